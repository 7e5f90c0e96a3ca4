"""Kill real ``mfsim run`` processes at random moments and check that nothing is lost.

    python scripts/kill_test.py --kills 100 --seed 1 [--workdir DIR] [--json results.json]

1. An uninterrupted reference run of a small 2D two-fluid scene (a frame every step, a
   checkpoint every 5 steps, float64 frames, so frame and checkpoint writes are a large share
   of the run time).
2. For each trial: start ``mfsim run`` as a subprocess and SIGKILL it at a random moment: one
   trial in four at a time uniform over the whole process life (start-up included), the rest at
   a time uniform over the first 90 % of the stepping phase (after the output file appeared). With probability
   one half the trial then starts ``mfsim resume`` and kills that too (up to three kills per
   trial). After every kill it checks, with plain h5py and with mfsim's reader:

   * the output file opens with h5py (or does not exist: killed before the file was
     published, which is allowed, and no half-written file is left under the output's name);
   * every frame marked complete equals the reference run's frame bit for bit;
   * the file holds a valid checkpoint.

3. ``mfsim resume`` runs the trial to the end and its frames are compared, bit for bit, with
   the reference. Killed before the file appeared: ``mfsim run --resume`` starts it afresh.

Prints one line per trial and a summary; ``--json`` writes the counts.
"""

from __future__ import annotations

import argparse
import json
import os
import random
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import h5py
import numpy as np

SCENE = """
[simulation]
dimensions = 2
dt = 0.2
steps = {steps}
kernel_radius = 1.0
gravity = [0.0, -0.05]
seed = 3
order = "{order}"

[ddr]
stiffness = 1.0
near_stiffness = 2.5
interface_strength = 0.3

[domain]
min = [0.0, 0.0]
max = [24.0, 16.0]

[[fluids]]
name = "heavy"
rest_density = 3.0
viscosity = 0.5
quadratic_viscosity = 0.1

[[fluids]]
name = "light"
rest_density = 1.5
viscosity = 0.3

[[blocks]]
fluid = "heavy"
min = [0.0, 0.0]
max = [24.0, {top}]
spacing = 0.37
jitter = 0.05

[[blocks]]
fluid = "light"
min = [4.0, 1.0]
max = [12.0, 5.0]
spacing = 0.42

[output]
every = 1
checkpoint_every = 5
precision = "float64"
"""


def mfsim(*args: str) -> list[str]:
    return [sys.executable, "-m", "mfsim", *args]


def frames_of(path: Path) -> dict[int, tuple[np.ndarray, ...]]:
    """step -> (positions, velocities, labels) of every complete frame, read with plain h5py."""
    out = {}
    with h5py.File(path, "r") as f:
        g = f["frames"]
        steps = g["step"][()]
        for k, s in enumerate(steps):
            if s < 0:
                break
            out[int(s)] = (g["positions"][k], g["velocities"][k], g["labels"][k])
    return out


def check_file(path: Path, ref: dict) -> dict:
    """What a kill left: opens, frames intact, checkpoint present (see the module docstring)."""
    from mfsim.io import open_run

    res = {
        "exists": path.exists(),
        "opens": False,
        "frames": 0,
        "frames_ok": False,
        "checkpoint": None,
    }
    if not res["exists"]:
        return res
    try:
        got = frames_of(path)
        res["opens"] = True
    except Exception as exc:  # noqa: BLE001 - any failure to read is what we count
        res["error"] = f"{type(exc).__name__}: {exc}"
        return res
    res["frames"] = len(got)
    res["frames_ok"] = all(
        s in ref and all(np.array_equal(a, b) for a, b in zip(arrs, ref[s]))
        for s, arrs in got.items()
    )
    with open_run(path) as run:
        steps = run.checkpoint_steps()
        res["checkpoint"] = steps[0] if steps else None
    return res


