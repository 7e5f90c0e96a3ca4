#!/usr/bin/env python
"""Peer runner: SPlisHSPlasH (DFSPH, C++/OpenMP) on its dam break scene, for bench_run.py.

Runs SPlisHSPlasH's ``splash`` (the pySPlisHSPlasH wheel's command-line simulator, no GUI) on a
copy of the ``DamBreakModel.json`` scene that ships in the wheel, with ``particleRadius`` (and
the fluid block's depth) chosen so the fluid particle count is close to a target, and reads the
number of steps, the stepping time and the DFSPH iteration counts from the timing summary it
prints when it exits. Each run is its own process; its CPU time (from the kernel, while it
steps) is reported against wall time so a busy machine shows.

    python scripts/splash_peer.py --particles 100000 --threads 1 2 --time 0.1
    python scripts/splash_peer.py --particles 10000 100000 --threads 1 2 --json peer.json
    python scripts/splash_peer.py --dam-break                 # Martin & Moyce front (2D)

From Python (what scripts/bench_run.py calls)::

    from splash_peer import find_splash, run_splash
    if find_splash() is not None:
        row = run_splash(particles=88740, threads=2, sim_time=0.1, workdir=Path("peer"))
        row["particle_steps_per_second"]

Setting up the peer (optional, benchmark only; not needed by the tests or CI)
------------------------------------------------------------------------------
Checked with Python 3.11.7 (pyenv) on x86_64 Debian::

    python3.11 -m venv --copies ~/.venvs/splash           # --copies: see (2)
    ~/.venvs/splash/bin/pip install pysplishsplash==2.19.0   # cp311 x86_64 wheel
    ls /usr/lib/x86_64-linux-gnu/libGLdispatch.so.0       # else: apt-get install libglvnd0
    LD_PRELOAD=/usr/lib/x86_64-linux-gnu/libGLdispatch.so.0 OMP_NUM_THREADS=2 \\
        ~/.venvs/splash/bin/splash --no-gui --no-initial-pause --stopAt 0.1 \\
        --output-dir "$PWD/peer/out" "$PWD/peer/DamBreakModel.json"

(``pip install mfsim[peer]`` names the same wheel, but the tricks below are still needed, so a
separate venv is the simple way.) What this script works around:

1. ``import pysplishsplash`` segfaults (exit 139) unless ``LD_PRELOAD`` names the system
   ``libGLdispatch.so.0`` (Debian package ``libglvnd0``): the wheel bundles its own copy
   (``pysplishsplash.libs/libGLdispatch-*.so``) and the two clash. :func:`find_ld_preload`
   finds the system one; apt is not available in CI, so this path is benchmark-only.
2. ``splash`` looks for ``resources/`` (GUI shaders and fonts, the emitter boundary meshes)
   next to the *real* interpreter (``/proc/self/exe``), and pip puts it in the venv's
   ``bin/``; a default venv's ``bin/python`` is a symlink to the base interpreter, so it looks
   in the base Python's folder. Hence ``--copies``. (Measured: the headless dam-break runs
   of this script do not touch ``resources/`` and also run from the base interpreter; the GUI
   and scenes with emitters need it.) The scenes (``data/Scenes``) are found next to it too.
3. A relative scene path is resolved against the interpreter's folder, not the working
   directory (so it crashes or loads the wrong file): always pass an absolute path. Relative
   ``geometryFile`` entries inside the scene are resolved against the scene's folder, so the
   copied scene gets absolute paths.
4. The scene loader's ``simulator.py`` imports ``tkinter`` even with ``--no-gui``: the base
   Python must have tkinter (pyenv's 3.11.7 has).

Where :func:`find_splash` looks: ``$MFSIM_SPLASH`` (the ``splash`` script, or a venv folder),
else ``splash`` on ``PATH``, else next to the running interpreter, else
``~/.venvs/splash/bin/splash``. ``$MFSIM_SPLASH_PRELOAD``
overrides the libGLdispatch path.

What is measured (see docs/peer_splishsplash.md)
------------------------------------------------
* ``steps``: SPlisHSPlasH times each step as ``SimStep`` and prints the average and the sum at
  exit; steps = sum / average (cross-checked against its ``Time step size`` counter: total /
  average). ``sim_seconds`` is that counter's total (the sum of the adaptive time steps; the
  run stops at the first step that passes ``--stopAt``, so it overshoots by < one step).
* ``seconds``: the ``SimStep`` time sum (wall clock around each time step: neighbour search,
  DFSPH divergence and pressure solves, viscosity, advection). It excludes start-up (scene
  loading, particle seeding, the boundary volume map, which is built once per radius and then
  cached in ``workdir/Cache``) and export (none is enabled).
* ``cpu_over_wall``: process CPU time over wall time while it steps (from the last start-up
  line of its log to the first line of its exit summary, read from /proc/PID/stat);
  ``process_cpu_over_wall``: the child's rusage over the whole process's wall time. libgomp
  threads spin while they wait, so cpu/wall near the thread count means the cores were ours,
  not that the threads were busy.
* Boundaries are SPlisHSPlasH's volume maps (Bender et al. 2019, ``boundaryHandlingMethod``
  2): no boundary particles, ``boundary_particles`` is 0.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import platform
import re
import shlex
import shutil
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
SCENE_NAME = "DamBreakModel.json"
DEFAULT_VENVS = (Path.home() / ".venvs" / "splash",)
PRELOAD_CANDIDATES = (
    "/usr/lib/x86_64-linux-gnu/libGLdispatch.so.0",
    "/lib/x86_64-linux-gnu/libGLdispatch.so.0",
    "/usr/lib64/libGLdispatch.so.0",
    "/usr/lib/libGLdispatch.so.0",
)
SETUP_HINT = (
    "python3.11 -m venv --copies ~/.venvs/splash && "
    "~/.venvs/splash/bin/pip install pysplishsplash==2.19.0"
)
#: the tank of DamBreakModel.json (UnitBox scaled 4 x 3 x 1.5, centred at y = 1.5): its inner
#: z extent is [-0.75, 0.75]; a fluid block deeper than this would not fit
TANK_DEPTH = 1.5
_CLK_TCK = os.sysconf("SC_CLK_TCK") if hasattr(os, "sysconf") else 100


# ----------------------------------------------------------------------------- locating
def _interpreter_of(script: Path) -> Path | None:
    """The interpreter named by a script's ``#!`` line (None if it has none)."""
    try:
        with open(script, "rb") as fh:
            first = fh.readline(4096)
    except OSError:
        return None
    if not first.startswith(b"#!"):
        return None
    parts = first[2:].decode(errors="replace").split()
    if not parts:
        return None
    if Path(parts[0]).name == "env" and len(parts) > 1:
        found = shutil.which(parts[1])
        return Path(found) if found else None
    return Path(parts[0])


