"""Unstable stratification: a heavy fluid seeded on top of a light one must turn over.

The scene (:func:`scene`) is a closed box, ``width`` wide (and deep in 3D), holding two layers
of equal seeded volume: the light fluid from the floor to ``depth / 2``, the heavy fluid from
there to ``depth``, with ``HEADROOM`` of empty box above. Gravity g = 0.05 along -y, h = 1 and
the DDR parameters of the validation cases (k = 1, k_near = 2.5, interface_strength 0.3,
viscosity 0.1 and quadratic viscosity 0.1 for both fluids). Each block carries a jitter of
``JITTER`` of its spacing (seed 0): the same broadband perturbation of the flat interface for
every case, for the instability to grow from (two flat lattices in a box are otherwise
symmetric).

Two mass models (docs/scene.md, ``[ddr] particle_mass``):

* ``"density"``: both fluids on the heavy fluid's at-rest lattice (rest_density 3) with mass
  densities ``ratio`` and 1, gravity uniform;
* ``"unit"`` (the paper): unit masses, ``gravity_scaling = "rest_density"``, the light fluid's
  rest_density 3 / ``ratio`` on its own at-rest lattice (:func:`spacing_at_rest`). Its weight per
  volume ratio is then ``ratio`` (s_l / s_h)^d, not ``ratio`` (:func:`effective_ratio`), and a
  rest density whose at-rest spacing exceeds ``MAX_SPACING`` h has no usable lattice:
  :class:`Unrepresentable`.

Measured (:func:`measure`, on the snapshots of the last ``TAIL`` of the run, then averaged):

* **order**: the heavy fluid's mean height below the light fluid's (in every sample);
* **interface height** y_i (:func:`mfsim.validation.measure.interface_heights`: where the
  heavy fluid's share of the particles in the middle half of the width falls through 1/2)
  against the height the seeded volumes give, y_ref = N_heavy s_heavy^d / A (A the floor's
  length or area), as a fraction of the seeded depth H = (N_heavy s_heavy^d +
  N_light s_light^d) / A;
* **free surface**: y_c + 2 (m - y_c), m the mean height of the upper fluid's particles above
  y_c = y_i (y_ref where no interface is found): the top of a uniform layer with their
  centroid; against H, as a fraction of H: it shows the compression;
* **trapped**: a light particle more than h below y_c, or a heavy particle more than h above
  it, as a fraction of all particles; also the part of them within h of the floor or a side
  wall;
* **residual RMS speed** over the tail, against sqrt(g H).

The run lasts ``free_fall_times`` free-fall times t_ff = sqrt(D / g), D the nominal depth (the
heavy block's top). The largest stable dt (:func:`stable_dt`) is the calibration module's bisection to 5 % with
its one stability test (:func:`mfsim.validation.calibration.run_checked`), run to the same end
time.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from mfsim.scene.calibrate import spacing_at_rest
from mfsim.validation import calibration as C
from mfsim.validation import measure as M
from mfsim.validation.sim import Run, simulate

G = 0.05  #: |g|, scene units (h / time^2), as the validation cases
K, K_NEAR = 1.0, 2.5
RHO_HEAVY = 3.0  #: the heavy fluid's rest_density (kernel-sum units)
INTERFACE = 0.3
VISCOSITY, QUADRATIC = 0.1, 0.1
JITTER = 0.05  #: of the spacing
HEADROOM = 4.0  #: h of empty box above the seeded fluid
DT = 0.2  #: the validation cases' step, k dt^2 = 0.04
TAIL = 0.2  #: the measured end of the run, as a fraction of it
MAX_SPACING = 0.95  #: h: a sparser lattice has too few neighbours to be a fluid
FREE_FALL_TIMES = 30.0
HEAVY, LIGHT = 0, 1  #: fluid indices of :func:`scene`


class Unrepresentable(ValueError):
    """The unit model has no at-rest lattice for the light fluid's rest density."""


@dataclass
class Geometry:
    d: int
    width: float
    depth: float  #: seeded depth of both layers together, h

    @property
    def box(self) -> list[float]:
        return [self.width, self.depth + HEADROOM, self.width][: self.d]


