"""Surface tension of the DDR solver, measured: the mechanical pressure, Laplace's law and a
drop's oscillation (``docs/surface_tension.md``; the pressure is ``docs/method.md (M21)``).

DDR (Sakamoto eqs. (1)-(6), Clavet Alg. 2) has no surface tension coefficient of its own:
``[[fluids]] tension``, ``[ddr] interface_strength``, h, the stiffnesses and the particle
spacing together make one. This module measures it.

* :func:`measured_step`: one solver step that also returns the virial of the momentum every
  pair exchanged in it, (M21): the relaxation sweep is replayed by the solver's own kernel
  (:func:`relax_virial`), one particle at a time in the solver's order, so the displacements
  are exactly those of the step; :func:`region_pressure` turns them into a pressure.
* :func:`hydrostatic_column`: the check with a known answer: in a settled column the pressure
  at height y is the weight above y per unit width.
* :func:`laplace`: drops of several radii (a drop of one fluid inside another in a closed box,
  or a free drop in empty space), settled, with the pressure inside and outside; the fit
  Delta p = (d - 1) sigma / R (:func:`fit_sigma`) gives the effective sigma and its
  uncertainty.
* :func:`effective_sigma`: sigma for a parameter set, from :data:`TABLE` (written by
  ``scripts/surface_tension.py``) or by running :func:`laplace`.
* :func:`oscillation`: a drop deformed into an ellipse (ellipsoid), its mode-2 period against
  the inviscid prediction (:func:`mode2_omega`) with that sigma.

Units: lengths in h = 1 (scene units), time in the scene's unit, mass in particle masses
(``particle_mass = "unit"``: every particle has mass 1, so a mass density is a number density).
Pressure is then mass / time^2 in 2D (a force per length) and mass / (h time^2) in 3D; sigma is
mass h / time^2 in 2D (a force) and mass / time^2 in 3D.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, field

import numpy as np

from mfsim.jit import kernel
from mfsim.scene.calibrate import rest_density_at_rest
from mfsim.solvers.ddr_kernels import (
    relax_multi,
    relax_single,
    viscosity_impulses,
    viscosity_impulses_single,
)

#: defaults of the settling protocol, in time units of a scene with k = 1 and h = 1: kinetic
#: damping (every velocity zeroed when the kinetic energy passes a peak) until T_DAMP, free
#: motion for T_SKIP, then a sample every T_SAMPLE for T_AVG
T_DAMP, T_SKIP, T_AVG, T_SAMPLE = 30.0, 10.0, 60.0, 1.0
#: the bulk regions keep this far (h) from the interface and from the walls
INNER_MARGIN, OUTER_MARGIN, WALL_MARGIN = 1.5, 1.5, 1.0


# ----------------------------------------------------------------------- parameters
@dataclass(frozen=True)
class Fluid:
    """The DDR parameters of one fluid (on both sides of an interface alike), scene units.

    ``spacing``: the lattice spacing (number density 1 / spacing^d); ``rest_density``: the
    kernel-sum rest density, by default the one at which that lattice is at rest
    (:func:`mfsim.scene.calibrate.rest_density_at_rest`, ``docs/method.md (M4)``)."""

    tension: float = 1.0
    interface_strength: float = 0.3
    k: float = 1.0
    k_near: float = 2.5
    spacing: float = 0.4259
    dims: int = 2
    h: float = 1.0
    rest_density: float | None = None
    viscosity: float = 0.3
    quadratic_viscosity: float = 0.1

    @property
    def rho0(self) -> float:
        if self.rest_density is not None:
            return float(self.rest_density)
        return rest_density_at_rest(self.spacing, self.h, self.dims, self.k, self.k_near)


def _ball_volume(r: float, d: int) -> float:
    return math.pi * r * r if d == 2 else 4.0 / 3.0 * math.pi * r**3


# ----------------------------------------------------------------------- pressure (M21)
@kernel
def relax_virial(x, labels, rho0, ktension, k, k_near, h, dt, offsets, indices, visit, single, wv):
    """One double density relaxation sweep (Sakamoto eqs. (1)-(4), Clavet Alg. 2) on x, by
    :func:`mfsim.solvers.ddr_kernels.relax_multi` itself (``relax_single`` when ``single``: the
    one-fluid plan), particle by particle in the order ``visit`` (m,) int64, adding the virial of every displacement to ``wv`` (n,)
    (``docs/method.md (M21)``).

    x (n, d) the predicted positions (moved in place, exactly as the solver's pass moves them
    when ``visit`` is its order); labels (n,); rho0, ktension (f,); offsets (n+1,), indices:
    CSR lists holding every pair within h. When i is relaxed, each neighbour j moves by
    dx_j = D n_ij / 2 (unit masses: the force on j is dx_j / dt^2 for this step) and the pair
    gets the virial (x_j - x_i)_a (dx_j)_a / dt^2 along each axis a, half booked to i and half
    to j (h^2 / time^2).
    """
    d = x.shape[1]
    buf = np.empty((64, d))
    xi = np.empty(d)
    inv = 1.0 / (dt * dt)
    for t in range(visit.shape[0]):
        i = visit[t]
        o = offsets[i]
        row = offsets[i + 1] - o
        if row > buf.shape[0]:
            buf = np.empty((2 * row, d))
        for a in range(d):
            xi[a] = x[i, a]
        for p in range(row):
            j = indices[o + p]
            for a in range(d):
                buf[p, a] = x[j, a]
        if single:
            kt = ktension[0]
            relax_single(x, rho0[0], kt * k, kt * k_near, h, dt, offsets, indices, i, i + 1)
        else:
            relax_multi(x, labels, rho0, ktension, k, k_near, h, dt, offsets, indices, i, i + 1)
        for p in range(row):
            j = indices[o + p]
            for a in range(d):
                c = 0.5 * inv * (buf[p, a] - xi[a]) * (x[j, a] - buf[p, a])
                wv[i, a] += c
                wv[j, a] += c


@kernel
def viscosity_virial(x, v, labels, alpha, beta, h, dt, offsets, indices, upper, visit, single, wv):
    """The viscosity impulses (Sakamoto eqs. (7)-(8)) by
    :func:`mfsim.solvers.ddr_kernels.viscosity_impulses` itself (``viscosity_impulses_single``
    when ``single``), row by row in the order ``visit`` (m,) int64, adding the virial of every
    impulse to ``wv`` (n, d), its diagonal components (``docs/method.md (M21)``).

    x (n, d) positions (the pass moves none); v (n, d) velocities, changed in place as the
    solver's pass changes them when ``visit`` is its order; offsets, indices, upper: the
    pass's lists (row i's pairs j > i are indices[upper[i]:offsets[i + 1]]). A pair's impulse
    changes v_j by dv_j (unit masses: the force on j is dv_j / dt) and gets the virial
    (x_j - x_i)_a (dv_j)_a / dt along each axis a, half booked to i and half to j
    (h^2 / time^2).
    """
    d = x.shape[1]
    buf = np.empty((64, d))
    inv = 1.0 / dt
    for t in range(visit.shape[0]):
        i = visit[t]
        o = upper[i]
        row = offsets[i + 1] - o
        if row <= 0:
            continue
        if row > buf.shape[0]:
            buf = np.empty((2 * row, d))
        for p in range(row):
            j = indices[o + p]
            for a in range(d):
                buf[p, a] = v[j, a]
        if single:
            viscosity_impulses_single(
                x, v, alpha[0], beta[0], h, dt, offsets, indices, upper, i, i + 1
            )
        else:
            viscosity_impulses(x, v, labels, alpha, beta, h, dt, offsets, indices, upper, i, i + 1)
        for p in range(row):
            j = indices[o + p]
            for a in range(d):
                c = 0.5 * inv * (x[j, a] - x[i, a]) * (v[j, a] - buf[p, a])
                wv[i, a] += c
                wv[j, a] += c


def neighbour_pairs(x: np.ndarray, h: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Every pair (i < j) with r_ij < h: (i (m,), j (m,), r (m,)); x (n, d)."""
    from mfsim.solvers.neighbours import build_verlet_lists, grid_for

    x = np.ascontiguousarray(x, dtype=np.float64)
    n = x.shape[0]
    if n == 0:
        e = np.zeros(0, dtype=np.int64)
        return e, e, np.zeros(0)
    lo, cell, dims = grid_for(x, float(h))
    offsets, indices, _ = build_verlet_lists(x, float(h), lo, cell, dims)
    rows = np.repeat(np.arange(n), np.diff(offsets))
    cols = indices.astype(np.int64)
    up = cols > rows
    rows, cols = rows[up], cols[up]
    r = np.linalg.norm(x[cols] - x[rows], axis=1)
    keep = r < h
    return rows[keep], cols[keep], r[keep]


