"""Stiffness for a target compression, and the largest stable time step, for any scene.

Both solvers are weakly compressible: a stiffer fluid compresses less under its own weight and
needs a smaller time step. Comparing them is only fair at equal compression, so this module
measures the compression on the scene's own hydrostatic column, finds the stiffness that gives a
target compression, and then the largest stable dt by bisection, with one stability test for
every solver.

Compression
-----------
The scene's **hydrostatic column** is a column of its heaviest fluid (largest weight per volume:
the one that ends at the bottom) as deep as the scene's deepest fluid at the start (the highest
block top above the floor), seeded on that fluid's own lattice (its first block's spacing, the
solver's equilibrium spacing), about 4 b wide (and deep in 3D; b = max(h, H_n) below; both whole
numbers of spacings, so the lattice fills the width exactly), with the scene's gravity, solver parameters and 3 h of air
above. It is settled by kinetic damping (every velocity set to zero each time the kinetic energy
passes a peak), which changes the path to rest, not the state at rest.

**Compression** is then the mean excess of the number density of the column's bottom layer over
that of the seeded lattice,

    c = < n_i / n_lattice > - 1   over particles with b <= y - floor < 2 b and at least b from
                                  every side wall,  b = max(h, H_n),

where n_i = sum_j W_poly6(r_ij, H_n) (j = i included) is a number density smoothed over
H_n = 3 spacings in 2D, 2.5 in 3D (:func:`number_density`; ~30 and ~65 neighbours), the same
for every solver: it follows the volume, within 2 % (2D) and 3 % (3D) of d eps for a uniform
compression by eps of a lattice, while DDR's own kernel sum (Sakamoto eq. (1), about 12
neighbours in 2D) overstates it by about 35 %. The layer starts b above the floor so that no
kernel is cut by it. A linear equation of state gives c ~ |g| (H - 1.5 h) / k for MSKG05 SPH
(its sound speed is sqrt(k)), so "1 %" is the usual weakly compressible target.

Stability
---------
:func:`run_checked` is the one stability test: after every step the runtime guards of
:class:`mfsim.solvers.guards.Guard` (finite state, inside the box, under 2 h a step, kinetic
energy bounded) and, stricter, the mean kinetic energy per unit mass (mass-weighted) under
v_ff^2 / 2 + e_0 (v_ff = sqrt(2 |g| H_box), the free-fall speed from the lid to the floor; e_0
the elastic energy per unit mass that the seeded state stores under the solver's own pressure
law, :func:`stored_energy`: a conservative run cannot have more kinetic energy than gravity and
that store can give it, so more is energy from nowhere) and no particle moving more than h in
one step; at the end, no particle at the lid (the
fluids never reach it in a sane run: a particle there was thrown by an explosion). A dt is
stable when the run to the scene's end time passes. :func:`largest_stable_dt` brackets the
limit by factors of 2 and bisects (geometric mean) until the bracket is within 5 %; it assumes
every dt below a stable one is stable.
"""

from __future__ import annotations

import copy
import math
import time
from dataclasses import dataclass, field
from typing import Callable

import numpy as np

from mfsim.errors import BlowUpError, InputError

#: width (and, in 3D, depth) of the calibration column, kernel radii
COLUMN_WIDTH = 4.0
COLUMN_DEPTH_3D = 4.0
#: radius of the number-density kernel, in particle spacings (2D, 3D)
NUMBER_KERNEL = {2: 3.0, 3: 2.5}
#: air above the column, kernel radii
COLUMN_HEADROOM = 3.0
#: calibration column steps: DDR at k dt^2 = this (its sweep is stable to about 0.08),
#: SPH at dt = this * h / sqrt(k) (an acoustic CFL number)
DDR_COLUMN_KDT2 = 0.04
SPH_COLUMN_CFL = 0.4


# ------------------------------------------------------------------------ scene helpers
def _h(data: dict) -> float:
    return float(data["simulation"].get("kernel_radius", 1.0))


def _gravity(data: dict) -> np.ndarray:
    sim = data["simulation"]
    d = int(sim.get("dimensions", 3))
    if sim.get("gravity") is not None:
        return np.asarray(sim["gravity"], dtype=float)
    g = np.zeros(d)
    g[1] = -0.02
    return g


