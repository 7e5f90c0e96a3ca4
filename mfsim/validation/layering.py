"""Layering: do fluids of different weight end in flat layers, heaviest at the bottom?

The measure (:func:`layered_fraction`) ranks all particles by height: in flat layers the
lowest N_1 particles are the heaviest fluid's, the next N_2 the next fluid's, and so on, so
each fluid's *ideal band* is its range of height ranks. The band is the one its volume gives
whatever the fluids' number densities (the unit mass model seeds them on different lattices),
and it ignores how much the column is compressed. The layered fraction of a fluid is the share
of its particles whose height rank lies in its own band: 1 in flat layers, about 1/2 for two
fluids side by side in equal columns, and what the wall films of docs/stratification.md leave
out of it (a layer of light particles pinned on the floor) is a few percent.

The scene (:func:`overturn_scene`) is the stall in its simplest form: a heavy fluid seeded on
top of a light one in a closed 2D box, the interface a cosine of the box's fundamental mode
(free-slip side walls allow it), y = D/2 - a cos(pi x / W), so the heavy fluid falls down one
side and the light one rises up the other. It completes the overturn (the heavy fluid ends in
its band) or stalls with the two fluids side by side. Parameters are the validation cases'
(docs/stratification.md) unless overridden.

:func:`run_tilted` seeds the same two fluids the stable way round (heavy below) with a tilted
or flat interface, which a fluid flattens or keeps flat (:func:`tilt` measures it), and
:func:`run_alternating` runs it with the sweep direction reversed every step.
:func:`bond_order` says how close the packing is to a hexagonal crystal, and
:func:`three_fluids_run` measures ``configs/three_fluids.toml``-shaped scenes, including the
particles left out of their band on the walls.
"""

from __future__ import annotations

import copy
import math

import numpy as np

from mfsim.scene.calibrate import spacing_at_rest
from mfsim.validation.sim import Run, simulate

G = 0.05  #: |g| as the validation cases
K, K_NEAR = 1.0, 2.5
RHO_HEAVY = 3.0
INTERFACE = 0.3
VISCOSITY, QUADRATIC = 0.1, 0.1
HEADROOM = 3.0  #: h of empty box above the fluid
HEAVY, LIGHT = 0, 1
LAYERED = 0.9  #: a fluid counts as layered with this share of its particles in its band


def layered_fraction(
    y: np.ndarray, labels: np.ndarray, order: list[int], slack: float = 0.0
) -> np.ndarray:
    """Per fluid of ``order`` (bottom first), the share of its particles in its ideal band
    (module docstring): its range of height ranks, as heights from the rank of its lowest to
    that of its highest slot, widened by ``slack`` (h) at both ends (an interface is about
    a kernel radius thick). y (n,) heights, labels (n,) fluid indices. Returns
    (len(order),) float64 in [0, 1]."""
    ys = np.sort(y)
    out = np.zeros(len(order))
    lo = 0
    for k, f in enumerate(order):
        mine = labels == f
        n = int(mine.sum())
        if n:
            a, b = ys[lo] - slack, ys[lo + n - 1] + slack
            out[k] = float(np.mean((y[mine] >= a) & (y[mine] <= b)))
        else:
            out[k] = 1.0
        lo += n
    return out


