#!/usr/bin/env python
"""Speed of `mfsim run`'s solver: particle-steps per second, time per pass, peak memory.

Runs `configs/three_fluids.toml` scaled up in 3D (every coordinate of the domain and blocks
multiplied so the particle count reaches the target; spacing, fluids and parameters unchanged),
each size in a fresh process so its peak memory (max RSS) is its own. Kernels are compiled (or
loaded from numba's cache) before timing; the compile time is reported separately.

What is timed is the run from its start (after one untimed step): by default 200 steps
(20 at 1M). At 100k
the first ~60 are calm (a list build a step, a patch before the impulse passes), then the
blocks collapse and splash (steps ~60-180: up to 14 % of the particles move past half the
skin between refreshes, some by 2 h, and the neighbour count rises by a half). A window of
the first 20 steps, the default before, measured only the calm part: about 1.4x faster
than the 200 steps, 1.6x faster than the splash alone.

    python scripts/bench_run.py                      # 10k and 100k particles
    python scripts/bench_run.py --sizes 10000 --steps 50 --json bench.json
    python scripts/bench_run.py --sizes 100000 --orders parallel --skins 0.1 0.15 0.25

When SPlisHSPlasH's ``splash`` is found (see scripts/splash_peer.py: a venv made with
``--copies`` and ``pip install pysplishsplash``), every size is also run through SPlisHSPlasH's
dam break scene at the same particle count and thread counts, in the same run, and the ratio of
particle-steps per second is printed (``--no-peer`` skips it).

The machine is shared and noisy: compare ratios measured in one run, not figures across runs.
"""

from __future__ import annotations

import argparse
import json
import platform
import resource
import subprocess
import sys
import time
import tomllib
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
SCENE = ROOT / "configs" / "three_fluids.toml"


def scaled_scene(target: int) -> dict:
    """three_fluids.toml with every length except spacing and h scaled to reach ~target particles."""
    from mfsim.config import scene_from_dict
    from mfsim.scene.seeding import seed_blocks

    data = tomllib.loads(SCENE.read_text())
    base = len(seed_blocks(scene_from_dict(data))[0])
    s = (target / base) ** (1.0 / 3.0)
    for key in ("min", "max"):
        data["domain"][key] = [c * s for c in data["domain"][key]]
    for blk in data["blocks"]:
        for key in ("min", "max", "center"):
            if key in blk:
                blk[key] = [c * s for c in blk[key]]
        if "radius" in blk:
            blk["radius"] *= s
    return data


