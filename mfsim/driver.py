"""The one driver loop: scene -> arrays -> solver steps -> HDF5 frames and checkpoints.

:func:`run_scene` is what ``mfsim run`` (and ``mfsim resume``) calls and what scripts and
notebooks can call directly. A run:

1. checks, before computing or writing anything (:func:`preflight`, which ``mfsim validate``
   runs too), that the scene fits in memory, that the output can be written or, when
   resuming, that the file's stored scene is the scene given, then takes the output's lock
   (:mod:`mfsim.io.lock`; held to the end) and checks that the disk holds the frames;
2. seeds the particles, builds the solver and compiles its kernels;
3. creates the frame file under a temporary name, writes frame 0 and the checkpoint of step 0,
   and renames it into place (or, resuming, restores the newest valid checkpoint and marks the
   frames after it incomplete);
4. steps, checking every step with the numerical guards, storing a frame every
   ``[output] every`` steps and a checkpoint every ``[output] checkpoint_every`` steps;
5. on SIGINT or SIGTERM finishes the current step, writes a checkpoint and stops with
   :class:`RunInterrupted` (exit code 130 or 143).

A resumed run's frames are bit-identical to an uninterrupted run's: a checkpoint holds
everything the solver's ``state()`` says it needs, and the guard's energy bound is computed
from the seeded state, not the checkpoint.
"""

from __future__ import annotations

import json
import math
import os
import shutil
import signal
import tempfile
import threading
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Callable

import numpy as np

from mfsim.config.schema import Scene
from mfsim.errors import BlowUpError, InputError, MfsimError
from mfsim.io.hdf5 import FrameWriter, RunFile, frame_index, frames_planned, versions
from mfsim.io.xdmf import write_xdmf
from mfsim.progress import progress_bar
from mfsim.scene.build import SceneArrays, build_arrays
from mfsim.scene.calibrate import lattice_density, rest_density_at_rest, spacing_at_rest
from mfsim.scene.masses import mass_hints
from mfsim.solvers import make_solver
from mfsim.solvers.guards import Guard


class RunInterrupted(MfsimError):
    """SIGINT or SIGTERM stopped the run after a checkpoint; exit code 128 + signal number."""

    def __init__(self, message: str, signum: int, step: int):
        super().__init__(message)
        self.exit_code = 128 + int(signum)
        self.signum = signum
        self.step = step


@dataclass
class RunResult:
    path: Path
    n_particles: int
    steps: int  #: steps computed by this call (all of them, or the rest when resuming)
    frames: int  #: complete frames in the file
    seconds: float  #: wall time of the stepping loop (compilation excluded)
    compile_seconds: float
    resumed_from: int | None = None  #: step of the checkpoint a resumed run started from

    @property
    def particle_steps_per_second(self) -> float:
        return self.n_particles * self.steps / self.seconds if self.seconds > 0 else float("inf")


def effective_scene(scene: Scene) -> dict:
    """The scene as a TOML-shaped dict with defaults that depend on other keys filled in."""
    data = scene.model_dump(mode="json")
    data["simulation"]["gravity"] = scene.gravity
    h = scene.simulation.kernel_radius
    for blk in data["blocks"]:
        if blk["spacing"] is None:
            blk["spacing"] = 0.5 * h
    return data


#: keys a resumed run may change: they do not affect any frame
RESUMABLE_CHANGES = {("output", "path"), ("output", "checkpoint_every")}


def scene_differences(stored: dict, current: dict) -> list[str]:
    """Key paths whose values differ, as ``path: stored -> current`` (for resume checks)."""
    out: list[str] = []

    def walk(a, b, path: tuple):
        if path in RESUMABLE_CHANGES:
            return
        name = _path_str(path)
        if isinstance(a, dict) and isinstance(b, dict):
            for k in sorted(set(a) | set(b)):
                if k not in a:
                    out.append(f"{_path_str(path + (k,))}: not in the file's scene")
                elif k not in b:
                    out.append(f"{_path_str(path + (k,))}: missing from the new scene")
                else:
                    walk(a[k], b[k], path + (k,))
        elif isinstance(a, list) and isinstance(b, list) and len(a) == len(b) and \
                any(isinstance(e, (dict, list)) for e in a + b):
            for i, (ea, eb) in enumerate(zip(a, b)):
                walk(ea, eb, path + (i,))
        elif isinstance(a, list) and isinstance(b, list) and len(a) != len(b) and \
                any(isinstance(e, dict) for e in a + b):
            out.append(f"{name}: {len(a)} entries in the file, {len(b)} now")
        elif a != b:
            out.append(f"{name}: {_short(a)} in the file, {_short(b)} now")

    walk(stored, current, ())
    return out