def light_spacing(ratio: float, d: int) -> float:
    """The unit model's light fluid: the at-rest spacing of rest_density 3 / ``ratio``; raises
    :class:`Unrepresentable` where there is none under ``MAX_SPACING`` h."""
    rho = RHO_HEAVY / ratio
    try:
        s = spacing_at_rest(rho, 1.0, d, K, K_NEAR)
    except ValueError as exc:
        raise Unrepresentable(f"light fluid: {exc}") from None
    if s > MAX_SPACING:
        raise Unrepresentable(
            f"light fluid: rest_density {rho:.3g} is at rest at spacing {s:.3f} h, over "
            f"{MAX_SPACING} h"
        )
    return s


def scene(
    ratio: float,
    model: str = "density",
    d: int = 2,
    width: float = 16.0,
    depth: float = 16.0,
    free_fall_times: float = FREE_FALL_TIMES,
    dt: float = DT,
) -> dict:
    """The heavy-over-light scene (module docstring) as a scene dict; ``model`` "density" or
    "unit". Lengths in h; the run lasts ``free_fall_times`` sqrt(depth / g)."""
    if model not in ("density", "unit"):
        raise ValueError(f"model: {model!r} is not 'density' or 'unit'")
    geo = Geometry(d, float(width), float(depth))
    s_h = spacing_at_rest(RHO_HEAVY, 1.0, d, K, K_NEAR)
    ddr = {"stiffness": K, "near_stiffness": K_NEAR, "interface_strength": INTERFACE}
    fluid = {"viscosity": VISCOSITY, "quadratic_viscosity": QUADRATIC}
    heavy = {"name": "heavy", "rest_density": RHO_HEAVY, **fluid}
    if model == "density":
        light = {"name": "light", "rest_density": RHO_HEAVY, "density": 1.0, **fluid}
        heavy["density"] = float(ratio)
        s_l = s_h
        ddr["particle_mass"] = "density"
    else:
        s_l = light_spacing(ratio, d)
        light = {"name": "light", "rest_density": RHO_HEAVY / ratio, **fluid}
        ddr["gravity_scaling"] = "rest_density"
    t_end = free_fall_times * math.sqrt(depth / G)
    zero = [0.0] * d
    half = [width, 0.5 * depth, width][:d]
    return {
        "simulation": {
            "solver": "ddr",
            "dimensions": d,
            "dt": float(dt),
            "steps": max(1, int(round(t_end / dt))),
            "kernel_radius": 1.0,
            "gravity": [0.0, -G, 0.0][:d],
            "seed": 0,
        },
        "ddr": ddr,
        "domain": {"min": zero, "max": geo.box},
        "fluids": [heavy, light],  # HEAVY, LIGHT
        "blocks": [
            {"fluid": "light", "min": zero, "max": half, "spacing": s_l, "jitter": JITTER},
            {
                "fluid": "heavy",
                "min": [0.0, 0.5 * depth, 0.0][:d],
                "max": [width, depth, width][:d],
                "spacing": s_h,
                "jitter": JITTER,
            },
        ],
    }


def effective_ratio(data: dict) -> float:
    """Heavy over light weight per volume as the solver sees it
    (:func:`mfsim.validation.calibration.weight_per_volume`)."""
    w = C.weight_per_volume(data)
    return w["heavy"] / w["light"]


def free_fall_time(data: dict) -> float:
    """t_ff = sqrt(D / g), D the nominal depth (the heavy block's top)."""
    return math.sqrt(_depth(data) / G)


def _depth(data: dict) -> float:
    return float(data["blocks"][1]["max"][1])


def _floor_area(data: dict) -> float:
    hi = data["domain"]["max"]
    return float(hi[0] * (hi[2] if len(hi) == 3 else 1.0))