def splash_problem(path: Path) -> str | None:
    """Why ``path`` is not a usable ``splash`` (one line), or None if it is."""
    path = Path(path)
    if not path.is_file():
        return f"{path} does not exist"
    try:
        head = path.read_bytes()[:4096]
    except OSError as exc:
        return f"{path} cannot be read ({exc})"
    if b"pySPlisHSPlasH" not in head:
        return f"{path} is not pySPlisHSPlasH's splash script"
    interp = _interpreter_of(path)
    if interp is None or not interp.exists():
        return f"{path}: its interpreter {interp} is missing"
    if _data_dir(path) is None:
        return f"{path}: no data/Scenes/{SCENE_NAME} next to it or its interpreter"
    return None


def _candidates() -> list[Path]:
    out: list[Path] = []
    env = os.environ.get("MFSIM_SPLASH")
    if env:
        p = Path(env).expanduser()
        out.append(p / "bin" / "splash" if p.is_dir() else p)
        return out  # an explicit choice: nothing else is tried
    which = shutil.which("splash")
    if which:
        out.append(Path(which))
    out.append(Path(sys.executable).parent / "splash")  # pip install mfsim[peer] into this venv
    out += [v / "bin" / "splash" for v in DEFAULT_VENVS]
    return out


def find_splash() -> Path | None:
    """A usable ``splash`` executable ($MFSIM_SPLASH, else on PATH, else a default venv), or
    None. It also needs :func:`find_ld_preload`; :func:`setup_problem` says what is missing."""
    for cand in _candidates():
        if splash_problem(cand) is None:
            return cand
    return None


def find_ld_preload() -> str | None:
    """The system ``libGLdispatch.so.0`` that must be in LD_PRELOAD (None if not found)."""
    env = os.environ.get("MFSIM_SPLASH_PRELOAD")
    if env:
        return env if Path(env).is_file() else None
    for cand in PRELOAD_CANDIDATES:
        if Path(cand).is_file():
            return cand
    try:
        out = subprocess.run(["ldconfig", "-p"], capture_output=True, text=True, timeout=10).stdout
    except (OSError, subprocess.SubprocessError):
        return None
    for line in out.splitlines():
        if "libGLdispatch.so.0" in line and "=>" in line and "x86-64" in line:
            return line.split("=>")[-1].strip()
    return None


def setup_problem() -> str | None:
    """One line saying why the peer cannot run here, or None if it can."""
    splash = find_splash()
    if splash is None:
        tried = "; ".join(f"{c}: {splash_problem(c)}" for c in _candidates())
        return f"SPlisHSPlasH's splash not found or unusable ({tried}); set up with: {SETUP_HINT}"
    if find_ld_preload() is None:
        return (
            "system libGLdispatch.so.0 not found (importing pysplishsplash segfaults without "
            "it in LD_PRELOAD): apt-get install libglvnd0, or set MFSIM_SPLASH_PRELOAD"
        )
    return None


def _data_dir(splash: Path) -> Path | None:
    interp = _interpreter_of(splash)
    dirs = [Path(splash).parent]
    if interp is not None:
        dirs = [Path(os.path.realpath(interp)).parent, interp.parent] + dirs
    for d in dirs:
        if (d / "data" / "Scenes" / SCENE_NAME).is_file():
            return d / "data"
    return None


def data_dir(splash: Path) -> Path:
    """The wheel's ``data/`` folder (Scenes, models): pip puts it in the venv's ``bin/``."""
    d = _data_dir(splash)
    if d is None:
        raise RuntimeError(f"{splash}: the wheel's data/Scenes/{SCENE_NAME} was not found")
    return d


def resources_ok(splash: Path) -> bool:
    """Whether ``resources/`` is next to splash's *real* interpreter, where splash looks for it
    (only the GUI and emitter scenes need it; a venv made without --copies fails this)."""
    interp = _interpreter_of(splash)
    return interp is not None and (Path(os.path.realpath(interp)).parent / "resources").is_dir()


