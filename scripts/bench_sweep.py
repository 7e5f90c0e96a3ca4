#!/usr/bin/env python
"""Wall time of a sweep and of a batch extraction on Dask against a plain serial loop.

Writes a small 2D scene (two fluids, 500 particles, a frame every 2 steps), an 8-variant sweep of it
(interface strength x viscosity), and times, each in a fresh process as a user would run it:

* ``serial loop``: the 8 variants one after the other with ``mfsim.driver.run_scene`` in one
  process (all cores for each);
* ``mfsim sweep --workers 1`` and ``--workers 2`` (``--overwrite``);
* ``mfsim extract --frames 0:40`` of the first variant's file, serial and ``--workers 1`` / ``2``.

Memory: the peak resident set of each worker process (and of the client process), sampled
every 0.1 s with psutil. Prints a markdown table; the kernels are compiled (cached) first.

    python scripts/bench_sweep.py                       # a scratch folder under the temp dir
    python scripts/bench_sweep.py --workdir bench --steps 200 --rounds 3
"""

from __future__ import annotations

import argparse
import os
import platform
import statistics
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]

SCENE = """
[simulation]
dimensions = 2
dt = 0.2
steps = {steps}
kernel_radius = 1.0
gravity = [0.0, -0.05]
seed = 1

[ddr]
stiffness = 1.0
near_stiffness = 2.5
interface_strength = 0.3

[domain]
min = [0.0, 0.0]
max = [20.0, 20.0]

[[fluids]]
name = "water"
rest_density = 3.0
viscosity = 0.3

[[fluids]]
name = "oil"
rest_density = 2.0
viscosity = 0.2

[[blocks]]
fluid = "oil"
min = [0.0, 0.0]
max = [20.0, 2.0]
spacing = 0.4
jitter = 0.1

[[blocks]]
fluid = "water"
min = [0.0, 2.0]
max = [20.0, 4.0]
spacing = 0.4
jitter = 0.1

[output]
every = 2
"""

SWEEP = """base = "base.toml"
[parameters]
"ddr.interface_strength" = [0.1, 0.2, 0.3, 0.4]
"fluids.water.viscosity" = [0.2, 0.4]
[output]
dir = "runs"
"""

SERIAL = """
import sys
from mfsim.driver import run_scene
from mfsim.sweep.spec import load_sweep
sweep = load_sweep(sys.argv[1])
sweep.out_dir.mkdir(exist_ok=True)
for v in sweep.variants:
    run_scene(v.scene, v.path, overwrite=True, progress=False)
"""


def timed(cmd: list[str], cwd: Path) -> tuple[float, float, list[float]]:
    """(wall s, client peak RSS MiB, [peak RSS MiB of each child process]) of a command."""
    import psutil

    env = {**os.environ, "PYTHONPATH": str(ROOT) + os.pathsep + os.environ.get("PYTHONPATH", "")}
    t0 = time.perf_counter()
    proc = subprocess.Popen(
        cmd, cwd=cwd, env=env, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True
    )
    peaks: dict[int, float] = {}
    stop = threading.Event()

    def sample():
        p = psutil.Process(proc.pid)
        while not stop.is_set():
            try:
                for q in [p] + p.children(recursive=True):
                    try:
                        rss = q.memory_info().rss / 2**20
                        peaks[q.pid] = max(peaks.get(q.pid, 0.0), rss)
                    except psutil.Error:
                        pass
            except psutil.Error:
                break
            time.sleep(0.1)

    th = threading.Thread(target=sample, daemon=True)
    th.start()
    _, err = proc.communicate()
    wall = time.perf_counter() - t0
    stop.set()
    th.join()
    if proc.returncode != 0:
        sys.exit(f"failed ({proc.returncode}): {' '.join(cmd)}\n{err[-2000:]}")
    client = peaks.pop(proc.pid, float("nan"))
    # the worker processes: children big enough to have imported numpy and numba
    workers = sorted((v for v in peaks.values() if v > 100.0), reverse=True)
    return wall, client, workers


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument(
        "--workdir",
        type=Path,
        default=None,
        help="folder for the scene, runs and meshes [default: a new temp folder]",
    )
    ap.add_argument("--steps", type=int, default=80, help="steps per variant [80]")
    ap.add_argument("--rounds", type=int, default=1, help="interleaved rounds (median) [1]")
    args = ap.parse_args(argv)
    wd = args.workdir or Path(tempfile.mkdtemp(prefix="mfsim-bench-sweep-"))
    wd.mkdir(parents=True, exist_ok=True)
    (wd / "base.toml").write_text(SCENE.format(steps=args.steps))
    (wd / "sweep.toml").write_text(SWEEP)
    py = sys.executable
    serial = [py, "-c", SERIAL, "sweep.toml"]
    subprocess.run(
        serial,
        cwd=wd,
        check=True,  # compile (or load) the kernels, make the runs
        env={**os.environ, "PYTHONPATH": str(ROOT)},
    )
    run = "runs/interface_strength=0.1_viscosity=0.2.h5"
    ex = [py, "-m", "mfsim", "extract", run, "--frames", "0:40", "-q"]
    subprocess.run(
        [*ex, "-o", "warm_meshes"], cwd=wd, check=True, env={**os.environ, "PYTHONPATH": str(ROOT)}
    )
    sweep = [py, "-m", "mfsim", "sweep", "sweep.toml", "--overwrite", "-q"]
    cases = [
        ("8-variant sweep", "serial loop (run_scene)", serial),
        ("8-variant sweep", "mfsim sweep --workers 1", [*sweep, "--workers", "1"]),
        ("8-variant sweep", "mfsim sweep --workers 2", [*sweep, "--workers", "2"]),
        ("40-frame extraction", "mfsim extract (serial)", [*ex, "-o", "m0"]),
        ("40-frame extraction", "mfsim extract --workers 1", [*ex, "-o", "m1", "--workers", "1"]),
        ("40-frame extraction", "mfsim extract --workers 2", [*ex, "-o", "m2", "--workers", "2"]),
    ]
    got: dict[str, list] = {label: [] for _, label, _ in cases}
    for _ in range(args.rounds):
        for _, label, cmd in cases:
            got[label].append(timed(cmd, wd))
    print(
        f"{platform.processor() or platform.machine()}, {os.cpu_count()} logical CPUs; "
        f"{args.steps} steps per variant, {args.rounds} round(s), medians\n"
    )
    print("| task | how | wall s | against the serial loop | client MiB | worker MiB |")
    print("|---|---|---|---|---|---|")
    base: dict[str, float] = {}
    for task, label, _ in cases:
        rows = got[label]
        wall = statistics.median(r[0] for r in rows)
        base.setdefault(task, wall)
        client = max(r[1] for r in rows)
        workers = [w for r in rows for w in r[2]]
        wmem = f"{max(workers):.0f}" if workers and "workers" in label else "-"
        print(
            f"| {task} | {label} | {wall:.1f} | {wall / base[task]:.2f}x | {client:.0f} | {wmem} |"
        )
    return 0


if __name__ == "__main__":
    sys.exit(main())
