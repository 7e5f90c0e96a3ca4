#!/usr/bin/env python
"""Speed against error at matched compression: DDR, the MSKG05 SPH baseline and SPlisHSPlasH.

The protocol (docs/speed_vs_error.md has the results and the reading):

1. **One physical scene per case, realised per solver.** A physical scene fixes the box, the
   gravity, the fluid volumes (blocks) and the fluids' mass densities (``density``, default their
   ``rest_density``), and the particle spacing of the densest fluid (the resolution). Each solver
   gets it at its own equilibrium spacing, without jitter (no start-up kick):

   * DDR, the paper's model (``--ddr-model unit``): unit particle masses, ``gravity_scaling =
     "uniform"``; a fluid's mass density is then its number density 1 / s^d, so the densest
     fluid keeps its rest_density and at-rest spacing s_ref (``spacing_at_rest``) and a fluid of
     mass density rho_f gets s_f = s_ref (rho_ref / rho_f)^(1/d) and the rest_density at which
     that lattice is at rest (``rest_density_at_rest``): its effective density ratio
     (n_a rho0_a) / (n_b rho0_b) under rest-density gravity becomes n_a / n_b = the scene's.
     ``--ddr-model density``: ``[ddr] particle_mass = "density"`` (where the scene format has it):
     one spacing s_ref and rest_density for every fluid, masses from ``density``.
   * SPH (MSKG05): one spacing s_ref for every fluid, kernel radius s_ref / (1/3 in 2D, 1/2 in
     3D), ``particle_mass = "lattice"`` (a bulk lattice starts exactly at its rest density),
     rest density = the mass density; viscosity mu_f = rho_f nu with one nu for every level,
     nu = 0.02 h sqrt(|g| H / 0.01) (Monaghan's alpha = 0.5 equivalence at the sound speed of a
     1 % column of depth H); interface and surface tension 0.5 rho_max |g| h^2.

2. **Stiffness per solver and compression level** (``--levels``, default 10 %, 3 %, 1 %) from
   :func:`mfsim.validation.calibration.calibrate_stiffness`: the compression of the scene's own
   hydrostatic column (the mean density excess of its bottom layer over the at-rest lattice,
   module docstring there), to within 10 % of the target. DDR scales k and k_near together.

3. **Largest stable dt** by bisection to 5 % (:func:`largest_stable_dt`) with the one stability
   test of :func:`run_checked`, on the scene itself, to its end time. Every stable run of the
   bisection, and the runs at ``--curve`` fractions of the largest stable dt, are points of the
   error-against-wall-time curves.

4. **Errors against references nobody here chose**:

   * ``height`` (bubbles): the fluids' height, twice the volume-weighted mean height above the
     floor (each particle weighted by its seeded volume s_f^d; mean over the last 20 % of the
     run), against the height the seeded volumes give, sum_f N_f s_f^d / W: incompressible
     fluids that fill the box's width from the floor keep it whatever the bubbles do; as a
     fraction of it;
   * ``front`` (dam break): RMS over Martin and Moyce's 15 points of the surge front
     Z = x / a against their experiment (:data:`MARTIN_MOYCE`), T = t sqrt(2 g / a); the front is
     the 3rd-largest x of the particles within 4 spacings of the floor plus half a spacing;
   * ``density``: DFSPH's measure of compression error (Bender and Koschier 2015), the mean
     over all particles of max(n_i / n_lattice - 1, 0), with one number density for every code
     (:func:`density_ratio`: a smooth kernel over 3 spacings in 2D, 2.5 in 3D, own fluid's
     neighbours only, against its value on the fluid's seeded lattice; free-surface and wall
     deficits clipped away), averaged over the samples of the run (bubbles: the last 20 %).

5. **Wall seconds per simulated time unit**, stepping only (kernels compiled before, guard checks
   not timed), on ``--threads`` threads (default 2: both cores; the SPH baseline's kernels are
   serial). The dam break's time unit is put in seconds at Martin and Moyce's a = 2.25 in.

6. **SPlisHSPlasH** (DFSPH, where ``scripts/splash_peer.py`` finds it): the same 3D dam break
   (same a in particles, so the same particle spacing, same depth and tank in units of a) at
   a = 2.25 in, water, its shipped DFSPH settings (adaptive CFL step, free-slip walls) but for
   its density-error tolerance ``maxError`` (the average of rho / rho0 - 1 its pressure solve
   iterates down to), set to each compression level (``--splash-error levels``; ``shipped``:
   the scene's 0.05 %): DFSPH's own bound on the density excess, against the excess of the
   column's bottom layer that the other two are calibrated to.

7. **Order**: level by level, and within a level SPlisHSPlasH, DDR and SPH in turn, so a change
   in the load of a shared machine falls on all three alike (``results.json`` keeps its cases
   solver by solver).

Scenes: ``bubbles`` (the x-y cross-section of configs/bubbles.toml, 2D: the stable dt ratio lines)
and ``dam_break`` (Martin and Moyce's n^2 = 2 column in 3D: a wide, 2a high, ``--dam-depth`` a
deep in a 6a x 3a tank, about ``--dam-particles`` particles, by default 100 000: the full size
is ``python scripts/speed_vs_error.py --scenes dam_break``).

    python scripts/speed_vs_error.py --quick --out speed_vs_error_quick
    python scripts/speed_vs_error.py --out sve_full --doc docs/speed_vs_error.md \\
        --plot docs/speed_vs_error.png
    python scripts/speed_vs_error.py --quick --out sve_quick --workers 2   # on a Dask cluster

Every result goes to ``--out`` (``results.json``, updated after each case, so a run that is
stopped resumes where it was with ``--resume``). :func:`run_one` is the per-run function: a
plain scene dict in, a plain result dict out.

Without ``--workers`` or ``--scheduler`` every run is made in this process, one after the
other. ``--workers N`` (a local Dask cluster of N worker processes) or ``--scheduler ADDRESS``
(a running scheduler's workers) submits them through :class:`mfsim.sweep.DaskPool`, the pool
of ``mfsim sweep`` and ``scripts/validate.py --workers``: each calibration
(:func:`calibrate_case`) is one task, and so is each calibrated case's bisection and curve
(:func:`measure_case`). A level's calibration starts from the stiffness the previous level's
found, so one (scene, solver)'s calibrations follow each other; everything else runs side by
side. The tasks run the same functions as the in-process loop, so ``results.json`` holds the
same numbers (its cases in the same order) but for the wall times. ``--threads`` is then each
task's numba threads (default: the cores shared among the workers; ``--workers`` x
``--threads`` may not exceed them); SPlisHSPlasH still runs in this process, before the tasks.
"""

from __future__ import annotations

import argparse
import copy
import json
import math
import os
import shlex
import sys
import time
import tomllib
from pathlib import Path

os.environ.setdefault("NUMBA_NUM_THREADS", "2")

import numpy as np  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

from mfsim.validation import calibration as C  # noqa: E402
from mfsim.validation.cases import MARTIN_MOYCE  # noqa: E402

#: Martin, J. C. and Moyce, W. J. (1952), "Part IV. An experimental study of the collapse of
#: liquid columns on a rigid horizontal plane", Phil. Trans. R. Soc. Lond. A 244 (882), 312-324:
MARTIN_MOYCE_A = 0.05715  #: m, their 2.25 in column
G_PHYS = 9.81

SPH_SPACING = {2: 1.0 / 3.0, 3: 0.5}  #: particle spacing, in kernel radii
SPH_NU = 0.02  #: kinematic viscosity, times h c_1% (c_1% = sqrt(|g| H / 0.01))
SPH_SIGMA = 0.5  #: tension coefficients, times rho_max |g| h^2
LEVELS = (0.10, 0.03, 0.01)
FRONT_BAND = 4.0  #: spacings above the floor that count as the surge front's layer


