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
fixed dt 0.2 the guard stops that run at step 94 (a particle moves 2.04 h in one step).
``--gravity shipped`` runs that scene as shipped, with adaptive time steps
(``time_step = "adaptive"``, dt 0.2 the largest step, the default CFL number), and reports
the simulated time per wall second beside the particle-steps per second (its steps are
shorter while the blocks splash).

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
import os
import platform
import re
import resource
import signal
import statistics
import subprocess
import sys
import tempfile
import time
import tomllib
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
SCENE = ROOT / "configs" / "three_fluids.toml"


#: "scaled": gravity / s at fixed dt (the default); "shipped": the scene's gravity with
#: adaptive time steps (set by --gravity, passed on to the worker processes)
GRAVITY = "scaled"


def scaled_scene(target: int, gravity: str = "scaled") -> dict:
    """three_fluids.toml with every length but spacing and h scaled by s to reach ~target
    particles, and gravity divided by s (``gravity="shipped"``: the scene's own gravity, with
    adaptive time steps of at most its dt)."""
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
    if gravity == "shipped":
        sim = data["simulation"]
        sim["time_step"] = "adaptive"
        sim["end_time"] = sim.pop("steps") * sim["dt"]  # the benchmark's steps end it first
        out = data.setdefault("output", {})
        out["interval"] = out.pop("every", 10) * data["simulation"]["dt"]
    else:
        data["simulation"]["gravity"] = [g / s for g in data["simulation"]["gravity"]]
    return data


def worker(target: int, steps: int, order: str, threads: int | str, skin: float | None) -> dict:
    import tempfile

    from mfsim import Simulation
    from mfsim.config import scene_from_dict
    from mfsim.driver.output import FrameOutput
    from mfsim.driver.run import step_and_store

    data = scaled_scene(target, GRAVITY)
    data["simulation"]["order"] = order
    if skin is not None:
        data["simulation"]["neighbour_skin"] = skin
    # "auto": numba's threads at most, fewer while the cores are busy (mfsim.threads); an
    # int: that many on every step
    sim = Simulation(
        scene_from_dict(data, "three_fluids (scaled)"), threads=threads, log=_stderr
    )  # kernels compiled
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
    t0 = sim.time
    with FrameOutput.create(sim, Path(folder.name) / "bench.h5", steps=steps + 1) as output:
        wall = step_and_store(sim, output, steps + 1, timed=True)  # from step 2 (1 was untimed)
    cpu = time.process_time() - c0
    folder.cleanup()
    gov = sim.governor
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
        "gravity": GRAVITY,
        "simulated_time_per_second": (sim.time - t0) / wall,
        "pass_seconds_per_step": sim.pass_seconds_per_step(),
        "neighbour_builds": nb.builds - builds0,
        "builds_per_step": (nb.builds - builds0) / steps,
        "patches_per_step": (getattr(nb, "patches", 0) - patches0) / steps,
        "candidates_per_particle": int(nb.offsets[-1]) / max(n, 1),
        "compile_or_cache_seconds": sim.compile_seconds,
        "peak_rss_mb": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0,
        # "auto": the thread count at each change, after how many steps (none: never changed)
        "thread_switches": [] if gov is None else [list(h) for h in gov.history],
        "threading_layer": _layer(),
    }


def _layer() -> str:
    import numba

    try:
        return numba.threading_layer()
    except ValueError:  # no parallel region ran (sequential order)
        return "-"


