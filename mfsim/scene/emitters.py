"""``[[emitters]]``: openings, their layer lattices and the schedule of the layers.

An emitter pours layers of particles across its opening. Layer k is due at
``t_k = start + k spacing / speed`` (while ``t_k < end``), so consecutive layers are one
spacing apart along the flow; the emission itself (:mod:`mfsim.solvers.emit`) places a layer
that is emitted at time t > t_k at ``speed (t - t_k)`` downstream of the opening, so the
spacing holds whatever the step lengths. The arrays are sized for every layer the schedule
holds (:func:`scheduled_layers`); a paused emitter emits fewer, never more.

The opening's lattice: the axes across the flow are the coordinate axes other than the one
``direction`` is closest to, in order, tilted with ``direction`` (Gram-Schmidt). A disc (a
segment in 2D) is anchored at its centre (a particle sits there) and keeps the points within
``radius``; a rect is cell-centred, ``floor(size / spacing)`` points along each axis, like a
box block (:mod:`mfsim.scene.seeding`).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

#: fraction of a layer interval by which a due time may lie after the current time and still
#: count as due: the simulated time is a sum of steps, t_k a product, and the two differ in
#: the last bits when a layer falls on a step's end
DUE_SLACK = 1e-9
#: a new particle must keep this fraction of its emitter's spacing from every particle in the
#: simulation (else the layer waits): closer than half a spacing is an overlap. A free
#: stream's previous layer is one spacing ahead; a cohesive jet that slows down (DDR pulls a
#: thin stream towards its rest density) may close the gap to about 0.7 spacing and still
#: pours on
CLEARANCE = 0.5


def run_end_time(scene) -> float:
    """The simulated time the run reaches: end_time, else steps dt."""
    sim = scene.simulation
    if sim.end_time is not None:
        return float(sim.end_time)
    return sim.n_steps * float(sim.dt)


def emitter_spacing(scene, em) -> float:
    """The emitter's spacing: its own, else the spacing of its fluid's first block, else h/2."""
    if em.spacing is not None:
        return float(em.spacing)
    h = float(scene.simulation.kernel_radius)
    for blk in scene.blocks:
        if blk.fluid == em.fluid:
            return float(blk.spacing) if blk.spacing is not None else 0.5 * h
    return 0.5 * h


def flow_basis(direction) -> tuple[np.ndarray, np.ndarray]:
    """(unit direction (d,), across (d-1, d)): orthonormal axes across the flow, the
    coordinate axes other than the one closest to ``direction``, in order, made orthogonal to
    it and to each other."""
    u = np.asarray(direction, dtype=np.float64)
    u = u / np.linalg.norm(u)
    d = u.shape[0]
    main = int(np.argmax(np.abs(u)))
    axes = []
    for a in range(d):
        if a == main:
            continue
        e = np.zeros(d)
        e[a] = 1.0
        for b in [u, *axes]:
            e = e - (e @ b) * b
        axes.append(e / np.linalg.norm(e))
    return u, np.array(axes).reshape(d - 1, d)


def _cell_axis(width: float, spacing: float) -> np.ndarray:
    n = max(1, int(math.floor(width / spacing + 1e-9)))
    return spacing * (np.arange(n) - 0.5 * (n - 1))


def opening_points(em, spacing: float) -> np.ndarray:
    """(m, d) the positions of one layer of emitter ``em`` (a schema ``Emitter``) at its
    opening, lattice ``spacing``, in a fixed order."""
    _u, across = flow_basis(em.direction)
    k = across.shape[0]
    if em.shape == "disc":
        j = int(math.floor(em.radius / spacing + 1e-9))
        offs = [spacing * np.arange(-j, j + 1)] * k
    else:
        offs = [_cell_axis(w, spacing) for w in em.size]
    grid = np.meshgrid(*offs, indexing="ij")
    c = np.stack([g.ravel() for g in grid], axis=1)  # (m, d-1) coordinates across the flow
    if em.shape == "disc":
        c = c[np.einsum("ij,ij->i", c, c) <= em.radius * em.radius * (1 + 1e-12)]
    return np.asarray(em.center, dtype=np.float64) + c @ across


def scheduled_layers(start: float, interval: float, end: float) -> int:
    """Layers due in [start, end): the k >= 0 with start + k interval < end (less the slack
    :data:`DUE_SLACK` interval, the emission's tolerance, so the count is the emission's)."""
    limit = end - DUE_SLACK * interval
    if start >= limit:
        return 0
    k = max(0, int(math.ceil((limit - start) / interval)) - 1)
    while start + k * interval < limit:  # exact float rule, as the emission evaluates it
        k += 1
    while k > 0 and start + (k - 1) * interval >= limit:
        k -= 1
    return k


@dataclass
class EmitterArrays:
    """The emitters of a scene as arrays (e emitters, d dimensions).

    ``points``: per emitter, (m_e, d) positions of one layer at the opening; ``label`` (e,)
    int32 fluid index; ``velocity`` (e, d) speed times unit direction; ``speed``, ``spacing``,
    ``interval`` (spacing / speed), ``start``, ``end`` (e,) float64; ``layers`` (e,) int64 the
    layers the schedule holds; ``mass`` (e,) float64 the particle mass of the DDR mass model
    (density spacing^d; 0 with unit masses); ``first`` the seeding index of the first reserved
    particle (the seeded block particles come before); ``capacity`` the reserved particles,
    sum of layers times points.
    """

    points: list[np.ndarray]
    label: np.ndarray
    velocity: np.ndarray
    speed: np.ndarray
    spacing: np.ndarray
    interval: np.ndarray
    start: np.ndarray
    end: np.ndarray
    layers: np.ndarray
    mass: np.ndarray
    first: int
    capacity: int

    @property
    def count(self) -> int:
        return int(self.label.shape[0])

    def per_layer(self) -> np.ndarray:
        """(e,) particles in one layer of each emitter."""
        return np.array([p.shape[0] for p in self.points], dtype=np.int64)


def build_emitters(scene, first: int, mass_density: np.ndarray) -> EmitterArrays | None:
    """The scene's emitters as :class:`EmitterArrays` (None without emitters); ``first``: the
    particles seeded by the blocks; ``mass_density`` (f,) each fluid's mass density."""
    if not scene.emitters:
        return None
    names = [f.name for f in scene.fluids]
    d = scene.simulation.dimensions
    t_run = run_end_time(scene)
    pts, lab, vel, spd, spc, itv, t0, t1, lay, mass = ([] for _ in range(10))
    for em in scene.emitters:
        s = emitter_spacing(scene, em)
        u, _ = flow_basis(em.direction)
        end = t_run if em.end is None else min(float(em.end), t_run)
        interval = s / float(em.speed)
        pts.append(np.ascontiguousarray(opening_points(em, s)))
        lab.append(names.index(em.fluid))
        vel.append(float(em.speed) * u)
        spd.append(float(em.speed))
        spc.append(s)
        itv.append(interval)
        t0.append(float(em.start))
        t1.append(end)
        lay.append(scheduled_layers(float(em.start), interval, end))
        rho = float(mass_density[lab[-1]])
        mass.append(rho * s**d if scene.ddr.particle_mass == "density" else 0.0)
    layers = np.array(lay, dtype=np.int64)
    per = np.array([p.shape[0] for p in pts], dtype=np.int64)
    return EmitterArrays(
        points=pts,
        label=np.array(lab, dtype=np.int32),
        velocity=np.array(vel, dtype=np.float64).reshape(-1, d),
        speed=np.array(spd),
        spacing=np.array(spc),
        interval=np.array(itv),
        start=np.array(t0),
        end=np.array(t1),
        layers=layers,
        mass=np.array(mass),
        first=int(first),
        capacity=int((layers * per).sum()),
    )