# ----------------------------------------------------------------------------- scenes
def _to_2d(data: dict) -> dict:
    """The x-y cross-section of a 3D scene dict: third entries dropped, spheres -> discs."""
    out = copy.deepcopy(data)
    out["simulation"]["dimensions"] = 2
    if "gravity" in out["simulation"]:
        out["simulation"]["gravity"] = out["simulation"]["gravity"][:2]
    for key in ("min", "max"):
        out["domain"][key] = out["domain"][key][:2]
    for blk in out["blocks"]:
        for key in ("min", "max", "center", "velocity"):
            if key in blk:
                blk[key] = blk[key][:2]
    return out


def _densest(phys: dict) -> dict:
    return max(phys["fluids"], key=lambda f: f.get("density", f.get("rest_density", 10.0)))


def bubbles_physical(t_end: float = 60.0) -> dict:
    """configs/bubbles.toml's x-y cross-section: a water tank (mass density 3.0) with three gas
    discs (1.2: the fluids' rest_density values taken as mass densities), resolution the water's
    at-rest DDR spacing."""
    from mfsim.scene.calibrate import spacing_at_rest

    data = tomllib.loads((ROOT / "configs" / "bubbles.toml").read_text())
    data.pop("output", None)
    phys = _to_2d(data)
    for f in phys["fluids"]:
        f.setdefault("density", f["rest_density"])
    for b in phys["blocks"]:
        b.pop("spacing", None)
        b.pop("jitter", None)
    ddr = phys["ddr"]
    ref = _densest(phys)
    phys["resolution"] = spacing_at_rest(
        ref["rest_density"], 1.0, 2, ddr["stiffness"], ddr["near_stiffness"]
    )
    phys["simulation"].pop("steps", None)
    phys["simulation"]["end_time"] = float(t_end)
    phys["protocol"] = {"kind": "bubbles"}
    return phys


def dam_break_physical(
    particles: int = 100_000, depth: float = 0.5, d: int = 3, t_star_end: float = 3.5
) -> dict:
    """Martin and Moyce's n^2 = 2 column in DDR units (h = 1, |g| = 0.05): n particles across
    its width a, 2n up, ``depth`` a deep (3D; the flow is along x), in a 6a x 3a tank; water
    (rest_density 3.0, the validation case's DDR parameters); n from ``particles``."""
    from mfsim.scene.calibrate import spacing_at_rest

    k, kn = 1.0, 2.5
    s = spacing_at_rest(3.0, 1.0, d, k, kn)
    if d == 3:
        n = max(4, int(round((particles / (2.0 * depth)) ** (1.0 / 3.0))))
        nz = max(2, int(round(depth * n)))
    else:
        n = max(4, int(round(math.sqrt(particles / 2.0))))
        nz = 1
    a = n * s
    g = 0.05
    lo = [0.0, 0.0, 0.0][:d]
    hi = [6.0 * a, 3.0 * a, nz * s][:d]
    t_end = t_star_end / math.sqrt(2.0 * g / a)
    return {
        "simulation": {
            "solver": "ddr",
            "dimensions": d,
            "dt": 0.2,
            "end_time": t_end,
            "kernel_radius": 1.0,
            "gravity": [0.0, -g, 0.0][:d],
            "seed": 0,
        },
        "ddr": {"stiffness": k, "near_stiffness": kn},
        "domain": {"min": lo, "max": hi},
        "fluids": [
            {
                "name": "water",
                "rest_density": 3.0,
                "density": 3.0,
                "viscosity": 0.3,
                "quadratic_viscosity": 0.1,
            }
        ],
        "blocks": [{"fluid": "water", "min": lo, "max": [a, 2.0 * a, nz * s][:d]}],
        "resolution": s,
        "protocol": {
            "kind": "dam_break",
            "a": a,
            "n_across": n,
            "n_depth": nz,
            "t_star_end": t_star_end,
        },
    }


def realise(phys: dict, solver: str, ddr_model: str = "unit") -> dict:
    """The physical scene as a scene dict for ``solver`` (module docstring, item 1)."""
    from mfsim.scene.calibrate import rest_density_at_rest

    s = copy.deepcopy(phys)
    d = s["simulation"]["dimensions"]
    s_ref = float(s.pop("resolution"))
    s["simulation"]["solver"] = solver
    dens = {f["name"]: float(f.get("density", f.get("rest_density", 10.0))) for f in s["fluids"]}
    ref = _densest(phys)["name"]
    g = float(np.linalg.norm(s["simulation"]["gravity"]))
    spacing = {}
    if solver == "ddr":
        ddr = s["ddr"]
        k, kn = float(ddr["stiffness"]), float(ddr["near_stiffness"])
        ddr["gravity_scaling"] = "uniform"
        rho_ref = next(f["rest_density"] for f in s["fluids"] if f["name"] == ref)
        for f in s["fluids"]:
            if ddr_model == "density":
                spacing[f["name"]] = s_ref
                f["rest_density"] = rho_ref
                continue
            sp = s_ref * (dens[ref] / dens[f["name"]]) ** (1.0 / d)
            if sp >= 0.95 * s["simulation"]["kernel_radius"]:
                raise ValueError(
                    f"fluids.{f['name']}: mass-density ratio "
                    f"{dens[ref] / dens[f['name']]:g} needs spacing {sp:.3g} h in "
                    "the paper's unit-mass model (over 0.95 h); use --ddr-model "
                    "density"
                )
            spacing[f["name"]] = sp
            f["rest_density"] = (
                rho_ref if f["name"] == ref else rest_density_at_rest(sp, 1.0, d, k, kn)
            )
            f.pop("density", None)
        if ddr_model == "density":
            ddr["particle_mass"] = "density"
        s.pop("sph", None)
    else:
        h = s_ref / SPH_SPACING[d]
        s["simulation"]["kernel_radius"] = h
        depth = max(C.block_top(b) for b in s["blocks"]) - s["domain"]["min"][1]
        nu = SPH_NU * h * math.sqrt(g * depth / 0.01)
        sigma = SPH_SIGMA * max(dens.values()) * g * h * h
        for f in s["fluids"]:
            spacing[f["name"]] = s_ref
            f["rest_density"] = dens[f["name"]]
            for key in ("density", "viscosity", "quadratic_viscosity", "tension"):
                f.pop(key, None)
        s.pop("ddr", None)
        s["sph"] = {
            "stiffness": g * max(depth - 1.5 * h, h) / 0.03,
            "viscosity": {n: r * nu for n, r in dens.items()},
            "interface_tension": sigma,
            "surface_tension": sigma,
            "particle_mass": "lattice",
            "spacing": s_ref,
            "density": "mass",
        }
    for b in s["blocks"]:
        b["spacing"] = spacing[b["fluid"]]
        b.pop("jitter", None)
    s["simulation"]["order"] = "parallel" if solver == "ddr" else "sequential"
    s["protocol"] = dict(
        s.get("protocol", {}),
        spacing=spacing,
        solver=solver,
        mass_density=dens,
        ddr_model=ddr_model if solver == "ddr" else None,
    )
    return s


def mfsim_scene(scene: dict) -> dict:
    """The scene without the protocol's own table (what mfsim validates)."""
    out = copy.deepcopy(scene)
    out.pop("protocol", None)
    return out


# ----------------------------------------------------------------------------- measures
def density_ratio(x: np.ndarray, labels: np.ndarray, spacing: np.ndarray) -> np.ndarray:
    """(n,) n_i / n_lattice: each particle's number density over its own fluid's neighbours
    (:func:`mfsim.validation.calibration.number_density`, one kernel for every code: 3 spacings
    in 2D, 2.5 in 3D, of the densest fluid) against the same on its fluid's seeded lattice;
    x (n, d), labels (n,), spacing (fluids,) the seeded spacing of each fluid."""
    d = x.shape[1]
    radius = C.NUMBER_KERNEL[d] * float(np.min(spacing))
    nd = C.number_density(np.ascontiguousarray(x, dtype=np.float64), radius, labels)
    from mfsim.solvers.sph_kernels import lattice_poly6_sum

    lat = np.array([lattice_poly6_sum(float(sp), radius, d, 1.0 / radius**6) for sp in spacing])
    return nd / lat[labels]