def _path_str(path: tuple) -> str:
    s = ""
    for p in path:
        s += f"[{p}]" if isinstance(p, int) else ("." if s else "") + str(p)
    return s


def _short(v) -> str:
    t = json.dumps(v)
    return t if len(t) <= 40 else t[:37] + "..."


def _block_list(ids: list[int]) -> str:
    """``blocks[0]``, ``blocks[0], [3] and [7]``, ``blocks[0], [3], [7] and 12 more``."""
    if len(ids) == 1:
        return f"blocks[{ids[0]}]"
    if len(ids) <= 3:
        return "blocks" + ", ".join(f"[{i}]" for i in ids[:-1]) + f" and [{ids[-1]}]"
    return "blocks" + ", ".join(f"[{i}]" for i in ids[:3]) + f" and {len(ids) - 3} more"


def seeding_hints(scene: Scene) -> list[str]:
    """Warnings for DDR blocks seeded far from their fluid's rest density.

    Two references bound where a lattice of a given spacing settles: its kernel sum
    (:func:`lattice_density`; walls and free surfaces pull a fluid towards it) and the rest
    density at which its bulk pressure vanishes with the near pressure counted
    (:func:`rest_density_at_rest`). Warn when the fluid's rest_density lies outside both by more
    than half, and name the spacing of zero bulk pressure. Blocks of one fluid and spacing
    share one warning (each value is worked out once).
    """
    if scene.simulation.solver != "ddr" or scene.ddr.stiffness <= 0.0:
        return []
    d, h = scene.simulation.dimensions, scene.simulation.kernel_radius
    k, kn = scene.ddr.stiffness, scene.ddr.near_stiffness
    rho0 = {f.name: f.rest_density for f in scene.fluids}
    groups: dict[tuple[float, str], list[int]] = {}
    for b, blk in enumerate(scene.blocks):
        spacing = blk.spacing if blk.spacing is not None else 0.5 * h
        if spacing < h:
            groups.setdefault((spacing, blk.fluid), []).append(b)
    out = []
    for (spacing, fluid), ids in groups.items():
        lattice = lattice_density(spacing, h, d)
        at_rest = rest_density_at_rest(spacing, h, d, k, kn)
        want = rho0[fluid]
        lo, hi = min(lattice, at_rest) / 1.5, max(lattice, at_rest) * 1.5
        if not lo <= want <= hi:
            verb = "expand" if want < lo else "collapse"
            try:
                better = f"spacing {spacing_at_rest(want, h, d, k, kn):.3g} starts near rest"
            except ValueError:
                better = "no spacing between 0.15 h and 0.95 h starts at rest"
            out.append(
                f"warning: {_block_list(ids)}: spacing {spacing:.4g} seeds kernel-sum density "
                f"{lattice:.3g} (bulk at rest for rest_density {at_rest:.3g}), but "
                f"\"{fluid}\" has rest_density {want:.4g}: it will {verb} at the start "
                f"({better})"
            )
    return out


# ----------------------------------------------------------------- resources
def block_particle_counts(scene: Scene) -> list[int]:
    """Upper bounds of the particles each block seeds (no arrays are allocated)."""
    d, h = scene.simulation.dimensions, scene.simulation.kernel_radius
    out = []
    for blk in scene.blocks:
        s = blk.spacing if blk.spacing is not None else 0.5 * h
        if blk.shape == "box":
            c = 1
            for lo, hi in zip(blk.min, blk.max):
                c *= max(1, int(math.floor((hi - lo) / s + 1e-9)))
        else:
            k = int(math.floor(blk.radius / s + 1e-9))
            ball = (math.pi if d == 2 else 4.0 / 3.0 * math.pi) * (blk.radius / s + 1.0) ** d
            c = int(min((2 * k + 1) ** d, math.ceil(ball)))
        out.append(c)
    return out