def splash_env(threads: int, preload: str | None = None) -> dict:
    """Environment for a splash run: OMP_NUM_THREADS and LD_PRELOAD set."""
    env = os.environ.copy()
    env["OMP_NUM_THREADS"] = str(int(threads))
    preload = preload or find_ld_preload()
    if preload:
        old = env.get("LD_PRELOAD", "")
        env["LD_PRELOAD"] = preload if not old else f"{preload}:{old}"
    return env


# ----------------------------------------------------------------------------- scene
def block_counts(particles: int, fit_tank: bool = True) -> tuple[int, int]:
    """(n, nz): a fluid block of n x n x nz particles (n along x and y, which keep the scene's
    1 x 1 block, nz along its depth) with n^2 nz closest to ``particles`` (``fit_tank``: and
    the block no deeper than 95 % of the tank)."""
    if particles < 1:
        raise ValueError("particles must be >= 1")
    c = particles ** (1.0 / 3.0)
    best = None
    for n in {max(1, math.floor(c)), max(1, math.ceil(c))}:
        nz = max(1, round(particles / (n * n)))
        if fit_tank:
            # the block (nz + 1) * 2r deep, r = 1 / (2 (n + 1)), must fit the tank
            nz = min(nz, max(1, math.floor(TANK_DEPTH * 0.95 * (n + 1)) - 1))
        key = (abs(n * n * nz - particles), abs(nz - n))
        if best is None or key < best[0]:
            best = (key, n, nz)
    return best[1], best[2]


def _absolute_geometry(scene: dict, scenes_dir: Path) -> None:
    for body in scene.get("RigidBodies", []):
        g = body.get("geometryFile")
        if g and not os.path.isabs(g):
            body["geometryFile"] = os.path.normpath(str(scenes_dir / g))


def no_export(cfg: dict) -> None:
    """Turn off every file export of a SPlisHSPlasH scene's ``Configuration`` (in place)."""
    for key in (
        "enablePartioExport",
        "enableVTKExport",
        "enableRigidBodyExport",
        "enableRigidBodyOBJExport",
        "enableRigidBodyPLYExport",
        "enableRigidBodyVTKExport",
        "enableStateExport",
        "enableAsyncExport",
    ):
        cfg[key] = False


def bench_scene(particles: int, splash: Path) -> tuple[dict, dict]:
    """DamBreakModel.json edited for ~``particles`` fluid particles, no export.
    Returns (scene, info) with info: radius, the block's n x n x nz and the expected count."""
    scenes = data_dir(splash) / "Scenes"
    scene = json.loads((scenes / SCENE_NAME).read_text())
    _absolute_geometry(scene, scenes)
    n, nz = block_counts(particles)
    r = 1.0 / (2.0 * (n + 1))
    cfg = scene["Configuration"]
    cfg["particleRadius"] = r
    cfg["pause"] = False
    no_export(cfg)
    (blk,) = scene["FluidBlocks"]
    blk["start"] = [-0.5, 0.0, -(nz + 1) * r]
    blk["end"] = [0.5, 1.0, (nz + 1) * r]
    return scene, {"particle_radius": r, "block": [n, n, nz], "expected_particles": n * n * nz}


# ----------------------------------------------------------------------------- running
def _machine_busy() -> float | None:
    """Seconds of CPU time all processes of the machine have used (from /proc/stat)."""
    try:
        with open("/proc/stat", "rb") as fh:
            f = fh.readline().split()
        user, nice, system, _idle, _iowait, irq, softirq, steal = (int(v) for v in f[1:9])
        return (user + nice + system + irq + softirq + steal) / _CLK_TCK
    except (OSError, IndexError, ValueError):
        return None


def _proc_cpu(pid: int) -> float | None:
    """utime + stime of a live process (all its threads), in seconds."""
    try:
        with open(f"/proc/{pid}/stat", "rb") as fh:
            fields = fh.read().rsplit(b")", 1)[1].split()
        return (int(fields[11]) + int(fields[12])) / _CLK_TCK
    except (OSError, IndexError, ValueError):
        return None


_END_MARK = re.compile(r"^(Sum of emitted particles|Average time: |Time sum: )")
_NUM = r"([-+0-9.eEinfa]+)"


def parse_log(text: str) -> dict:
    """The numbers splash prints: version, particle counts, and its exit summary (Timing:
    average and sum of each timer in ms; Counting: average and total of each counter)."""
    out: dict = {"avg_ms": {}, "sum_ms": {}, "count_avg": {}, "count_total": {}}
    pats = {
        "avg_ms": re.compile(rf"^Average time: (.+): {_NUM} ms$"),
        "sum_ms": re.compile(rf"^Time sum: (.+): {_NUM} ms$"),
        "count_avg": re.compile(rf"^Average number: (.+): {_NUM}$"),
        "count_total": re.compile(rf"^Total number: (.+): {_NUM}$"),
    }
    for line in text.splitlines():
        line = line.strip()
        m = re.match(r"^SPlisHSPlasH version: (\S+)", line)
        if m:
            out["version"] = m.group(1)
        m = re.match(r"^Number of fluid particles: (\d+)", line)
        if m:
            out["fluid_particles"] = int(m.group(1))
        m = re.match(r"^Number of boundary particles: (\d+)", line)
        if m:
            out["boundary_particles"] = int(m.group(1))
        if line.startswith(("Load volume map", "Loaded cached")):
            out["cache_hit"] = True
        if line.startswith("Generate volume map"):
            out["cache_hit"] = False
        for key, pat in pats.items():
            m = pat.match(line)
            if m:
                out[key][m.group(1)] = float(m.group(2))
    return out


