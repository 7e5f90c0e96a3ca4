#!/usr/bin/env python
"""Fixed against adaptive time steps: steps taken, wall time and error on the shipped scenes,
a dam break 4x as tall, and three_fluids tiled to about 100k particles.

Cases (``--cases``, default all):

* ``bubbles``, ``dam_break``, ``obstacles``, ``outflow``, ``three_fluids``: the shipped scenes
  (configs/*.toml) to their own end (``--quick``: a quarter of it);
* ``tall_dam_break``: configs/dam_break.toml with the water column and the box 4x as tall;
* ``three_fluids_100k``: configs/three_fluids.toml tiled to about 100k particles the way
  scripts/bench_run.py scales it (every length but h and spacing times s), with the shipped
  gravity (bench_run.py divides it by s: with it, the fixed run's guard stops at step 88).

Runs of each case, with dt0 the scene's dt: ``ref`` (fixed dt0 / 2, the reference), ``fixed``
(dt0), ``fixed-2x`` (2 dt0), ``adaptive`` (largest step dt0) and ``adaptive-2x`` (2 dt0), all
with cfl 0.4 (``--cfl``); the 100k case runs ``fixed`` and ``adaptive-2x`` only. Every run
stores (in memory) a frame every ``--interval`` time units (default 2, the shipped scenes'
10 steps of 0.2), the same times for all. ``motion``: the largest distance a particle moved in
one step, max over steps of v_max dt / h (the guards stop a run at 2; the method resolves
under about 1).

Errors, per run against its case's ``ref`` at the same frame times:

* ``com``: RMS over frames and fluids of |centre of mass of fluid f - the reference's| / h (a
  smooth measure of how the flow's course moved);
* ``density``: the mean over frames of DFSPH's density error, mean over particles of
  max(n_i / n_lattice - 1, 0), n_i the number density over the particle's own fluid within
  3 spacings (2D) or 2.5 (3D) (scripts/speed_vs_error.py's measure; no reference needed);
* ``front`` (dam_break only): RMS over Martin and Moyce's (1952) points of the surge front
  Z = x / a against theirs (mfsim.validation.cases.MARTIN_MOYCE, T = t sqrt(2 g / a)).

Wall time is the stepping alone (the guards every step included, as ``mfsim run`` does;
kernels compiled before, frames measured outside it). The machine is shared: wall times are
indicative; the table names the CPU, the threads and the load average.

    python scripts/bench_adaptive.py                           # everything (about 30 min)
    python scripts/bench_adaptive.py --quick --cases dam_break tall_dam_break
    python scripts/bench_adaptive.py --json adaptive.json
"""

from __future__ import annotations

import argparse
import copy
import importlib.util
import json
import math
import os
import sys
import time
import tomllib
from pathlib import Path

import numpy as np

from mfsim.cpu import cpu_name

ROOT = Path(__file__).resolve().parents[1]
SHIPPED = ["bubbles", "dam_break", "obstacles", "outflow", "three_fluids"]
CASES = SHIPPED + ["tall_dam_break", "three_fluids_100k"]
RUNS = {  # name: (mode, factor of dt0)
    "ref": ("fixed", 0.5),
    "fixed": ("fixed", 1.0),
    "fixed-2x": ("fixed", 2.0),
    "adaptive": ("adaptive", 1.0),
    "adaptive-2x": ("adaptive", 2.0),
}


def shipped(name: str) -> dict:
    return tomllib.loads((ROOT / "configs" / f"{name}.toml").read_text())


def tall_dam_break() -> dict:
    data = shipped("dam_break")
    data["domain"]["max"][1] *= 4.0
    data["blocks"][0]["max"][1] *= 4.0
    return data