def bytes_per_particle(scene: Scene, spacing: float) -> float:
    """Rough peak bytes one particle costs: seeding, solver arrays, neighbour lists, output."""
    d, h = scene.simulation.dimensions, scene.simulation.kernel_radius
    cutoff = h * (1.0 + scene.simulation.neighbour_skin)
    ball = (math.pi if d == 2 else 4.0 / 3.0 * math.pi) * (cutoff / spacing) ** d
    neighbours = 4.0 * ball  # int32 Verlet list entries
    return neighbours + 150.0 * d + 120.0


def available_memory() -> int:
    """Bytes of memory this process can still use (MemAvailable, within a cgroup limit)."""
    avail = None
    try:
        for line in Path("/proc/meminfo").read_text().splitlines():
            if line.startswith("MemAvailable:"):
                avail = int(line.split()[1]) * 1024
    except OSError:
        pass
    if avail is None:
        try:
            avail = os.sysconf("SC_PAGE_SIZE") * os.sysconf("SC_AVPHYS_PAGES")
        except (ValueError, OSError, AttributeError):
            avail = 1 << 62
    for limit_f, usage_f in (("/sys/fs/cgroup/memory.max", "/sys/fs/cgroup/memory.current"),
                             ("/sys/fs/cgroup/memory/memory.limit_in_bytes",
                              "/sys/fs/cgroup/memory/memory.usage_in_bytes")):
        try:
            limit = Path(limit_f).read_text().strip()
            usage = int(Path(usage_f).read_text().strip())
        except (OSError, ValueError):
            continue
        if limit.isdigit() and int(limit) < (1 << 60):
            avail = min(avail, max(0, int(limit) - usage))
    return int(avail)


def check_memory(scene: Scene, source: str = "scene") -> float:
    """Refuse (InputError naming ``blocks``) a scene whose particles cannot fit in memory.

    Returns the estimate in bytes. Runs before any particle array is allocated.
    """
    counts = block_particle_counts(scene)
    h = scene.simulation.kernel_radius
    need = 0.0
    for blk, c in zip(scene.blocks, counts):
        need += c * bytes_per_particle(scene, blk.spacing if blk.spacing is not None else 0.5 * h)
    have = available_memory()
    if need > 0.9 * have:
        big = int(np.argmax(counts))
        raise InputError(
            f"{source}: blocks: about {sum(counts):.3g} particles need about "
            f"{need / 2**30:.3g} GiB of memory, more than the {have / 2**30:.3g} GiB available "
            f"(largest: blocks[{big}] with {counts[big]:.3g}; use larger spacings or smaller "
            "blocks)"
        )
    return need


#: suffixes an output run file may have
RUN_SUFFIXES = (".h5", ".hdf5")


def _same_file(a: Path, b: Path) -> bool:
    try:
        return a.exists() and b.exists() and os.path.samefile(a, b)
    except OSError:
        return os.path.abspath(a) == os.path.abspath(b)


def _is_hdf5(path: Path) -> bool:
    """Whether ``path`` starts with the HDF5 signature (at 0, 512, 1024, ...: a user block)."""
    from mfsim.io.hdf5 import HDF5_SIGNATURE

    try:
        with open(path, "rb") as f:
            for off in (0, 512, 1024, 2048, 4096):
                f.seek(off)
                if f.read(8) == HDF5_SIGNATURE:
                    return True
    except OSError:
        return False
    return False


def _is_xdmf(path: Path) -> bool:
    try:
        with open(path, "rb") as f:
            head = f.read(512)
    except OSError:
        return False
    return head.lstrip().startswith(b"<?xml") and b"<Xdmf" in head