def _launch(cmd: list[str], env: dict, cwd: Path, timeout: float) -> dict:
    """Run cmd, stamping each output line with wall time and the process's CPU time.
    Returns text, rc, wall, rusage cpu, peak RSS and the start-up / stepping split."""
    t0 = time.perf_counter()
    p = subprocess.Popen(
        cmd,
        env=env,
        cwd=cwd,
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        stdin=subprocess.DEVNULL,
    )
    killed = threading.Event()

    def _kill():
        killed.set()
        try:
            p.kill()
        except OSError:
            pass

    timer = threading.Timer(timeout, _kill)
    timer.start()
    lines: list[tuple[float, float | None, float | None, str]] = []
    try:
        for raw in iter(p.stdout.readline, b""):
            lines.append(
                (
                    time.perf_counter() - t0,
                    _proc_cpu(p.pid),
                    _machine_busy(),
                    raw.decode(errors="replace").rstrip("\n"),
                )
            )
    finally:
        p.stdout.close()
        _, status, ru = os.wait4(p.pid, 0)
        wall = time.perf_counter() - t0
        timer.cancel()
    p.returncode = os.waitstatus_to_exitcode(status)
    # start of stepping: the last line before the exit summary; end: the summary's first line
    end_i = next((i for i, (*_, s) in enumerate(lines) if _END_MARK.match(s.strip())), None)
    split = {}
    if end_i is not None and end_i > 0:
        (ta, ca, ma, _), (tb, cb, mb, _) = lines[end_i - 1], lines[end_i]
        split = {
            "startup_seconds": ta,
            "loop_seconds": tb - ta,
            "loop_cpu_seconds": (cb - ca) if (ca is not None and cb is not None) else None,
        }
        if split["loop_cpu_seconds"] is not None and ma is not None and mb is not None and tb > ta:
            # cores kept busy by everything else on the machine while splash stepped
            split["other_cores_busy"] = max(0.0, (mb - ma) - split["loop_cpu_seconds"]) / (tb - ta)
    return {
        "text": "\n".join(s for *_, s in lines),
        "rc": p.returncode,
        "timed_out": killed.is_set(),
        "wall": wall,
        "cpu": ru.ru_utime + ru.ru_stime,
        "peak_rss_mb": ru.ru_maxrss / 1024.0,
        **split,
    }


def _tail(text: str, n: int = 3) -> str:
    lines = [s for s in text.splitlines() if s.strip()]
    return " | ".join(lines[-n:]) if lines else "(no output)"


def run_scene(
    scene: dict, threads: int, sim_time: float, workdir: Path, tag: str, timeout: float = 900.0
) -> tuple[dict, dict, str]:
    """Write ``scene`` to workdir/<tag>.json and run splash on it to ``sim_time``.
    Returns (process facts, parsed log, command string). Raises RuntimeError on failure."""
    problem = setup_problem()
    if problem:
        raise RuntimeError(problem)
    splash = find_splash()
    preload = find_ld_preload()
    workdir = Path(workdir).resolve()
    workdir.mkdir(parents=True, exist_ok=True)
    scene_path = workdir / f"{tag}.json"
    scene_path.write_text(json.dumps(scene, indent=1))
    out_dir = workdir / f"out_{tag}_t{threads}"
    cmd = [
        str(splash),
        "--no-gui",
        "--no-initial-pause",
        "--stopAt",
        repr(float(sim_time)),
        "--output-dir",
        str(out_dir),
        str(scene_path),
    ]
    command = f"LD_PRELOAD={preload} OMP_NUM_THREADS={int(threads)} " + " ".join(
        shlex.quote(c) for c in cmd
    )
    res = _launch(cmd, splash_env(threads, preload), workdir, timeout)
    if res["timed_out"]:
        raise RuntimeError(f"splash ran past {timeout:.0f} s and was killed: {command}")
    if res["rc"] != 0:
        why = "segfault (is LD_PRELOAD right?)" if res["rc"] == -11 else f"exit {res['rc']}"
        raise RuntimeError(f"splash failed ({why}): {_tail(res['text'])}")
    log = parse_log(res["text"])
    # the log file also has splash's debug lines; "Particle in boundary." means a particle
    # got inside a wall (a sign of a bad start or too long a step)
    try:
        debug = (out_dir / "log" / "SPH_log.txt").read_text(errors="replace")
        log["particle_in_boundary_warnings"] = debug.count("Particle in boundary")
    except OSError:
        log["particle_in_boundary_warnings"] = None
    if log.get("fluid_particles") == 0:
        raise RuntimeError(f"splash seeded no fluid particles from {scene_path}")
    if "SimStep" not in log["sum_ms"] or "SimStep" not in log["avg_ms"]:
        raise RuntimeError(f"splash printed no SimStep timing: {_tail(res['text'])}")
    return res, log, command


def step_counts(log: dict) -> tuple[int, int | None]:
    """Steps of a run from its parsed log (:func:`parse_log`): SimStep's sum / average, and
    the ``Time step size`` counter's total / average (None when it is missing)."""
    s, a = log["sum_ms"]["SimStep"], log["avg_ms"]["SimStep"]
    steps = int(round(s / a)) if a > 0 else 0
    cnt = None
    ca, ct = log["count_avg"].get("Time step size"), log["count_total"].get("Time step size")
    if ca and ct:
        cnt = int(round(ct / ca))
    return steps, cnt