def block_top(blk: dict) -> float:
    """The height (axis 1) of the top of a scene block dict (a box or a sphere)."""
    return blk["max"][1] if blk.get("shape", "box") == "box" else blk["center"][1] + blk["radius"]


def _spacing_of(data: dict, fluid: str) -> float:
    for blk in data["blocks"]:
        if blk["fluid"] == fluid:
            sp = blk.get("spacing")
            return float(sp) if sp is not None else 0.5 * _h(data)
    return 0.5 * _h(data)


def weight_per_volume(data: dict) -> dict[str, float]:
    """Weight per volume of each fluid as the scene's solver sees it (its mass density times
    |g|, in scene units).

    DDR: every particle has unit mass, so a fluid's mass density is its number density
    1 / s^d (s its block spacing); ``gravity_scaling = "rest_density"`` multiplies its weight by
    rest_density / reference_density. With ``[ddr] particle_mass = "density"`` (where the scene
    format has it) it is the fluid's ``density``. SPH: its rest density (MSKG05 masses).
    """
    sim = data["simulation"]
    solver = sim.get("solver", "ddr")
    d = int(sim.get("dimensions", 3))
    g = float(np.linalg.norm(_gravity(data)))
    out = {}
    if solver == "sph":
        over = (data.get("sph") or {}).get("rest_density") or {}
        for f in data["fluids"]:
            out[f["name"]] = float(over.get(f["name"], f.get("rest_density", 10.0))) * g
        return out
    ddr = data.get("ddr") or {}
    rho0 = {f["name"]: float(f.get("rest_density", 10.0)) for f in data["fluids"]}
    if ddr.get("particle_mass", "unit") == "density":
        for f in data["fluids"]:
            out[f["name"]] = float(f.get("density", rho0[f["name"]])) * g
        return out
    from mfsim.config import scene_from_dict
    from mfsim.scene.build import gravity_factors

    factors = gravity_factors(scene_from_dict(data, "scene"))
    for name, scale in zip(rho0, factors):
        out[name] = float(scale) * g / _spacing_of(data, name) ** d
    return out


def get_stiffness(data: dict) -> float:
    """k of the scene's solver ([ddr] stiffness or [sph] stiffness, defaults filled in)."""
    if data["simulation"].get("solver", "ddr") == "sph":
        return float((data.get("sph") or {}).get("stiffness", 20.0))
    return float((data.get("ddr") or {}).get("stiffness", 0.004))


def with_stiffness(data: dict, k: float) -> dict:
    """A copy of the scene with stiffness k; DDR's near_stiffness is scaled with it (the ratio
    k_near / k, which sets the at-rest spacing, is kept)."""
    out = copy.deepcopy(data)
    if out["simulation"].get("solver", "ddr") == "sph":
        out.setdefault("sph", {})["stiffness"] = float(k)
        return out
    ddr = out.setdefault("ddr", {})
    k_old = float(ddr.get("stiffness", 0.004))
    kn_old = float(ddr.get("near_stiffness", 0.01))
    ddr["stiffness"] = float(k)
    ddr["near_stiffness"] = kn_old * float(k) / k_old if k_old > 0 else kn_old
    return out


def column_dt(data: dict, k: float) -> float:
    """A time step safely inside the stability limit of stiffness k (for the column only)."""
    h = _h(data)
    if data["simulation"].get("solver", "ddr") == "sph":
        rule = SPH_COLUMN_CFL * h / math.sqrt(k)
    else:
        rule = math.sqrt(DDR_COLUMN_KDT2 / k) if k > 0 else float(data["simulation"]["dt"])
    return min(float(data["simulation"].get("dt", 0.2)), rule)