def check_output_path(path: str | Path, overwrite: bool, *, key: str = "output.path",
                      scene_path: str | Path | None = None) -> Path:
    """Fail early, before anything is computed or written, if ``path`` cannot be written.

    ``key`` names where the path came from (``-o`` or ``output.path``) in the messages.
    Refused even with ``overwrite``: the scene file itself, a folder, a name without an
    HDF5 suffix (``.h5``, ``.hdf5``; its XDMF index would otherwise collide with it), an
    existing file that is not an mfsim run file, and an XDMF index name taken by another file.
    """
    text = str(path)
    p = Path(path)
    if text.endswith(("/", "\\")) or p.is_dir():
        raise InputError(f"{key}: {text} is a directory; give a file name such as "
                         f"{(p / 'out.h5').as_posix()}")
    if scene_path and _same_file(p, Path(scene_path)):
        raise InputError(f"{key}: {text} is the scene file itself; give the run file another "
                         "name (such as out.h5)")
    if p.suffix.lower() not in RUN_SUFFIXES:
        raise InputError(f"{key}: {text} does not end in .h5 or .hdf5 (the run file is HDF5, "
                         f"and its XDMF index goes beside it as {p.with_suffix('.xdmf').name})")
    index = p.with_suffix(".xdmf")
    if scene_path and _same_file(index, Path(scene_path)):
        raise InputError(f"{key}: {text}'s XDMF index {index} would replace the scene file; "
                         "give the run file another name")
    if index.exists() and not _is_xdmf(index):
        raise InputError(f"{key}: {text}'s XDMF index {index} exists and is not an XDMF "
                         "file; move it or give the run file another name")
    if p.exists():
        if not overwrite:
            raise InputError(f"{p}: output file exists; pass --overwrite to replace it "
                             "(or --resume to continue it)")
        if not _is_hdf5(p):
            raise InputError(f"{p}: exists and is not an HDF5 file; --overwrite replaces only "
                             "mfsim run files (move it, or give another output name)")
        from mfsim.io.hdf5 import is_mfsim_file

        if is_mfsim_file(p) is False:
            raise InputError(f"{p}: is an HDF5 file not written by mfsim run; --overwrite "
                             "replaces only mfsim run files (move it, or give another name)")
    parent = p.parent if str(p.parent) else Path(".")
    if not parent.is_dir():
        raise InputError(f"{p}: output directory {parent} does not exist; create it first")
    try:  # os.access is no use as root or on read-only mounts: try it
        fd, probe = tempfile.mkstemp(prefix=f".{p.name}.", suffix=".probe", dir=parent)
        os.close(fd)
        os.unlink(probe)
    except OSError as exc:
        raise InputError(f"{p}: output directory {parent} is not writable "
                         f"({exc.strerror or exc})") from None
    return p


def frames_bytes(scene: Scene, n: int) -> int:
    """Bytes of the run file of n particles: every planned frame and the checkpoint slots."""
    d = scene.simulation.dimensions
    item = np.dtype(scene.output.precision).itemsize
    store_active = bool(scene.domain.open)
    per_frame = n * (d * item * (2 if scene.output.velocities else 1) + 1
                     + (1 if store_active else 0)) + 16
    return frames_planned(scene.simulation.n_steps, scene.output.every) * per_frame \
        + 2 * n * (d * 32 + 32)


def check_disk(path: Path, need: int) -> None:
    parent = path.parent if str(path.parent) else Path(".")
    try:
        free = shutil.disk_usage(parent).free
    except OSError:
        return
    if need > free:
        raise InputError(f"{path}: the run's frames need about {need / 2**30:.3g} GiB, but only "
                         f"{free / 2**30:.3g} GiB are free there (store fewer frames: raise "
                         "output.every, or use output.precision = \"float32\")")


@dataclass
class Preflight:
    """What :func:`preflight` found: the output path, whether an existing file is resumed
    (``done``: its frame count when it is already complete), particle upper bounds per block,
    the memory and disk estimates, and the lock (held when asked for)."""

    out: Path
    resuming: bool
    done: int | None
    counts: list[int]
    memory: float
    disk: int
    lock: object | None = None