def run_splash(
    particles: int, threads: int, sim_time: float, workdir: Path, timeout: float = 900.0
) -> dict:
    """Run SPlisHSPlasH's DFSPH dam break (3D) with ~``particles`` fluid particles on
    ``threads`` OpenMP threads for ``sim_time`` simulated seconds, in ``workdir`` (the edited
    scene, the boundary volume-map cache and splash's log go there; reuse one workdir so the
    cache is reused). Returns a dict (keys: see the module docstring and docs/
    peer_splishsplash.md); raises RuntimeError with a one-line reason if splash is missing or
    fails."""
    problem = setup_problem()
    if problem:
        raise RuntimeError(problem)
    splash = find_splash()
    scene, info = bench_scene(int(particles), splash)
    tag = f"dambreak_{info['expected_particles']}"
    res, log, command = run_scene(scene, threads, sim_time, workdir, tag, timeout)
    steps, steps_counter = step_counts(log)
    seconds = log["sum_ms"]["SimStep"] / 1000.0
    n = log.get("fluid_particles", info["expected_particles"])
    phases = {k: v / 1000.0 / max(steps, 1) for k, v in log["sum_ms"].items() if k != "SimStep"}
    loop = res.get("loop_seconds")
    loop_cpu = res.get("loop_cpu_seconds")
    return {
        "code": f"SPlisHSPlasH {log.get('version', '?')}",
        "method": "DFSPH",
        "scene": "DamBreakModel (3D), block n x n x nz",
        "dimensions": 3,
        "particles_requested": int(particles),
        "particles": n,
        "fluid_particles": n,
        "boundary_particles": log.get("boundary_particles", 0),
        "boundary_handling": "volume maps (Bender et al. 2019): no boundary particles"
        if "boundary_particles" not in log
        else "boundary particles (Akinci et al. 2012)",
        "particle_radius": info["particle_radius"],
        "block": info["block"],
        "threads": int(threads),
        "steps": steps,
        "steps_from_dt_counter": steps_counter,
        "sim_seconds": log["count_total"].get("Time step size"),
        "mean_dt": log["count_avg"].get("Time step size"),
        "seconds": seconds,
        "seconds_per_step": seconds / max(steps, 1),
        "particle_steps_per_second": n * steps / seconds if seconds > 0 else float("nan"),
        "pressure_iterations_per_step": log["count_avg"].get("DFSPH - iterations"),
        "divergence_iterations_per_step": log["count_avg"].get("DFSPH - iterationsV"),
        "phase_seconds_per_step": phases,
        "startup_seconds": res.get("startup_seconds"),
        "loop_seconds": loop,
        "process_seconds": res["wall"],
        "cpu_over_wall": (loop_cpu / loop) if (loop and loop_cpu is not None) else None,
        "other_cores_busy": res.get("other_cores_busy"),
        "process_cpu_seconds": res["cpu"],
        "process_cpu_over_wall": res["cpu"] / res["wall"],
        "volume_map_cached": log.get("cache_hit"),
        "particle_in_boundary_warnings": log.get("particle_in_boundary_warnings"),
        "peak_rss_mb": res["peak_rss_mb"],
        "command": command,
    }


# ----------------------------------------------------------------------------- dam break
#: Martin & Moyce's (1952) wider column, 2.25 in: the physical scale both codes are put at
MARTIN_MOYCE_A = 0.05715


def read_vtk_points(path: Path):
    """Positions (n, 3) from one of splash's legacy binary VTK particle files (big-endian)."""
    import numpy as np

    data = Path(path).read_bytes()
    i = data.index(b"POINTS ")
    j = data.index(b"\n", i)
    _, n, kind = data[i:j].split()
    dtype = ">f8" if kind == b"double" else ">f4"
    n = int(n)
    return np.frombuffer(data, dtype=dtype, count=3 * n, offset=j + 1).reshape(n, 3).astype(float)