def density_error(ratio: np.ndarray) -> float:
    """DFSPH's average density error: mean of max(rho / rho0 - 1, 0) over the particles."""
    return float(np.mean(np.maximum(ratio - 1.0, 0.0))) if ratio.size else float("nan")


def reference_surface(scene: dict, labels: np.ndarray) -> float:
    """The free-surface height the seeded volumes give: sum_f N_f s_f^d / W + floor."""
    d = scene["simulation"]["dimensions"]
    lo, hi = np.asarray(scene["domain"]["min"]), np.asarray(scene["domain"]["max"])
    width = float(np.prod(np.delete(hi - lo, 1)))
    names = [f["name"] for f in scene["fluids"]]
    sp = scene["protocol"]["spacing"]
    vol = sum(np.count_nonzero(labels == k) * sp[nm] ** d for k, nm in enumerate(names))
    return float(lo[1] + vol / width)


def run_one(scene: dict, threads: int | None = None) -> dict:
    """One run of a realised scene (``realise``; simulation.dt and end_time set) under the
    stability test, with the errors of its kind. A plain dict in, a plain dict out."""
    from mfsim.validation import measure as M

    prot = scene["protocol"]
    kind = prot["kind"]
    data = mfsim_scene(scene)
    sim = data["simulation"]
    dt, t_end = float(sim["dt"]), float(sim["end_time"])
    s_ref = min(prot["spacing"].values())
    a = prot.get("a")
    g = float(np.linalg.norm(sim["gravity"]))

    names = [f["name"] for f in scene["fluids"]]
    sp = np.array([prot["spacing"][nm] for nm in names])
    floor = float(scene["domain"]["min"][1])

    def sample(solver, t):
        x, _, lab = solver.frame_arrays()
        out = {"t": t, "density": density_error(density_ratio(x, lab, sp))}
        if kind == "bubbles":
            vol = sp[lab] ** x.shape[1]  # each particle's seeded volume
            out["height"] = 2.0 * float(np.sum(vol * (x[:, 1] - floor)) / np.sum(vol))
        else:
            out["front"] = (M.front_position(x, band=FRONT_BAND * s_ref) + 0.5 * s_ref) / a
        return out

    if kind == "bubbles":
        every = t_end / 25.0
    else:
        every = 0.1 / math.sqrt(2.0 * g / a)  # 0.1 in T
    res = C.run_checked(data, dt, t_end, sample=sample, sample_every=every, threads=threads)
    out = {
        "kind": kind,
        "solver": sim["solver"],
        "dt": dt,
        "t_end": t_end,
        "n": res.n,
        "steps": res.steps,
        "stable": res.stable,
        "why": res.why,
        "seconds": res.seconds,
        "wall_per_time": res.seconds / max(res.simulated_time, 1e-300),
        "cpu_over_wall": res.cpu_seconds / res.seconds if res.seconds > 0 else None,
        "stiffness": C.get_stiffness(data),
        "threads": threads,
    }
    if not res.stable:
        return out
    smp = res.samples
    if kind == "bubbles":
        tail = [p for p in smp if p["t"] >= 0.8 * t_end - 1e-9]
        want = reference_surface(scene, res.labels) - floor
        got = float(np.mean([p["height"] for p in tail]))
        out.update(
            height=got,
            height_ref=want,
            height_error=abs(got - want) / want,
            density_error=float(np.mean([p["density"] for p in tail])),
        )
    else:
        T = np.array([0.0] + [p["t"] for p in smp]) * math.sqrt(2.0 * g / a)
        Z = np.array([1.0 + 0.5 * s_ref / a] + [p["front"] for p in smp])
        zi, err = front_errors(T, Z)
        tau = math.sqrt(g * (MARTIN_MOYCE_A / a) / G_PHYS)  # seconds per scene time unit
        out.update(
            front_error=float(np.sqrt(np.mean(err**2))),
            front_mean_error=float(np.mean(err)),
            front_last=float(zi[-1]),
            density_error=float(np.mean([p["density"] for p in smp])),
            wall_per_second=out["wall_per_time"] / tau,
            T=T.tolist(),
            Z=Z.tolist(),
        )
    return out


# ----------------------------------------------------------------------------- protocol
def first_dt(scene: dict) -> float:
    """Where the bisection starts: near the expected limit (DDR: k dt^2 = 0.04; SPH: an
    acoustic CFL number 0.4), so a factor of 2 either way brackets it."""
    k = C.get_stiffness(mfsim_scene(scene))
    h = float(scene["simulation"].get("kernel_radius", 1.0))
    if scene["simulation"]["solver"] == "sph":
        return 0.4 * h / math.sqrt(k)
    return math.sqrt(0.04 / k)


def _calibration_rows(history: list) -> list[dict]:
    return [
        {
            "stiffness": c.stiffness,
            "compression": c.compression,
            "dt": c.dt,
            "settled_time": c.settled_time,
            "seconds": c.seconds,
        }
        for c in history
    ]


def calibrate_case(
    phys: dict,
    solver: str,
    level: float,
    k_start: float | None,
    log,
    calibration_runs: int = 10,
    ddr_model: str = "unit",
) -> tuple[dict, dict | None]:
    """Step 2 of one (scene, solver, compression level): (the case's record so far, the
    calibrated realised scene); the scene is None, and the record complete, when the level is
    not reached. ``k_start``: the stiffness to start from (None: the scene's own, or DDR's
    guess from the paper's k = 1)."""
    scene = realise(phys, solver, ddr_model)
    base = mfsim_scene(scene)
    if k_start is not None:
        base = C.with_stiffness(base, k_start)
    elif solver == "ddr":  # the paper's k = 1 compresses about 15 %: start from that guess
        base = C.with_stiffness(base, C.get_stiffness(base) * 0.15 / level)
    t0 = time.perf_counter()
    history_seen: list = []
    try:
        calibrated, history = C.calibrate_stiffness(
            base, level, log=log, max_iter=calibration_runs, history=history_seen
        )
    except C.InputError as exc:  # the compression does not get to the target
        log(f"  not reached: {exc}")
        return {
            "solver": solver,
            "level": level,
            "reached": False,
            "why": str(exc),
            "stiffness": history_seen[-1].stiffness if history_seen else None,
            "compression": history_seen[-1].compression if history_seen else None,
            "calibration": _calibration_rows(history_seen),
            "calibration_seconds": time.perf_counter() - t0,
            "dt_stable": None,
            "dt_unstable": None,
            "runs": [],
            "n": None,
        }, None
    cal_seconds = time.perf_counter() - t0
    scene = dict(copy.deepcopy(calibrated), protocol=scene["protocol"])
    return {
        "solver": solver,
        "level": level,
        "stiffness": C.get_stiffness(mfsim_scene(scene)),
        "near_stiffness": scene.get("ddr", {}).get("near_stiffness"),
        "compression": history[-1].compression,
        "calibration_seconds": cal_seconds,
        "calibration": _calibration_rows(history),
    }, scene