def overturn_scene(
    ratio: float,
    model: str = "density",
    width: float = 12.0,
    depth: float = 12.0,
    t_end: float = 300.0,
    dt: float = 0.2,
    ddr: dict | None = None,
    fluid: dict | None = None,
    jitter: float = 0.0,
    seed: int = 0,
    order: str = "parallel",
    spacing: float | None = None,
    g: float = G,
    rest_density: float = RHO_HEAVY,
) -> dict:
    """Heavy over light in a 2D box ``width`` x (``depth`` + HEADROOM) (module docstring), as a
    scene dict with flat blocks; :func:`run_overturn` re-seeds the cosine interface. ``model``
    "density" (both fluids on the heavy fluid's at-rest lattice, mass densities ``ratio`` and
    1) or "unit" (the paper: unit masses, rest densities 3 and 3 / ``ratio`` on their own
    at-rest lattices, gravity scaled by rest density). ``ddr`` and ``fluid`` update the
    ``[ddr]`` table and both fluids' tables. The dict carries ``"_jitter"`` (of the spacing),
    which the run functions pop before the scene is validated."""
    k, k_near = (ddr or {}).get("stiffness", K), (ddr or {}).get("near_stiffness", K_NEAR)
    s_h = spacing or spacing_at_rest(rest_density, 1.0, 2, k, k_near)
    d_ddr = {"stiffness": K, "near_stiffness": K_NEAR, "interface_strength": INTERFACE}
    common = {"viscosity": VISCOSITY, "quadratic_viscosity": QUADRATIC}
    common.update(fluid or {})
    heavy = {"name": "heavy", "rest_density": rest_density, **common}
    if model == "density":
        light = {"name": "light", "rest_density": rest_density, "density": 1.0, **common}
        heavy["density"] = float(ratio)
        s_l = s_h
        d_ddr["particle_mass"] = "density"
    elif model == "unit":
        light = {"name": "light", "rest_density": rest_density / ratio, **common}
        s_l = spacing or spacing_at_rest(rest_density / ratio, 1.0, 2, k, k_near)
        d_ddr["gravity_scaling"] = "rest_density"
    else:
        raise ValueError(f"model: {model!r} is not 'density' or 'unit'")
    d_ddr.update(ddr or {})
    half = 0.5 * depth
    return {
        "simulation": {
            "solver": "ddr",
            "dimensions": 2,
            "dt": float(dt),
            "steps": max(1, int(round(t_end / dt))),
            "kernel_radius": 1.0,
            "gravity": [0.0, -float(g)],
            "seed": int(seed),
            "order": order,
        },
        "ddr": d_ddr,
        "domain": {"min": [0.0, 0.0], "max": [width, depth + HEADROOM]},
        "fluids": [heavy, light],  # HEAVY, LIGHT
        "blocks": [
            {"fluid": "light", "min": [0.0, 0.0], "max": [width, half], "spacing": s_l},
            {
                "fluid": "heavy",
                "min": [0.0, half],
                "max": [width, depth],
                "spacing": s_h,
                "jitter": 0.0,
            },
        ],
        "_jitter": float(jitter),
    }


def run_overturn(data: dict, amp: float = 1.0, every_time: float = 10.0) -> Run:
    """Step an :func:`overturn_scene` with its interface re-seeded as the cosine
    y = D/2 - amp cos(pi x / W) (:func:`mfsim.validation.cases.perturb_interface`), each
    particle then offset by ``data["_jitter"]`` of its spacing (seeded); a snapshot every
    ``every_time`` time units."""
    from mfsim.validation.cases import perturb_interface

    data = copy.deepcopy(data)
    jit = data.pop("_jitter", 0.0)
    width = data["domain"]["max"][0]
    y0 = data["blocks"][1]["min"][1]
    top = data["blocks"][1]["max"][1]
    spacing = {0: data["blocks"][1]["spacing"], 1: data["blocks"][0]["spacing"]}

    def edit(arr):
        perturb_interface(arr, data, y0, amp, 2.0 * width)
        keep = arr.positions[:, 1] < top  # the lattices fill the headroom too
        arr.positions = np.ascontiguousarray(arr.positions[keep])
        arr.velocities = np.zeros_like(arr.positions)
        arr.labels = np.ascontiguousarray(arr.labels[keep])
        if jit > 0.0:
            rng = np.random.default_rng(data["simulation"]["seed"])
            s = np.array([spacing[int(lab)] for lab in arr.labels])[:, None]
            arr.positions += rng.uniform(-jit, jit, size=arr.positions.shape) * s
            np.clip(arr.positions, arr.domain_min, arr.domain_max, out=arr.positions)
        if arr.mass is not None:
            dens = np.array([f.get("density", f["rest_density"]) for f in data["fluids"]])
            arr.mass = dens[arr.labels] * np.array([spacing[int(lab)] for lab in arr.labels]) ** 2

    dt = float(data["simulation"]["dt"])
    return simulate(data, every=max(1, int(round(every_time / dt))), edit=edit)