def dam_break_scene(
    columns: int,
    splash: Path,
    a: float = MARTIN_MOYCE_A,
    viscosity: float = 1.0e-6,
    fps: float = 200.0,
    boundary_viscosity: float = 0.0,
) -> tuple[dict, dict]:
    """A 2D Martin & Moyce column for splash: width a, height 2a, ``columns`` particles across
    (2 columns up), particles in [0, a] x [0, 2a], in a 6a x 3a tank whose walls are 2r beyond
    (x = -2r, y = -2r), water
    (density 1000, kinematic viscosity ``viscosity``; ``boundary_viscosity`` > 0 adds wall
    friction, 0 leaves the walls free-slip as in the shipped scenes), g = 9.81, VTK export at
    ``fps``.
    Returns (scene, info)."""
    scenes = data_dir(splash) / "Scenes"
    base = json.loads((scenes / SCENE_NAME).read_text())
    r = a / (2.0 * columns)
    cfg = dict(base["Configuration"])
    # the shipped scene's largest step (5 ms at r = 25 mm) in units of sqrt(r / g): at r ~ 1 mm
    # 5 ms is too long for the first steps (the column at rest, CFL not yet limiting): DFSPH
    # then hits maxIterations and the column blows up
    dt_max = float(cfg.get("cflMaxTimeStepSize", 0.005)) * math.sqrt(r / 0.025)
    cfg.update(
        {
            "particleRadius": r,
            "sim2D": True,
            "pause": False,
            "gravitation": [0, -9.81, 0],
            "timeStepSize": 0.2 * dt_max,
            "cflMaxTimeStepSize": dt_max,
            "particleAttributes": "velocity",
        }
    )
    no_export(cfg)
    cfg.update({"enableVTKExport": True, "dataExportFPS": fps})
    L, H = 6.0 * a, 3.0 * a
    scene = {
        "Configuration": cfg,
        "Materials": [
            {
                "id": "Fluid",
                "density0": 1000,
                "viscosityMethod": 1,
                "Standard viscosity": {
                    "viscosity": viscosity,
                    "viscosityBoundary": boundary_viscosity,
                },
            }
        ],
        "RigidBodies": [
            {
                "geometryFile": str(data_dir(splash) / "models" / "UnitBox.obj"),
                "translation": [0.5 * L - 2 * r, 0.5 * H - 2 * r, 0.0],
                "rotationAxis": [1, 0, 0],
                "rotationAngle": 0,
                "scale": [L, H, L],
                "color": [0.1, 0.4, 0.6, 1.0],
                "isDynamic": False,
                "isWall": True,
                "mapInvert": True,
                "mapThickness": 0.0,
                "mapResolution": [60, 30, 4],
            }
        ],
        # splash seeds a block's particles from min + 2r in steps of 2r, round(len / 2r) - 1 of
        # them: with the block one radius larger on each side the particles fill [0, a] x [0, 2a]
        # (its z extent only has to hold one particle: 2D uses one layer at z = 0). The tank's
        # mesh is 2r further out (the first particle centres 3r from it), as in splash's own
        # scenes: a lattice seeded r from a volume-map wall blows up (see the docs)
        "FluidBlocks": [
            {
                "denseMode": 0,
                "start": [-r, -r, -0.5 * a],
                "end": [a + r, 2 * a + r, 0.5 * a],
                "translation": [0, 0, 0],
                "scale": [1, 1, 1],
            }
        ],
    }
    return scene, {
        "particle_radius": r,
        "block": [columns, 2 * columns],
        "expected_particles": 2 * columns * columns,
        "a": a,
        "fps": fps,
    }


def dam_break_front(
    columns: int = 23,
    threads: int = 1,
    workdir: Path | None = None,
    a: float = MARTIN_MOYCE_A,
    viscosity: float = 1.0e-6,
    t_star_end: float = 3.5,
    fps: float | None = None,
    boundary_viscosity: float = 0.0,
    timeout: float = 900.0,
) -> dict:
    """SPlisHSPlasH's DFSPH on the Martin & Moyce dam break in 2D (see :func:`dam_break_scene`)
    to T = t sqrt(2 g / a) = ``t_star_end``; the surge front Z = x / a at each exported frame
    (:func:`mfsim.validation.measure.front_position`: the 3rd-largest x of the particles within
    two support radii, 8 r, of the floor, plus one radius) against
    :data:`mfsim.validation.cases.MARTIN_MOYCE`. Returns speed (wall seconds of stepping per
    simulated second) and error (RMS and last point) with the curves."""
    import numpy as np

    if str(ROOT) not in sys.path:
        sys.path.insert(0, str(ROOT))
    from mfsim.validation import measure as M
    from mfsim.validation.cases import MARTIN_MOYCE

    problem = setup_problem()
    if problem:
        raise RuntimeError(problem)
    splash = find_splash()
    g = 9.81
    t_end = t_star_end / math.sqrt(2.0 * g / a)
    fps = fps or 40.0 / t_end  # ~40 frames over the run
    scene, info = dam_break_scene(columns, splash, a, viscosity, fps, boundary_viscosity)
    workdir = Path(workdir or tempfile.mkdtemp(prefix="splash-dam-"))
    tag = f"martin_moyce_{columns}"
    out_dir = Path(workdir).resolve() / f"out_{tag}_t{threads}"
    shutil.rmtree(out_dir / "vtk", ignore_errors=True)
    res, log, command = run_scene(scene, threads, t_end, workdir, tag, timeout)
    steps, _ = step_counts(log)
    seconds = log["sum_ms"]["SimStep"] / 1000.0
    sim_seconds = log["count_total"].get("Time step size")
    r = info["particle_radius"]
    frames = sorted(
        (out_dir / "vtk").glob("ParticleData_Fluid_*.vtk"),
        key=lambda p: int(p.stem.rsplit("_", 1)[1]),
    )
    if not frames:
        raise RuntimeError(f"splash wrote no VTK frames in {out_dir / 'vtk'}")
    T, Z = [], []
    for f in frames:
        k = int(f.stem.rsplit("_", 1)[1])
        # frame k is written after the first step that reaches (k - 1) / fps (< one dt late)
        t = (k - 1) / fps
        x = read_vtk_points(f)
        T.append(t * math.sqrt(2.0 * g / a))
        Z.append((M.front_position(x[:, :2], band=8.0 * r) + r) / a)
    T, Z = np.asarray(T), np.asarray(Z)
    zi = np.interp(MARTIN_MOYCE[:, 0], T, Z)
    err = zi - MARTIN_MOYCE[:, 1]
    n = log.get("fluid_particles", info["expected_particles"])
    return {
        "code": f"SPlisHSPlasH {log.get('version', '?')} DFSPH",
        "case": "Martin & Moyce dam break, 2D, n^2 = 2",
        "a_m": a,
        "columns": columns,
        "particles": n,
        "particle_radius": r,
        "viscosity_m2_s": viscosity,
        "boundary_viscosity": boundary_viscosity,
        "threads": int(threads),
        "steps": steps,
        "seconds": seconds,
        "sim_seconds": sim_seconds,
        "wall_per_sim_second": seconds / sim_seconds if sim_seconds else float("nan"),
        "mean_dt": log["count_avg"].get("Time step size"),
        "pressure_iterations_per_step": log["count_avg"].get("DFSPH - iterations"),
        "cpu_over_wall": (res["loop_cpu_seconds"] / res["loop_seconds"])
        if res.get("loop_seconds") and res.get("loop_cpu_seconds") is not None
        else None,
        "other_cores_busy": res.get("other_cores_busy"),
        "particle_in_boundary_warnings": log.get("particle_in_boundary_warnings"),
        "front_rms": float(np.sqrt(np.mean(err**2))),
        "front_mean_error": float(np.mean(err)),
        "front_last": float(zi[-1]),
        "front_last_error": float(err[-1]),
        "T": T.tolist(),
        "Z": Z.tolist(),
        "Z_at_reference": zi.tolist(),
        "command": command,
    }