def preflight(scene: Scene, output: str | Path | None = None, *, overwrite: bool = False,
              resume: bool = False, scene_path: str = "", lock: bool = True) -> Preflight:
    """Every check ``mfsim run`` makes before it seeds a particle, in the order it makes them:
    memory (from the blocks' particle counts), the output path (or, resuming, the file's
    stored scene), the output's lock (``lock``), the disk. ``mfsim validate`` calls it with
    ``lock=False``. Allocates no particle array; raises :class:`InputError`.
    """
    from mfsim.io.lock import RunLock

    src = scene_path or "scene"
    key = "-o" if output is not None else "output.path"
    given = output if output is not None else scene.output.path
    out = Path(given)
    if resume and overwrite:
        raise InputError(f"{out}: give --resume or --overwrite, not both")
    need = check_memory(scene, src)
    counts = block_particle_counts(scene)
    resuming = resume and out.exists()
    held = None
    if not resuming:
        out = check_output_path(given, overwrite, key=key, scene_path=scene_path or None)
    if lock:
        held = RunLock(out).acquire()
    try:
        done = _check_resumable(scene, out, src) if resuming else None
        disk = 0 if resuming else frames_bytes(scene, sum(counts))
        if not resuming:
            check_disk(out, disk)
    except BaseException:
        if held is not None:
            held.release()
        raise
    return Preflight(out, resuming, done, counts, need, disk, held)


def _fluid_columns(a: SceneArrays) -> dict:
    return {
        "names": a.fluid_names,
        "rest_density": a.rest_density,
        "tension": a.tension,
        "viscosity": a.viscosity,
        "quadratic_viscosity": a.quadratic_viscosity,
        "colors": a.colors,
        # the mass density each fluid's particles carry (SPH: its rho0)
        "density": a.sph.rest_density if a.sph is not None else a.mass_density,
    }


# ----------------------------------------------------------------- signals
class _StopSignals:
    """SIGINT / SIGTERM set a flag the loop checks after each step; a second one forces a stop
    at once (KeyboardInterrupt). Installed only in the main thread."""

    SIGNALS = (signal.SIGINT, signal.SIGTERM)

    def __init__(self, enabled: bool):
        self.enabled = enabled and threading.current_thread() is threading.main_thread()
        self.signum: int | None = None
        self._old: dict = {}

    def _handler(self, signum, frame):
        if self.signum is not None:
            raise KeyboardInterrupt
        self.signum = signum

    def __enter__(self) -> "_StopSignals":
        if self.enabled:
            for s in self.SIGNALS:
                self._old[s] = signal.signal(s, self._handler)
        return self

    def __exit__(self, *exc) -> None:
        for s, h in self._old.items():
            signal.signal(s, h)
        self._old.clear()


def _frames_at(step: int, steps: int, every: int) -> int:
    """Frames a run has stored once ``step`` is done."""
    if step >= steps:
        return frames_planned(steps, every)
    return step // every + 1


def _frame_arrays(solver, dtype=None):
    """(x, v, labels) in seeding order; x and v of float type dtype where the solver
    re-orders anyway (the writer converts the rest)."""
    if hasattr(solver, "frame_arrays"):
        return solver.frame_arrays(dtype)
    return solver.x, solver.v, solver.labels


def _active_state(solver):
    """(x, v) of the particles still in the simulation, for the guards."""
    if hasattr(solver, "active_state"):
        return solver.active_state()
    return solver.x, solver.v


def _can_checkpoint(solver) -> bool:
    return callable(getattr(solver, "state", None)) and callable(getattr(solver, "set_state", None))


# ----------------------------------------------------------------- the run
def run_scene(
    scene: Scene,
    output: str | Path | None = None,
    *,
    overwrite: bool = False,
    resume: bool = False,
    progress: bool = True,
    log: Callable[[str], None] | None = None,
    scene_path: str = "",
    handle_signals: bool = True,
    after_step: Callable[[int], None] | None = None,
    verbose: bool = False,
) -> RunResult:
    """Run a validated scene and store its frames and checkpoints.

    ``output`` overrides ``[output] path``. ``resume``: continue the output file from its
    newest checkpoint (a new run if the file does not exist; refused if its scene differs).
    ``log`` receives one-line status messages. ``after_step(step)`` is called after each step
    is stored (for tests and monitoring); a signal number it returns stops the run as that
    signal would (checkpoint, status, :class:`RunInterrupted`): how Dask workers stop. ``verbose`` times every pass and logs the split at
    the end. Raises :class:`InputError` before writing anything if
    the input or output is bad, :class:`BlowUpError` (after marking the file's status) if a
    numerical guard trips, :class:`RunInterrupted` after SIGINT or SIGTERM.
    """
    say = log or (lambda msg: None)
    pre = preflight(scene, output, overwrite=overwrite, resume=resume, scene_path=scene_path)
    try:
        return _run_locked(scene, pre, say, progress=progress, scene_path=scene_path,
                           handle_signals=handle_signals, after_step=after_step,
                           verbose=verbose)
    finally:
        pre.lock.release()