def worker(target: int, steps: int, order: str, threads: int, skin: float | None) -> dict:
    import numba

    from mfsim.config import scene_from_dict
    from mfsim.scene import build_arrays
    from mfsim.solvers import make_solver

    numba.set_num_threads(threads)
    data = scaled_scene(target)
    data["simulation"]["order"] = order
    if skin is not None:
        data["simulation"]["neighbour_skin"] = skin
    scene = scene_from_dict(data, "three_fluids (scaled)")
    arrays = build_arrays(scene)
    solver = make_solver(arrays, scene.simulation.solver)
    t0 = time.perf_counter()
    solver.warm_up()
    compile_s = time.perf_counter() - t0
    # let the initial transient start before timing (lists rebuild more often at first)
    solver.step()
    solver.pass_seconds.clear()
    builds0 = solver.neighbours.builds
    patches0 = getattr(solver.neighbours, "patches", 0)
    t0 = time.perf_counter()
    c0 = time.process_time()
    for _ in range(steps):
        solver.step(timed=True)
    wall = time.perf_counter() - t0
    cpu = time.process_time() - c0
    n = arrays.n
    nb = solver.neighbours
    return {
        "code": "mfsim",
        "particles": n,
        "order": order,
        "skin": arrays.skin,
        "threads": threads,
        "cpu_over_wall": cpu / wall,
        "dimensions": arrays.d,
        "fluids": arrays.n_fluids,
        "steps": steps,
        "seconds": wall,
        "particle_steps_per_second": n * steps / wall,
        "seconds_per_step": wall / steps,
        "pass_seconds_per_step": {k: v / steps for k, v in solver.pass_seconds.items()},
        "neighbour_builds": nb.builds - builds0,
        "builds_per_step": (nb.builds - builds0) / steps,
        "patches_per_step": (getattr(nb, "patches", 0) - patches0) / steps,
        "candidates_per_particle": int(nb.offsets[-1]) / max(n, 1),
        "compile_or_cache_seconds": compile_s,
        "peak_rss_mb": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0,
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--sizes", type=int, nargs="+", default=[10_000, 100_000])
    ap.add_argument("--steps", type=int, default=0,
                    help="steps per size, from the start (default: 200 up to 100k particles, "
                         "fewer above: ~20M particle-steps, at least 10)")
    ap.add_argument("--orders", nargs="+", default=["sequential", "parallel"],
                    choices=["sequential", "parallel"])
    ap.add_argument("--threads", type=int, nargs="+", default=[1, 2])
    ap.add_argument("--skins", type=float, nargs="+", default=[None],
                    help="neighbour_skin values to try (default: the scene's)")
    ap.add_argument("--no-peer", action="store_true", help="do not run SPlisHSPlasH")
    ap.add_argument("--peer-time", type=float, default=0.1,
                    help="simulated seconds of each SPlisHSPlasH run (default 0.1)")
    ap.add_argument("--json", type=Path, default=None, help="also write the results as JSON")
    ap.add_argument("--order", default="parallel", help=argparse.SUPPRESS)
    ap.add_argument("--worker", type=int, default=None, help=argparse.SUPPRESS)
    args = ap.parse_args()

    if args.worker is not None:
        print(json.dumps(worker(args.worker, args.steps, args.order, args.threads[0],
                                args.skins[0])))
        return

    peer = None if args.no_peer else find_peer()
    rows, peer_rows = [], []
    for size in args.sizes:
        steps = args.steps or max(10, min(200, 20_000_000 // size))
        for order in args.orders:
            for threads in (args.threads if order == "parallel" else [1]):
                for skin in args.skins:
                    cmd = [sys.executable, __file__, "--worker", str(size), "--steps", str(steps),
                           "--order", order, "--threads", str(threads)]
                    if skin is not None:
                        cmd += ["--skins", str(skin)]
                    out = subprocess.run(cmd, capture_output=True, text=True, check=True)
                    rows.append(json.loads(out.stdout.strip().splitlines()[-1]))
        if peer is not None:
            n = rows[-1]["particles"]  # the same particle count as mfsim's scaled scene
            for threads in args.threads:
                try:
                    peer_rows.append(peer(n, threads, args.peer_time, PEER_WORKDIR))
                except RuntimeError as exc:
                    print(f"SPlisHSPlasH: {exc}", file=sys.stderr)

    passes = sorted({k for r in rows for k in r["pass_seconds_per_step"]},
                    key=lambda k: ["gravity", "neighbours", "interface", "viscosity", "predict",
                                   "relax", "walls", "velocity"].index(k))
    head = ["particles", "order", "threads", "skin", "cpu/wall", "steps", "particle-steps/s",
            "s/step"] + [f"{p} s" for p in passes] + [
        "builds/step", "patches/step", "cand/particle", "compile s", "peak MB"]
    print("| " + " | ".join(head) + " |")
    print("|" + "---|" * len(head))
    for r in rows:
        cells = [f"{r['particles']}", r["order"], f"{r['threads']}", f"{r['skin']:g}",
                 f"{r['cpu_over_wall']:.2f}",
                 f"{r['steps']}",
                 f"{r['particle_steps_per_second']:.3g}", f"{r['seconds_per_step']:.3g}"]
        cells += [f"{r['pass_seconds_per_step'].get(p, 0.0):.3g}" for p in passes]
        cells += [f"{r['builds_per_step']:.2f}", f"{r.get('patches_per_step', 0.0):.2f}",
                  f"{r['candidates_per_particle']:.0f}",
                  f"{r['compile_or_cache_seconds']:.1f}", f"{r['peak_rss_mb']:.0f}"]
        print("| " + " | ".join(cells) + " |")
    print(f"\n(3D; cpu/wall near the thread count means the cores were ours; "
          f"{platform.machine()}, python {platform.python_version()})")
    if peer_rows:
        print_peer(rows, peer_rows)
    elif peer is None and not args.no_peer:
        print("\n(SPlisHSPlasH not found: see scripts/splash_peer.py to set it up)")
    if args.json:
        args.json.write_text(json.dumps({"rows": rows, "peer": peer_rows,
                                         "command": " ".join(sys.argv)}, indent=2))


PEER_WORKDIR = Path("/tmp/mfsim-bench-peer")


def find_peer():
    """run_splash from scripts/splash_peer.py when splash is set up here, else None."""
    sys.path.insert(0, str(Path(__file__).resolve().parent))
    try:
        import splash_peer
    except ImportError:
        return None
    return splash_peer.run_splash if splash_peer.setup_problem() is None else None


def print_peer(rows: list[dict], peer_rows: list[dict]) -> None:
    """SPlisHSPlasH rows and, per particle count and thread count, the mfsim/peer ratio."""
    print("\n| code | particles | threads | cpu/wall | steps | particle-steps/s | s/step | "
          "mfsim (parallel) / this |")
    print("|---|---|---|---|---|---|---|---|")
    for p in peer_rows:
        mine = [r for r in rows if r["order"] == "parallel" and r["threads"] == p["threads"]
                and abs(r["particles"] - p["particles"]) <= 0.1 * p["particles"]]
        best = max((r["particle_steps_per_second"] for r in mine), default=float("nan"))
        cw = p.get("cpu_over_wall")
        print(f"| {p['code']} ({p['method']}) | {p['particles']} | {p['threads']} | "
              f"{'-' if cw is None else f'{cw:.2f}'} | {p['steps']} | "
              f"{p['particle_steps_per_second']:.3g} | {p['seconds_per_step']:.3g} | "
              f"{best / p['particle_steps_per_second']:.2f}x |")
    print("\n(SPlisHSPlasH: its own 3D dam break at the same fluid particle count, DFSPH with "
          "adaptive dt; mfsim: three_fluids scaled. Same run, same machine.)")


if __name__ == "__main__":
    main()
