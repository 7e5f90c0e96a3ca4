#!/usr/bin/env python
"""Speed of `mfsim run`'s solver: particle-steps per second, time per pass, peak memory.

Runs `configs/three_fluids.toml` scaled up in 3D (every coordinate of the domain and blocks
multiplied by s so the particle count reaches the target, gravity divided by s so the blocks
reach the shipped scene's speeds, over s times as many steps; spacing, fluids and the other
parameters unchanged), each size in a fresh process so its peak memory (max RSS) is its own.
Kernels are compiled (or loaded from numba's cache) before timing; the compile time is
reported separately.

What is timed is the run from its start (after one untimed step): by default 200 steps
(20 at 1M), with what `mfsim run` does beside the solver (the guards every step, a frame to
HDF5 every ``[output] every`` steps, checkpoints), timed as the passes "guards" and "output".
With gravity not scaled, the 100k blocks collapse and splash from step ~60 (up to 14 % of the
particles past half the skin between refreshes, the neighbour count up by a half), and at
step 88 the guard stops that run (a particle moves 2.03 h in one step).

    python scripts/bench_run.py                      # 10k and 100k particles
    python scripts/bench_run.py --sizes 10000 --steps 50 --json bench.json
    python scripts/bench_run.py --sizes 100000 --orders parallel --skins 0.1 0.15 0.25

When SPlisHSPlasH's ``splash`` is found (see scripts/splash_peer.py: a venv made with
``--copies`` and ``pip install pysplishsplash``), every size is also run through SPlisHSPlasH's
dam break scene at the same particle count and thread counts, in the same run, and the ratio of
particle-steps per second is printed (``--no-peer`` skips it). The machine's speed drifts over
minutes, so each SPlisHSPlasH run follows mfsim's at the same thread count at once, and
``--rounds K`` repeats those pairs K times (the sequential reference runs once) and prints each
ratio and the median:

    python scripts/bench_run.py --sizes 100000 --orders parallel --peer-time 1.0 --rounds 3

The machine is shared and noisy: compare ratios measured in one run, not figures across runs.
"""

from __future__ import annotations

import argparse
import json
import platform
import resource
import statistics
import subprocess
import sys
import tempfile
import time
import tomllib
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
SCENE = ROOT / "configs" / "three_fluids.toml"


def scaled_scene(target: int) -> dict:
    """three_fluids.toml with every length but spacing and h scaled by s to reach ~target
    particles, and gravity divided by s."""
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
    # gravity / s keeps g * height, so the blocks reach the shipped scene's speeds: with g
    # unchanged, the 100k scene's splash (parallel order) throws a particle 2.03 h in one
    # step at step 88, which mfsim run's guard stops as an explosion
    data["simulation"]["gravity"] = [g / s for g in data["simulation"]["gravity"]]
    return data


def worker(target: int, steps: int, order: str, threads: int, skin: float | None) -> dict:
    import tempfile

    import numba

    from mfsim import Simulation
    from mfsim.config import scene_from_dict
    from mfsim.driver.output import FrameOutput
    from mfsim.driver.run import step_and_store

    numba.set_num_threads(threads)
    data = scaled_scene(target)
    data["simulation"]["order"] = order
    if skin is not None:
        data["simulation"]["neighbour_skin"] = skin
    sim = Simulation(scene_from_dict(data, "three_fluids (scaled)"))  # kernels compiled
    arrays, nb = sim.arrays, sim.solver.neighbours
    n = arrays.n
    # let the initial transient start before timing (lists rebuild more often at first)
    sim.step()
    sim.reset_timers()
    # what `mfsim run` adds to the solver's passes, through its own loop
    # (mfsim.driver.run.step_and_store, which times them as "guards" and "output": frames,
    # checkpoints, the XDMF index), into an HDF5 file in a temporary folder (tempfile's: on a
    # tmpfs the fsync of a checkpoint costs nothing)
    folder = tempfile.TemporaryDirectory(prefix="mfsim-bench-")
    builds0 = nb.builds
    patches0 = getattr(nb, "patches", 0)
    c0 = time.process_time()
    with FrameOutput.create(sim, Path(folder.name) / "bench.h5", steps=steps + 1) as output:
        wall = step_and_store(sim, output, steps + 1, timed=True)  # from step 2 (1 was untimed)
    cpu = time.process_time() - c0
    folder.cleanup()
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
        "output_every": output.every,
        "checkpoint_every": output.checkpoint_every,
        "seconds": wall,
        "particle_steps_per_second": n * steps / wall,
        "seconds_per_step": wall / steps,
        "pass_seconds_per_step": sim.pass_seconds_per_step(),
        "neighbour_builds": nb.builds - builds0,
        "builds_per_step": (nb.builds - builds0) / steps,
        "patches_per_step": (getattr(nb, "patches", 0) - patches0) / steps,
        "candidates_per_particle": int(nb.offsets[-1]) / max(n, 1),
        "compile_or_cache_seconds": sim.compile_seconds,
        "peak_rss_mb": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0,
    }