def column_scene(data: dict) -> dict:
    """The scene's hydrostatic column (see the module docstring) as a scene dict."""
    g = _gravity(data)
    d = g.shape[0]
    if not (g[1] < 0.0 and np.allclose(np.delete(g, 1), 0.0)):
        raise InputError(
            f"simulation.gravity: the calibration column needs gravity along -y (got {g.tolist()})"
        )
    h = _h(data)
    wpv = weight_per_volume(data)
    used = [b["fluid"] for b in data["blocks"]]
    fluid = max((f for f in wpv if f in used), key=lambda f: wpv[f])
    s = _spacing_of(data, fluid)
    lo = list(data["domain"]["min"])
    depth = max(block_top(b) for b in data["blocks"]) - lo[1]
    layers = max(1, int(math.floor(depth / s + 1e-9)))
    if layers * s < 2.5 * max(h, NUMBER_KERNEL[d] * s):
        raise InputError(
            f"blocks: the deepest fluid ({depth:g}) is under 2.5 kernel radii "
            "deep: no bottom layer to measure compression on"
        )
    b = max(h, NUMBER_KERNEL[d] * s)
    m = max(2, int(round(COLUMN_WIDTH * b / s)))
    mz = max(2, int(round(COLUMN_DEPTH_3D * b / s)))
    size = [m * s, layers * s, mz * s][:d]
    top = [m * s, layers * s + COLUMN_HEADROOM * h, mz * s][:d]
    out = copy.deepcopy(data)
    out["domain"] = {"min": [0.0] * d, "max": top}
    out["blocks"] = [{"fluid": fluid, "min": [0.0] * d, "max": size, "spacing": s}]
    out["obstacles"] = []
    out.pop("output", None)
    sim = out["simulation"]
    sim.pop("steps", None)
    sim.pop("end_time", None)
    if sim.get("solver", "ddr") == "ddr":
        sim["order"] = "sequential"  # small: one thread; results do not depend on it
    return out


def number_density(x: np.ndarray, radius: float, labels: np.ndarray | None = None) -> np.ndarray:
    """n_i = sum_j W(r_ij) with W(r) = (1 - r^2 / radius^2)^3 (poly6's shape, j = i included),
    over every neighbour, or only those of the particle's own label; x (n, d) -> (n,)."""
    from mfsim.solvers.neighbours import NeighbourList

    nb = NeighbourList(radius, 0.0)
    nb.build(x)
    rows = np.repeat(np.arange(x.shape[0]), np.diff(nb.offsets))
    cols = nb.indices.astype(np.int64)
    if labels is not None:
        same = labels[rows] == labels[cols]
        rows, cols = rows[same], cols[same]
    dx = x[cols] - x[rows]
    u = np.maximum(1.0 - np.einsum("ij,ij->i", dx, dx) / (radius * radius), 0.0)
    out = np.ones(x.shape[0])  # the particle itself
    np.add.at(out, rows, u * u * u)
    return out


def lattice_number_density(spacing: float, d: int) -> float:
    """:func:`number_density` inside a cubic lattice of this spacing (radius NUMBER_KERNEL)."""
    from mfsim.solvers.sph_kernels import lattice_poly6_sum

    radius = NUMBER_KERNEL[d] * spacing
    return float(lattice_poly6_sum(spacing, radius, d, 1.0 / radius**6))


@dataclass
class Compression:
    """One settled column: ``compression`` (fraction), its spread over the final samples, and
    what it was measured on."""

    compression: float
    spread: float
    stiffness: float
    dt: float
    particles: int
    layer_particles: int
    settled_time: float
    seconds: float
    fluid: str
    depth: float
    x: np.ndarray | None = None  #: (n, d) the settled column, seeding order