def away_from_walls(x: np.ndarray, lo: np.ndarray, hi: np.ndarray, margin: float = 1.0):
    """(n,) bool: particles more than ``margin`` from the floor and the side walls (the lid
    is above the free surface): outside the wall films of docs/stratification.md."""
    ok = x[:, 1] > lo[1] + margin
    for a in [0, 2][: x.shape[1] - 1]:
        ok &= (x[:, a] > lo[a] + margin) & (x[:, a] < hi[a] - margin)
    return ok


def tilt(x: np.ndarray, labels: np.ndarray, lo: np.ndarray, hi: np.ndarray) -> float:
    """Interface height in the right fifth of the box minus that in the left fifth (strips
    [0.1, 0.3] and [0.7, 0.9] of the width, h): 0 for a flat interface."""
    from mfsim.validation.measure import interface_heights

    w = hi[0] - lo[0]
    ys = [
        interface_heights(
            x, labels, [HEAVY, LIGHT], lo[1], hi[1], strip=(lo[0] + a * w, lo[0] + b * w)
        )[0]
        for a, b in [(0.1, 0.3), (0.7, 0.9)]
    ]
    return float(ys[1] - ys[0])


def seed_split(arr, data: dict, heavy_at) -> None:
    """Re-seed ``arr`` (SceneArrays, edited in place) with each fluid on its own lattice (its
    block's spacing) over the width and from the floor to the heavy block's top, the heavy
    fluid where ``heavy_at(x, y)`` (arrays of coordinates -> bool array) holds, the light one
    elsewhere; masses recomputed with ``particle_mass = "density"``."""
    from mfsim.scene.seeding import _lattice_box

    lo, hi = arr.domain_min, arr.domain_max
    top = data["blocks"][1]["max"][1]
    xs, ls, ss = [], [], []
    for blk in data["blocks"]:
        fl = [f["name"] for f in data["fluids"]].index(blk["fluid"])
        pts = _lattice_box([lo[0], lo[1]], [hi[0], top], blk["spacing"])
        h = heavy_at(pts[:, 0], pts[:, 1])
        keep = h if fl == HEAVY else ~h
        xs.append(pts[keep])
        ls.append(np.full(int(keep.sum()), fl, dtype=np.int32))
        ss.append(np.full(int(keep.sum()), blk["spacing"]))
    arr.positions = np.ascontiguousarray(np.concatenate(xs))
    arr.velocities = np.zeros_like(arr.positions)
    arr.labels = np.ascontiguousarray(np.concatenate(ls))
    if arr.mass is not None:
        dens = np.array([f.get("density", f["rest_density"]) for f in data["fluids"]])
        arr.mass = np.ascontiguousarray(dens[arr.labels] * np.concatenate(ss) ** 2)


def run_tilted(
    data: dict, slope: float = 0.5, every_time: float = 10.0, reverse: bool = False
) -> Run:
    """Step an :func:`overturn_scene` re-seeded *stably* (heavy below) with a tilted interface
    y = D/2 + slope (x - W/2): in a fluid the tilt decays (sloshes down); a material with a
    yield stress keeps part of it. ``reverse``: seed the particles in the reverse order (the
    sequential order then sweeps them from +x to -x)."""
    data = copy.deepcopy(data)
    data.pop("_jitter", None)
    w = data["domain"]["max"][0]
    y0 = data["blocks"][1]["min"][1]
    dt = float(data["simulation"]["dt"])

    def edit(arr):
        seed_split(arr, data, lambda x, y: y < y0 + slope * (x - 0.5 * w))
        if reverse:
            arr.positions = np.ascontiguousarray(arr.positions[::-1])
            arr.velocities = np.ascontiguousarray(arr.velocities[::-1])
            arr.labels = np.ascontiguousarray(arr.labels[::-1])
            if arr.mass is not None:
                arr.mass = np.ascontiguousarray(arr.mass[::-1])

    return simulate(data, every=max(1, int(round(every_time / dt))), edit=edit)