def measure_case(case: dict, scene: dict, curve, threads: int | None, rel: float, log) -> dict:
    """Steps 3-5 of one calibrated case (:func:`calibrate_case`'s record and scene): the dt
    bisection and the ``curve`` runs, each with its errors and wall time, on ``threads`` numba
    threads (None: the number this process runs now). Returns the complete record."""
    if threads is None:
        import numba

        threads = numba.get_num_threads()

    def stable(dt):
        r = run_one(
            dict(copy.deepcopy(scene), simulation=dict(scene["simulation"], dt=dt)), threads
        )
        log(
            f"  dt = {dt:.4g}: "
            + (
                f"stable, {r['wall_per_time']:.3g} s per time unit"
                if r["stable"]
                else f"unstable ({r['why']})"
            )
        )
        return type("R", (), {"stable": r["stable"], "result": r})()

    bis = C.largest_stable_dt(stable, first_dt(scene), rel=rel)
    runs = [t[2].result for t in bis.trials]
    if bis.lo is not None:
        for frac in curve:
            if frac != 1.0 and not any(abs(r["dt"] - frac * bis.lo) < 1e-12 for r in runs):
                runs.append(stable(frac * bis.lo).result)
    return {
        **case,
        "dt_stable": bis.lo,
        "dt_unstable": bis.hi,
        "runs": runs,
        "reached": True,
        "spacing": scene["protocol"]["spacing"],
        "n": runs[0]["n"] if runs else None,
    }


def protocol_case(
    phys: dict,
    solver: str,
    level: float,
    k_start: float | None,
    curve,
    threads: int | None,
    rel: float,
    log,
    calibration_runs: int = 10,
    ddr_model: str = "unit",
) -> dict:
    """Calibrate, bisect and measure one (scene, solver, compression level)."""
    case, scene = calibrate_case(phys, solver, level, k_start, log, calibration_runs, ddr_model)
    if scene is None:
        return case
    return measure_case(case, scene, curve, threads, rel, log)


def next_start(case: dict, level: float, k_prev: float | None) -> float | None:
    """Where the next level's calibration starts after ``case``, calibrated at ``level``: the
    stiffness the power law c ~ 1 / k through its calibrated point gives for ``level`` itself
    (its calibration ends within 10 % of it), or ``k_prev`` if the level was not reached."""
    if case.get("reached", True):
        return case["stiffness"] * case["compression"] / level
    return k_prev


# ----------------------------------------------------------------------------- on Dask
# A case's calibration starts from the stiffness the previous level's calibration found, so the
# calibrations of one (scene, solver) run one after the other; each calibrated level's
# bisection and curve (the bulk of the runs) is a task of its own beside them. The tasks run
# the functions above, so the numbers are those of the in-process loop.
def _worker_log(tag: str, msg: str) -> None:
    print(f"{tag}:{msg if msg.startswith(' ') else ' ' + msg}", file=sys.stderr, flush=True)


def calibrate_task(phys, solver, level, k_start, calibration_runs, ddr_model, tag):
    """Worker side of :func:`calibrate_case` (log lines to the worker's stderr, after ``tag``)."""
    import functools

    log = functools.partial(_worker_log, tag)
    return calibrate_case(phys, solver, level, k_start, log, calibration_runs, ddr_model)


def measure_task(case, scene, curve, rel, tag):
    """Worker side of :func:`measure_case`, on the numba threads the pool gave the task."""
    import functools

    return measure_case(case, scene, curve, None, rel, functools.partial(_worker_log, tag))


def run_chains_on_pool(pool, chains: list[dict], done, log) -> None:
    """Run every chain's missing levels as tasks on ``pool`` (a :class:`mfsim.sweep.DaskPool`).

    A chain is one (scene, solver): ``{"scene", "phys", "solver", "levels", "cases", "curve",
    "rel", "calibration_runs", "ddr_model"}``, ``cases`` the records it has already (a resumed
    run). ``done(chain, key, case)`` is called as each case completes, in any order. The first
    failing task's error is raised once the others are cancelled."""
    from distributed import as_completed

    _ship_script(pool)
    pending = as_completed()
    what: dict = {}

    def calibrate_from(chain: dict, i: int, k_prev: float | None) -> None:
        levels = chain["levels"]
        while i < len(levels) and f"{chain['solver']}@{levels[i]:g}" in chain["cases"]:
            k_prev = next_start(
                chain["cases"][f"{chain['solver']}@{levels[i]:g}"], levels[i], k_prev
            )
            i += 1
        if i == len(levels):
            return
        level = levels[i]
        tag = f"{chain['scene']} {chain['solver']} {100 * level:g} %"
        log(f"{tag}: calibration submitted")
        fut = pool.submit(
            calibrate_task,
            chain["phys"],
            chain["solver"],
            level,
            k_prev,
            chain["calibration_runs"],
            chain["ddr_model"],
            tag,
            key=f"calibrate-{chain['scene']}-{chain['solver']}-{level:g}",
        )
        what[fut.key] = ("calibrate", chain, i, k_prev, tag, fut)
        pending.add(fut)

    for chain in chains:
        calibrate_from(chain, 0, None)
    try:
        for fut in pending:
            stage, chain, i, k_prev, tag, _ = what.pop(fut.key)
            level = chain["levels"][i]
            key = f"{chain['solver']}@{level:g}"
            res = fut.result()
            if stage == "measure":
                log(f"{tag}: done, largest stable dt {fmt(res['dt_stable'], '.4g')}")
                done(chain, key, res)
                continue
            case, scene = res
            if scene is None:
                log(f"{tag}: not reached")
                done(chain, key, case)
            else:
                fut = pool.submit(
                    measure_task,
                    case,
                    scene,
                    chain["curve"],
                    chain["rel"],
                    tag,
                    key=f"measure-{chain['scene']}-{chain['solver']}-{level:g}",
                )
                what[fut.key] = ("measure", chain, i, k_prev, tag, fut)
                pending.add(fut)
            calibrate_from(chain, i + 1, next_start(case, level, k_prev))
    except BaseException:  # a failed task or Ctrl-C: nothing more is wanted of the others
        pool.client.cancel([v[-1] for v in what.values()])
        raise


def _ship_script(pool) -> None:
    """Make this script importable by the workers when it was imported as a module (its tasks
    are then pickled by reference; run as a script, ``__main__``, Dask pickles them by
    value)."""
    if __name__ == Path(__file__).stem:
        pool.client.upload_file(str(Path(__file__).resolve()))