def measure_compression(
    data: dict,
    t_max: float | None = None,
    tol: float = 1e-4,
    dt: float | None = None,
    start: np.ndarray | None = None,
) -> Compression:
    """Settle the scene's hydrostatic column (:func:`column_scene`) and measure its compression
    (module docstring). Runs until the bottom layer's density has changed by under ``tol``
    over the last 4 of its samples (one per sqrt(h / |g|)), at least 10 and at most ``t_max``
    (default 400) samples' time; the result is the mean of those last samples. ``start``: the
    column's positions to start from (a settled column of another stiffness, which is much
    nearer to rest than the lattice), instead of its lattice.

    Raises :class:`BlowUpError` if the column blows up at the step used (``dt``, default
    :func:`column_dt`)."""
    from mfsim.simulation import Simulation
    from mfsim.solvers.guards import Guard

    col = column_scene(data)
    k = get_stiffness(col)
    dt = float(dt) if dt is not None else column_dt(col, k)
    col["simulation"]["dt"] = dt
    col["simulation"]["steps"] = 1
    # the one stepper, with this loop's own guard (its energy bound from the start given)
    run = Simulation(col, guards=False, warm_up=False, source="calibration column")
    arrays, solver = run.arrays, run.solver
    if start is not None and start.shape == solver.x.shape:
        solver.x[...] = start  # sequential order and a closed box: the seeding order
    run.warm_up()
    h, d = arrays.h, arrays.d
    fluid = col["blocks"][0]["fluid"]
    s = float(col["blocks"][0]["spacing"])
    radius = NUMBER_KERNEL[d] * s
    n_lat = lattice_number_density(s, d)
    b = max(h, radius)
    lo, hi = arrays.domain_min, arrays.domain_max
    g = float(np.linalg.norm(arrays.gravity[0]))
    sample_time = math.sqrt(h / g)
    every = max(1, int(round(sample_time / dt)))
    t_max = 400.0 * sample_time if t_max is None else float(t_max)
    guard = Guard(solver.x, solver.v, solver.labels, arrays.gravity, lo, hi, h, dt)
    samples: list[float] = []
    counts: list[int] = []
    ke_prev = 0.0
    t0 = time.perf_counter()
    step = 0
    while True:
        step += 1
        run.step()
        guard.check(solver.x, solver.v, step)
        ke = float(np.einsum("ij,ij->", solver.v, solver.v))
        if ke < ke_prev:  # past a kinetic-energy peak: stop every particle (kinetic damping)
            solver.v[...] = 0.0
            ke = 0.0
        ke_prev = ke
        if step % every:
            continue
        x = solver.frame_arrays()[0]
        y = x[:, 1] - lo[1]
        side = np.ones(x.shape[0], dtype=bool)
        for a in [0, 2][: d - 1]:
            side &= (x[:, a] - lo[a] >= b) & (hi[a] - x[:, a] >= b)
        rows = np.nonzero(side & (y >= b) & (y < 2.0 * b))[0]
        if rows.shape[0] == 0:
            raise InputError("calibration column: no particle in its bottom layer")
        nd = number_density(np.ascontiguousarray(x, dtype=np.float64), radius)[rows]
        samples.append(float(np.mean(nd)) / n_lat - 1.0)
        counts.append(int(rows.shape[0]))
        last = np.asarray(samples[-4:])
        done = len(samples) >= 10 and float(np.ptp(last)) <= tol
        if done or step * dt >= t_max:
            break
    last = np.asarray(samples[-4:])
    return Compression(
        compression=float(last.mean()),
        spread=float(np.ptp(last)),
        stiffness=k,
        dt=dt,
        particles=arrays.n,
        layer_particles=counts[-1],
        settled_time=step * dt,
        seconds=time.perf_counter() - t0,
        fluid=fluid,
        depth=float(col["blocks"][0]["max"][1]),
        x=np.array(solver.frame_arrays()[0], copy=True),
    )


def calibrate_stiffness(
    data: dict,
    target: float,
    rel_tol: float = 0.1,
    max_iter: int = 10,
    log: Callable[[str], None] | None = None,
    history: list | None = None,
) -> tuple[dict, list[Compression]]:
    """The scene with the stiffness (DDR: k and k_near together) whose hydrostatic column
    compresses by ``target`` (a fraction, e.g. 0.03) to within ``rel_tol`` of it.

    The compression falls like 1/k (it is |g| depth / k for a linear equation of state), so each
    step solves c(k) = target on the power law through the last two measurements (slope -1 for
    the first); each column after the first starts from the previous one, settled. Returns (the scene, every measurement); raises :class:`InputError` if
    ``max_iter`` measurements do not get there (``history``, if given, is filled with the
    measurements as they are made, so a caller still has them then).
    """
    if not (0.0 < target < 0.5):
        raise InputError(f"--compression: {target:g} must lie between 0 and 0.5")
    k = get_stiffness(data)
    if not k > 0.0:
        raise InputError("stiffness: must be positive to calibrate")
    history = [] if history is None else history
    cur = data
    tol = 0.02 * target  # the settled value's wobble, well inside rel_tol
    for _ in range(max_iter):
        start = history[-1].x if history else None
        try:
            m = measure_compression(cur, tol=tol, start=start)
        except BlowUpError:  # the column's own dt was too large here: halve it once
            col_dt = 0.5 * column_dt(column_scene(cur), k)
            m = measure_compression(cur, tol=tol, dt=col_dt, start=start)
        history.append(m)
        if log:
            log(
                f"k = {k:.4g}: compression {m.compression:.4%} (dt {m.dt:.3g}, "
                f"{m.settled_time:.0f} time units, {m.seconds:.1f} s)"
            )
        if abs(m.compression - target) <= rel_tol * target:
            return cur, history
        if m.compression <= 0.0:
            k_new = 0.5 * k  # no compression measured: far too stiff
        elif (
            len(history) >= 2
            and history[-2].compression > 0.0
            and history[-2].stiffness != k
            and history[-2].compression != m.compression
        ):
            a = history[-2]
            slope = math.log(m.compression / a.compression) / math.log(k / a.stiffness)
            slope = min(-0.25, max(-4.0, slope))  # keep the step sane on noisy points
            k_new = k * (target / m.compression) ** (1.0 / slope)
        else:
            k_new = k * m.compression / target
        k = float(min(max(k_new, k / 20.0), k * 20.0))
        cur = with_stiffness(data, k)
    raise InputError(
        f"--compression: {target:g} not reached in {max_iter} calibration runs "
        f"(last: k = {history[-1].stiffness:.4g}, compression "
        f"{history[-1].compression:.4g})"
    )