def reference(data: dict, labels: np.ndarray) -> tuple[float, float]:
    """(y_ref, depth): the interface and free-surface heights the seeded volumes give,
    N_f s_f^d summed up from the floor over the floor's area (labels: the seeded ones)."""
    d = data["simulation"]["dimensions"]
    spacing = {b["fluid"]: b["spacing"] for b in data["blocks"]}
    counts = np.bincount(labels, minlength=2)
    area = _floor_area(data)
    vol = [counts[HEAVY] * spacing["heavy"] ** d, counts[LIGHT] * spacing["light"] ** d]
    return vol[0] / area, (vol[0] + vol[1]) / area


def measure(x: np.ndarray, labels: np.ndarray, data: dict) -> dict:
    """The quantities of one snapshot (module docstring): x (n, d) positions, labels (n,)."""
    hi = np.asarray(data["domain"]["max"], dtype=float)
    d = x.shape[1]
    h = 1.0
    y_ref, depth = reference(data, labels)
    heavy, light = labels == HEAVY, labels == LIGHT
    mh, ml = float(x[heavy, 1].mean()), float(x[light, 1].mean())
    y_i = M.interface_heights(x, labels, [HEAVY, LIGHT], 0.0, float(hi[1]))[0]
    cut = y_i if np.isfinite(y_i) else y_ref
    y = x[:, 1]
    # the top of a uniform layer whose centroid is that of the upper fluid above the cut: a
    # count profile would miss it where the fluids' number densities differ or a film of
    # the upper fluid lines the floor
    up = (light if ml >= mh else heavy) & (y > cut)
    y_s = 2.0 * float(y[up].mean()) - cut if up.any() else float("nan")
    trapped = (light & (y < cut - h)) | (heavy & (y > cut + h))
    wall = y < h
    for a in [0, 2][: d - 1]:
        wall |= (x[:, a] < h) | (x[:, a] > hi[a] - h)
    n = float(labels.shape[0])
    return {
        "heavy_mean_height": mh,
        "light_mean_height": ml,
        "heavy_below": bool(mh < ml),
        "interface": float(y_i),
        "free_surface": float(y_s),
        "interface_error": float((y_i - y_ref) / depth),
        "free_surface_error": float((y_s - depth) / depth),
        "trapped": float(trapped.sum() / n),
        "trapped_light": float((trapped & light).sum() / max(light.sum(), 1)),
        "trapped_heavy": float((trapped & heavy).sum() / max(heavy.sum(), 1)),
        "trapped_at_wall": float((trapped & wall).sum() / n),
    }


def summarise(run: Run, data: dict, tail: float = TAIL) -> dict:
    """The tail means of :func:`measure` over a run's snapshots, with the residual RMS speed
    over sqrt(g H), the start's order and ``turned_over_at``, the first snapshot's time (in
    free-fall times) with the heavy fluid's mean height under the light's; ``heavy_below``: in
    every snapshot of the tail."""
    last = run.snapshots[-1]
    snaps = [s for s in run.snapshots if s.time >= (1.0 - tail) * last.time - 1e-9]
    rows = [measure(s.x, run.labels, data) for s in snaps]
    out = {}
    for key in rows[0]:
        vals = [r[key] for r in rows]
        if key == "heavy_below":
            out[key] = bool(all(vals))
        else:
            fin = [v for v in vals if np.isfinite(v)]
            out[key] = float(np.mean(fin)) if fin else float("nan")
    y_ref, depth = reference(data, run.labels)
    v = np.mean([M.rms_speed(s.v) for s in snaps])
    hv = run.labels == HEAVY
    below = [s.time for s in run.snapshots if s.x[hv, 1].mean() < s.x[~hv, 1].mean()]
    out.update(
        turned_over_at=float(below[0] / free_fall_time(data)) if below else float("nan"),
        interface_reference=float(y_ref),
        depth=float(depth),
        residual_speed=float(v / math.sqrt(G * depth)),
        tail_samples=len(snaps),
        heavy_on_top_at_start=bool(
            run.snapshots[0].x[run.labels == HEAVY, 1].mean()
            > run.snapshots[0].x[run.labels == LIGHT, 1].mean()
        ),
    )
    return out


