#!/usr/bin/env python
"""The vector paths against each other, in one process: the passes that call mfsim.solvers.simd.

Runs `configs/three_fluids.toml` scaled up in 3D (as scripts/bench_run.py does) for a few
steps, then, on that state, times the neighbour list build (sort, sweep, assembly: the sweep
calls ``hits8``), the cut to h (``near8``) and relaxation (``dist8``) with each vector path's
forms (``"8"``, ``"4"``, ``"0"``: see docs/simd.md). The kernels of each path are copies of
mfsim's, their helper calls bound to that path's forms (compiled here, not cached), so all
paths run in one process on the same input, their calls interleaved (the order rotated each
repetition). It checks that every path builds the same lists, cuts the same entries and
relaxes to the same positions, bit for bit, and prints, per pass and path, the median CPU and
wall time of a call and the median over repetitions of the CPU time's ratio to path 0's.

    python scripts/bench_simd.py                       # ~100k particles, one thread
    python scripts/bench_simd.py --threads 2 --reps 21

On a shared machine the wall time swings with the other load; with one thread the CPU time of a
call is the steadier figure (cpu/wall says how much of a core the process had).
"""

from __future__ import annotations

import argparse
import platform
import statistics
import sys
import time
import types
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
PASSES = ("neighbours", "cut", "relax")


def for_path(disp, path: str, simd, memo: dict):
    """A copy of the kernel ``disp`` whose calls of hits8, near8 and dist8 (its own, and those
    of the mfsim kernels it calls) are bound to path's forms; disp itself if it makes none."""
    import numba

    if disp in memo:
        return memo[disp]
    forms = {
        simd.hits8: simd.HITS8[path],
        simd.near8: simd.NEAR8[path],
        simd.dist8: simd.DIST8[path],
    }
    fn = disp.py_func
    env = dict(fn.__globals__)
    changed = False
    for name in fn.__code__.co_names:
        value = env.get(name)
        form = next((f for helper, f in forms.items() if value is helper), None)
        if form is not None:
            env[name], changed = form, True
        elif isinstance(
            value, numba.core.dispatcher.Dispatcher
        ) and value.py_func.__module__.startswith("mfsim"):
            copy = for_path(value, path, simd, memo)
            if copy is not value:
                env[name], changed = copy, True
    if changed:
        new = types.FunctionType(fn.__code__, env, fn.__name__, fn.__defaults__, fn.__closure__)
        opts = {k: v for k, v in disp.targetoptions.items() if k != "nopython"}
        memo[disp] = numba.njit(**opts, cache=False)(new)
    else:
        memo[disp] = disp
    return memo[disp]