# ------------------------------------------------------------------------- stability
@dataclass
class Checked:
    """A run under the stability test: ``stable``, the reason if not, the stepping wall time
    (``seconds``, guard checks excluded, kernels compiled before) and the final state."""

    stable: bool
    why: str
    steps: int
    dt: float
    seconds: float
    n: int
    cpu_seconds: float = 0.0  #: process CPU time (all threads) over the same steps
    x: np.ndarray | None = None  #: (n, d) final positions, seeding order
    v: np.ndarray | None = None
    labels: np.ndarray | None = None
    samples: list = field(default_factory=list)  #: what ``sample`` returned, every sample_every
    kinetic_peak: float = 0.0  #: the largest mean kinetic energy per unit mass of the run
    stored_energy: float = 0.0  #: e_0 of the seeded state (:func:`stored_energy`)

    @property
    def simulated_time(self) -> float:
        return self.steps * self.dt


def run_checked(
    data: dict,
    dt: float,
    t_end: float,
    sample: Callable | None = None,
    sample_every: float | None = None,
    threads: int | None = None,
) -> Checked:
    """Run ``data`` at step ``dt`` to time ``t_end`` under the one stability test (module
    docstring). ``sample(solver, t)`` is called every ``sample_every`` time units (and at the
    end when the run is stable); its values are kept in ``Checked.samples``."""
    from mfsim.simulation import Simulation
    from mfsim.solvers.guards import Guard

    s = copy.deepcopy(data)
    sim = s["simulation"]
    sim["dt"] = float(dt)
    sim.pop("end_time", None)
    sim["steps"] = max(1, int(round(t_end / dt)))
    # the one stepper; this test checks every step itself (the guard below, energy, samples)
    run = Simulation(s, guards=False, warm_up=False, source="stability run")
    arrays, solver = run.arrays, run.solver
    if threads is not None:
        import numba

        numba.set_num_threads(int(threads))
    run.warm_up()
    lo, hi, h = arrays.domain_min, arrays.domain_max, arrays.h
    g = float(np.max(np.linalg.norm(arrays.gravity, axis=1))) if arrays.gravity.size else 0.0
    v_ff2 = 2.0 * g * float(hi[1] - lo[1])
    e0 = stored_energy(solver)
    mass = getattr(solver, "mass", None)
    guard = Guard(solver.x, solver.v, solver.labels, arrays.gravity, lo, hi, h, dt)
    every = max(1, int(round(sample_every / dt))) if sample_every else 0
    out = Checked(stable=True, why="", steps=0, dt=float(dt), seconds=0.0, n=arrays.n)
    out.stored_energy = e0
    n_steps = arrays.n_steps
    for step in range(1, n_steps + 1):
        t0, c0 = time.perf_counter(), time.process_time()
        run.step()
        out.seconds += time.perf_counter() - t0
        out.cpu_seconds += time.process_time() - c0
        out.steps = step
        xa, va = solver.active_state()
        try:
            guard.check(xa, va, step)
        except BlowUpError as exc:
            out.stable, out.why = False, str(exc)
            break
        sp2 = np.einsum("ij,ij->i", va, va)
        ke = 0.5 * float(
            sp2.mean() if mass is None else np.dot(mass[: sp2.size], sp2) / mass[: sp2.size].sum()
        )
        out.kinetic_peak = max(out.kinetic_peak, ke)
        if v_ff2 > 0.0 and ke > 0.5 * v_ff2 + e0:
            out.stable, out.why = (
                False,
                (
                    f"step {step}: kinetic energy per unit mass {ke:.3g} > v_ff^2 / 2 + e_0 "
                    f"= {0.5 * v_ff2:.3g} + {e0:.3g}"
                ),
            )
            break
        if float(sp2.max()) * dt * dt > h * h:
            out.stable, out.why = (
                False,
                (
                    f"step {step}: a particle moved "
                    f"{math.sqrt(sp2.max()) * dt / h:.3g} h in one step"
                ),
            )
            break
        if every and step % every == 0 and step != n_steps and sample is not None:
            out.samples.append(sample(solver, step * dt))
    x, v, lab = solver.frame_arrays()
    if out.stable:
        pinned = int(np.sum(x[:, 1] >= hi[1] - 1e-6 * h))
        if pinned:
            out.stable, out.why = False, f"{pinned} particle(s) pinned to the lid at the end"
    if out.stable and sample is not None:
        out.samples.append(sample(solver, out.steps * dt))
    out.x, out.v, out.labels = np.array(x, copy=True), np.array(v, copy=True), np.array(lab)
    return out