def _run_locked(scene: Scene, pre: Preflight, say, *, progress: bool, scene_path: str,
                handle_signals: bool, after_step, verbose: bool) -> RunResult:
    """:func:`run_scene` once the checks have passed and the output is locked."""
    out, resuming = pre.out, pre.resuming
    steps, every = scene.simulation.n_steps, scene.output.every
    if resuming and pre.done is not None:
        say(f"{out} is already complete ({steps} steps, {pre.done} frames); nothing to do")
        return RunResult(out, 0, 0, pre.done, 0.0, 0.0, resumed_from=steps)

    arrays = build_arrays(scene, progress=progress)
    solver = make_solver(arrays, scene.simulation.solver)
    n = arrays.n
    checkpoints = _can_checkpoint(solver)
    if resuming and not checkpoints:
        raise InputError(f"{out}: cannot resume: solver \"{scene.simulation.solver}\" has no "
                         "state()/set_state() (checkpoints unsupported)")
    n_frames_planned = frames_planned(steps, every)
    store_active = arrays.has_open_sides  # frames/active: only when particles can leave
    counts = ", ".join(
        f"{name} {int((arrays.labels == k).sum())}" for k, name in enumerate(arrays.fluid_names)
    )
    say(f"{n} particles ({counts}), {arrays.d}D, {steps} steps of dt = {arrays.dt:g}")
    say(f"plan: {solver.describe()}")
    for hint in seeding_hints(scene) + mass_hints(scene):
        say(hint)
    if not checkpoints:
        say(f"warning: solver \"{solver.name}\" cannot checkpoint; this run cannot be resumed")

    t0 = time.perf_counter()
    solver.warm_up()
    compile_s = time.perf_counter() - t0
    say(f"kernels ready in {compile_s:.1f} s (the first run compiles them; later runs load a cache)")

    meta = {
        "scene_json": json.dumps(effective_scene(scene), sort_keys=True),
        "scene_path": str(scene_path),
        "solver": solver.name,
        "plan": solver.describe(),
        "dimensions": arrays.d,
        "kernel_radius": arrays.h,
        "dt": arrays.dt,
        "steps_planned": steps,
        "every": every,
        "checkpoint_every": scene.output.checkpoint_every,
        "domain_min": arrays.domain_min,
        "domain_max": arrays.domain_max,
        "n_particles": n,
        "particle_mass": (arrays.sph.particle_mass if arrays.sph is not None
                          else arrays.particle_mass),
    }
    # the energy bound comes from the seeded state, so a resumed run checks exactly the same
    guard = Guard(arrays.positions, arrays.velocities, arrays.labels, arrays.gravity,
                  arrays.domain_min, arrays.domain_max, arrays.h, arrays.dt)
    ck_every = scene.output.checkpoint_every
    stop = _StopSignals(handle_signals)
    with stop:
        if resuming:
            writer = FrameWriter.open_existing(out)
            got = writer.checkpoints.latest() if writer.checkpoints is not None else None
            if got is None:
                writer.close()
                raise InputError(f"{out}: cannot resume: no complete checkpoint in the file")
            state, _extra = got
            solver.set_state(state)
            start = int(state["step"])
            writer.discard_frames_from(_frames_at(start, steps, every))
            write_xdmf(out, h5file=writer.file)  # ParaView index of the frames kept
            writer.set_status("running")
            say(f"resuming {out} from the checkpoint of step {start} "
                f"({steps - start} steps to go, {writer.n_frames} frames kept)")
        else:
            writer = FrameWriter.create(
                out, meta, _fluid_columns(arrays), n_particles=n, dimensions=arrays.d,
                frames=n_frames_planned, precision=scene.output.precision,
                store_velocities=scene.output.velocities, store_active=store_active,
                state_template=solver.state() if checkpoints else None,
            )
            start = 0
        with writer:
            last_ck = start if resuming else -1

            def checkpoint(step: int) -> None:
                nonlocal last_ck
                if checkpoints and last_ck != step:
                    writer.checkpoint(solver.state(), {"frames": writer.n_frames})
                    last_ck = step

            if not resuming:
                x, v, lab = _frame_arrays(solver, writer.dtype)
                writer.write_frame(0, 0.0, x, v, lab,
                                   active=solver.active_mask() if store_active else None)
                checkpoint(0)
                writer.publish()
                write_xdmf(out, h5file=writer.file)
            res = _loop(solver, guard, writer, stop, scene, out, start, steps, every, ck_every,
                        checkpoint, progress, after_step, lambda: last_ck, timed=verbose)
            checkpoint(steps)
            writer.set_status("complete")
            frames = writer.n_frames
    seconds = res
    result = RunResult(out, n, steps - start, frames, seconds, compile_s,
                       resumed_from=start if resuming else None)
    say(
        f"wrote {frames} frames to {out} in {seconds:.1f} s "
        f"({result.particle_steps_per_second:.3g} particle-steps/s)"
    )
    if store_active:
        left = n - int(getattr(solver, "n_active", n))
        say(f"outflow: {left} of {n} particles left through {', '.join(arrays.open_side_names())}"
            f"; {n - left} remain")
    if verbose and getattr(solver, "pass_seconds", None) and steps > start:
        total = sum(solver.pass_seconds.values()) or 1.0
        split = ", ".join(f"{k} {v / (steps - start) * 1e3:.3g} ms ({100 * v / total:.0f} %)"
                          for k, v in sorted(solver.pass_seconds.items(), key=lambda kv: -kv[1]))
        say(f"time per step by pass: {split}")
        nb = getattr(solver, "neighbours", None)
        if nb is not None:
            patched = (f", {nb.patches} patches ({nb.patched_pairs} missing pairs found)"
                       if getattr(nb, "patches", 0) else "")
            say(f"neighbour lists: {nb.builds} builds{patched}, "
                f"{int(nb.offsets[-1]) / max(n, 1):.0f} candidates per particle")
    return result