def pair_forces(
    x: np.ndarray,
    labels: np.ndarray,
    rest_density: np.ndarray,
    tension: np.ndarray,
    interface: np.ndarray,
    k: float,
    k_near: float,
    h: float,
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """The central pair forces of a DDR state in the limit dt -> 0, ``docs/method.md (M21)``.

    x (n, d) positions; labels (n,) fluid index; rest_density, tension (f,) rho0 and k_tension
    per fluid; interface (f, f) k_interface; k, k_near the stiffnesses; unit masses. Returns
    (i, j, r, F_relax, F_interface), each (m,): every pair within h once (i < j), its distance
    and the force each particle of the pair exerts on the other along n_ij, positive when
    repulsive (mass h / time^2):

        F_relax     = ((P_i + P_j)(1 - q) + (P_near_i + P_near_j)(1 - q)^2) / 2
        F_interface = -s k_int (1 - q) / 2

    with P, P_near of Sakamoto eqs. (3)-(4) evaluated on x and s of eq. (6).
    """
    labels = np.asarray(labels)
    i, j, r = neighbour_pairs(x, h)
    n = x.shape[0]
    w = 1.0 - r / h
    rho0 = np.asarray(rest_density, dtype=np.float64)
    w2, w3 = w * w, w * w * w
    rho = np.bincount(i, w2, n) + np.bincount(j, w2, n)
    near = np.bincount(i, w3, n) + np.bincount(j, w3, n)
    mix = np.bincount(i, w2 * rho0[labels[j]], n) + np.bincount(j, w2 * rho0[labels[i]], n)
    kt = np.asarray(tension, dtype=np.float64)[labels]
    safe = np.where(rho > 0.0, rho, 1.0)
    p = np.where(rho > 0.0, kt * k * (rho - mix / safe), 0.0)
    pn = np.where(rho > 0.0, kt * k_near * near, 0.0)
    li, lj = labels[i], labels[j]
    s = np.where(li == lj, 1.0, -1.0)
    kint = np.asarray(interface, dtype=np.float64)[li, lj]
    f_relax = 0.5 * ((p[i] + p[j]) * w + (pn[i] + pn[j]) * w2)
    f_int = -0.5 * s * kint * w
    return i, j, r, f_relax, f_int


def interface_virial(x: np.ndarray, labels: np.ndarray, interface: np.ndarray, h: float):
    """(n, d) the virial of the interface impulses, Sakamoto eqs. (5)-(6), at positions x
    (n, d), its diagonal components: each pair's (r_a n_a) F_interface (:func:`pair_forces`)
    split evenly between its two particles (h^2 / time^2). The impulses depend on positions
    alone, so this is exact at any dt."""
    labels = np.asarray(labels)
    n, d = x.shape
    out = np.zeros((n, d))
    kint = np.asarray(interface, dtype=np.float64)
    if not np.any(kint > 0.0):
        return out
    i, j, r = neighbour_pairs(x, h)
    s = np.where(labels[i] == labels[j], 1.0, -1.0)
    f = -0.5 * s * kint[labels[i], labels[j]] * (1.0 - r / h)
    rv = x[j] - x[i]
    for a in range(d):
        half = 0.5 * f * rv[:, a] * rv[:, a] / r
        out[:, a] = np.bincount(i, half, n) + np.bincount(j, half, n)
    return out


def formula_virial(x: np.ndarray, arrays) -> np.ndarray:
    """(n, d) the diagonal virial of the dt -> 0 pair forces (:func:`pair_forces`, viscosity
    left out) on one configuration x (n, d) of a scene's arrays, each pair's share split
    evenly, h^2 / time^2: what (M21) would give without the replay of the step."""
    a = arrays
    i, j, r, fr, fi = pair_forces(
        x, a.labels, a.rest_density, a.tension, a.interface, a.stiffness, a.near_stiffness, a.h
    )
    n, d = x.shape
    rv = x[j] - x[i]
    out = np.zeros((n, d))
    f = fr + fi
    for k in range(d):
        half = 0.5 * f * rv[:, k] * rv[:, k] / r
        out[:, k] = np.bincount(i, half, n) + np.bincount(j, half, n)
    return out


def _visit_order(solver) -> np.ndarray:
    """The order in which the solver's relaxation visits its particles (current order):
    0..n-1 in the sequential order (M9); in the parallel order (M10) every even slab, then
    every odd slab, each in index order (slabs of one parity share no neighbour, so this
    sequential order gives the parallel sweep's results)."""
    n = solver.n_active
    if solver.order != "parallel":
        return np.arange(n, dtype=np.int64)
    slabs = solver.neighbours.slabs
    m = slabs.shape[0] - 1
    parts = [
        np.arange(slabs[s], slabs[s + 1], dtype=np.int64) for p in (0, 1) for s in range(p, m, 2)
    ]
    return np.concatenate(parts) if parts else np.zeros(0, dtype=np.int64)


def measured_step(sim) -> tuple[np.ndarray, np.ndarray]:
    """Advance a :class:`mfsim.simulation.Simulation` of a DDR scene one step (its plan's
    passes, then the guards) and return, in seeding order, (kinetic (n, d), virial (n, d)),
    the diagonal components of each particle's m v_a v_a after the step and of its share of
    the virial of the step's interface and viscosity impulses and relaxation displacements
    (:func:`interface_virial`, :func:`viscosity_virial`, :func:`relax_virial`: the last two
    replayed exactly), h^2 / time^2. The stress of a region is their sum over its particles
    over its volume, the pressure the mean of the diagonal (:func:`region_stress`,
    :func:`region_pressure`, ``docs/method.md (M21)``).

    Unit masses, a closed box, no obstacles. Raises RuntimeError if the replay does not give
    the solver's own relaxation (the solver changed under this module)."""
    s = sim.solver
    a = s.arrays
    if a.particle_mass != "unit" or a.has_open_sides or a.obstacle_kind.shape[0]:
        raise ValueError("measured_step: unit masses, a closed box and no obstacles only")
    n, d = s.n_active, a.d
    out_w = np.zeros((a.n, d))  # seeding order: a refresh may re-sort the particles mid-step
    relaxed = False
    single = a.n_fluids == 1
    for p in s.plan:
        if p.name == "interface":
            out_w[s.ids[:n]] += interface_virial(s.x[:n], s.labels[:n], a.interface, a.h)
        if p.name == "viscosity":
            wv = np.zeros((n, d))
            vr = s.v[:n].copy()
            nb = s.neighbours
            x = s.x[:n]
            lab = s.labels[:n]
            args = (x, vr, lab, a.viscosity, a.quadratic_viscosity, a.h, a.dt)
            viscosity_virial(
                *args, nb.near_ends, nb.near_indices, nb.upper, _visit_order(s), single, wv
            )
            if s.order == "parallel" and nb.n_extra:
                i0, i1 = nb.extra_rows
                extra = np.arange(i0, i1, dtype=np.int64)
                viscosity_virial(
                    *args, nb.extra_offsets, nb.extra_indices, nb.extra_offsets, extra, single, wv
                )
            p.run()
            if not np.array_equal(vr, s.v[:n]):
                raise RuntimeError("measured_step: the replayed viscosity differs from the step")
            out_w[s.ids[:n]] += wv
            continue
        if p.name == "relax":
            wv = np.zeros((n, d))
            xr = s.x[:n].copy()
            nb = s.neighbours
            relax_virial(
                xr,
                s.labels[:n],
                a.rest_density,
                a.tension,
                a.stiffness,
                a.near_stiffness,
                a.h,
                a.dt,
                nb.offsets,
                nb.indices,
                _visit_order(s),
                single,
                wv,
            )
            p.run()
            if not np.array_equal(xr, s.x[:n]):
                raise RuntimeError("measured_step: the replayed relaxation differs from the step")
            out_w[s.ids[:n]] += wv
            relaxed = True
        else:
            p.run()
    if not relaxed:
        raise RuntimeError("measured_step: the solver's plan has no relax pass")
    s.step_index += 1
    s.time = s.step_index * a.dt
    sim.check()
    out_k = np.zeros((a.n, d))
    out_k[s.ids[:n]] = s.v[:n] * s.v[:n]
    return out_k, out_w


def region_stress(
    kin: np.ndarray, wv: np.ndarray, mask: np.ndarray, volume: float, weight=None
) -> np.ndarray:
    """(d,) the normal stresses p_aa of a region, ``docs/method.md (M21)``: the kinetic and
    virial terms (:func:`measured_step`, (n, d)) summed over the particles in ``mask`` (n,),
    each times ``weight`` (n,) if given, over the region's ``volume`` (h^d: an area in 2D; with
    a weight, the integral of the weight)."""
    t = kin[mask] + wv[mask]
    if weight is not None:
        t = t * np.asarray(weight)[mask][:, None]
    return t.sum(axis=0) / volume


def region_pressure(
    kin: np.ndarray, wv: np.ndarray, mask: np.ndarray, volume: float, weight=None
) -> float:
    """The pressure of a region, the mean of its normal stresses (:func:`region_stress`)."""
    return float(np.mean(region_stress(kin, wv, mask, volume, weight)))


def kinetic_damping(sim, ke_prev: float) -> float:
    """Zero every velocity when the kinetic energy has passed a peak (it fell since the last
    call): the path to rest changes, not the state at rest. Returns the energy to pass next."""
    v = sim.solver.v
    ke = float(np.einsum("ij,ij->", v, v))
    if ke < ke_prev:
        v[...] = 0.0
        return 0.0
    return ke


# ----------------------------------------------------------------------- hydrostatic check
@dataclass
class Column:
    """A settled hydrostatic column: normal stress p_yy against the weight above."""

    dims: int
    dt: float
    n: int
    heights: list  #: window centres (h above the floor)
    p_yy: list  #: measured vertical normal stress (M21)
    pressure: list  #: measured pressure, the mean normal stress (M21)
    weight: list  #: the weight above each height per unit width (area): the known p_yy
    samples: int
    p_yy_formula: list = field(default_factory=list)  #: p_yy without the replay

    @property
    def ratio(self) -> float:
        """Mean of p_yy / weight over the windows."""
        return float(np.mean(np.asarray(self.p_yy) / np.asarray(self.weight)))

    def as_dict(self) -> dict:
        return {**asdict(self), "ratio": self.ratio}


def column_scene(
    dims: int = 2,
    dt: float = 0.2,
    width: float = 8.0,
    depth: float = 10.0,
    gravity: float = 0.05,
    fluid: Fluid | None = None,
    empty_fluid: bool = False,
) -> dict:
    """A scene dict: one fluid filling a closed box ``width`` wide (and deep in 3D) to
    ``depth``, seeded on its lattice, with 3 h of air above, under gravity. ``empty_fluid``:
    the scene also names a second fluid with no particles (the solver then runs its
    multi-fluid kernels, the same physics)."""
    f = fluid or Fluid(dims=dims, spacing=_at_rest_spacing(dims), interface_strength=0.0)
    d = dims
    lo = [0.0] * d
    hi_dom = [width, depth + 3.0] + ([width] if d == 3 else [])
    hi_blk = [width, depth] + ([width] if d == 3 else [])
    g = [0.0] * d
    g[1] = -float(gravity)
    return {
        "simulation": {
            "dimensions": d,
            "dt": dt,
            "steps": 1,
            "kernel_radius": f.h,
            "gravity": g,
        },
        "ddr": {
            "stiffness": f.k,
            "near_stiffness": f.k_near,
            "interface_strength": f.interface_strength,
        },
        "domain": {"min": lo, "max": hi_dom},
        "fluids": [
            {
                "name": name,
                "rest_density": f.rho0,
                "tension": f.tension,
                "viscosity": f.viscosity,
                "quadratic_viscosity": f.quadratic_viscosity,
            }
            for name in (["liquid", "unused"] if empty_fluid else ["liquid"])
        ],
        "blocks": [{"fluid": "liquid", "min": lo, "max": hi_blk, "spacing": f.spacing}],
    }


def hydrostatic_column(
    dims: int = 2,
    dt: float = 0.2,
    width: float | None = None,
    depth: float | None = None,
    gravity: float = 0.05,
    t_settle: float = 130.0,
    t_avg: float = 60.0,
    window: float = 0.75,
    fluid: Fluid | None = None,
    empty_fluid: bool = False,
) -> Column:
    """Settle :func:`column_scene` (kinetic damping for all but the last 30 time units), then
    measure (:func:`measured_step`, one sample per time unit) the stresses in Gaussian windows
    (standard deviation ``window``) over the full width, at heights from 2 h above the floor to
    2 h below the surface, against the weight above per unit width, g N_above / W^(d-1),
    smoothed by the same window: the exact p_yy of a column at rest, since the walls are
    frictionless and hold it up from below only. ``empty_fluid``: see :func:`column_scene`."""
    from mfsim.simulation import Simulation

    width = width if width is not None else (8.0 if dims == 2 else 5.0)
    depth = depth if depth is not None else (10.0 if dims == 2 else 8.0)
    data = column_scene(dims, dt, width, depth, gravity, fluid, empty_fluid)
    sim = Simulation(data, source="hydrostatic column")
    ke = 0.0
    for _ in range(int(round((t_settle - 30.0) / dt))):
        sim.step()
        ke = kinetic_damping(sim, ke)
    sim.step(int(round(30.0 / dt)))
    every = max(1, int(round(1.0 / dt)))
    section = width ** (dims - 1)
    samples = []
    for it in range(int(round(t_avg / dt))):
        if it % every:
            sim.step()
            continue
        kin, wv = measured_step(sim)
        x = np.array(sim.frame()[0])
        samples.append((x, kin, wv, formula_virial(x, sim.arrays)))
    top = float(np.median([np.sort(x[:, 1])[-max(1, len(x) // 50)] for x, *_ in samples]))
    centres = np.arange(2.0, top - 2.0 + 1e-9, 0.5)
    every_p = np.ones(sim.arrays.n, dtype=bool)
    pyy, pm, ref, pyf = [], [], [], []
    for x, kin, wv, wf in samples:
        y = x[:, 1]
        ys = np.sort(y)
        rows_s, rows_r, rows_f = [], [], []
        for c in centres:
            phi = np.exp(-0.5 * ((y - c) / window) ** 2)
            vol = section * math.sqrt(2 * math.pi) * window
            rows_s.append(region_stress(kin, wv, every_p, vol, phi))
            rows_f.append(region_stress(kin, wf, every_p, vol, phi)[1])
            yy = np.linspace(c - 5 * window, c + 5 * window, 401)
            ph = np.exp(-0.5 * ((yy - c) / window) ** 2)
            above = len(ys) - np.searchsorted(ys, yy)
            rows_r.append(gravity * float(np.sum(ph * above) / np.sum(ph)) / section)
        st = np.array(rows_s)
        pyy.append(st[:, 1])
        pm.append(st.mean(axis=1))
        ref.append(rows_r)
        pyf.append(rows_f)
    return Column(
        dims,
        dt,
        sim.arrays.n,
        centres.tolist(),
        np.mean(pyy, axis=0).tolist(),
        np.mean(pm, axis=0).tolist(),
        np.mean(ref, axis=0).tolist(),
        len(samples),
        np.mean(pyf, axis=0).tolist(),
    )


def _at_rest_spacing(dims: int, rest_density: float = 3.0, k: float = 1.0, k_near: float = 2.5):
    from mfsim.scene.calibrate import spacing_at_rest

    return spacing_at_rest(rest_density, 1.0, dims, k, k_near)


# ----------------------------------------------------------------------- Laplace
def drop_scene(
    fluid: Fluid,
    radius: float,
    surface: str = "interface",
    dt: float = 0.2,
    seed: int = 0,
    jitter: float = 0.3,
    margin: float | None = None,
) -> dict:
    """A scene dict, no gravity: a disc (ball) of fluid "drop" of ``radius`` at the centre of a
    closed square (cube) box ``2 radius + 2 margin`` wide, rounded up to whole spacings. ``surface = "interface"``: the rest
    of the box is fluid "outer", with the same parameters (so only the interface terms tell
    them apart); ``"free"``: the rest is empty (fluid "outer" has no particles). Both fluids on
    the lattice of ``fluid.spacing``, jittered by ``jitter`` spacings (``seed``)."""
    if surface not in ("interface", "free"):
        raise ValueError(f"surface: {surface!r} is not 'interface' or 'free'")
    d = fluid.dims
    if margin is None:
        margin = (4.0 if d == 2 else 3.0) if surface == "interface" else 4.0
    # a whole number of spacings: the lattice then meets every wall half a spacing away, as
    # it meets itself. Otherwise the outer fluid starts compressed against the walls or pulls
    # away from them, and in 3D it settles denser or thinner than the drop (a frozen stress
    # that Delta p then shows: 3D, R = 4 h, a box of 26.94 spacings gave a third of it)
    size = fluid.spacing * math.ceil((2.0 * radius + 2.0 * margin) / fluid.spacing - 1e-9)
    centre = [0.5 * size] * d

    def fl(name):
        return {
            "name": name,
            "rest_density": fluid.rho0,
            "tension": fluid.tension,
            "viscosity": fluid.viscosity,
            "quadratic_viscosity": fluid.quadratic_viscosity,
        }

    blocks = []
    if surface == "interface":
        blocks.append(
            {
                "fluid": "outer",
                "min": [0.0] * d,
                "max": [size] * d,
                "spacing": fluid.spacing,
                "jitter": jitter,
            }
        )
    blocks.append(
        {
            "fluid": "drop",
            "shape": "sphere",
            "center": centre,
            "radius": radius,
            "spacing": fluid.spacing,
            "jitter": jitter,
        }
    )
    return {
        "simulation": {
            "dimensions": d,
            "dt": dt,
            "steps": 1,
            "kernel_radius": fluid.h,
            "gravity": [0.0] * d,
            "seed": int(seed),
        },
        "ddr": {
            "stiffness": fluid.k,
            "near_stiffness": fluid.k_near,
            "interface_strength": fluid.interface_strength,
        },
        "domain": {"min": [0.0] * d, "max": [size] * d},
        "fluids": [fl("outer"), fl("drop")],
        "blocks": blocks,
    }


@dataclass
class DropRun:
    """One settled drop: its equimolar radius and the pressures inside and outside."""

    radius: float  #: seeded radius (h)
    seed: int
    n: int  #: particles
    r_eq: float  #: equimolar radius (h), the mean over the samples
    p_in: float
    p_out: float
    dp: float  #: mean p_in - p_out
    dp_err: float  #: its standard error from 6 block means of the samples
    density_in: float  #: number density of the drop's core (mass density, unit masses)
    density_out: float  #: of the outer fluid's bulk (0 for a free drop)
    samples: int
    failed: str | None = None


def settle(sim, t_damp: float, t_skip: float) -> None:
    """Kinetic damping (:func:`kinetic_damping`) until ``t_damp``, then free steps for
    ``t_skip`` (time units)."""
    dt = sim.arrays.dt
    ke = 0.0
    for _ in range(int(round(t_damp / dt))):
        sim.step()
        ke = kinetic_damping(sim, ke)
    sim.step(int(round(t_skip / dt)))


def drop_regions(x: np.ndarray, drop: np.ndarray, radius: float, size: float, d: int):
    """The regions of a drop snapshot x (n, d) (drop (n,) bool): returns (r_eq, inner mask,
    inner volume, outer mask, outer volume, core density). r_eq is the equimolar radius,
    (N_drop / (c_d n_core))^(1/d), c_d the unit ball's volume and n_core the number density
    within ``radius`` - INNER_MARGIN of the drop's centroid; the inner region is the drop's
    particles within r_eq - INNER_MARGIN, the outer one the other particles beyond
    r_eq + OUTER_MARGIN and at least WALL_MARGIN from every wall of the box [0, size]^d."""
    c = x[drop].mean(axis=0)
    r = np.linalg.norm(x - c, axis=1)
    core_r = max(radius - INNER_MARGIN, 0.5)
    n_core = np.count_nonzero(drop & (r < core_r)) / _ball_volume(core_r, d)
    unit = _ball_volume(1.0, d)
    r_eq = (np.count_nonzero(drop) / (unit * n_core)) ** (1.0 / d) if n_core > 0 else radius
    r_in = max(r_eq - INNER_MARGIN, 0.5)
    inner = drop & (r < r_in)
    r_out = r_eq + OUTER_MARGIN
    wall = np.min(np.minimum(x, size - x), axis=1)
    outer = (~drop) & (r > r_out) & (wall > WALL_MARGIN)
    v_out = (size - 2.0 * WALL_MARGIN) ** d - _ball_volume(r_out, d)
    return r_eq, inner, _ball_volume(r_in, d), outer, v_out, n_core


def measure_drop(
    fluid: Fluid,
    radius: float,
    surface: str = "interface",
    dt: float = 0.2,
    seed: int = 0,
    t_damp: float = T_DAMP,
    t_skip: float = T_SKIP,
    t_avg: float = T_AVG,
    t_sample: float = T_SAMPLE,
) -> DropRun:
    """Settle :func:`drop_scene` (:func:`settle`), then sample the pressures (M21) inside and
    outside the drop (:func:`drop_regions`) every ``t_sample`` for ``t_avg``."""
    from mfsim.errors import BlowUpError
    from mfsim.simulation import Simulation

    data = drop_scene(fluid, radius, surface, dt, seed)
    d = fluid.dims
    size = data["domain"]["max"][0]
    sim = Simulation(data, source="Laplace drop")
    drop = sim.labels == 1
    every = max(1, int(round(t_sample / dt)))
    rows = []
    try:
        settle(sim, t_damp, t_skip)
        for it in range(int(round(t_avg / dt))):
            if it % every:
                sim.step()
                continue
            kin, wv = measured_step(sim)
            x = np.array(sim.frame()[0])
            r_eq, inner, v_in, outer, v_out, n_core = drop_regions(x, drop, radius, size, d)
            p_in = region_pressure(kin, wv, inner, v_in)
            if surface == "interface":
                p_out = region_pressure(kin, wv, outer, v_out)
                n_out = np.count_nonzero(outer) / v_out
            else:
                p_out, n_out = 0.0, 0.0
            rows.append((r_eq, p_in, p_out, n_core, n_out))
    except BlowUpError as exc:
        return DropRun(radius, seed, sim.arrays.n, *([float("nan")] * 7), 0, str(exc))
    a = np.array(rows)
    dps = a[:, 1] - a[:, 2]
    blocks = [b.mean() for b in np.array_split(dps, min(6, len(dps))) if len(b)]
    err = float(np.std(blocks, ddof=1) / math.sqrt(len(blocks))) if len(blocks) > 1 else 0.0
    return DropRun(
        radius,
        seed,
        sim.arrays.n,
        float(a[:, 0].mean()),
        float(a[:, 1].mean()),
        float(a[:, 2].mean()),
        float(dps.mean()),
        err,
        float(a[:, 3].mean()),
        float(a[:, 4].mean()),
        len(rows),
    )


def fit_sigma(radii, dp, err, d: int) -> tuple[float, float, float]:
    """Weighted least squares of Delta p = (d - 1) sigma / R through the origin (Laplace).

    radii, dp, err (m,): radii, pressure jumps and their standard errors. Returns (sigma, its
    uncertainty, chi^2 per degree of freedom): the uncertainty is the fit's standard error,
    scaled up by sqrt(chi^2 / dof) when that exceeds 1 (the scatter of the points about the
    1 / R law is then larger than their error bars say)."""
    x = (d - 1) / np.asarray(radii, dtype=float)
    y = np.asarray(dp, dtype=float)
    e = np.maximum(np.asarray(err, dtype=float), 1e-12)
    w = 1.0 / e**2
    sxx = float(np.sum(w * x * x))
    sigma = float(np.sum(w * x * y) / sxx)
    dof = max(len(x) - 1, 1)
    chi2 = float(np.sum(w * (y - sigma * x) ** 2) / dof)
    unc = math.sqrt(1.0 / sxx) * max(1.0, math.sqrt(chi2))
    return sigma, unc, chi2


@dataclass
class Laplace:
    """Laplace's law fitted over several drops: sigma and the runs behind it."""

    fluid: dict
    surface: str
    dt: float
    sigma: float
    uncertainty: float
    chi2: float
    points: list  #: per radius: R, dp, dp_err, sigma_R = dp R / (d - 1), densities, runs
    runs: list = field(default_factory=list)
    #: the fit Delta p = (d - 1) sigma / R + c, for the record
    offset_fit: dict = field(default_factory=dict)
    scatter: float | None = None  #: the pooled relative scatter of dp between seeds

    def as_dict(self) -> dict:
        return asdict(self)


def combine_seeds(runs: list[DropRun], rel_scatter: float | None = None):
    """(R, dp, dp_err, density_in, density_out) over the runs of one radius: means, and the
    standard error of the mean dp. Its variance is the seeds' scatter (the pooled relative
    ``rel_scatter`` times |dp|, when given, else this radius' own sample variance) plus the
    runs' own block errors, over the number of runs."""
    ok = [r for r in runs if r.failed is None]
    dp = np.array([r.dp for r in ok])
    own = np.array([r.dp_err for r in ok])
    n = len(ok)
    if rel_scatter is not None:
        spread = (rel_scatter * float(dp.mean())) ** 2
    else:
        spread = float(np.var(dp, ddof=1)) if n > 1 else 0.0
    err = math.sqrt((spread + float(np.mean(own**2))) / n)
    return (
        float(np.mean([r.r_eq for r in ok])),
        float(dp.mean()),
        err,
        float(np.mean([r.density_in for r in ok])),
        float(np.mean([r.density_out for r in ok])),
    )


def pooled_scatter(groups: list[list[DropRun]]) -> float | None:
    """The relative scatter of dp between seeds, pooled over radii: sqrt of the sum over radii
    and seeds of ((dp - mean) / mean)^2 over the sum of (seeds - 1). The settled drops are
    amorphous solids whose frozen structure differs from seed to seed, a scatter much larger
    than one run's time fluctuations and about the same fraction of dp at every radius; pooled,
    a few seeds per radius estimate it. None with one seed per radius."""
    num, dof = 0.0, 0
    for g in groups:
        dp = np.array([r.dp for r in g if r.failed is None])
        if len(dp) < 2 or dp.mean() == 0.0:
            continue
        num += float(np.sum(((dp - dp.mean()) / dp.mean()) ** 2))
        dof += len(dp) - 1
    return math.sqrt(num / dof) if dof else None


def laplace(
    fluid: Fluid,
    radii,
    surface: str = "interface",
    dt: float = 0.2,
    seeds=(0, 1, 2),
    progress=None,
    **times,
) -> Laplace:
    """Run :func:`measure_drop` for every radius and seed and fit Laplace's law
    (:func:`fit_sigma`) on the per-radius means (:func:`combine_seeds`, with the seeds' scatter
    pooled over the radii, :func:`pooled_scatter`). ``times``: t_damp,
    t_skip, t_avg, t_sample of :func:`measure_drop`. ``progress(run)`` is called after each
    run."""
    d = fluid.dims
    runs, groups, points = [], [], []
    for R in radii:
        these = []
        for s in seeds:
            run = measure_drop(fluid, float(R), surface, dt, int(s), **times)
            these.append(run)
            runs.append(run)
            if progress is not None:
                progress(run)
        if any(r.failed is None for r in these):
            groups.append((float(R), these))
    rel = pooled_scatter([g for _, g in groups])
    for R, these in groups:
        r_eq, dp, err, n_in, n_out = combine_seeds(these, rel)
        points.append(
            {
                "R_seeded": float(R),
                "R": r_eq,
                "dp": dp,
                "dp_err": err,
                "sigma_R": dp * r_eq / (d - 1),
                "sigma_R_err": err * r_eq / (d - 1),
                "density_in": n_in,
                "density_out": n_out,
                "runs": len([r for r in these if r.failed is None]),
            }
        )
    if not points:
        nan = float("nan")
        return Laplace(asdict(fluid), surface, dt, nan, nan, nan, [], [asdict(r) for r in runs])
    R = [p["R"] for p in points]
    sigma, unc, chi2 = fit_sigma(R, [p["dp"] for p in points], [p["dp_err"] for p in points], d)
    off = {}
    if len(points) >= 3:
        x = (d - 1) / np.asarray(R)
        w = 1.0 / np.maximum([p["dp_err"] for p in points], 1e-12) ** 2
        A = np.stack([x, np.ones_like(x)], axis=1) * np.sqrt(w)[:, None]
        coef, *_ = np.linalg.lstsq(A, np.array([p["dp"] for p in points]) * np.sqrt(w), rcond=None)
        cov = np.linalg.inv(A.T @ A)
        off = {
            "sigma": float(coef[0]),
            "sigma_err": float(math.sqrt(cov[0, 0])),
            "c": float(coef[1]),
            "c_err": float(math.sqrt(cov[1, 1])),
        }
    return Laplace(
        asdict(fluid), surface, dt, sigma, unc, chi2, points, [asdict(r) for r in runs], off, rel
    )


# ----------------------------------------------------------------------- oscillation
def mode2_omega(sigma: float, radius: float, rho_in: float, rho_out: float, d: int) -> float:
    """Angular frequency of the n = 2 shape mode of an inviscid drop (mass density rho_in,
    radius R) in an inviscid outer fluid (rho_out; 0: empty space), surface tension sigma:

        2D (a cylinder, Rayleigh 1879):  omega^2 = (n^3 - n) sigma / ((rho_in + rho_out) R^3)
        3D (a sphere, Lamb 1932 s. 275): omega^2 = (n-1) n (n+1) (n+2) sigma
                                                    / (((n+1) rho_in + n rho_out) R^3)

    (``docs/surface_tension.md``)."""
    n = 2
    if d == 2:
        w2 = (n**3 - n) * sigma / ((rho_in + rho_out) * radius**3)
    else:
        w2 = (
            (n - 1)
            * n
            * (n + 1)
            * (n + 2)
            * sigma
            / (((n + 1) * rho_in + n * rho_out) * radius**3)
        )
    return math.sqrt(w2) if w2 > 0 else float("nan")


def mode2_displacement(r: np.ndarray, inside: np.ndarray, radius: float, eps: float):
    """(n, d) displacements that deform a disc (ball) of ``radius`` into the n = 2 mode with
    relative amplitude ``eps``: radius(theta) = R (1 + eps cos 2 theta) (2D), R (1 + eps P_2(cos
    theta)) about the last axis (3D). r (n, d): positions relative to the centre; inside (n,):
    the drop's particles. Inside, the volume-preserving linear map (an ellipse, a spheroid);
    outside, the gradient of the decaying potential (r^-2 cos 2 theta, r^-3 P_2) whose radial
    displacement matches at R, so that an outer fluid stays incompressible and in contact to
    first order in eps."""
    n, d = r.shape
    out = np.zeros_like(r)
    ri = r[inside]
    if d == 2:
        out[inside] = ri * np.array([eps, -eps / (1.0 + eps)])
    else:
        out[inside] = ri * np.array([1.0 / math.sqrt(1.0 + eps) - 1.0] * 2 + [eps])
    ro = r[~inside]
    rr = np.maximum(np.linalg.norm(ro, axis=1), 1e-12)[:, None]
    if d == 2:
        # phi = B (x^2 - y^2) / r^4, B = -eps R^4 / 2 (radial displacement eps R at r = R)
        b = -0.5 * eps * radius**4
        g = ro[:, 0] ** 2 - ro[:, 1] ** 2
        grad = np.stack([2.0 * ro[:, 0], -2.0 * ro[:, 1]], axis=1) / rr**4
        out[~inside] = b * (grad - 4.0 * g[:, None] * ro / rr**6)
    else:
        # phi = B (2 z^2 - x^2 - y^2) / (2 r^5), B = -eps R^5 / 3
        b = -eps * radius**5 / 3.0
        g = 2.0 * ro[:, 2] ** 2 - ro[:, 0] ** 2 - ro[:, 1] ** 2
        dg = np.stack([-2.0 * ro[:, 0], -2.0 * ro[:, 1], 4.0 * ro[:, 2]], axis=1)
        out[~inside] = 0.5 * b * (dg / rr**5 - 5.0 * g[:, None] * ro / rr**7)
    return out


def mode2_amplitude(x: np.ndarray, axis: np.ndarray | None = None) -> float:
    """The n = 2 shape moment of a drop's particles x (m, d) about their centroid along the
    unit vector ``axis`` (default: the first axis in 2D, the last in 3D): with
    a = <(r . axis)^2>, <r^2 - a> / (d - 1) subtracted, i.e. <x^2> - <y^2> (2D) and
    <z^2> - (<x^2> + <y^2>) / 2 (3D) for the default axes, h^2."""
    d = x.shape[1]
    if axis is None:
        axis = np.eye(d)[0 if d == 2 else d - 1]
    r = x - x.mean(axis=0)
    along = float(np.mean((r @ axis) ** 2))
    total = float(np.mean(np.einsum("ij,ij->i", r, r)))
    return along - (total - along) / (d - 1)


def rotate_axis(x: np.ndarray, v: np.ndarray, axis: np.ndarray, dt: float) -> np.ndarray:
    """``axis`` (d,) turned by the drop's rigid rotation over ``dt``: the angular velocity
    I^-1 L of its particles x, v (m, d) about their centroid (a slow spin the shape moment must
    not mistake for a change of shape)."""
    r = x - x.mean(axis=0)
    u = v - v.mean(axis=0)
    if x.shape[1] == 2:
        om = float(np.sum(r[:, 0] * u[:, 1] - r[:, 1] * u[:, 0]) / np.sum(r * r))
        c, s = math.cos(om * dt), math.sin(om * dt)
        return np.array([c * axis[0] - s * axis[1], s * axis[0] + c * axis[1]])
    L = np.sum(np.cross(r, u), axis=0)
    inertia = np.sum(np.einsum("ij,ij->i", r, r)) * np.eye(3) - r.T @ r
    om = np.linalg.solve(inertia, L)
    e = axis + dt * np.cross(om, axis)
    return e / np.linalg.norm(e)


def fit_damped_cosine(t: np.ndarray, q: np.ndarray, omega_guess: float) -> dict:
    """Least squares of q(t) = c + c' t + exp(-gamma t) (a cos omega t + b sin omega t) (a
    damped oscillation about a slowly creeping mean): a grid over omega (0.2 to 5 times
    ``omega_guess``) and gamma, then Levenberg-Marquardt on all six. Returns omega, gamma, their
    standard errors (from the residual and the Jacobian), the amplitude, the drift c' and the
    RMS residual."""
    t = np.asarray(t, dtype=float)
    q = np.asarray(q, dtype=float)
    t0 = t[0]
    tt = t - t0

    def lin(om, ga):
        e = np.exp(-ga * tt)
        A = np.stack([np.ones_like(tt), tt, e * np.cos(om * tt), e * np.sin(om * tt)], axis=1)
        coef, *_ = np.linalg.lstsq(A, q, rcond=None)
        return coef, float(np.sum((A @ coef - q) ** 2))

    best = None
    for om in omega_guess * np.geomspace(0.2, 5.0, 241):
        for ga in om * np.array([0.0, 0.02, 0.05, 0.1, 0.2, 0.35, 0.5, 0.75, 1.0]):
            coef, res = lin(om, ga)
            if best is None or res < best[0]:
                best = (res, om, ga, coef)
    _, om, ga, coef = best
    p = np.array([coef[0], coef[1], coef[2], coef[3], ga, om], dtype=float)

    def model(p):
        e = np.exp(-p[4] * tt)
        return p[0] + p[1] * tt + e * (p[2] * np.cos(p[5] * tt) + p[3] * np.sin(p[5] * tt))

    def jac(p):
        J = np.empty((tt.shape[0], 6))
        for k in range(6):
            dp = np.zeros(6)
            dp[k] = 1e-6 * max(abs(p[k]), 1e-3)
            J[:, k] = (model(p + dp) - model(p - dp)) / (2 * dp[k])
        return J

    # Levenberg-Marquardt from the grid's best: a step is kept only if it lowers the residual
    res = float(np.sum((model(p) - q) ** 2))
    lam = 1e-3
    for _ in range(100):
        J = jac(p)
        r0 = model(p) - q
        A = J.T @ J
        step = np.linalg.solve(A + lam * np.diag(np.diag(A) + 1e-30), -J.T @ r0)
        trial = p + step
        with np.errstate(over="ignore", invalid="ignore"):
            new = float(np.sum((model(trial) - q) ** 2))
        if np.isfinite(new) and new < res:
            done = res - new <= 1e-12 * res
            p, res, lam = trial, new, lam * 0.3
            if done:
                break
        else:
            lam *= 10.0
            if lam > 1e8:
                break
    J = jac(p)
    r0 = model(p) - q
    dof = max(len(q) - 6, 1)
    s2 = float(np.sum(r0**2) / dof)
    try:
        cov = np.linalg.inv(J.T @ J) * s2
        err = np.sqrt(np.maximum(np.diag(cov), 0.0))
    except np.linalg.LinAlgError:
        err = np.full(6, float("nan"))
    return {
        "omega": float(abs(p[5])),
        "omega_err": float(err[5]),
        "gamma": float(p[4]),
        "gamma_err": float(err[4]),
        "amplitude": float(math.hypot(p[2], p[3])),
        "offset": float(p[0]),
        "drift": float(p[1]),
        "rms": float(math.sqrt(np.mean(r0**2))),
    }


@dataclass
class Oscillation:
    """A drop's mode-2 oscillation against the inviscid prediction."""

    dims: int
    surface: str
    dt: float
    radius: float  #: equimolar radius of the settled drop (h)
    eps: float
    sigma: float  #: the surface tension used for the prediction
    sigma_err: float
    density_in: float
    density_out: float
    omega_pred: float
    period_pred: float
    period_pred_err: float  #: from sigma's uncertainty
    omega: float  #: fitted (damped) angular frequency
    omega_err: float
    gamma: float  #: fitted damping rate
    period: float  #: 2 pi / omega
    period_err: float
    period_undamped: float  #: 2 pi / sqrt(omega^2 + gamma^2), the linear oscillator's own
    q0: float  #: the shape moment at the start (h^2)
    q_end: float  #: its mean over the last quarter of the run
    crossings: int  #: how often the drop passed through round (sign changes of q)
    turned: float  #: the angle (degrees) the drop's rigid spin turned the measuring axis
    n: int
    t: list = field(default_factory=list)
    q: list = field(default_factory=list)
    failed: str | None = None

    def as_dict(self) -> dict:
        return asdict(self)


def elliptic_arrays(scene, fluid: Fluid, radius: float, eps: float, surface: str):
    """The seeded arrays of :func:`drop_scene`'s box with the drop re-seeded as the n = 2 mode
    of relative amplitude ``eps`` (an ellipse x^2 / a^2 + y^2 / b^2 < 1, a = R (1 + eps),
    b = R / (1 + eps); in 3D a spheroid, c = R (1 + eps) along the last axis and
    R / sqrt(1 + eps) across it, the same volume as the ball): the lattice of the outer fluid
    over the whole box, relabelled "drop" inside (``surface = "interface"``), or only the
    particles inside kept (``"free"``)."""
    from mfsim.scene.build import build_arrays

    arrays = build_arrays(scene)
    x = arrays.positions
    c = 0.5 * (arrays.domain_min + arrays.domain_max)
    d = x.shape[1]
    if d == 2:
        semi = np.array([radius * (1.0 + eps), radius / (1.0 + eps)])
    else:
        across = radius / math.sqrt(1.0 + eps)
        semi = np.array([across, across, radius * (1.0 + eps)])
    inside = np.sum(((x - c) / semi) ** 2, axis=1) < 1.0
    if surface == "interface":
        arrays.labels = np.ascontiguousarray(np.where(inside, 1, 0).astype(np.int32))
    else:
        arrays.positions = np.ascontiguousarray(x[inside])
        arrays.velocities = np.zeros_like(arrays.positions)
        arrays.labels = np.ones(int(inside.sum()), dtype=np.int32)
    return arrays


def oscillation(
    fluid: Fluid,
    radius: float,
    sigma: float,
    sigma_err: float = 0.0,
    surface: str = "free",
    dt: float = 0.2,
    eps: float = 0.15,
    periods: float = 4.0,
    seed: int = 0,
    start: str = "seeded",
    t_damp: float = T_DAMP,
    t_skip: float = T_SKIP,
) -> Oscillation:
    """A drop of ``radius`` in the n = 2 mode of relative amplitude ``eps``, followed by its
    shape moment (:func:`mode2_amplitude`) for ``periods`` predicted periods
    (:func:`mode2_omega` with ``sigma`` and the drop's equimolar radius and densities, means
    over the run), and a damped cosine fitted to it (:func:`fit_damped_cosine`).

    ``start = "seeded"``: the drop is seeded elliptic on the fluid's lattice
    (:func:`elliptic_arrays`) and released, as a scene would start; ``"settled"``: a round drop
    is settled first (:func:`settle`: kinetic damping, which leaves it at rest) and then
    deformed (:func:`mode2_displacement`)."""
    from mfsim.config import scene_from_dict
    from mfsim.errors import BlowUpError
    from mfsim.simulation import Simulation

    if start not in ("seeded", "settled"):
        raise ValueError(f"start: {start!r} is not 'seeded' or 'settled'")
    d = fluid.dims
    data = drop_scene(fluid, radius, surface, dt, seed, margin=4.0 + eps * radius)
    size = data["domain"]["max"][0]
    if start == "seeded":
        blk = dict(data["blocks"][0])
        blk.update(
            {"fluid": "outer" if surface == "interface" else "drop", "shape": "box"},
            min=[0.0] * d,
            max=[size] * d,
        )
        blk.pop("center", None)
        blk.pop("radius", None)
        data["blocks"] = [blk]
        scene = scene_from_dict(data, "oscillating drop")
        sim = Simulation(scene, arrays=elliptic_arrays(scene, fluid, radius, eps, surface))
    else:
        sim = Simulation(data, source="oscillating drop")
        settle(sim, t_damp, t_skip)
        s = sim.solver
        n = s.n_active
        inside = s.labels[:n] == 1
        c = s.x[:n][inside].mean(axis=0)
        r_eq0 = drop_regions(np.array(sim.frame()[0]), sim.labels == 1, radius, size, d)[0]
        s.x[:n] += mode2_displacement(s.x[:n] - c, inside, r_eq0, eps)
        np.clip(s.x[:n], s.arrays.domain_min, s.arrays.domain_max, out=s.x[:n])
        s.v[...] = 0.0
        s.x_prev[...] = s.x
    drop = sim.labels == 1
    s = sim.solver
    # the prediction needs the period before the run: from the lattice (corrected at the end)
    n_lat = fluid.spacing ** (-d)
    r_lat = (np.count_nonzero(drop) / (n_lat * _ball_volume(1.0, d))) ** (1.0 / d)
    w0 = mode2_omega(sigma, r_lat, n_lat, n_lat if surface == "interface" else 0.0, d)
    steps = int(round(periods * 2.0 * math.pi / w0 / dt))
    every = max(1, steps // 400)
    t0 = sim.time
    ts, qs, geo = [], [], []
    axis = np.eye(d)[0 if d == 2 else d - 1]
    failed = None
    try:
        for it in range(steps + 1):
            if it % every == 0:
                na = s.n_active
                mine = s.labels[:na] == 1
                xd = s.x[:na][mine]
                if it:
                    axis = rotate_axis(xd, s.v[:na][mine], axis, every * dt)
                ts.append(sim.time - t0)
                qs.append(mode2_amplitude(xd, axis))
                if it % (every * 20) == 0:
                    x = np.array(sim.frame()[0])
                    r_eq, _, _, outer, v_out, n_core = drop_regions(x, drop, radius, size, d)
                    n_out = np.count_nonzero(outer) / v_out if surface == "interface" else 0.0
                    geo.append((r_eq, n_core, n_out))
            if it < steps:
                sim.step()
    except BlowUpError as exc:
        failed = str(exc)
    r_eq, n_core, n_out = np.mean(geo, axis=0)
    w_pred = mode2_omega(sigma, r_eq, n_core, n_out, d)
    t_pred = 2.0 * math.pi / w_pred
    t_pred_err = 0.5 * t_pred * sigma_err / sigma if sigma > 0 else float("nan")
    q = np.array(qs)
    fit = fit_damped_cosine(np.array(ts), q, w_pred) if len(ts) > 10 else None
    # an oscillation the run saw: more than one cycle within it, damped less than critically
    if fit is not None and not (
        fit["omega"] * ts[-1] > 3.0 * math.pi and abs(fit["gamma"]) < fit["omega"]
    ):
        fit = None
    nan = float("nan")
    om = fit["omega"] if fit else nan
    ga = fit["gamma"] if fit else nan
    sign = np.sign(q[np.abs(q) > 1e-3 * abs(q[0])])
    return Oscillation(
        dims=d,
        surface=surface,
        dt=dt,
        radius=float(r_eq),
        eps=eps,
        sigma=float(sigma),
        sigma_err=float(sigma_err),
        density_in=float(n_core),
        density_out=float(n_out),
        omega_pred=float(w_pred),
        period_pred=float(t_pred),
        period_pred_err=float(t_pred_err),
        omega=float(om),
        omega_err=fit["omega_err"] if fit else nan,
        gamma=float(ga),
        period=2.0 * math.pi / om if fit else nan,
        period_err=2.0 * math.pi * fit["omega_err"] / om**2 if fit else nan,
        period_undamped=2.0 * math.pi / math.sqrt(om**2 + ga**2) if fit else nan,
        q0=float(q[0]),
        q_end=float(np.mean(q[3 * len(q) // 4 :])),
        crossings=int(np.count_nonzero(np.diff(sign) != 0)),
        turned=float(math.degrees(math.acos(min(1.0, abs(float(axis[0 if d == 2 else d - 1])))))),
        n=int(sim.arrays.n),
        t=ts,
        q=qs,
        failed=failed,
    )


# ----------------------------------------------------------------------- sigma, looked up
#: sigma measured by ``scripts/surface_tension.py --table`` (the rows it rewrites between the
#: markers): one dict per parameter set, the scene values it ran (h = 1) and the Laplace fit
# BEGIN TABLE (scripts/surface_tension.py)
TABLE: list[dict] = [
    {
        "dims": 2,
        "surface": "interface",
        "tension": 1.0,
        "interface_strength": 0.3,
        "k": 1.0,
        "k_near": 2.5,
        "spacing": 0.425902,
        "h": 1.0,
        "dt": 0.2,
        "rest_density": 3.0,
        "sigma": 0.24344,
        "uncertainty": 0.00865,
        "chi2": 1.28,
        "radii": [3.0, 4.0, 6.0, 8.0],
        "seeds": 3,
    },
    {
        "dims": 2,
        "surface": "free",
        "tension": 1.0,
        "interface_strength": 0.3,
        "k": 1.0,
        "k_near": 2.5,
        "spacing": 0.425902,
        "h": 1.0,
        "dt": 0.2,
        "rest_density": 3.0,
        "sigma": 0.17423,
        "uncertainty": 0.01841,
        "chi2": 13.007,
        "radii": [3.0, 4.0, 6.0, 8.0],
        "seeds": 3,
    },
    {
        "dims": 3,
        "surface": "interface",
        "tension": 1.0,
        "interface_strength": 0.3,
        "k": 1.0,
        "k_near": 2.5,
        "spacing": 0.51973,
        "h": 1.0,
        "dt": 0.2,
        "rest_density": 3.0,
        "sigma": 0.37725,
        "uncertainty": 0.03851,
        "chi2": 4.228,
        "radii": [2.5, 3.0, 4.0],
        "seeds": 2,
    },
    {
        "dims": 3,
        "surface": "free",
        "tension": 1.0,
        "interface_strength": 0.3,
        "k": 1.0,
        "k_near": 2.5,
        "spacing": 0.51973,
        "h": 1.0,
        "dt": 0.2,
        "rest_density": 3.0,
        "sigma": 0.26766,
        "uncertainty": 0.02339,
        "chi2": 13.269,
        "radii": [3.0, 4.0, 6.0],
        "seeds": 2,
    },
    {
        "dims": 2,
        "surface": "interface",
        "tension": 1.0,
        "interface_strength": 0.2,
        "k": 1.0,
        "k_near": 2.5,
        "spacing": 0.425902,
        "h": 1.0,
        "dt": 0.2,
        "rest_density": 3.0,
        "sigma": 0.17198,
        "uncertainty": 0.01151,
        "chi2": 0.857,
        "radii": [4.0, 6.0, 8.0],
        "seeds": 2,
    },
    {
        "dims": 2,
        "surface": "free",
        "tension": 1.0,
        "interface_strength": 0.2,
        "k": 1.0,
        "k_near": 2.5,
        "spacing": 0.425902,
        "h": 1.0,
        "dt": 0.2,
        "rest_density": 3.0,
        "sigma": 0.14991,
        "uncertainty": 0.02438,
        "chi2": 38.526,
        "radii": [4.0, 6.0, 8.0],
        "seeds": 2,
    },
    {
        "dims": 3,
        "surface": "interface",
        "tension": 1.0,
        "interface_strength": 0.1,
        "k": 1.0,
        "k_near": 2.5,
        "spacing": 0.51973,
        "h": 1.0,
        "dt": 0.2,
        "rest_density": 3.0,
        "sigma": 0.13134,
        "uncertainty": 0.00468,
        "chi2": 1.16,
        "radii": [2.5, 3.0],
        "seeds": 2,
    },
    {
        "dims": 3,
        "surface": "free",
        "tension": 1.0,
        "interface_strength": 0.1,
        "k": 1.0,
        "k_near": 2.5,
        "spacing": 0.51973,
        "h": 1.0,
        "dt": 0.2,
        "rest_density": 3.0,
        "sigma": 0.2596,
        "uncertainty": 0.01096,
        "chi2": 17.567,
        "radii": [3.0, 4.0],
        "seeds": 2,
    },
    {
        "dims": 3,
        "surface": "free",
        "tension": 1.0,
        "interface_strength": 0.0,
        "k": 1.0,
        "k_near": 2.5,
        "spacing": 0.51973,
        "h": 1.0,
        "dt": 0.2,
        "rest_density": 3.0,
        "sigma": 0.25283,
        "uncertainty": 0.01327,
        "chi2": 1.184,
        "radii": [3.0, 4.0],
        "seeds": 2,
    },
    {
        "dims": 2,
        "surface": "interface",
        "tension": 1.0,
        "interface_strength": 0.3,
        "k": 1.0,
        "k_near": 2.5,
        "spacing": 0.425902,
        "h": 1.0,
        "dt": 0.1,
        "rest_density": 3.0,
        "sigma": 0.23659,
        "uncertainty": 0.01717,
        "chi2": 0.0,
        "radii": [4.0, 8.0],
        "seeds": 2,
    },
    {
        "dims": 2,
        "surface": "free",
        "tension": 1.0,
        "interface_strength": 0.3,
        "k": 1.0,
        "k_near": 2.5,
        "spacing": 0.425902,
        "h": 1.0,
        "dt": 0.1,
        "rest_density": 3.0,
        "sigma": 0.19552,
        "uncertainty": 0.01948,
        "chi2": 0.835,
        "radii": [4.0, 8.0],
        "seeds": 2,
    },
]
# END TABLE


def similarity_key(
    dims: int,
    surface: str,
    tension: float,
    interface_strength: float,
    k: float,
    k_near: float,
    spacing: float,
    h: float,
    dt: float,
    rest_density: float,
) -> tuple:
    """The dimensionless groups that fix a DDR drop's settled state (``docs/surface_tension.md``):
    with lengths in h and a step of dt, Clavet's displacement dt^2 P (1 - q) and the impulses
    make kappa = k_tension k dt^2 / h, k_near / k, k_interface / (k_tension k), spacing / h and
    the kernel-sum rest density the only parameters; sigma is then sigma~ h^(3 - d) / dt^2 for
    a dimensionless sigma~ of these groups (unit masses)."""
    kt = tension * k
    return (
        int(dims),
        surface,
        kt * dt * dt / h,
        k_near / k,
        interface_strength / kt,
        spacing / h,
        float(rest_density),
    )


def _same_key(a: tuple, b: tuple) -> bool:
    if a[:2] != b[:2]:
        return False
    # 1e-3: a spacing or rest density given to four digits (0.4259) is the tabulated one
    return all(math.isclose(x, y, rel_tol=1e-3, abs_tol=1e-9) for x, y in zip(a[2:], b[2:]))


def effective_sigma(
    tension: float = 1.0,
    interface_strength: float = 0.3,
    h: float = 1.0,
    k: float = 1.0,
    k_near: float = 2.5,
    spacing: float = 0.4259,
    dims: int = 2,
    surface: str = "interface",
    dt: float = 0.2,
    rest_density: float | None = None,
    run: bool = True,
    quick: bool = True,
) -> tuple[float, float]:
    """The surface tension sigma a DDR parameter set produces, and its uncertainty.

    ``surface = "interface"``: between two fluids that share these parameters (only the
    interface term, Sakamoto eqs. (5)-(6), tells them apart); ``"free"``: a free surface (the
    fluid against empty space). ``spacing``: the fluid's lattice spacing (number density
    1 / spacing^d, unit masses); ``rest_density``: its kernel-sum rest density, by default the
    one at which that lattice is at rest (``docs/method.md (M4)``). ``dt``: the time step the
    scenes run with (sigma depends on k dt^2 / h through the Gauss-Seidel relaxation).

    Looks the parameters up in :data:`TABLE` (up to the similarity of
    :func:`similarity_key`); otherwise, with ``run``, measures them by :func:`laplace` (2D: R =
    4, 6, 8 h; 3D: R = 3, 4 h; two seeds each with ``quick``, else 2D R = 3, 4, 6, 8 and 3D
    R = 2.5, 3, 4 with three seeds: dozens of drop runs), else raises LookupError. Returns
    (sigma, uncertainty): mass h / time^2 in 2D, mass / time^2 in 3D, mass in particle
    masses."""
    if surface not in ("interface", "free"):
        raise ValueError(f"surface: {surface!r} is not 'interface' or 'free'")
    if dims not in (2, 3):
        raise ValueError(f"dims: {dims!r} is not 2 or 3")
    if rest_density is None:
        rest_density = rest_density_at_rest(spacing, h, dims, k, k_near)
    key = similarity_key(
        dims, surface, tension, interface_strength, k, k_near, spacing, h, dt, rest_density
    )
    scale_of = lambda hh, tt: hh ** (3 - dims) / (tt * tt)  # noqa: E731
    for row in TABLE:
        rk = similarity_key(
            row["dims"],
            row["surface"],
            row["tension"],
            row["interface_strength"],
            row["k"],
            row["k_near"],
            row["spacing"],
            row["h"],
            row["dt"],
            row["rest_density"],
        )
        if _same_key(key, rk):
            f = scale_of(h, dt) / scale_of(row["h"], row["dt"])
            return row["sigma"] * f, row["uncertainty"] * f
    if not run:
        raise LookupError(
            "effective_sigma: these parameters are not in mfsim.validation.tension.TABLE "
            "(run=True measures them)"
        )
    # the similar scene with h = 1 and the same dt: k, k_near, k_interface over h
    fluid = Fluid(
        tension=tension,
        interface_strength=interface_strength / h,
        k=k / h,
        k_near=k_near / h,
        spacing=spacing / h,
        dims=dims,
        h=1.0,
        rest_density=rest_density,
    )
    if quick:
        radii, seeds = ((4.0, 6.0, 8.0), (0, 1)) if dims == 2 else ((3.0, 4.0), (0, 1))
    else:
        radii, seeds = (
            ((3.0, 4.0, 6.0, 8.0), (0, 1, 2)) if dims == 2 else ((2.5, 3.0, 4.0), (0, 1, 2))
        )
    fit = laplace(fluid, radii, surface, dt, seeds)
    f = scale_of(h, dt) / scale_of(1.0, dt)
    return fit.sigma * f, fit.uncertainty * f