def three_fluids_100k() -> dict:
    spec = importlib.util.spec_from_file_location("bench_run", ROOT / "scripts" / "bench_run.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    data = mod.scaled_scene(100_000)
    data["simulation"]["gravity"] = shipped("three_fluids")["simulation"]["gravity"]
    return data


def case_scene(name: str) -> dict:
    if name == "tall_dam_break":
        return tall_dam_break()
    if name == "three_fluids_100k":
        return three_fluids_100k()
    return shipped(name)


def run_scene_dict(base: dict, mode: str, dt: float, end: float, interval: float, cfl: float):
    """The scene dict of one run."""
    data = copy.deepcopy(base)
    sim, out = data["simulation"], data.setdefault("output", {})
    sim.pop("steps", None)
    sim.pop("end_time", None)
    sim["dt"] = dt
    out.pop("path", None)
    if mode == "adaptive":
        sim.update(time_step="adaptive", end_time=end, cfl=cfl)
        out.pop("every", None)
        out["interval"] = interval
    else:
        sim["steps"] = int(round(end / dt))
        out["every"] = max(1, int(round(interval / dt)))
    return data


def spacings(scene) -> np.ndarray:
    """(fluids,) the spacing of each fluid's first block (default h / 2)."""
    h = scene.simulation.kernel_radius
    out = []
    for f in scene.fluids:
        blk = next((b for b in scene.blocks if b.fluid == f.name), None)
        out.append(blk.spacing if blk is not None and blk.spacing is not None else 0.5 * h)
    return np.asarray(out, dtype=np.float64)


def density_error(x: np.ndarray, labels: np.ndarray, spacing: np.ndarray) -> float:
    """DFSPH's density error of one frame (module docstring)."""
    from mfsim.solvers.sph_kernels import lattice_poly6_sum
    from mfsim.validation.calibration import NUMBER_KERNEL, number_density

    d = x.shape[1]
    radius = NUMBER_KERNEL[d] * float(np.min(spacing))
    nd = number_density(np.ascontiguousarray(x, dtype=np.float64), radius, labels)
    lat = np.array([lattice_poly6_sum(float(s), radius, d, 1.0 / radius**6) for s in spacing])
    ratio = nd / lat[labels]
    return float(np.mean(np.maximum(ratio - 1.0, 0.0))) if ratio.size else float("nan")


def one_run(data: dict, density_every: int) -> dict:
    """Step ``data`` to its end (or a blow-up); frames: time, per-fluid centres of mass,
    fronts, density errors (every ``density_every``-th frame; 0: the last only)."""
    from mfsim.config import scene_from_dict
    from mfsim.errors import BlowUpError
    from mfsim.simulation import Simulation
    from mfsim.solvers.timestep import max_speed
    from mfsim.validation.measure import front_position

    scene = scene_from_dict(data, "bench")
    sim = Simulation(scene)  # kernels compiled here, outside the timing
    nf, sp = len(scene.fluids), spacings(scene)
    out = {"n": sim.arrays.n, "times": [], "com": [], "front": [], "density": [], "dts": []}
    h, motion = sim.arrays.h, 0.0

    def frame():
        x, _, lab = sim.frame()
        act = sim.active
        x, lab = np.asarray(x)[act], np.asarray(lab)[act]
        out["times"].append(sim.time)
        out["com"].append(
            [x[lab == f].mean(axis=0).tolist() if np.any(lab == f) else None for f in range(nf)]
        )
        out["front"].append(front_position(x, band=2.0) + 0.5 * float(sp[0]))
        k = len(out["times"]) - 1
        if density_every and k % density_every == 0:
            out["density"].append(density_error(x, lab, sp))

    if sim.adaptive:
        is_frame = lambda: sim.frame_times.index(sim.time) is not None  # noqa: E731
    else:
        every = scene.output.every
        is_frame = lambda: sim.step_index % every == 0  # noqa: E731
    frame()
    wall, why = 0.0, ""
    t0 = time.perf_counter()
    try:
        for _ in sim.iter_steps():
            wall += time.perf_counter() - t0
            out["dts"].append(sim.dt)
            motion = max(motion, max_speed(sim.solver.active_state()[1]) * sim.dt / h)
            if is_frame():
                frame()
            t0 = time.perf_counter()
    except BlowUpError as exc:
        wall += time.perf_counter() - t0
        why = str(exc).split(";")[0]
    if not density_every and not why:
        x, _, lab = sim.frame()
        act = sim.active
        out["density"].append(density_error(np.asarray(x)[act], np.asarray(lab)[act], sp))
    out.update(steps=sim.step_index, time=sim.time, wall=wall, failed=why, motion=motion)
    return out


def front_rms(run: dict, a: float, g: float) -> float:
    from mfsim.validation.cases import MARTIN_MOYCE

    T = np.asarray(run["times"]) * math.sqrt(2.0 * g / a)
    Z = np.asarray(run["front"]) / a
    pts = MARTIN_MOYCE[MARTIN_MOYCE[:, 0] <= T[-1]]
    if len(pts) == 0:
        return float("nan")
    err = np.interp(pts[:, 0], T, Z) - pts[:, 1]
    return float(np.sqrt(np.mean(err**2)))


def com_error(run: dict, ref: dict, h: float) -> float:
    """RMS over the frames both have (after frame 0) and fluids of the centre-of-mass gap / h."""
    sq = []
    for a, b in zip(run["com"][1:], ref["com"][1:]):
        for ca, cb in zip(a, b):
            if ca is not None and cb is not None:
                sq.append(float(np.sum((np.asarray(ca) - np.asarray(cb)) ** 2)) / h**2)
    return math.sqrt(float(np.mean(sq))) if sq else float("nan")


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--cases", nargs="+", choices=CASES, default=CASES)
    ap.add_argument("--quick", action="store_true", help="a quarter of each scene's time")
    ap.add_argument("--cfl", type=float, default=0.4)
    ap.add_argument(
        "--interval",
        type=float,
        default=2.0,
        help="time between frames (default 2: the shipped scenes' every = 10 steps of 0.2)",
    )
    ap.add_argument("--threads", type=int, default=1, help="numba threads (default 1)")
    ap.add_argument("--json", help="write every run's numbers here")
    args = ap.parse_args(argv)

    import numba

    numba.set_num_threads(args.threads)
    load0 = os.getloadavg()
    t_start = time.time()
    results = {}
    header = (
        "| case | run | particles | dt max | steps | mean dt | wall s | outcome | motion (h) | "
        "com error (h) | density error | front RMS (a) |"
    )
    print(header)
    print("|" + "---|" * 12, flush=True)
    for name in args.cases:
        base = case_scene(name)
        sim0 = base["simulation"]
        dt0 = float(sim0.get("dt", 0.2))
        end = float(sim0.get("steps", 400)) * dt0 if "end_time" not in sim0 else sim0["end_time"]
        if args.quick:
            end *= 0.25
        big = name == "three_fluids_100k"
        runs = ["fixed", "adaptive-2x"] if big else list(RUNS)
        h = float(sim0.get("kernel_radius", 1.0))
        results[name] = {}
        for rn in runs:
            mode, f = RUNS[rn]
            data = run_scene_dict(base, mode, f * dt0, end, args.interval, args.cfl)
            r = one_run(data, density_every=0 if big else 1)
            results[name][rn] = r
            ref = results[name].get("ref")
            ce = (
                com_error(r, ref, h)
                if ref is not None and rn != "ref" and not r["failed"]
                else None
            )
            fr = None
            if name == "dam_break" and not r["failed"]:
                blk = base["blocks"][0]
                fr = front_rms(r, blk["max"][0] - blk["min"][0], abs(sim0["gravity"][1]))
            r["com_error"], r["front_rms"] = ce, fr
            dens = float(np.mean(r["density"])) if r["density"] and not r["failed"] else None
            r["density_error"] = dens
            outcome = (
                f"stopped at step {r['steps']} (t = {r['time']:.4g})"
                if r["failed"]
                else "complete"
            )
            mean_dt = r["time"] / r["steps"] if r["steps"] else float("nan")
            print(
                f"| {name} | {rn} | {r['n']} | {f * dt0:g} | {r['steps']} | {mean_dt:.4g} | "
                f"{r['wall']:.3g} | {outcome} | {r['motion']:.2f} | "
                f"{'-' if ce is None else f'{ce:.3g}'} | "
                f"{'-' if dens is None else f'{dens:.4f}'} | "
                f"{'-' if fr is None else f'{fr:.3g}'} |",
                flush=True,
            )
            if r["failed"]:
                print(f"|  |  |  |  |  |  |  | {r['failed'][:90]} |  |  |  |  |", flush=True)
    load1 = os.getloadavg()
    minutes = (time.time() - t_start) / 60.0
    tail = (
        f"{cpu_name()}, {os.cpu_count()} CPUs, {args.threads} numba thread(s), load average "
        f"{' '.join(f'{v:.2f}' for v in load0)} at the start, "
        f"{' '.join(f'{v:.2f}' for v in load1)} at the end, {minutes:.0f} minutes"
    )
    print(f"\n{tail}")
    print("command: python scripts/bench_adaptive.py " + " ".join(sys.argv[1:]))
    if args.json:
        for case in results.values():
            for r in case.values():
                r["dt_min"] = min(r["dts"]) if r["dts"] else None
                r["dt_max"] = max(r["dts"]) if r["dts"] else None
                del r["dts"]
        with open(args.json, "w") as f:
            json.dump({"machine": tail, "results": results}, f, indent=1)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