def _add_seconds(solver, name: str, seconds: float) -> None:
    """Add to the solver's ``pass_seconds`` (when it keeps one) under ``name``."""
    ps = getattr(solver, "pass_seconds", None)
    if ps is not None:
        ps[name] = ps.get(name, 0.0) + seconds


def _loop(solver, guard, writer, stop, scene, out, start, steps, every, ck_every, checkpoint,
          progress, after_step, last_ck, timed=False) -> float:
    n = solver.x.shape[0]
    store_active = writer.active is not None
    bar = progress_bar(steps, initial=start, unit="step", enabled=progress, desc="run")
    t_loop = time.perf_counter()
    t_post = t_index = t_loop
    s = start
    try:
        for s in range(start + 1, steps + 1):
            solver.step(timed=timed)
            t_guard = time.perf_counter()
            guard.check(*_active_state(solver), s)
            t_out = time.perf_counter()
            if frame_index(s, steps, every) is not None:
                x, v, lab = _frame_arrays(solver, writer.dtype)
                writer.write_frame(s, solver.time, x, v, lab,
                                   active=solver.active_mask() if store_active else None)
                now = time.perf_counter()
                if s == steps or now - t_index > 1.0:  # the XDMF index, at most once a second
                    write_xdmf(out, h5file=writer.file)
                    t_index = now
            if ck_every and s % ck_every == 0:
                checkpoint(s)
            if timed:  # beside the solver's passes: the guards, and frames with checkpoints
                _add_seconds(solver, "guards", t_out - t_guard)
                _add_seconds(solver, "output", time.perf_counter() - t_out)
            bar.update(1)
            if after_step is not None:
                asked = after_step(s)  # a signal number: stop as that signal does
                if asked and stop.signum is None:
                    stop.signum = int(asked)
            if stop.signum is not None:
                checkpoint(s)
                name = signal.Signals(stop.signum).name
                msg = (f"interrupted by {name} after step {s} of {steps}; checkpoint written to "
                       f"{out}; resume with: mfsim resume {out}")
                write_xdmf(out, h5file=writer.file)
                writer.set_status(f"interrupted: by {name} after step {s}")
                raise RunInterrupted(msg, stop.signum, s)
            now = time.perf_counter()
            if progress and now - t_post > 0.5:
                bar.set_postfix_str(f"{n * (s - start) / (now - t_loop):.3g} particle-steps/s")
                t_post = now
    except BlowUpError as exc:
        bar.close()
        write_xdmf(out, h5file=writer.file)
        text, ids = str(exc), exc.particles
        if hasattr(solver, "frame_arrays"):  # name particles by seeding index, as frames do
            x, v, _ = solver.frame_arrays()
            names = None
            if getattr(solver, "n_active", n) < n:  # only those still in the simulation
                names = np.flatnonzero(solver.active_mask())
                x, v = x[names], v[names]
            try:
                guard.check(x, v, exc.step, names)
            except BlowUpError as again:
                text, ids = str(again), again.particles
        writer.set_status(f"failed: {text}")
        ck = last_ck()
        kept = f"; the {writer.n_frames} frame(s) before it are kept in {out}"
        if ck >= 0:
            kept += f", with the last good checkpoint (step {ck})"
        raise BlowUpError(text + kept, exc.step, ids) from None
    except KeyboardInterrupt:
        bar.close()
        write_xdmf(out, h5file=writer.file)
        ck = last_ck()
        writer.set_status(f"interrupted: after step {s} (checkpoint of step {ck})")
        signum = stop.signum or signal.SIGINT
        raise RunInterrupted(
            f"interrupted after step {s} of {steps}; the last checkpoint (step {ck}) is in "
            f"{out}; resume with: mfsim resume {out}", signum, s) from None
    bar.close()
    return time.perf_counter() - t_loop