# ----------------------------------------------------------------------------- SPlisHSPlasH
def splash_dam_break(
    phys: dict, threads: int, workdir: Path, timeout: float, max_error: float | None = None
) -> dict:
    """SPlisHSPlasH (DFSPH) on the physical dam break at a = 2.25 in: the same particles across
    a and through the depth, the same tank in units of a, water (density 1000, nu = 1e-6 m^2/s,
    free-slip walls), its shipped DFSPH settings but for ``max_error`` (a fraction: DFSPH's
    average density-error tolerance ``maxError``, which it takes in percent; None: the shipped
    0.05 %); front and density error as :func:`run_one`."""
    sys.path.insert(0, str(ROOT / "scripts"))
    import splash_peer as P

    problem = P.setup_problem()
    if problem:
        raise RuntimeError(problem)
    splash = P.find_splash()
    prot = phys["protocol"]
    n, nz = prot["n_across"], prot["n_depth"]
    a = MARTIN_MOYCE_A
    r = a / (2.0 * n)
    D = nz * 2.0 * r
    t_end = prot["t_star_end"] / math.sqrt(2.0 * G_PHYS / a)
    fps = math.sqrt(2.0 * G_PHYS / a) / 0.1  # a frame every 0.1 in T
    base = json.loads((P.data_dir(splash) / "Scenes" / P.SCENE_NAME).read_text())
    cfg = dict(base["Configuration"])
    dt_max = float(cfg.get("cflMaxTimeStepSize", 0.005)) * math.sqrt(r / 0.025)
    cfg.update(
        {
            "particleRadius": r,
            "sim2D": False,
            "pause": False,
            "gravitation": [0, -G_PHYS, 0],
            "timeStepSize": 0.2 * dt_max,
            "cflMaxTimeStepSize": dt_max,
            "particleAttributes": "velocity;density",
        }
    )
    if max_error is not None:
        cfg["DFSPH"] = dict(cfg.get("DFSPH", {}), maxError=100.0 * max_error)
    P.no_export(cfg)
    cfg.update({"enableVTKExport": True, "dataExportFPS": fps})
    L, H = 6.0 * a, 3.0 * a
    scene = {
        "Configuration": cfg,
        "Materials": [
            {
                "id": "Fluid",
                "density0": 1000,
                "viscosityMethod": 1,
                "Standard viscosity": {"viscosity": 1.0e-6, "viscosityBoundary": 0.0},
            }
        ],
        # the tank's mesh 2r beyond the particles' lattice on every side, as in splash's own
        # scenes (see splash_peer.dam_break_scene)
        "RigidBodies": [
            {
                "geometryFile": str(P.data_dir(splash) / "models" / "UnitBox.obj"),
                "translation": [0.5 * L - 2 * r, 0.5 * H - 2 * r, 0.5 * D],
                "rotationAxis": [1, 0, 0],
                "rotationAngle": 0,
                "scale": [L, H, D + 4 * r],
                "color": [0.1, 0.4, 0.6, 1.0],
                "isDynamic": False,
                "isWall": True,
                "mapInvert": True,
                "mapThickness": 0.0,
                "mapResolution": [60, 30, 15],
            }
        ],
        "FluidBlocks": [
            {
                "denseMode": 0,
                "start": [-r, -r, -r],
                "end": [a + r, 2 * a + r, D + r],
                "translation": [0, 0, 0],
                "scale": [1, 1, 1],
            }
        ],
    }
    tag = f"mm3d_{n}x{2 * n}x{nz}" + (f"_e{max_error:g}" if max_error is not None else "")
    out_dir = Path(workdir).resolve() / f"out_{tag}_t{threads}"
    done = finished_splash_run(out_dir, Path(workdir).resolve() / f"{tag}.json", scene)
    if done is not None:  # the same scene ran to its end before (a resumed protocol)
        res, log, command = done
    else:
        import shutil

        shutil.rmtree(out_dir / "vtk", ignore_errors=True)
        res, log, command = P.run_scene(scene, threads, t_end, Path(workdir), tag, timeout)
    steps, _ = P.step_counts(log)
    seconds = log["sum_ms"]["SimStep"] / 1000.0
    sim_seconds = log["count_total"].get("Time step size")
    frames = sorted(
        (out_dir / "vtk").glob("ParticleData_Fluid_*.vtk"),
        key=lambda p: int(p.stem.rsplit("_", 1)[1]),
    )
    if not frames:
        raise RuntimeError(f"splash wrote no VTK frames in {out_dir / 'vtk'}")
    T, Z, dens, own = [], [], [], []
    for f in frames:
        k = int(f.stem.rsplit("_", 1)[1])
        t = (k - 1) / fps  # frame k: after the first step that reaches (k - 1) / fps
        x = P.read_vtk_points(f)
        T.append(t * math.sqrt(2.0 * G_PHYS / a))
        Z.append((float(np.sort(x[x[:, 1] <= FRONT_BAND * 2 * r, 0])[-3]) + r) / a)
        if k > 1:  # the common number density of :func:`density_ratio` (spacing 2r)
            dens.append(
                density_error(
                    density_ratio(x, np.zeros(x.shape[0], dtype=np.int64), np.array([2.0 * r]))
                )
            )
            rho = read_vtk_field(f, "density")
            if rho is not None:
                own.append(density_error(rho / 1000.0))
    zi, err = front_errors(np.asarray(T), np.asarray(Z))
    return {
        "code": f"SPlisHSPlasH {log.get('version', '?')} DFSPH",
        "solver": "splash",
        "level": max_error,
        "max_error_percent": cfg.get("DFSPH", {}).get("maxError"),
        "kind": "dam_break",
        "n": log.get("fluid_particles"),
        "threads": threads,
        "steps": steps,
        "seconds": seconds,
        "sim_seconds": sim_seconds,
        "stable": True,
        "wall_per_second": seconds / sim_seconds if sim_seconds else float("nan"),
        "mean_dt": log["count_avg"].get("Time step size"),
        "pressure_iterations_per_step": log["count_avg"].get("DFSPH - iterations"),
        "other_cores_busy": res.get("other_cores_busy"),
        "cpu_over_wall": (res["loop_cpu_seconds"] / res["loop_seconds"])
        if res.get("loop_seconds") and res.get("loop_cpu_seconds") is not None
        else None,
        "front_error": float(np.sqrt(np.mean(err**2))),
        "front_mean_error": float(np.mean(err)),
        "front_last": float(zi[-1]),
        "density_error": float(np.mean(dens)) if dens else float("nan"),
        # DFSPH's own density (boundary volume maps included) in the same measure
        "own_density_error": float(np.mean(own)) if own else float("nan"),
        "T": list(T),
        "Z": list(Z),
        "command": command,
        "particle_radius": r,
    }


def run_splash_row(results: dict, phys: dict, threads: int, tol, args, log) -> None:
    """One SPlisHSPlasH run (``threads``, DFSPH tolerance ``tol``) into ``results["splash"]``,
    kept in order of tolerance (largest first) and threads."""
    what = f"DFSPH maxError {100 * tol:g} %" if tol is not None else "shipped settings"
    log(f"SPlisHSPlasH dam break, {threads} thread(s), {what}")
    row = splash_dam_break(phys, threads, args.out / "splash", args.splash_timeout, tol)
    rows = results.setdefault("splash", []) + [row]
    rows.sort(key=lambda r: (-(r.get("level") or 0.0), r["threads"]))
    results["splash"] = rows


def finished_splash_run(out_dir: Path, scene_path: Path, scene: dict):
    """(facts, parsed log, command) of a splash run of exactly ``scene`` that ran to its end in
    ``out_dir`` (its log file holds the exit summary), else None. Facts that only the live
    process gave (CPU share, other cores busy) are None then."""
    import splash_peer as P

    log_file = out_dir / "log" / "SPH_log.txt"
    try:
        same = json.loads(scene_path.read_text()) == json.loads(json.dumps(scene))
        text = log_file.read_text(errors="replace")
    except (OSError, ValueError):
        return None
    # the log file's lines carry a "[time] Info:" prefix that splash's stdout has not
    plain = "\n".join(line.split("Info:", 1)[-1].strip() for line in text.splitlines())
    log = P.parse_log(plain)
    if not same or "SimStep" not in log["sum_ms"] or "SimStep" not in log["avg_ms"]:
        return None
    log["particle_in_boundary_warnings"] = text.count("Particle in boundary")
    command = f"splash --no-gui --no-initial-pause --output-dir {out_dir.name} {scene_path.name}"
    return {"other_cores_busy": None}, log, command