def run(data: dict, samples_per_free_fall: int = 2) -> tuple[Run, dict]:
    """Step ``data`` through :class:`mfsim.Simulation` (:func:`mfsim.validation.sim.simulate`),
    a snapshot every 1 / ``samples_per_free_fall`` free-fall times; returns the run and, unless
    a guard stopped it (``Run.failed``), :func:`summarise`'s dict (else {})."""
    dt = float(data["simulation"]["dt"])
    every = max(1, int(round(free_fall_time(data) / samples_per_free_fall / dt)))
    r = simulate(data, every=every)
    return r, ({} if r.failed else summarise(r, data))


def stable_dt(
    data: dict,
    rel: float = 0.05,
    dt0: float = DT,
    dt_min: float = DT / 16.0,
    threads: int | None = None,
    log=None,
) -> C.Bisection:
    """The largest stable dt of ``data`` to its end time (steps * dt, kept while dt varies):
    :func:`mfsim.validation.calibration.largest_stable_dt` to ``rel`` with the one stability
    test :func:`~mfsim.validation.calibration.run_checked`, starting at ``dt0`` and not going
    under ``dt_min``."""
    t_end = C.scene_end_time(data)

    def stable(dt: float) -> C.Checked:
        res = C.run_checked(data, dt, t_end, threads=threads)
        res.x = res.v = None  # the bisection keeps every trial: not their states
        if log:
            log(f"  dt = {dt:.4g}: " + ("stable" if res.stable else f"unstable ({res.why})"))
        return res

    return C.largest_stable_dt(stable, dt0, rel=rel, dt_min=dt_min)


def at_dt(data: dict, dt: float) -> dict:
    """``data`` at step ``dt`` to the same end time, with the step count
    :func:`~mfsim.validation.calibration.run_checked` gives it (so a dt the bisection found
    stable is this very run)."""
    t_end = C.scene_end_time(data)
    out = {**data, "simulation": dict(data["simulation"], dt=float(dt))}
    out["simulation"]["steps"] = max(1, int(round(t_end / dt)))
    return out


def study_case(
    ratio: float,
    model: str,
    d: int,
    width: float,
    depth: float,
    free_fall_times: float = FREE_FALL_TIMES,
    rel: float = 0.05,
    threads: int | None = None,
    log=None,
) -> dict:
    """One row of the study: the largest stable dt (:func:`stable_dt`, from ``DT``), then the
    run at min(``DT``, that dt) through :func:`run` and its :func:`summarise` values. A plain
    dict; ``"unrepresentable"`` or ``"failed"`` says why a row has no measurement."""
    import time

    row = {
        "ratio": float(ratio),
        "model": model,
        "d": int(d),
        "width": float(width),
        "depth_seeded": float(depth),
        "free_fall_times": float(free_fall_times),
        "rel": float(rel),
    }
    try:
        data = scene(ratio, model, d, width, depth, free_fall_times)
    except Unrepresentable as exc:
        return dict(row, unrepresentable=str(exc))
    t0 = time.perf_counter()
    bis = stable_dt(data, rel=rel, threads=threads, log=log)
    row.update(
        effective_ratio=effective_ratio(data),
        light_spacing=float(data["blocks"][0]["spacing"]),
        heavy_spacing=float(data["blocks"][1]["spacing"]),
        t_end=C.scene_end_time(data),
        free_fall_time=free_fall_time(data),
        dt_stable=bis.lo,
        dt_unstable=bis.hi,
        trials=[{"dt": dt, "stable": ok, "why": r.why} for dt, ok, r in bis.trials],
        bisection_seconds=time.perf_counter() - t0,
    )
    if bis.lo is None:
        return dict(row, failed=f"no dt down to {DT / 16:g} passes the stability test")
    dt_run = min(DT, bis.lo)
    t0 = time.perf_counter()
    r, out = run(at_dt(data, dt_run))
    row.update(dt_run=dt_run, n=int(r.arrays.n), run_seconds=time.perf_counter() - t0)
    if r.failed:
        return dict(row, failed=r.failed)
    row.update(out)
    return row