def emitter_capacity(scene) -> list[int]:
    """Particles each emitter's schedule can emit (no arrays of particles are made)."""
    if not scene.emitters:
        return []
    arr = build_emitters(scene, 0, np.ones(len(scene.fluids)))
    return (arr.layers * arr.per_layer()).tolist()


def reserve_particles(em: EmitterArrays, pos, vel, lab, mass):
    """The seeded arrays (pos, vel (n, d), lab (n,), mass (n,) or None) extended by the
    particles the emitters can emit, emitter by emitter: at the opening, with the emitter's
    velocity, label and mass (where and what they will be when emitted: the guards' energy
    bound counts them, and the mass kernels are chosen over every mass the run can hold)."""
    xs, vs, ls, ms = [pos], [vel], [lab], [mass] if mass is not None else None
    for e in range(em.count):
        if em.layers[e] == 0:
            continue
        p = np.tile(em.points[e], (int(em.layers[e]), 1))
        xs.append(p)
        vs.append(np.repeat(em.velocity[e][None, :], p.shape[0], axis=0))
        ls.append(np.full(p.shape[0], em.label[e], dtype=lab.dtype))
        if ms is not None:
            ms.append(np.full(p.shape[0], em.mass[e]))
    cat = np.concatenate
    return (
        np.ascontiguousarray(cat(xs)),
        np.ascontiguousarray(cat(vs)),
        np.ascontiguousarray(cat(ls)),
        np.ascontiguousarray(cat(ms)) if ms is not None else None,
    )