def front_errors(T: np.ndarray, Z: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Z(T) at Martin and Moyce's points up to the last T simulated, and Z - Z_exp there."""
    ref = MARTIN_MOYCE[MARTIN_MOYCE[:, 0] <= T[-1] + 1e-9]
    zi = np.interp(ref[:, 0], T, Z)
    return zi, zi - ref[:, 1]


def read_vtk_field(path: Path, name: str) -> np.ndarray | None:
    """A scalar point field (``name 1 n float``) of one of splash's binary VTK files."""
    data = Path(path).read_bytes()
    key = f"\n{name} 1 ".encode()
    i = data.find(key)
    if i < 0:
        return None
    j = data.index(b"\n", i + 1)
    _, _, n, kind = data[i + 1 : j].split()
    dtype = ">f8" if kind == b"double" else ">f4"
    return np.frombuffer(data, dtype=dtype, count=int(n), offset=j + 1).astype(float)


# ----------------------------------------------------------------------------- report
def fmt(x, spec=".3g") -> str:
    if x is None or (isinstance(x, float) and not math.isfinite(x)):
        return "-"
    return format(x, spec)


def ratio_lines(results: dict) -> list[str]:
    out = []
    cases = results["cases"].get("bubbles", {})
    for level in results["levels"]:
        ca, cb = cases.get(f"ddr@{level:g}"), cases.get(f"sph@{level:g}")
        a = ca.get("dt_stable") if ca else None
        b = cb.get("dt_stable") if cb else None
        if a and b:
            val = f"{a / b:.2f} (DDR {a:.3g}, SPH {b:.3g})"
        elif ca and cb and a and not b:
            val = (
                f"none: no SPH dt passes the stability test, down to {cb['dt_unstable']:.3g} "
                f"(DDR {a:.3g})"
            )
        elif ca and cb and b and not a:
            val = (
                f"0: no DDR dt passes the stability test, down to {ca['dt_unstable']:.3g} "
                f"(SPH {b:.3g})"
            )
        else:
            val = "not measured"
        out.append(
            f"Largest stable dt ratio (ddr/sph) on bubbles at matched compression "
            f"{100 * level:g} %: {val}"
        )
    return out


ERROR_LEVELS = {
    "height_error": (0.10, 0.05, 0.02),
    "front_error": (0.4, 0.2, 0.1),
    "density_error": (0.03, 0.01, 0.003),
}
ERROR_NAMES = {
    "height_error": "fluid height error",
    "front_error": "dam-break front RMS error (a)",
    "density_error": "density error",
}


def sooner_lines(results: dict) -> list[str]:
    """Which code reaches each error level at the least wall time per simulated time, and at
    the least CPU time (wall time times the run's share of a core: on a shared machine the
    closer to what one core of its own would take, for one-thread runs)."""
    out = []
    names = {"ddr": "DDR", "sph": "SPH", "splash": "SPlisHSPlasH"}
    for kind, errs in (
        ("bubbles", ("height_error", "density_error")),
        ("dam_break", ("front_error", "density_error")),
    ):
        runs = []
        for case in results["cases"].get(kind, {}).values():
            runs += [r for r in case.get("runs", []) if r.get("stable")]
        runs += [r for r in results.get("splash", []) if kind == "dam_break"]
        if not runs:
            continue
        key_t = "wall_per_second" if kind == "dam_break" else "wall_per_time"
        per = "simulated s" if kind == "dam_break" else "time unit"

        def wall(r):
            return r.get(key_t)

        def cpu(r):  # wall time times the run's share of a core: its CPU seconds
            w, share = r.get(key_t), r.get("cpu_over_wall")
            return None if w is None or share is None else w * share

        for err, clock, what in [
            (e, c, w) for e in errs for c, w in ((wall, "wall"), (cpu, "CPU"))
        ]:
            unit = f"{what} s per {per}"
            parts = []
            for lev in ERROR_LEVELS[err]:
                best = {}
                for r in runs:
                    e, t = r.get(err), clock(r)
                    if e is None or t is None or not math.isfinite(e) or e > lev:
                        continue
                    s = r["solver"]
                    best[s] = min(best.get(s, math.inf), t)
                if not best:
                    parts.append(f"{fmt(lev, 'g')}: none")
                    continue
                win = min(best, key=best.get)
                others = ", ".join(
                    f"{names[s]} {fmt(v)}" for s, v in sorted(best.items()) if s != win
                )
                parts.append(
                    f"{fmt(lev, 'g')}: {names[win]} ({fmt(best[win])} {unit}"
                    + (f"; {others}" if others else "; the others never get there")
                    + ")"
                )
            head = f"{kind}, {ERROR_NAMES[err]}" + (", on CPU time," if what == "CPU" else "")
            out.append(f"{head} at or under " + "; ".join(parts) + ".")
    return out


def table(results: dict) -> str:
    lines = []
    for kind, cases in results["cases"].items():
        err = (
            ("height_error", "density_error")
            if kind == "bubbles"
            else ("front_error", "density_error")
        )
        tcol = "wall s / time unit" if kind == "bubbles" else "wall s / sim s"
        lines += [
            f"### {kind}",
            "",
            "| solver | target | k | compression | n | dt stable / unstable |",
            "|---|---|---|---|---|---|",
        ]
        for c in cases.values():
            if not c.get("reached", True):
                steps = ", ".join(
                    f"{100 * m['compression']:.2f} % at k = {m['stiffness']:.4g}"
                    for m in c["calibration"]
                )
                lines.append(
                    f"| {c['solver']} | {100 * c['level']:g} % | not reached in "
                    f"{len(c['calibration'])} runs: {steps} | - | - | - |"
                )
                continue
            lines.append(
                f"| {c['solver']} | {100 * c['level']:g} % | {fmt(c['stiffness'], '.4g')} "
                f"| {fmt(100 * c['compression'], '.2f')} % | {c['n']} | "
                f"{fmt(c['dt_stable'], '.4g')} / {fmt(c['dt_unstable'], '.4g')} |"
            )
        lines += [
            "",
            (
                f"| solver | target | dt | stable | {tcol} | CPU share | "
                f"{ERROR_NAMES[err[0]]} | {ERROR_NAMES[err[1]]} |"
            ),
            "|---|---|---|---|---|---|---|---|",
        ]
        for c in cases.values():
            for r in sorted(c["runs"], key=lambda r: r["dt"]):
                t = r.get("wall_per_second") if kind == "dam_break" else r.get("wall_per_time")
                st = "yes" if r["stable"] else "no: " + r["why"].split(":", 1)[-1].strip()[:80]
                lines.append(
                    f"| {c['solver']} | {100 * c['level']:g} % | {r['dt']:.4g} | {st} | "
                    f"{fmt(t)} | {fmt(r.get('cpu_over_wall'), '.2f')} | "
                    f"{fmt(r.get(err[0]))} | {fmt(r.get(err[1]))} |"
                )
        if kind == "dam_break":
            for r in results.get("splash", []):
                tol = r.get("level")
                lines.append(
                    f"| SPlisHSPlasH ({r['threads']} thr., {r['n']} particles, mean dt "
                    f"{fmt(r['mean_dt'])} s, "
                    f"{fmt(r.get('pressure_iterations_per_step'))} pressure iterations a step) "
                    f"| {'-' if tol is None else f'{100 * tol:g} %'} | adaptive | yes | "
                    f"{fmt(r['wall_per_second'])} | {fmt(r.get('cpu_over_wall'), '.2f')} | "
                    f"{fmt(r['front_error'])} | {fmt(r['density_error'])} |"
                )
        lines.append("")
    return "\n".join(lines)


def plot(results: dict, path: Path) -> bool:
    try:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt
    except ImportError:
        return False
    panels = [
        ("bubbles", "height_error", "wall_per_time"),
        ("bubbles", "density_error", "wall_per_time"),
        ("dam_break", "front_error", "wall_per_second"),
        ("dam_break", "density_error", "wall_per_second"),
    ]
    panels = [p for p in panels if p[0] in results["cases"]]
    cols = 2 if len(panels) > 1 else 1
    rows = (len(panels) + cols - 1) // cols
    fig, axes = plt.subplots(rows, cols, figsize=(6.0 * cols, 4.6 * rows), squeeze=False)
    colours = {"ddr": "tab:blue", "sph": "tab:red"}
    # every level of the cases (merged runs bring their own), largest first
    levels = sorted(
        {c["level"] for cases in results["cases"].values() for c in cases.values()}
        | set(results["levels"]),
        reverse=True,
    )
    marks = {lev: m for lev, m in zip(levels, "o^sDv")}
    for ax, (kind, err, tk) in zip(axes.ravel(), panels):
        for c in results["cases"][kind].values():
            pts = [
                (r[tk], r[err])
                for r in sorted(c["runs"], key=lambda r: r["dt"])
                if r["stable"] and r.get(err) is not None and math.isfinite(r[err])
            ]
            if pts:
                ax.plot(
                    [p[0] for p in pts],
                    [max(p[1], 1e-5) for p in pts],
                    marker=marks.get(c["level"], "o"),
                    color=colours[c["solver"]],
                    label=f"{c['solver'].upper()} {100 * c['level']:g} %",
                )
        if kind == "dam_break":
            for r in results.get("splash", []):
                tol = r.get("level")
                ax.plot(
                    [r["wall_per_second"]],
                    [max(r[err], 1e-5)],
                    "k" + ("*" if tol is None else marks.get(tol, "*")),
                    ms=11 if tol is None else 8,
                    mfc="none" if r["threads"] > 1 else "k",
                    label=f"SPlisHSPlasH ({r['threads']} thr."
                    + (f", maxError {100 * tol:g} %)" if tol is not None else ")"),
                )
        ax.set_xscale("log")
        ax.set_yscale("log")
        ax.set_xlabel("wall s per simulated " + ("s" if tk == "wall_per_second" else "time unit"))
        ax.set_ylabel(ERROR_NAMES[err])
        ax.set_title(kind)
        ax.legend(fontsize=7)
    fig.suptitle(
        "error against wall time (one curve per solver and compression level, "
        "its points in order of dt)",
        fontsize=10,
    )
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return True


def cpu_name() -> str:
    """The CPU (:func:`mfsim.cpu.cpu_name`) and how many CPUs this process sees."""
    from mfsim.cpu import cpu_name as name

    return f"{name()}, {os.cpu_count()} vCPUs"


def write_doc(results: dict, path: Path, command: str, section: str = "main") -> None:
    """Write the generated part ``section`` of the doc between its markers (the rest is kept;
    a doc without them gets them appended)."""
    begin = f"<!-- generated by scripts/speed_vs_error.py ({section}): begin -->"
    end = f"<!-- generated by scripts/speed_vs_error.py ({section}): end -->"
    body = [begin, ""]
    # the bubbles' dt-ratio lines only where the run has the bubbles
    ratios = ratio_lines(results) if "bubbles" in results.get("cases", {}) else []
    for line in ratios + sooner_lines(results):
        body += [line, ""]
    body += [*made_by(results, command), "", table(results), end]
    text = "\n".join(body) + "\n"
    if path.exists():
        old = path.read_text()
        if begin in old and end in old:
            text = old[: old.index(begin)] + text.rstrip("\n") + old[old.index(end) + len(end) :]
        else:
            text = old.rstrip("\n") + "\n\n" + text
    path.write_text(text)


def made_by(results: dict, command: str) -> list[str]:
    out = ["Runs:", ""]
    for r in results.get("runs_made_by", []):
        for c in r["commands"]:
            out.append(
                f"* `{c}`: {r['minutes']:.0f} minutes on {r['cpu']}, {r['threads']} "
                + (
                    f"thread(s) per task on {r['workers']} Dask workers"
                    if r.get("workers")
                    else "thread(s)"
                )
                + f", load average {r['load'][0]} at the start, {r['load'][1]} at the end"
            )
    out += ["", f"Lines, tables and plot: `{command}`."]
    return out


def _load() -> str:
    try:
        return " ".join(Path("/proc/loadavg").read_text().split()[:3])
    except OSError:
        return "?"


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument(
        "--out",
        type=Path,
        required=True,
        help="folder for results.json (and the SPlisHSPlasH work files); created if missing",
    )
    ap.add_argument(
        "--quick",
        action="store_true",
        help="a small version: bubbles to T = 20, a 3D dam break of about 1500 "
        "particles to T = 1.5, bisections to 20 %% there, curves of two points",
    )
    ap.add_argument("--scenes", default="bubbles,dam_break")
    ap.add_argument("--solvers", default="ddr,sph")
    ap.add_argument(
        "--levels",
        default=",".join(f"{v:g}" for v in LEVELS),
        help="target compressions (fractions)",
    )
    ap.add_argument(
        "--time", type=float, default=None, help="bubbles: simulated time (default 60, quick 20)"
    )
    ap.add_argument(
        "--dam-particles",
        type=int,
        default=None,
        help="dam break particles, about (default 100000, quick 1500)",
    )
    ap.add_argument("--dam-depth", type=float, default=0.5, help="dam break depth, in a")
    ap.add_argument(
        "--dam-time",
        type=float,
        default=None,
        help="dam break end, in T = t sqrt(2 g / a) (default 3.5, quick 2)",
    )
    ap.add_argument(
        "--curve",
        default=None,
        help="extra runs at these fractions of the largest stable dt "
        "(default 0.5,0.25; quick 0.5)",
    )
    ap.add_argument("--rel", type=float, default=0.05, help="bisection's bracket (5 %%)")
    ap.add_argument(
        "--dam-rel",
        type=float,
        default=None,
        help="the dam break's bisection bracket (default 0.05, quick 0.2)",
    )
    ap.add_argument(
        "--dam-curve",
        default=None,
        help="the dam break's extra runs (default as --curve, quick none)",
    )
    ap.add_argument(
        "--report-only",
        action="store_true",
        help="no runs: the lines, tables, doc and plot from --out's results.json",
    )
    ap.add_argument(
        "--merge",
        nargs="*",
        default=[],
        metavar="JSON[:SCENES]",
        help="results.json files of other runs whose cases (and SPlisHSPlasH rows) "
        "join this one's in the report; :bubbles,dam_break takes those scenes only",
    )
    ap.add_argument("--ddr-model", choices=("unit", "density"), default="unit")
    ap.add_argument(
        "--threads",
        "--threads-per-worker",
        dest="threads",
        type=int,
        default=None,
        help="numba threads per run (default 2; with --workers or --scheduler, each task's "
        "threads, default the cores shared among the workers)",
    )
    ap.add_argument(
        "--workers",
        type=int,
        default=None,
        metavar="N",
        help="run the cases as tasks on a local Dask cluster of N worker processes "
        "(needs mfsim[dask]; see docs/sweeps.md)",
    )
    ap.add_argument(
        "--scheduler",
        default=None,
        metavar="ADDRESS",
        help="run the cases as tasks on a running Dask scheduler's workers",
    )
    ap.add_argument(
        "--calibration-runs",
        type=int,
        default=10,
        help="column measurements before a level counts as not reached",
    )
    ap.add_argument(
        "--splash",
        default="auto",
        choices=("auto", "yes", "no"),
        help="SPlisHSPlasH on the dam break (auto: where splash_peer finds it)",
    )
    ap.add_argument("--splash-threads", default="2", help="comma-separated thread counts")
    ap.add_argument(
        "--splash-error",
        choices=("levels", "shipped"),
        default="levels",
        help="DFSPH's density-error tolerance (maxError): each --levels compression "
        "(default), or the shipped scene's 0.05 %%",
    )
    ap.add_argument("--splash-timeout", type=float, default=3600.0)
    ap.add_argument("--resume", action="store_true", help="keep the cases results.json has")
    ap.add_argument(
        "--doc",
        type=Path,
        default=None,
        help="write the lines and tables into "
        "this Markdown file (between its generated-part markers)",
    )
    ap.add_argument(
        "--doc-section",
        default="main",
        help="which generated part of --doc to replace (its markers name it)",
    )
    ap.add_argument("--plot", type=Path, default=None, help="PNG of error against wall time")
    args = ap.parse_args(argv)

    levels = [float(v) for v in args.levels.split(",")]
    solvers = [v for v in args.solvers.split(",") if v]
    scenes = [] if args.report_only else args.scenes.split(",")
    pool = None
    if not args.report_only and (args.workers is not None or args.scheduler is not None):
        from mfsim.errors import InputError
        from mfsim.sweep import DaskPool

        try:
            pool = DaskPool(
                scheduler=args.scheduler,
                workers=args.workers,
                threads_per_worker=args.threads,
                tasks=len(scenes) * len(solvers) * len(levels),
                log=lambda m: print(m, file=sys.stderr, flush=True),
            )
        except InputError as exc:  # no Dask, a bad cluster size or address
            print(f"error: {exc}", file=sys.stderr)
            return 2
    try:
        return _main(args, argv, levels, solvers, scenes, pool)
    finally:
        if pool is not None:
            pool.close()


def _main(args, argv, levels: list, solvers: list, scenes: list, pool) -> int:
    quick = args.quick
    t_bub = args.time or (20.0 if quick else 60.0)
    n_dam = args.dam_particles or (1500 if quick else 100_000)
    t_dam = args.dam_time or (1.5 if quick else 3.5)
    curve = [float(v) for v in (args.curve or ("0.5" if quick else "0.5,0.25")).split(",") if v]
    dam_rel = args.dam_rel or (0.2 if quick else args.rel)
    dam_curve = [
        float(v)
        for v in (
            args.dam_curve
            if args.dam_curve is not None
            else ("" if quick else ",".join(map(str, curve)))
        ).split(",")
        if v
    ]
    if pool is None:
        threads = 2 if args.threads is None else args.threads
    else:  # what each task runs on (a {host: threads} table on a scheduler's workers)
        threads = pool.threads
    args.out.mkdir(parents=True, exist_ok=True)
    store = args.out / "results.json"
    resume = args.resume or args.report_only
    results = json.loads(store.read_text()) if resume and store.exists() else {}
    if args.report_only and not results:
        log_line = f"--report-only: no results.json in {args.out}"
        print(log_line, file=sys.stderr)
        return 2
    command = "python scripts/speed_vs_error.py " + shlex.join(
        argv if argv is not None else sys.argv[1:]
    )
    if not args.report_only:
        results.setdefault("commands", []).append(command)
    if not args.report_only:
        results.update(
            {
                "levels": levels,
                "cpu": cpu_name(),
                "threads": threads if isinstance(threads, int) else "per host",
                "workers": None if pool is None else pool.n_workers,
                "options": {
                    "quick": quick,
                    "bubbles_time": t_bub,
                    "dam_particles": n_dam,
                    "dam_depth_a": args.dam_depth,
                    "dam_time_T": t_dam,
                    "curve": curve,
                    "rel": args.rel,
                    "dam_rel": dam_rel,
                    "dam_curve": dam_curve,
                    "ddr_model": args.ddr_model,
                },
            }
        )
    results.setdefault("levels", levels)
    results.setdefault("cases", {})
    results.setdefault("load_start", _load())
    t_all = time.perf_counter() - results.get("wall_seconds", 0.0)

    def log(msg: str) -> None:
        print(msg, file=sys.stderr, flush=True)

    def save() -> None:
        results["wall_seconds"] = time.perf_counter() - t_all
        results["load_end"] = _load()
        store.write_text(json.dumps(results, indent=1))

    phys_of = {
        "bubbles": lambda: bubbles_physical(t_bub),
        "dam_break": lambda: dam_break_physical(n_dam, args.dam_depth, 3, t_dam),
    }
    chains = []  # with a pool: one (scene, solver) each, run after the loop
    for name in scenes:
        phys = phys_of[name]()
        rel, crv = (dam_rel, dam_curve) if name == "dam_break" else (args.rel, curve)
        cases = results["cases"].setdefault(name, {})
        planned = [f"{s}@{lev:g}" for s in solvers for lev in levels]
        splash_rows = []  # (threads, DFSPH tolerance or None) still to run, level by level
        if name == "dam_break" and args.splash != "no":
            sys.path.insert(0, str(ROOT / "scripts"))
            import splash_peer as P

            problem = P.setup_problem()
            if problem and args.splash == "yes":
                log(f"SPlisHSPlasH: {problem}")
                return 1
            if not problem:
                have = {(r["threads"], r.get("level")) for r in results.get("splash", [])}
                tols = levels if args.splash_error == "levels" else [None]
                splash_rows = [
                    (t, tol)
                    for tol in tols
                    for t in [int(v) for v in args.splash_threads.split(",")]
                    if (t, tol) not in have
                ]
        if pool is not None:
            for t, tol in splash_rows:  # SPlisHSPlasH in this process, before the tasks
                run_splash_row(results, phys, t, tol, args, log)
                save()
            for solver in solvers:
                chains.append(
                    {
                        "scene": name,
                        "phys": phys,
                        "solver": solver,
                        "levels": levels,
                        "cases": dict(cases),
                        "curve": crv,
                        "rel": rel,
                        "calibration_runs": args.calibration_runs,
                        "ddr_model": args.ddr_model,
                    }
                )
            continue
        # level by level, the solvers (and SPlisHSPlasH) in turn within each level, so that a
        # change in the load of a shared machine falls on all of them alike; the cases are
        # stored solver by solver, level by level, whatever order they ran in
        k_prev = dict.fromkeys(solvers)
        for level in levels:
            for t, tol in [r for r in splash_rows if r[1] == level or r[1] is None]:
                run_splash_row(results, phys, t, tol, args, log)
                save()
            splash_rows = [r for r in splash_rows if r[1] != level and r[1] is not None]
            for solver in solvers:
                key = f"{solver}@{level:g}"
                if key in cases:
                    k_prev[solver] = next_start(cases[key], level, k_prev[solver])
                    continue
                log(f"{name} {solver} compression {100 * level:g} %")
                c = protocol_case(
                    phys,
                    solver,
                    level,
                    k_prev[solver],
                    crv,
                    threads,
                    rel,
                    log,
                    args.calibration_runs,
                    args.ddr_model,
                )
                cases[key] = c
                k_prev[solver] = next_start(c, level, k_prev[solver])
                for k in planned:
                    if k in cases:
                        cases[k] = cases.pop(k)
                save()
    if chains:
        had = {name: set(results["cases"][name]) for name in scenes}
        planned = [f"{s}@{lev:g}" for s in solvers for lev in levels]

        def done(chain: dict, key: str, case: dict) -> None:
            # the in-process loop's order: resumed cases first, then solver by solver, level
            # by level, whatever order the tasks end in
            cases = results["cases"][chain["scene"]]
            cases[key] = case
            for k in planned:
                if k in cases and k not in had[chain["scene"]]:
                    cases[k] = cases.pop(k)
            save()

        run_chains_on_pool(pool, chains, done, log)
    if not args.report_only:
        save()
    runs = [results]
    for other in args.merge:
        path, _, kinds = other.partition(":")
        more = json.loads(Path(path).read_text())
        take = set(kinds.split(",")) if kinds else set(more.get("cases", {})) | {"dam_break"}
        for kind, cases in more.get("cases", {}).items():
            if kind in take:
                results["cases"].setdefault(kind, {}).update(cases)
        if "dam_break" in take:  # SPlisHSPlasH rows of levels (and threads) not yet here
            have = {(r.get("level"), r.get("threads")) for r in results.get("splash") or []}
            rows = [
                r
                for r in more.get("splash") or []
                if (r.get("level"), r.get("threads")) not in have
            ]
            results["splash"] = (results.get("splash") or []) + rows
        runs.append(more)
    results["runs_made_by"] = [
        {
            "commands": r.get("commands", []),
            "minutes": r.get("wall_seconds", 0.0) / 60.0,
            "load": [r.get("load_start"), r.get("load_end")],
            "cpu": r.get("cpu"),
            "threads": r.get("threads"),
            "workers": r.get("workers"),
        }
        for r in runs
    ]
    for line in ratio_lines(results) + sooner_lines(results):
        print(line)
    print(table(results))
    if args.doc:
        write_doc(results, args.doc, command, args.doc_section)
    if args.plot and plot(results, args.plot):
        log(f"plot: {args.plot}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