def history(run: Run, interior: bool = False, slack: float = 0.5) -> tuple[np.ndarray, np.ndarray]:
    """(t (m,), layered fraction (m, 2): heavy, light) over a run's snapshots; ``interior``:
    of the particles :func:`away_from_walls` alone."""
    lo, hi = run.arrays.domain_min, run.arrays.domain_max
    t = np.array([s.time for s in run.snapshots])
    rows = []
    for s in run.snapshots:
        m = away_from_walls(s.x, lo, hi) if interior else np.ones(len(s.x), dtype=bool)
        rows.append(layered_fraction(s.x[m, 1], run.labels[m], [HEAVY, LIGHT], slack))
    return t, np.array(rows)


def time_to_layer(t: np.ndarray, frac: np.ndarray, level: float = LAYERED) -> float:
    """The first time every fluid's layered fraction reaches ``level`` (nan if never)."""
    ok = np.all(frac >= level, axis=1)
    return float(t[np.argmax(ok)]) if ok.any() else math.nan


def run_alternating(data: dict, slope: float = 0.0, t_end: float = 300.0, block: int = 1):
    """:func:`run_tilted` in the sequential order with the sweep direction reversed every
    ``block`` steps: the particles' order is reversed between blocks (a fresh
    :class:`~mfsim.simulation.Simulation` on the reversed arrays), so relaxation and the pair
    passes visit them from +x to -x and back. Returns (t (m,), tilt (m,)) every 20 time units.
    The experiment that isolates the sweep-direction bias (docs/layering.md); not an option of
    the solver."""
    from mfsim.config import scene_from_dict
    from mfsim.scene.build import build_arrays
    from mfsim.simulation import Simulation

    data = copy.deepcopy(data)
    data.pop("_jitter", None)
    data["simulation"]["order"] = "sequential"
    w = data["domain"]["max"][0]
    y0 = data["blocks"][1]["min"][1]
    scene = scene_from_dict(data)
    arr = build_arrays(scene)
    seed_split(arr, data, lambda x, y: y < y0 + slope * (x - 0.5 * w))
    dt = float(data["simulation"]["dt"])
    n_steps, every = int(round(t_end / dt)), int(round(20.0 / dt))
    lo, hi = arr.domain_min, arr.domain_max
    done, ts, tilts = 0, [0.0], [tilt(arr.positions, arr.labels, lo, hi)]
    while done < n_steps:
        sim = Simulation(scene, arrays=arr)
        k = min(block, n_steps - done, every - done % every)
        sim.step(k)
        done += k
        x, v, lab = sim.frame()
        if done % every == 0:
            ts.append(done * dt)
            tilts.append(tilt(x, lab, lo, hi))
        arr.positions = np.ascontiguousarray(x[::-1])
        arr.velocities = np.ascontiguousarray(v[::-1])
        arr.labels = np.ascontiguousarray(lab[::-1])
        if arr.mass is not None:
            arr.mass = np.ascontiguousarray(arr.mass[::-1])
    return np.array(ts), np.array(tilts)


# ----------------------------------------------------------------------- three_fluids
THREE = ["heavy", "mid", "light"]  #: configs/three_fluids.toml's fluids, bottom first


def three_fluids_run(data: dict, every: int = 40) -> tuple[Run, dict]:
    """Step a three_fluids-shaped scene dict (fluids named as :data:`THREE`) and measure it:
    per snapshot the layered fractions of all particles and of those
    :func:`away_from_walls` (slack h/2), the first time every interior fraction reaches
    :data:`LAYERED` and, at the end, the particles outside their band and how many of them lie
    on a wall (within 0.05 h) or were seeded in the lattice layer next to one (within 0.3 h)."""
    r = simulate(data, every=every)
    names = list(r.arrays.fluid_names)
    order = [names.index(n) for n in THREE]
    lo, hi = r.arrays.domain_min, r.arrays.domain_max
    t, f_all, f_int = [], [], []
    for s in r.snapshots:
        m = away_from_walls(s.x, lo, hi)
        t.append(s.time)
        f_all.append(layered_fraction(s.x[:, 1], r.labels, order, 0.5))
        f_int.append(layered_fraction(s.x[m, 1], r.labels[m], order, 0.5))
    t, f_all, f_int = np.array(t), np.array(f_all), np.array(f_int)
    x0, x = r.snapshots[0].x, r.snapshots[-1].x
    out = out_of_band(x, r.labels, order, 0.5)
    w, w0 = wall_distance(x, lo, hi), wall_distance(x0, lo, hi)
    return r, {
        "t": t.tolist(),
        "all": f_all.tolist(),
        "interior": f_int.tolist(),
        "time_to_layer": time_to_layer(t, f_int),
        "out_of_band": int(out.sum()),
        "out_on_wall": int((out & (w < 0.05)).sum()),
        "out_on_wall_seeded_at_wall": int((out & (w < 0.05) & (w0 < 0.3)).sum()),
        "n": int(len(x)),
        "failed": r.failed,
    }