def cpu_name() -> str:
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or platform.machine()


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--size", type=int, default=100000, help="target particle count")
    ap.add_argument("--steps", type=int, default=10, help="steps run before timing")
    ap.add_argument("--reps", type=int, default=15, help="timed calls of each pass and path")
    ap.add_argument("--threads", type=int, default=1)
    ap.add_argument("--paths", nargs="+", default=["8", "4", "0"], choices=["8", "4", "0"])
    args = ap.parse_args()

    import numba
    import numpy as np

    import mfsim
    from mfsim import jit
    from mfsim.solvers import ddr_kernels_3d as K3
    from mfsim.solvers import simd
    from mfsim.solvers.neighbours import lists as NL  # the names the list classes call

    sys.path.insert(0, str(ROOT / "scripts"))
    from bench_run import scaled_scene

    data = scaled_scene(args.size)
    data["simulation"]["order"] = "parallel"
    sim = mfsim.Simulation(data)
    numba.set_num_threads(args.threads)
    sim.step(args.steps)
    solver, a = sim.solver, sim.arrays
    nb = solver.neighbours
    x0 = solver.x[: solver.n_active].copy()
    labels0 = solver.labels[: solver.n_active].copy()
    xs = x0.copy()
    nb.invalidate()
    labels = labels0[nb.refresh(xs)]  # the lists and x of the timed calls: cell-sorted x0

    originals = {"sweep": NL.sorted_upper_3d, "cut": NL.near_upper, "relax": K3.relax_multi_slabs}
    kernels = {}
    t0 = time.perf_counter()
    for path in args.paths:
        memo: dict = {}
        kernels[path] = {k: for_path(v, path, simd, memo) for k, v in originals.items()}

    def run(path: str, name: str):
        """One call of pass ``name`` with path's kernels: (cpu s, wall s, what it made)."""
        k = kernels[path]
        if name == "neighbours":  # the whole build, its sweep path's (the module's name swapped)
            x = x0.copy()
            nb.invalidate()
            NL.sorted_upper_3d = k["sweep"]
            try:
                c0, w0 = time.process_time(), time.perf_counter()
                nb.refresh(x)
                cpu, wall = time.process_time() - c0, time.perf_counter() - w0
            finally:
                NL.sorted_upper_3d = originals["sweep"]
            return cpu, wall, (x, nb.offsets.copy(), nb.indices[: nb.offsets[-1]].copy())
        if name == "cut":
            NL.near_upper = k["cut"]
            try:
                c0, w0 = time.process_time(), time.perf_counter()
                nb.cut_near(xs)
                cpu, wall = time.process_time() - c0, time.perf_counter() - w0
            finally:
                NL.near_upper = originals["cut"]
            ends = nb.near_ends.copy()
            return (
                cpu,
                wall,
                (
                    ends,
                    np.concatenate(
                        [
                            nb.near_indices[nb.upper[i] : ends[i + 1]]
                            for i in range(0, len(xs), 101)
                        ]
                    ),
                ),
            )
        x = xs.copy()
        c0, w0 = time.process_time(), time.perf_counter()
        k["relax"](
            x,
            labels,
            a.rest_density,
            a.tension,
            a.stiffness,
            a.near_stiffness,
            a.h,
            a.dt,
            nb.offsets,
            nb.indices,
            nb.slabs,
            nb.tasks,
        )
        return time.process_time() - c0, time.perf_counter() - w0, (x,)

    ref: dict = {}
    for name in ("cut", "relax", "neighbours"):  # compile each copy; the same results
        for path in args.paths:
            made = run(path, name)[2]
            ref.setdefault(name, made)
            if not all(
                np.array_equal(
                    u.view(np.int64) if u.dtype == np.float64 else u,
                    v.view(np.int64) if v.dtype == np.float64 else v,
                )
                for u, v in zip(made, ref[name])
            ):
                sys.exit(f"path {path} gave other results in {name}")
    compile_s = time.perf_counter() - t0

    cpu = {(n, p): [] for n in PASSES for p in args.paths}
    wall = {(n, p): [] for n in PASSES for p in args.paths}
    for rep in range(args.reps):
        for name in PASSES:
            k = rep % len(args.paths)
            for path in args.paths[k:] + args.paths[:k]:
                c, w, _ = run(path, name)
                cpu[name, path].append(c)
                wall[name, path].append(w)

    print(
        f"{len(x0)} particles, {args.threads} thread(s), {args.reps} calls of each pass and "
        f"path, interleaved; CPU: {cpu_name()}; this CPU's path: "
        f"{jit.auto_path(jit.target_features())}; compiling took {compile_s:.0f} s"
    )
    print()
    print("| pass | path | cpu ms (median) | wall ms (median) | cpu/wall | cpu vs path 0 |")
    print("|---|---|---|---|---|---|")
    for name in PASSES:
        for path in args.paths:
            c, w = cpu[name, path], wall[name, path]
            ratio = "-"
            if "0" in args.paths and path != "0":
                ratio = f"{statistics.median(u / v for u, v in zip(c, cpu[name, '0'])):.2f}"
            print(
                f"| {name} | {path} | {1e3 * statistics.median(c):.2f} | "
                f"{1e3 * statistics.median(w):.2f} | "
                f"{statistics.median(u / v for u, v in zip(c, w)):.2f} | {ratio} |"
            )


if __name__ == "__main__":
    main()