def measure(args, peer) -> tuple[list[dict], list[dict], str | None]:
    """Every mfsim run the options ask for (each in its own process) and, after each parallel
    one, SPlisHSPlasH's at the same thread count: (mfsim rows, peer rows, None), or the rows
    so far and why a run failed (e.g. a guard stopped it)."""
    rows: list[dict] = []
    peer_rows: list[dict] = []
    for size in args.sizes:
        steps = args.steps or max(10, min(200, 20_000_000 // size))
        for rnd in range(args.rounds):
            for order in args.orders:
                if order == "sequential" and rnd > 0:
                    continue  # the slow reference: once
                for threads in args.threads if order == "parallel" else [1]:
                    for skin in args.skins:
                        cmd = [
                            sys.executable,
                            __file__,
                            "--worker",
                            str(size),
                            "--steps",
                            str(steps),
                            "--order",
                            order,
                            "--threads",
                            str(threads),
                        ]
                        if skin is not None:
                            cmd += ["--skins", str(skin)]
                        out = subprocess.run(cmd, capture_output=True, text=True)
                        if out.returncode != 0:  # e.g. a guard stopped the run: say why, once
                            last = (out.stderr.strip().splitlines() or ["no message"])[-1]
                            return (
                                rows,
                                peer_rows,
                                (
                                    f"the {size}-particle {order} run on "
                                    f"{threads} thread(s) failed: {last}"
                                ),
                            )
                        rows.append(
                            dict(json.loads(out.stdout.strip().splitlines()[-1]), round=rnd)
                        )
                    if peer is not None and order == "parallel":
                        # right after mfsim's run at this thread count: the machine's speed
                        # drifts over minutes, so the pair is timed as close together as it can
                        try:
                            peer_rows.append(
                                dict(
                                    peer(
                                        rows[-1]["particles"],
                                        threads,
                                        args.peer_time,
                                        PEER_WORKDIR,
                                    ),
                                    round=rnd,
                                )
                            )
                        except RuntimeError as exc:
                            print(f"SPlisHSPlasH: {exc}", file=sys.stderr)
    return rows, peer_rows, None


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--sizes", type=int, nargs="+", default=[10_000, 100_000])
    ap.add_argument(
        "--steps",
        type=int,
        default=0,
        help="steps per size, from the start (default: 200 up to 100k particles, "
        "fewer above: ~20M particle-steps, at least 10)",
    )
    ap.add_argument(
        "--orders",
        nargs="+",
        default=["sequential", "parallel"],
        choices=["sequential", "parallel"],
    )
    ap.add_argument("--threads", type=int, nargs="+", default=[1, 2])
    ap.add_argument(
        "--skins",
        type=float,
        nargs="+",
        default=[None],
        help="neighbour_skin values to try (default: the scene's)",
    )
    ap.add_argument("--no-peer", action="store_true", help="do not run SPlisHSPlasH")
    ap.add_argument(
        "--peer-time",
        type=float,
        default=0.1,
        help="simulated seconds of each SPlisHSPlasH run (default 0.1)",
    )
    ap.add_argument(
        "--rounds",
        type=int,
        default=1,
        help="repeat the parallel runs (and SPlisHSPlasH's, each right after "
        "mfsim's at the same thread count) this many times; the ratio is "
        "taken within each round and its median printed (default 1)",
    )
    ap.add_argument("--json", type=Path, default=None, help="also write the results as JSON")
    ap.add_argument("--order", default="parallel", help=argparse.SUPPRESS)
    ap.add_argument("--worker", type=int, default=None, help=argparse.SUPPRESS)
    args = ap.parse_args()

    if args.worker is not None:
        print(
            json.dumps(worker(args.worker, args.steps, args.order, args.threads[0], args.skins[0]))
        )
        return

    peer = None if args.no_peer else find_peer()
    rows, peer_rows, failure = measure(args, peer)

    passes = sorted(
        {k for r in rows for k in r["pass_seconds_per_step"]},
        key=lambda k: [
            "gravity",
            "neighbours",
            "interface",
            "viscosity",
            "predict",
            "relax",
            "walls",
            "velocity",
            "guards",
            "output",
        ].index(k),
    )
    head = (
        [
            "particles",
            "order",
            "threads",
            "round",
            "skin",
            "cpu/wall",
            "steps",
            "particle-steps/s",
            "s/step",
        ]
        + [f"{p} s" for p in passes]
        + ["builds/step", "patches/step", "cand/particle", "compile s", "peak MB"]
    )
    print("| " + " | ".join(head) + " |")
    print("|" + "---|" * len(head))
    for r in rows:
        cells = [
            f"{r['particles']}",
            r["order"],
            f"{r['threads']}",
            f"{r.get('round', 0) + 1}",
            f"{r['skin']:g}",
            f"{r['cpu_over_wall']:.2f}",
            f"{r['steps']}",
            f"{r['particle_steps_per_second']:.3g}",
            f"{r['seconds_per_step']:.3g}",
        ]
        cells += [f"{r['pass_seconds_per_step'].get(p, 0.0):.3g}" for p in passes]
        cells += [
            f"{r['builds_per_step']:.2f}",
            f"{r.get('patches_per_step', 0.0):.2f}",
            f"{r['candidates_per_particle']:.0f}",
            f"{r['compile_or_cache_seconds']:.1f}",
            f"{r['peak_rss_mb']:.0f}",
        ]
        print("| " + " | ".join(cells) + " |")
    print(
        f"\n(3D; cpu/wall near the thread count means the cores were ours; "
        f"{platform.machine()}, python {platform.python_version()})"
    )
    if peer_rows:
        print_peer(rows, peer_rows)
    elif peer is None and not args.no_peer:
        print("\n(SPlisHSPlasH not found: see scripts/splash_peer.py to set it up)")
    elif peer is not None and "parallel" not in args.orders:
        print("\n(SPlisHSPlasH runs beside mfsim's parallel order only: add --orders parallel)")
    if args.json:
        args.json.write_text(
            json.dumps(
                {
                    "rows": rows,
                    "peer": peer_rows,
                    "command": " ".join(sys.argv),
                    "failure": failure,
                },
                indent=2,
            )
        )
    if failure:  # the finished runs are printed (and saved) above
        sys.exit(f"bench_run: {failure}")


PEER_WORKDIR = Path(tempfile.gettempdir()) / "mfsim-bench-peer"


def find_peer():
    """run_splash from scripts/splash_peer.py when splash is set up here, else None."""
    sys.path.insert(0, str(Path(__file__).resolve().parent))
    try:
        import splash_peer
    except ImportError:
        return None
    return splash_peer.run_splash if splash_peer.setup_problem() is None else None


def peer_ratio(rows: list[dict], p: dict) -> float:
    """mfsim's particle-steps per second over the SPlisHSPlasH row p's: mfsim's best parallel
    row of the same round and thread count at a particle count within 10 % (nan if none)."""
    mine = [
        r
        for r in rows
        if r["order"] == "parallel"
        and r["threads"] == p["threads"]
        and r.get("round", 0) == p.get("round", 0)
        and abs(r["particles"] - p["particles"]) <= 0.1 * p["particles"]
    ]
    best = max((r["particle_steps_per_second"] for r in mine), default=float("nan"))
    return best / p["particle_steps_per_second"]


def ratios_by_case(rows: list[dict], peer_rows: list[dict]) -> dict[tuple[int, int], list]:
    """{(peer particles, threads): [ratio of each round, in round order]}."""
    out: dict[tuple[int, int], list[float]] = {}
    for p in sorted(peer_rows, key=lambda p: p.get("round", 0)):
        out.setdefault((p["particles"], p["threads"]), []).append(peer_ratio(rows, p))
    return out


def print_peer(rows: list[dict], peer_rows: list[dict]) -> None:
    """SPlisHSPlasH rows with the mfsim/peer ratio of their round (:func:`peer_ratio`); with
    several rounds, each case's ratios and their median."""
    print(
        "\n| code | particles | threads | round | cpu/wall | steps | particle-steps/s | s/step "
        "| mfsim (parallel) / this |"
    )
    print("|---|---|---|---|---|---|---|---|---|")
    for p in peer_rows:
        cw = p.get("cpu_over_wall")
        print(
            f"| {p['code']} ({p['method']}) | {p['particles']} | {p['threads']} | "
            f"{p.get('round', 0) + 1} | {'-' if cw is None else f'{cw:.2f}'} | {p['steps']} | "
            f"{p['particle_steps_per_second']:.3g} | {p['seconds_per_step']:.3g} | "
            f"{peer_ratio(rows, p):.2f}x |"
        )
    print(
        "\n(SPlisHSPlasH: its own 3D dam break at the same fluid particle count, DFSPH with "
        "adaptive dt; mfsim: three_fluids scaled. Same run, same machine; a ratio is taken "
        "within one round, where the two codes run one right after the other.)"
    )
    cases = ratios_by_case(rows, peer_rows)
    if any(len(v) > 1 for v in cases.values()):
        print("\n| SPlisHSPlasH particles | threads | ratio per round | median |")
        print("|---|---|---|---|")
        for (n, t), v in cases.items():
            print(
                f"| {n} | {t} | {', '.join(f'{x:.2f}x' for x in v)} | "
                f"{statistics.median(v):.2f}x |"
            )


if __name__ == "__main__":
    main()