def mfsim_dam_break(size: float = 1.0, threads: int = 1, a: float = MARTIN_MOYCE_A) -> dict:
    """mfsim's own validation case (:func:`mfsim.validation.cases.dam_break`) in a fresh
    process on ``threads`` numba threads, with its time put in seconds for a column of width
    ``a`` metres: tau = sqrt(g_scene (a / a_scene) / 9.81) seconds per scene time unit."""
    code = (
        "import json, math, sys, numba\n"
        f"numba.set_num_threads({int(threads)})\n"
        "from mfsim.validation.cases import dam_break, MARTIN_MOYCE, load, scaled\n"
        "dam_break(size=0.5, t_star_end=0.5)  # compile or load every kernel, untimed\n"
        f"res = dam_break(size={float(size)!r})\n"
        f"base = scaled(load('dam_break_2d'), {float(size)!r})\n"
        "a = base['blocks'][0]['max'][0] - base['blocks'][0]['min'][0]\n"
        "g = abs(base['simulation']['gravity'][1])\n"
        "t_end = res.steps * res.extra['dt']\n"
        "rows = {r.quantity: r for r in res.rows}\n"
        "print(json.dumps({'n': res.n_particles, 'steps': res.steps, 'seconds': res.seconds,\n"
        "  'a_scene': a, 'g_scene': g, 't_end_scene': t_end, 'dt': res.extra['dt'],\n"
        "  'rms': rows['RMS of Z - Z_exp over 15 points'].measured,\n"
        "  'last': rows['front Z at T = 3.33'].measured,\n"
        "  'mean_error': float(sum(res.extra['error']) / len(res.extra['error'])),\n"
        "  'T': res.extra['T'], 'Z': res.extra['Z']}))\n"
    )
    env = os.environ.copy()
    env["NUMBA_NUM_THREADS"] = str(max(1, int(threads)))
    env["PYTHONPATH"] = str(ROOT) + os.pathsep + env.get("PYTHONPATH", "")
    import resource

    t0, m0 = time.perf_counter(), _machine_busy()
    r0 = resource.getrusage(resource.RUSAGE_CHILDREN)
    out = subprocess.run(
        [sys.executable, "-c", code], capture_output=True, text=True, env=env, cwd=ROOT
    )
    wall, m1 = time.perf_counter() - t0, _machine_busy()
    r1 = resource.getrusage(resource.RUSAGE_CHILDREN)
    child_cpu = (r1.ru_utime + r1.ru_stime) - (r0.ru_utime + r0.ru_stime)
    if out.returncode != 0:
        raise RuntimeError(f"mfsim dam break failed: {_tail(out.stderr)}")
    d = json.loads(out.stdout.strip().splitlines()[-1])
    tau = math.sqrt(d["g_scene"] * (a / d["a_scene"]) / 9.81)
    sim_seconds = d["t_end_scene"] * tau
    return {
        "code": "mfsim DDR",
        "case": "Martin & Moyce dam break, 2D, n^2 = 2",
        "a_m": a,
        "size": size,
        "particles": d["n"],
        "threads": int(threads),
        "steps": d["steps"],
        "seconds": d["seconds"],
        "sim_seconds": sim_seconds,
        "wall_per_sim_second": d["seconds"] / sim_seconds,
        "front_rms": d["rms"],
        "front_mean_error": d["mean_error"],
        "front_last": d["last"],
        "front_last_error": d["last"] - 4.11,
        "T": d["T"],
        "Z": d["Z"],
        "process_seconds": wall,
        # whole process (imports, warm-up run, the case): a busy-machine flag, not a measure
        "process_cpu_over_wall": child_cpu / wall,
        "other_cores_busy": max(0.0, (m1 - m0) - child_cpu) / wall if m0 and m1 else None,
        "command": f"NUMBA_NUM_THREADS={threads} python -c 'dam_break(size={size})'",
    }