def stored_energy(solver) -> float:
    """e_0: the mean elastic energy per unit mass (mass-weighted) of the solver's current state
    under its own pressure law, the energy it can turn into motion besides gravity's.

    * SPH (MSKG05, p = k (rho - rho0)): e_i = k (ln(rho_i / rho0_i) + rho0_i / rho_i - 1), the
      integral of p / rho^2 from rho0 (zero at the rest density, positive off it), rho_i from
      the solver's own density (mass or number form) over the current positions.
    * DDR: Clavet's relaxation pushes each pair apart by (P_i + P_j) (1 - q) / 2 per unit mass
      and time squared, minus the gradient of U = sum_i (h / 8) k_t k (rho_i - rho0_i)^2 with
      rho_i = sum_j (1 - q)^2 (eq. (1)) and rho0_i the rest density its pressure eq. (3) uses;
      e_0 is U over the particles. The near-pressure and interface terms are left out, so DDR's
      bound is, if anything, tighter than its energy budget.

    Other solvers: 0. Evaluated on the seeded state (the start of the run)."""
    from mfsim.solvers.neighbours import NeighbourList

    na = int(getattr(solver, "n_active", solver.x.shape[0]))
    x = np.ascontiguousarray(solver.x[:na], dtype=np.float64)
    a = solver.arrays
    h = float(a.h)
    if getattr(solver, "name", None) not in ("sph", "ddr") or na == 0:
        return 0.0
    nb = NeighbourList(h, 0.0)
    nb.build(x)
    i = np.repeat(np.arange(na), np.diff(nb.offsets))  # every ordered pair (i, j), j != i
    j = nb.indices.astype(np.int64)
    r = np.linalg.norm(x[j] - x[i], axis=1)
    i, j, r = i[r < h], j[r < h], r[r < h]
    lab = np.asarray(solver.labels[:na])
    if solver.name == "sph":
        from mfsim.solvers import sph_kernels as K

        s = solver.params
        c_poly = K.kernel_constants(a.d, h)[0]
        m, rest = solver.mass[:na], solver.rest[:na]
        w = c_poly * (h * h - r * r) ** 3
        w0 = c_poly * h**6
        if s.density == "number":
            rho = m * (w0 + np.bincount(i, w, na))
        else:
            rho = m * w0 + np.bincount(i, m[j] * w, na)
        ratio = rho / rest
        e = float(s.stiffness) * (np.log(ratio) + 1.0 / ratio - 1.0)
        return float(np.dot(m, e) / m.sum())
    w = (1.0 - r / h) ** 2
    nf = int(a.n_fluids)
    part = np.zeros((nf, na))  # rho_i^L: the density of fluid L's neighbours around i
    for L in range(nf):
        part[L] = np.bincount(i, w * (lab[j] == L), na)
    rho = part.sum(axis=0)
    rest = np.asarray(a.rest_density, dtype=np.float64)
    if nf == 1:
        rho0 = np.full(na, rest[0])
    else:  # eq. (3): the neighbours' rest densities weighted by their share of rho_i
        rho0 = np.divide(rest @ part, rho, out=np.zeros(na), where=rho > 0)
    kt = np.asarray(a.tension, dtype=np.float64)[lab]
    u = 0.125 * h * kt * float(a.stiffness) * (rho - rho0) ** 2
    m = solver.mass[:na] if getattr(solver, "mass", None) is not None else None
    return float(u.mean() if m is None else u.sum() / m.sum())  # U is an energy, not per mass