def _stderr(msg: str) -> None:
    print(msg, file=sys.stderr, flush=True)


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
                        cmd += ["--gravity", GRAVITY]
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
    ap.add_argument(
        "--threads",
        type=threads_arg,
        nargs="+",
        default=None,
        help="thread counts of the parallel order, or auto (mfsim's default: fewer threads "
        "while the cores are busy); default 1 2, and 1 2 auto with --load",
    )
    ap.add_argument(
        "--load",
        type=int,
        nargs="+",
        default=None,
        metavar="K",
        help="also time every run with K competing single-threaded processes running "
        "(each kind of --load-kinds in turn), beside the same runs with none, and print "
        "the throughput under load against one thread's under the same load",
    )
    ap.add_argument(
        "--load-kinds",
        nargs="+",
        default=["busy", "mfsim"],
        choices=["busy", "mfsim"],
        help="busy: a plain CPU loop; mfsim: `mfsim run --threads 1` of a scene (default: both)",
    )
    ap.add_argument(
        "--no-spin-baseline",
        dest="spin_baseline",
        action="store_false",
        help="with --load: leave out the runs on the most threads (fixed) with libgomp's "
        "default waiting (threads spin before they sleep, GOMP_SPINCOUNT=300000), where a "
        "fixed count otherwise waits with OMP_WAIT_POLICY=PASSIVE (mfsim.jit.start_threads)",
    )
    ap.add_argument(
        "--doc",
        type=Path,
        default=None,
        help="with --load: write the table into this Markdown file, between its "
        f"{DOC_BEGIN} and {DOC_END} lines",
    )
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
    ap.add_argument(
        "--gravity",
        choices=("scaled", "shipped"),
        default="scaled",
        help="scaled: gravity / s at fixed dt (default); shipped: the scene's gravity with "
        "adaptive time steps",
    )
    ap.add_argument("--order", default="parallel", help=argparse.SUPPRESS)
    ap.add_argument("--worker", type=int, default=None, help=argparse.SUPPRESS)
    args = ap.parse_args()
    global GRAVITY
    GRAVITY = args.gravity

    if args.worker is not None:
        print(
            json.dumps(worker(args.worker, args.steps, args.order, args.threads[0], args.skins[0]))
        )
        return

    if args.threads is None:
        args.threads = [1, 2, "auto"] if args.load else [1, 2]
    if args.load:
        sys.exit(load_main(args))

    peer = None if args.no_peer else find_peer()
    rows, peer_rows, failure = measure(args, peer)

    # the step's order; a pass not named here (a scene feature) goes before the guards
    known = ["timestep", "gravity", "neighbours", "interface", "viscosity", "predict", "relax"]
    known += ["obstacles", "walls", "velocity", "outflow", "guards", "output"]
    passes = sorted(
        {k for r in rows for k in r["pass_seconds_per_step"]},
        key=lambda k: known.index(k) if k in known else known.index("guards") - 0.5,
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
            "sim time/s",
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
            f"{r.get('simulated_time_per_second', float('nan')):.3g}",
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


def threads_arg(text: str) -> int | str:
    """--threads entries: a positive integer or auto."""
    if text.strip().lower() == "auto":
        return "auto"
    n = int(text)
    if n < 1:
        raise argparse.ArgumentTypeError(f"{text!r}: threads are at least 1")
    return n


# -- under load -----------------------------------------------------------------------------

DOC_BEGIN = "<!-- bench_run --load: begin -->"
DOC_END = "<!-- bench_run --load: end -->"

#: the competitor of --load-kinds busy: one thread that never sleeps
BUSY = "while True:\n    pass\n"


class Competitors:
    """K competing processes of one kind, running while the ``with`` block runs, killed (their
    whole process group) when it ends, by an exception or Ctrl-C too.

    ``busy``: a plain Python CPU loop. ``mfsim``: ``mfsim run --threads 1`` of
    configs/three_fluids.toml with a million steps and a frame every 1000, into a temporary
    folder (one thread of mfsim's own stepping; restarted by :meth:`check` if it ended)."""

    def __init__(self, kind: str, k: int):
        self.kind, self.k = kind, int(k)
        self.procs: list[subprocess.Popen] = []
        self.folder: tempfile.TemporaryDirectory | None = None
        self.restarts = 0

    def _command(self, i: int) -> list[str]:
        if self.kind == "busy":
            return [sys.executable, "-c", BUSY]
        assert self.folder is not None
        scene = Path(self.folder.name) / "load.toml"
        if not scene.exists():
            text = re.sub(r"(?m)^steps = \d+", "steps = 1000000", SCENE.read_text())
            scene.write_text(re.sub(r"(?m)^every = \d+", "every = 1000", text))
        out = Path(self.folder.name) / f"load{i}.h5"
        return [sys.executable, "-m", "mfsim", "run", str(scene), "-o", str(out)] + [
            "--overwrite",
            "-q",
            "--threads",
            "1",
        ]

    def _start(self, i: int) -> subprocess.Popen:
        # its own session, so that killing its group ends whatever it started too
        return subprocess.Popen(
            self._command(i),
            cwd=ROOT,
            stdin=subprocess.DEVNULL,
            stdout=subprocess.DEVNULL,
            stderr=subprocess.DEVNULL,
            start_new_session=True,
        )

    def __enter__(self) -> "Competitors":
        if self.kind == "mfsim":
            self.folder = tempfile.TemporaryDirectory(prefix="mfsim-bench-load-")
        try:
            self.procs = [self._start(i) for i in range(self.k)]
        except BaseException:
            self.stop()
            raise
        if self.kind == "mfsim":
            time.sleep(3.0)  # past its start (imports, seeding, loading the kernels)
        return self

    def check(self) -> None:
        """Restart a competitor that ended (an mfsim run that finished or failed)."""
        for i, p in enumerate(self.procs):
            if p.poll() is not None:
                self.procs[i] = self._start(i)
                self.restarts += 1

    def stop(self) -> None:
        for p in self.procs:
            if p.poll() is None:
                try:
                    os.killpg(p.pid, signal.SIGKILL)
                except ProcessLookupError:
                    pass
        for p in self.procs:
            try:
                p.wait(timeout=10)
            except subprocess.TimeoutExpired:
                p.kill()
        self.procs = []
        if self.folder is not None:
            self.folder.cleanup()
            self.folder = None

    def __exit__(self, *exc) -> None:
        self.stop()


def load_cases(args) -> list[tuple[str, int]]:
    """(kind, K) of every case, quiet (("none", 0)) first."""
    cases = [("none", 0)]
    for k in args.load:
        if k > 0:
            cases += [(kind, k) for kind in args.load_kinds]
    return cases


#: libgomp's own default spin before a waiting thread sleeps (its documentation's figure):
#: set, it keeps a fixed count from starting its threads with OMP_WAIT_POLICY=PASSIVE
#: (mfsim.jit.start_threads); "auto" runs wait this way anyway
SPIN_DEFAULT = "300000"


def run_worker(size: int, steps: int, threads, skin, spin: bool = False) -> dict:
    """One timed run in its own process; ``spin``: with libgomp's default waiting (threads
    spin before they sleep) also at a fixed count, which mfsim starts with passive waits."""
    cmd = [sys.executable, __file__, "--worker", str(size), "--steps", str(steps)]
    cmd += ["--order", "parallel", "--threads", str(threads)]
    if skin is not None:
        cmd += ["--skins", str(skin)]
    cmd += ["--gravity", GRAVITY]
    env = dict(os.environ)
    if spin:
        env.pop("OMP_WAIT_POLICY", None)
        env["GOMP_SPINCOUNT"] = SPIN_DEFAULT
    out = subprocess.run(cmd, capture_output=True, text=True, env=env)
    if out.returncode != 0:
        last = (out.stderr.strip().splitlines() or ["no message"])[-1]
        raise RuntimeError(f"the {size}-particle run on {threads} thread(s) failed: {last}")
    row = json.loads(out.stdout.strip().splitlines()[-1])
    row["log"] = [ln for ln in out.stderr.splitlines() if ln.startswith("threads:")]
    return row


def measure_load(args) -> list[dict]:
    """Every size, round, load case and thread count: worker runs (each its own process) with
    the case's competitors running throughout. Within a case the runs go in one order and
    then in the reverse one (ABC CBA), and each thread count's row merges its two runs: a
    drift of the machine's speed over the case then shifts every row alike."""
    rows: list[dict] = []
    for size in args.sizes:
        steps = args.steps or max(10, min(200, 20_000_000 // size))
        for rnd in range(args.rounds):
            for kind, k in load_cases(args):
                runs = [(t, False) for t in args.threads]
                if args.spin_baseline:
                    runs.append((max(t for t in args.threads if t != "auto"), True))
                done: dict = {}
                for threads, spin in runs + runs[::-1]:
                    with Competitors(kind, k) as comp:
                        row = run_worker(size, steps, threads, args.skins[0], spin)
                        comp.check()
                    row.update(load=kind, load_k=k, round=rnd, restarts=comp.restarts, spin=spin)
                    done.setdefault((threads, spin), []).append(row)
                    print(
                        f"  {size} particles, load {case_name(kind, k)}, {threads} threads"
                        f"{' (spinning waits)' if spin else ''}: "
                        f"{row['particle_steps_per_second']:.3g} particle-steps/s "
                        f"(cpu/wall {row['cpu_over_wall']:.2f})",
                        file=sys.stderr,
                        flush=True,
                    )
                rows += [merge_runs(done[r]) for r in runs]
    return rows


def merge_runs(pair: list[dict]) -> dict:
    """One row of the runs of one case and thread count: throughput over their summed wall
    time, CPU over wall likewise, the thread changes of each, each run's throughput kept."""
    row = dict(pair[0])
    wall = sum(r["seconds"] for r in pair)
    row["seconds"] = wall
    row["particle_steps_per_second"] = sum(r["particles"] * r["steps"] for r in pair) / wall
    row["cpu_over_wall"] = sum(r["cpu_over_wall"] * r["seconds"] for r in pair) / wall
    row["runs_particle_steps_per_second"] = [r["particle_steps_per_second"] for r in pair]
    row["runs_thread_switches"] = [r.get("thread_switches") or [] for r in pair]
    return row


def case_name(kind: str, k: int) -> str:
    if kind == "none":
        return "none"
    what = "busy loop" if kind == "busy" else "mfsim run"
    return f"{k} {what}{'s' if k > 1 else ''}"


def load_table(rows: list[dict]) -> list[str]:
    """The Markdown table of a --load run: throughput of every case and thread count, against
    one thread's under the same load (and round) and against two threads' quiet."""

    def pss(kind, k, t, rnd, n):
        for r in rows:
            key = (r["load"], r["load_k"], r["threads"], r["round"], r["particles"])
            if key == (kind, k, t, rnd, n) and not r.get("spin"):
                return r["particle_steps_per_second"]
        return float("nan")

    out = [
        "| particles | round | load | threads | cpu/wall | particle-steps/s (its two runs) "
        "| / 1 thread, same load | / 2 threads, quiet | thread changes (step: threads) |",
        "|---|---|---|---|---|---|---|---|---|",
    ]
    for r in rows:
        one = pss(r["load"], r["load_k"], 1, r["round"], r["particles"])
        quiet2 = pss("none", 0, 2, r["round"], r["particles"])
        runs_sw = r.get("runs_thread_switches") or [r.get("thread_switches") or []]
        changes = " / ".join(", ".join(f"{s}: {t}" for s, t in sw) or "-" for sw in runs_sw)
        if r["threads"] != "auto":
            changes = "fixed"
        threads = f"{r['threads']}" + (" (spinning waits)" if r.get("spin") else "")
        each = r.get("runs_particle_steps_per_second") or []
        runs = f" ({', '.join(f'{x:.3g}' for x in each)})" if len(each) > 1 else ""
        out.append(
            f"| {r['particles']} | {r['round'] + 1} | {case_name(r['load'], r['load_k'])} | "
            f"{threads} | {r['cpu_over_wall']:.2f} | "
            f"{r['particle_steps_per_second']:.3g}{runs} | "
            f"{r['particle_steps_per_second'] / one:.2f} | "
            f"{r['particle_steps_per_second'] / quiet2:.2f} | {changes} |"
        )
    return out


def write_doc(path: Path, block: list[str]) -> None:
    """Replace the lines between DOC_BEGIN and DOC_END of ``path`` with ``block``."""
    text = path.read_text(encoding="utf-8")
    if DOC_BEGIN not in text or DOC_END not in text:
        sys.exit(f"bench_run: --doc {path}: no {DOC_BEGIN} ... {DOC_END} block in it")
    head, rest = text.split(DOC_BEGIN, 1)
    _, tail = rest.split(DOC_END, 1)
    path.write_text(head + DOC_BEGIN + "\n" + "\n".join(block) + "\n" + DOC_END + tail)


def load_main(args) -> int:
    """--load: measure, print the table (and the JSON, the doc block); 1 if a run failed."""
    from mfsim.cpu import cpu_name

    # SIGTERM as Ctrl-C: the with blocks end, so the competitors are killed
    signal.signal(signal.SIGTERM, lambda *_: sys.exit(143))
    cpu = cpu_name()
    load0 = os.getloadavg()
    failure = None
    try:
        rows = measure_load(args)
    except RuntimeError as exc:
        rows, failure = [], str(exc)
    load1 = os.getloadavg()
    argv, skip = [], False
    for a in sys.argv[1:]:  # the command as the docs give it: --json FILE changes no figure
        if skip or a == "--json" or a.startswith("--json="):
            skip = a == "--json"
            continue
        argv.append(a)
    cmd = "python scripts/bench_run.py " + " ".join(argv)
    layers = sorted({r.get("threading_layer", "-") for r in rows}) or ["-"]
    block = [
        f"`{cmd}`",
        "",
        f"**{cpu}**, {os.cpu_count()} logical CPUs, numba threading layer "
        f"{', '.join(layers)}; load average (1, 5, 15 min) "
        f"{', '.join(f'{x:.2f}' for x in load0)} at the start and "
        f"{', '.join(f'{x:.2f}' for x in load1)} at the end.",
        "",
        *load_table(rows),
    ]
    print("\n".join(block))
    if args.json:
        args.json.write_text(
            json.dumps(
                {
                    "rows": rows,
                    "command": cmd,
                    "cpu": cpu,
                    "loadavg_start": load0,
                    "loadavg_end": load1,
                    "failure": failure,
                },
                indent=2,
            )
        )
    if args.doc and rows and failure is None:
        write_doc(args.doc, block)
    if failure:
        print(f"bench_run: {failure}", file=sys.stderr)
        return 1
    return 0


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