def out_of_band(x: np.ndarray, labels: np.ndarray, order: list[int], slack: float) -> np.ndarray:
    """(n,) bool: the particles outside their fluid's band (:func:`layered_fraction`)."""
    y = x[:, 1]
    ys = np.sort(y)
    out = np.zeros(len(y), dtype=bool)
    lo = 0
    for f in order:
        mine = labels == f
        n = int(mine.sum())
        if n:
            out |= mine & ((y < ys[lo] - slack) | (y > ys[lo + n - 1] + slack))
        lo += n
    return out


def wall_distance(x: np.ndarray, lo: np.ndarray, hi: np.ndarray) -> np.ndarray:
    """(n,) distance of each particle to the floor or the nearest side wall (not the lid)."""
    dd = [x[:, 1] - lo[1]]
    for a in [0, 2][: x.shape[1] - 1]:
        dd += [x[:, a] - lo[a], hi[a] - x[:, a]]
    return np.min(dd, axis=0)


def bond_order(x: np.ndarray, mask: np.ndarray) -> float:
    """Mean |psi_6| of the particles in ``mask`` (2D): psi_6 = mean over a particle's six
    nearest neighbours of exp(6 i theta), theta the bond's angle. 1 on a perfect hexagonal
    lattice, about 0.3-0.4 for a random arrangement: how close the packing is to a crystal.
    x (n, 2); brute force, for the validation scenes' few thousand particles."""
    sel = np.flatnonzero(mask)
    if len(sel) == 0 or len(x) < 7:
        return float("nan")
    d2 = ((x[sel, None, :] - x[None, :, :]) ** 2).sum(axis=-1)
    nn = np.argsort(d2, axis=1)[:, 1:7]  # column 0 is the particle itself
    b = x[nn] - x[sel, None, :]
    psi = np.exp(6j * np.arctan2(b[..., 1], b[..., 0])).mean(axis=1)
    return float(np.abs(psi).mean())


def overturn_summary(run: Run) -> dict:
    """What the study reports of a :func:`run_overturn` (or :func:`run_tilted`): the layered
    fractions (heavy, light) of all particles and of the interior at the end, the first time
    the interior is layered (:func:`time_to_layer`), the interface tilt (:func:`tilt`, h) at
    the end and its mean over the last quarter of the run, the RMS speed and the bulk's
    :func:`bond_order` at the end."""
    lo, hi = run.arrays.domain_min, run.arrays.domain_max
    t, f_all = history(run)
    _, f_int = history(run, interior=True)
    tl = np.array([tilt(s.x, run.labels, lo, hi) for s in run.snapshots])
    late = t >= 0.75 * t[-1]
    v, x = run.snapshots[-1].v, run.snapshots[-1].x
    # the bulk: off the walls and under the free surface's rough top
    bulk = away_from_walls(x, lo, hi, 1.5) & (x[:, 1] < np.percentile(x[:, 1], 85))
    return {
        "n": int(run.arrays.n),
        "failed": run.failed,
        "t_end": float(t[-1]),
        "time_to_layer": time_to_layer(t, f_int),
        "all_end": f_all[-1].tolist(),
        "interior_end": f_int[-1].tolist(),
        "tilt_end": float(tl[-1]),
        "tilt_late": float(np.nanmean(tl[late])),
        "tilt": tl.tolist(),
        "t": t.tolist(),
        "rms_speed_end": float(np.sqrt((v**2).sum(axis=1).mean())),
        "bond_order_end": bond_order(x, bulk) if x.shape[1] == 2 else float("nan"),
    }