def _check_resumable(scene: Scene, out: Path, src: str) -> int | None:
    """Refuse to resume ``out`` with a different scene. Returns its frame count if complete."""
    with RunFile(out) as run:
        if run.format_version < 2:
            raise InputError(f"{out}: cannot resume: format version {run.format_version} files "
                             "have no checkpoints")
        stored = run.scene
        try:  # re-validate with this mfsim: keys added since then compare at their defaults
            from mfsim.config import scene_from_dict

            stored = json.loads(json.dumps(effective_scene(scene_from_dict(stored, str(out))),
                                           sort_keys=True))
        except InputError:
            pass
        current = json.loads(json.dumps(effective_scene(scene), sort_keys=True))
        diff = scene_differences(stored, current)
        if diff:
            more = f" (and {len(diff) - 1} more)" if len(diff) > 1 else ""
            raise InputError(
                f"{out}: cannot resume with a changed scene: {diff[0]}{more} ({src}); "
                "run with --overwrite to start over"
            )
        if run.status == "complete":
            return run.n_frames
        if not run.checkpoint_steps():
            raise InputError(f"{out}: cannot resume: no complete checkpoint in the file")
        stored_versions = {k: _decode_attr(run.attrs.get(k)) for k in versions()}
    now = versions()
    changed = [k for k in now if stored_versions.get(k) != now[k]]
    if changed:
        import sys

        print(f"warning: {out} was written with other versions ({', '.join(changed)}); "
              "resumed frames may differ in the last bits", file=sys.stderr)
    return None


def _decode_attr(v) -> str:
    return v.decode() if isinstance(v, bytes) else str(v)


def resume_run(path: str | Path, **kwargs) -> RunResult:
    """Continue the frame file ``path`` from its newest checkpoint, with its stored scene."""
    from mfsim.config import scene_from_dict

    p = Path(path)
    with RunFile(p) as run:
        if run.format_version < 2:
            raise InputError(f"{p}: cannot resume: format version {run.format_version} files "
                             "have no checkpoints")
        scene = scene_from_dict(run.scene, f"{p} (stored scene)")
        scene_path = _decode_attr(run.attrs.get("scene_path", ""))
    kwargs.setdefault("scene_path", scene_path)
    return run_scene(scene, p, resume=True, **kwargs)