def front_table(rows: list[dict]) -> str:
    head = [
        "code",
        "particles",
        "threads",
        "others",
        "steps",
        "sim s",
        "wall s",
        "wall s / sim s",
        "RMS Z - Z_exp (a)",
        "mean error (a)",
        "Z at T = 3.33 (4.11)",
    ]
    out = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for r in rows:
        out.append(
            "| "
            + " | ".join(
                [
                    r["code"],
                    f"{r['particles']}",
                    f"{r['threads']}",
                    f"{r['other_cores_busy']:.2f}"
                    if r.get("other_cores_busy") is not None
                    else "?",
                    f"{r['steps']}",
                    f"{r['sim_seconds']:.3g}",
                    f"{r['seconds']:.3g}",
                    f"{r['wall_per_sim_second']:.3g}",
                    f"{r['front_rms']:.3f}",
                    f"{r['front_mean_error']:+.3f}",
                    f"{r['front_last']:.2f}",
                ]
            )
            + " |"
        )
    return "\n".join(out)


# ----------------------------------------------------------------------------- CLI
def table(rows: list[dict]) -> str:
    head = [
        "code",
        "particles",
        "threads",
        "cpu/wall",
        "others",
        "steps",
        "sim s",
        "particle-steps/s",
        "s/step",
        "pressure it.",
        "startup s",
        "peak MB",
    ]
    out = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for r in rows:
        cpu = r.get("cpu_over_wall")
        out.append(
            "| "
            + " | ".join(
                [
                    r["code"] + " DFSPH",
                    f"{r['particles']}",
                    f"{r['threads']}",
                    f"{cpu:.2f}" if cpu is not None else "?",
                    f"{r['other_cores_busy']:.2f}"
                    if r.get("other_cores_busy") is not None
                    else "?",
                    f"{r['steps']}",
                    f"{r['sim_seconds']:.3g}",
                    f"{r['particle_steps_per_second']:.3g}",
                    f"{r['seconds_per_step']:.3g}",
                    f"{r['pressure_iterations_per_step']:.3g}",
                    f"{r['startup_seconds']:.1f}" if r.get("startup_seconds") is not None else "?",
                    f"{r['peak_rss_mb']:.0f}",
                ]
            )
            + " |"
        )
    return "\n".join(out)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--particles", type=int, nargs="+", default=[10_000, 100_000])
    ap.add_argument("--threads", type=int, nargs="+", default=[1, 2])
    ap.add_argument("--time", type=float, default=0.1, help="simulated seconds (--stopAt)")
    ap.add_argument(
        "--workdir",
        type=Path,
        default=None,
        help="scenes, volume-map cache and logs (default: a new folder in /tmp)",
    )
    ap.add_argument("--json", type=Path, default=None, help="also write the results as JSON")
    ap.add_argument(
        "--retry-busy",
        type=int,
        default=0,
        metavar="N",
        help="rerun a row up to N times while other processes kept more than "
        "0.25 cores busy during it (the table keeps the quietest try)",
    )
    ap.add_argument("--check", action="store_true", help="only say whether the peer can run")
    ap.add_argument(
        "--dam-break",
        action="store_true",
        help="Martin & Moyce front (2D) instead of the speed table",
    )
    ap.add_argument(
        "--columns",
        type=int,
        nargs="+",
        default=[23, 46],
        help="--dam-break: particles across the column width a (mfsim's "
        "dam_break(size=columns / 23): 23 across at size 1)",
    )
    ap.add_argument("--no-mfsim", action="store_true", help="--dam-break: the peer only")
    ap.add_argument(
        "--boundary-viscosity",
        type=float,
        default=0.0,
        help="--dam-break: splash's viscosityBoundary (wall friction; 0: free-slip)",
    )
    ap.add_argument(
        "--a",
        type=float,
        default=MARTIN_MOYCE_A,
        help="--dam-break: column width in metres (default Martin & Moyce's 2.25 in)",
    )
    args = ap.parse_args(argv)

    problem = setup_problem()
    if args.check:
        sp = find_splash()
        print(
            problem
            or f"ok: {sp} with LD_PRELOAD={find_ld_preload()} "
            f"(resources/ next to its real interpreter: {resources_ok(sp)})"
        )
        return 1 if problem else 0
    if problem:
        print(f"peer unavailable: {problem}", file=sys.stderr)
        return 1
    workdir = args.workdir or Path(tempfile.mkdtemp(prefix="splash-peer-"))
    if args.dam_break:
        rows = []
        for c in args.columns:
            for t in args.threads:
                rows.append(
                    dam_break_front(
                        c, t, workdir, a=args.a, boundary_viscosity=args.boundary_viscosity
                    )
                )
                if not args.no_mfsim:
                    rows.append(mfsim_dam_break(c / 23.0, t, a=args.a))
        print(front_table(rows))
        print(
            f"\n(2D, column a = {args.a} m, to T = t sqrt(2 g / a) = 3.5; wall s: "
            f"stepping only; Z(T) interpolated at Martin & Moyce's 15 points)"
        )
    else:
        rows = []
        for n in args.particles:
            for t in args.threads:
                tries = [run_splash(n, t, args.time, workdir)]
                while (
                    len(tries) <= args.retry_busy
                    and (tries[-1].get("other_cores_busy") or 0.0) > 0.25
                ):
                    time.sleep(5)
                    tries.append(run_splash(n, t, args.time, workdir))
                best = min(tries, key=lambda r: r.get("other_cores_busy") or 0.0)
                best["tries"] = len(tries)
                rows.append(best)
        print(table(rows))
        print(
            f"\n(steps and seconds from splash's SimStep timer; start-up excluded; "
            f"{platform.machine()}, workdir {workdir})"
        )
    if args.json:
        args.json.write_text(json.dumps({"rows": rows, "command": " ".join(sys.argv)}, indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