@dataclass
class Bisection:
    """``lo``: the largest dt found stable, ``hi``: the smallest found unstable (hi / lo <=
    1 + rel at the end, unless a limit was hit); ``trials``: (dt, stable, payload) in order."""

    lo: float | None
    hi: float | None
    trials: list = field(default_factory=list)


def largest_stable_dt(
    stable: Callable[[float], object],
    dt0: float,
    rel: float = 0.05,
    dt_min: float = 1e-4,
    dt_max: float = 100.0,
    max_trials: int = 40,
) -> Bisection:
    """Bisect the stability limit of ``stable(dt)`` (truthy: stable; it may return a payload
    whose ``.stable`` says so) to a bracket hi / lo <= 1 + ``rel``.

    Starts at ``dt0``; doubles while stable (up to ``dt_max``) or halves while unstable (down to
    ``dt_min``) to bracket the limit, then tries the geometric mean of the bracket. Assumes
    stability is monotonic in dt (every dt below a stable one is stable).
    """
    out = Bisection(None, None)

    def trial(dt: float) -> bool:
        res = stable(dt)
        ok = bool(getattr(res, "stable", res))
        out.trials.append((dt, ok, res))
        return ok

    dt = float(dt0)
    if trial(dt):
        out.lo = dt
        while out.hi is None and len(out.trials) < max_trials:
            dt = min(2.0 * dt, dt_max)
            if dt <= out.lo:
                return out  # stable at dt_max
            if trial(dt):
                out.lo = dt
            else:
                out.hi = dt
    else:
        out.hi = dt
        while out.lo is None and len(out.trials) < max_trials:
            dt = max(0.5 * dt, dt_min)
            if dt >= out.hi:
                return out  # unstable at dt_min
            if trial(dt):
                out.lo = dt
            else:
                out.hi = dt
    while (
        out.lo is not None
        and out.hi is not None
        and out.hi / out.lo > 1.0 + rel
        and len(out.trials) < max_trials
    ):
        dt = math.sqrt(out.lo * out.hi)
        if trial(dt):
            out.lo = dt
        else:
            out.hi = dt
    return out


def scene_end_time(data: dict) -> float:
    """The scene's simulated time (steps * dt, or end_time; default 400 steps)."""
    sim = data["simulation"]
    if sim.get("end_time") is not None:
        return float(sim["end_time"])
    return float(sim.get("steps") if sim.get("steps") is not None else 400) * float(
        sim.get("dt", 0.2)
    )


def calibrate(
    data: dict,
    target: float,
    t_end: float | None = None,
    rel: float = 0.05,
    log: Callable[[str], None] | None = None,
) -> dict:
    """Stiffness for compression ``target`` on the scene's hydrostatic column, then the largest
    stable dt of the scene itself at that stiffness (run to ``t_end``, default the scene's own
    time) by bisection to ``rel``. Returns a plain dict (stiffness, near_stiffness for DDR,
    compression, dt_stable, dt_unstable, the trials)."""
    scene, history = calibrate_stiffness(data, target, log=log)
    t_end = scene_end_time(data) if t_end is None else float(t_end)
    k = get_stiffness(scene)

    def stable(dt: float) -> Checked:
        res = run_checked(scene, dt, t_end)
        if log:
            log(f"dt = {dt:.4g}: {'stable' if res.stable else 'unstable: ' + res.why}")
        return res

    dt0 = column_dt(scene, k) * 2.0
    bis = largest_stable_dt(stable, dt0, rel=rel)
    out = {
        "solver": scene["simulation"].get("solver", "ddr"),
        "target": target,
        "stiffness": k,
        "compression": history[-1].compression,
        "column_depth": history[-1].depth,
        "column_fluid": history[-1].fluid,
        "calibration_runs": [
            {
                "stiffness": c.stiffness,
                "compression": c.compression,
                "dt": c.dt,
                "settled_time": c.settled_time,
            }
            for c in history
        ],
        "dt_stable": bis.lo,
        "dt_unstable": bis.hi,
        "t_end": t_end,
        "trials": [
            {"dt": dt, "stable": ok, "why": getattr(r, "why", "")} for dt, ok, r in bis.trials
        ],
    }
    if out["solver"] == "ddr":
        out["near_stiffness"] = float(scene["ddr"]["near_stiffness"])
    return out