def kill_at(
    cmd: list[str], out: Path, delay: float, wait_for_file: bool, env: dict, cwd: Path
) -> tuple[float, int]:
    """Start cmd, SIGKILL it ``delay`` s later (counted from the file's appearance if
    wait_for_file); returns (seconds it ran, return code)."""
    t0 = time.perf_counter()
    p = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, env=env, cwd=cwd)
    if wait_for_file:
        while not out.exists() and p.poll() is None and time.perf_counter() - t0 < 120:
            time.sleep(0.002)
    deadline = time.perf_counter() + delay
    while p.poll() is None and time.perf_counter() < deadline:
        time.sleep(0.001)
    if p.poll() is None:
        p.send_signal(signal.SIGKILL)
    p.wait()
    p.stderr.close()
    return time.perf_counter() - t0, p.returncode


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--kills", type=int, default=100, help="trials (each has 1-3 kills)")
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--steps", type=int, default=300)
    ap.add_argument("--order", choices=["parallel", "sequential"], default="parallel")
    ap.add_argument("--top", type=float, default=8.0, help="height of the heavy layer")
    ap.add_argument("--workdir", type=Path, default=None)
    ap.add_argument("--json", type=Path, default=None)
    args = ap.parse_args()

    work = args.workdir or Path(tempfile.mkdtemp(prefix="mfsim-kill-"))
    work.mkdir(parents=True, exist_ok=True)
    env = dict(os.environ)
    env.setdefault("NUMBA_CACHE_DIR", str(work / "numba-cache"))
    scene = work / "scene.toml"
    scene.write_text(SCENE.format(steps=args.steps, top=args.top, order=args.order))
    ref_path = work / "ref.h5"

    print(f"workdir {work}")
    subprocess.run(
        mfsim("run", str(scene), "-o", str(ref_path), "-q", "--overwrite"),
        check=True,
        env=env,
        cwd=work,
    )  # compiles into the cache
    # time the phases of an uninterrupted run (twice; the faster): start-up until the file
    # appears, then stepping
    t_file, t_loop = 1e9, 1e9
    for _ in range(2):
        ref_path.unlink()
        t0 = time.perf_counter()
        p = subprocess.Popen(
            mfsim("run", str(scene), "-o", str(ref_path), "-q"), env=env, cwd=work
        )
        while not ref_path.exists() and p.poll() is None:
            time.sleep(0.002)
        tf = time.perf_counter() - t0
        p.wait()
        t_file, t_loop = min(t_file, tf), min(t_loop, time.perf_counter() - t0 - tf)
    t_run = t_file + t_loop
    ref = frames_of(ref_path)
    with h5py.File(ref_path, "r") as f:
        n = int(f.attrs["n_particles"])
    print(
        f"reference: {n} particles, {args.steps} steps, {len(ref)} frames; an uninterrupted "
        f"run takes {t_run:.2f} s, {t_file:.2f} s of it before the output file appears"
    )

    rng = random.Random(args.seed)
    tally = {
        "trials": 0,
        "kills": 0,
        "no_file_yet": 0,
        "opens_ok": 0,
        "frames_intact": 0,
        "checkpoint_present": 0,
        "resumes": 0,
        "resumes_bit_identical": 0,
        "leftover_temp_files": 0,
        "failures": [],
    }
    out = work / "trial.h5"
    for trial in range(args.kills):
        out.unlink(missing_ok=True)
        for p in work.glob(".trial.h5.*"):
            p.unlink()
        tally["trials"] += 1
        notes = []
        cmd = mfsim("run", str(scene), "-o", str(out), "-q")
        for kill in range(3):
            whole = rng.random() < 0.25
            delay = rng.uniform(0.0, t_run if whole else 0.9 * t_loop)
            ran, rc = kill_at(cmd, out, delay, wait_for_file=not whole, env=env, cwd=work)
            if rc != -signal.SIGKILL:
                notes.append(f"finished before the kill (rc {rc})")
                break
            tally["kills"] += 1
            res = check_file(out, ref)
            if not res["exists"]:
                tally["no_file_yet"] += 1
                notes.append(f"kill {kill + 1} at {ran:.2f} s: no file yet")
            else:
                tally["opens_ok"] += res["opens"]
                tally["frames_intact"] += res["opens"] and res["frames_ok"]
                tally["checkpoint_present"] += res["checkpoint"] is not None
                notes.append(
                    f"kill {kill + 1} at {ran:.2f} s: {res['frames']} frames, "
                    f"checkpoint {res['checkpoint']}"
                    + ("" if res["opens"] and res["frames_ok"] else " BAD")
                )
                if not (res["opens"] and res["frames_ok"] and res["checkpoint"] is not None):
                    tally["failures"].append({"trial": trial, "kill": kill, **res})
            if rng.random() < 0.5:
                break
            cmd = (
                mfsim("resume", str(out), "-q")
                if out.exists()
                else mfsim("run", str(scene), "-o", str(out), "-q", "--resume")
            )
        # finish the run
        cmd = (
            mfsim("resume", str(out), "-q")
            if out.exists()
            else mfsim("run", str(scene), "-o", str(out), "-q", "--resume")
        )
        p = subprocess.run(cmd, capture_output=True, text=True, env=env, cwd=work)
        tally["resumes"] += 1
        same = False
        if p.returncode == 0:
            got = frames_of(out)
            same = got.keys() == ref.keys() and all(
                all(np.array_equal(a, b) for a, b in zip(got[s], ref[s])) for s in ref
            )
        tally["resumes_bit_identical"] += same
        leftovers = list(work.glob(".trial.h5.*"))
        tally["leftover_temp_files"] += len(leftovers)
        if not same:
            tally["failures"].append(
                {"trial": trial, "resume_rc": p.returncode, "stderr": p.stderr[-500:]}
            )
        print(
            f"trial {trial:3d}: {'; '.join(notes)}; resumed: "
            f"{'bit-identical' if same else 'DIFFERENT rc=' + str(p.returncode)}",
            flush=True,
        )

    print()
    print(
        f"trials {tally['trials']}, kills {tally['kills']} "
        f"({tally['no_file_yet']} before the output file existed)"
    )
    with_file = tally["kills"] - tally["no_file_yet"]
    print(f"  file opens with h5py:       {tally['opens_ok']} / {with_file}")
    print(f"  completed frames intact:    {tally['frames_intact']} / {with_file}")
    print(f"  valid checkpoint present:   {tally['checkpoint_present']} / {with_file}")
    print(
        f"  resumed to the end, frames bit-identical to the uninterrupted run: "
        f"{tally['resumes_bit_identical']} / {tally['resumes']}"
    )
    print(
        f"  temporary files left behind (killed while creating the file): "
        f"{tally['leftover_temp_files']}"
    )
    if args.json:
        args.json.write_text(json.dumps(tally, indent=2))
    ok = (
        tally["opens_ok"] == with_file == tally["frames_intact"] == tally["checkpoint_present"]
        and tally["resumes_bit_identical"] == tally["resumes"]
    )
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