# ------------------------------------------------------------------------------ command
def parse_fraction(name: str, text: str | None, lo: float, hi: float) -> float:
    """The number ``text`` given for the option ``name``, strictly between ``lo`` and ``hi``
    (InputError naming the option otherwise)."""
    if text is None:
        raise InputError(f"{name}: required (a fraction, e.g. 0.03 for 3 %)")
    try:
        val = float(text)
    except ValueError:
        raise InputError(f"{name}: {text!r} is not a number") from None
    if not (math.isfinite(val) and lo < val < hi):
        raise InputError(f"{name}: {text} must lie between {lo:g} and {hi:g}")
    return val


def calibrate_scene_file(
    scene_path: str,
    compression: str | None,
    t_end: str | None = None,
    *,
    find_dt: bool = True,
    json_path: str | None = None,
    log: Callable[[str], None] | None = None,
) -> dict:
    """What ``mfsim calibrate`` computes for the scene file ``scene_path``: the stiffness for
    the target ``compression`` (a fraction, as text: the option's value) and, with
    ``find_dt``, the largest stable dt (:func:`calibrate`; runs to ``t_end``, default the
    scene's time). ``json_path`` is only checked here (not a folder), before the scene is
    read; :func:`write_json` writes it. Bad input raises :class:`InputError`.
    """
    from pathlib import Path

    from mfsim.config import load_scene

    target = parse_fraction("--compression", compression, 0.0, 0.5)
    t = None if t_end is None else parse_fraction("--time", t_end, 0.0, math.inf)
    if json_path is not None and Path(json_path).is_dir():
        raise InputError(f"--json: {json_path} is a directory")
    data = load_scene(scene_path).model_dump()
    solver = data["simulation"]["solver"]
    if find_dt:
        return calibrate(data, target, t_end=t, log=log)
    cal, history = calibrate_stiffness(data, target, log=log)
    out = {
        "solver": solver,
        "target": target,
        "stiffness": get_stiffness(cal),
        "compression": history[-1].compression,
        "column_depth": history[-1].depth,
        "column_fluid": history[-1].fluid,
        "dt_stable": None,
        "dt_unstable": None,
    }
    if solver == "ddr":
        out["near_stiffness"] = float(cal["ddr"]["near_stiffness"])
    return out


def summary_lines(out: dict) -> list[str]:
    """The lines ``mfsim calibrate`` prints of :func:`calibrate_scene_file`'s result: the
    stiffness, and the stable dt when it was searched for."""
    near = f", near_stiffness {out['near_stiffness']:.6g}" if "near_stiffness" in out else ""
    lines = [
        f"{out['solver']}: stiffness {out['stiffness']:.6g}{near} (compression "
        f"{100 * out['compression']:.3g} % on a column of {out['column_fluid']} "
        f"{out['column_depth']:.4g} deep; target {100 * out['target']:g} %)"
    ]
    if "t_end" in out:  # the dt bisection ran
        hi = "not found" if out["dt_unstable"] is None else f"{out['dt_unstable']:.4g}"
        lo = "none found" if out["dt_stable"] is None else f"{out['dt_stable']:.4g}"
        lines.append(f"largest stable dt: {lo} (unstable at {hi}; runs to t = {out['t_end']:g})")
    return lines


def write_json(json_path: str, out: dict) -> None:
    """Every number of ``out`` into the JSON file ``json_path`` (through a temporary file)."""
    import json
    from pathlib import Path

    tmp = Path(json_path + ".part")
    tmp.write_text(json.dumps(out, indent=1))
    tmp.replace(json_path)
