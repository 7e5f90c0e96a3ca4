"""The one driver loop: scene -> arrays -> solver steps -> HDF5 frames and checkpoints.

:func:`run_scene` is what ``mfsim run`` (and ``mfsim resume``) calls and what scripts and
notebooks can call directly. A run:

1. checks, before computing or writing anything (:func:`preflight`, which ``mfsim validate``
   runs too), that the scene fits in memory, that the output can be written or, when
   resuming, that the file's stored scene is the scene given, then takes the output's lock
   (:mod:`mfsim.io.lock`; held to the end) and checks that the disk holds the frames;
2. seeds the particles, builds the solver and compiles its kernels
   (:class:`mfsim.simulation.Simulation`, the one stepper, which also holds the guards);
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
from mfsim.memory import available_memory
from mfsim.progress import progress_bar
from mfsim.scene.build import SceneArrays, build_arrays
from mfsim.scene.calibrate import lattice_density, rest_density_at_rest, spacing_at_rest
from mfsim.scene.masses import mass_hints
from mfsim.simulation import Simulation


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
        elif (
            isinstance(a, list)
            and isinstance(b, list)
            and len(a) == len(b)
            and any(isinstance(e, (dict, list)) for e in a + b)
        ):
            for i, (ea, eb) in enumerate(zip(a, b)):
                walk(ea, eb, path + (i,))
        elif (
            isinstance(a, list)
            and isinstance(b, list)
            and len(a) != len(b)
            and any(isinstance(e, dict) for e in a + b)
        ):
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
                f'"{fluid}" has rest_density {want:.4g}: it will {verb} at the start '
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


def check_output_path(
    path: str | Path,
    overwrite: bool,
    *,
    key: str = "output.path",
    scene_path: str | Path | None = None,
) -> Path:
    """Fail early, before anything is computed or written, if ``path`` cannot be written.

    ``key`` names where the path came from (``-o`` or ``output.path``) in the messages.
    Refused even with ``overwrite``: the scene file itself, a folder, a name without an
    HDF5 suffix (``.h5``, ``.hdf5``; its XDMF index would otherwise collide with it), an
    existing file that is not an mfsim run file, and an XDMF index name taken by another file.
    """
    text = str(path)
    p = Path(path)
    if text.endswith(("/", "\\")) or p.is_dir():
        raise InputError(
            f"{key}: {text} is a directory; give a file name such as {(p / 'out.h5').as_posix()}"
        )
    if scene_path and _same_file(p, Path(scene_path)):
        raise InputError(
            f"{key}: {text} is the scene file itself; give the run file another "
            "name (such as out.h5)"
        )
    if p.suffix.lower() not in RUN_SUFFIXES:
        raise InputError(
            f"{key}: {text} does not end in .h5 or .hdf5 (the run file is HDF5, "
            f"and its XDMF index goes beside it as {p.with_suffix('.xdmf').name})"
        )
    index = p.with_suffix(".xdmf")
    if scene_path and _same_file(index, Path(scene_path)):
        raise InputError(
            f"{key}: {text}'s XDMF index {index} would replace the scene file; "
            "give the run file another name"
        )
    if index.exists() and not _is_xdmf(index):
        raise InputError(
            f"{key}: {text}'s XDMF index {index} exists and is not an XDMF "
            "file; move it or give the run file another name"
        )
    if p.exists():
        if not overwrite:
            raise InputError(
                f"{p}: output file exists; pass --overwrite to replace it "
                "(or --resume to continue it)"
            )
        if not _is_hdf5(p):
            raise InputError(
                f"{p}: exists and is not an HDF5 file; --overwrite replaces only "
                "mfsim run files (move it, or give another output name)"
            )
        from mfsim.io.hdf5 import is_mfsim_file

        if is_mfsim_file(p) is False:
            raise InputError(
                f"{p}: is an HDF5 file not written by mfsim run; --overwrite "
                "replaces only mfsim run files (move it, or give another name)"
            )
    parent = p.parent if str(p.parent) else Path(".")
    if not parent.is_dir():
        raise InputError(f"{p}: output directory {parent} does not exist; create it first")
    try:  # os.access is no use as root or on read-only mounts: try it
        fd, probe = tempfile.mkstemp(prefix=f".{p.name}.", suffix=".probe", dir=parent)
        os.close(fd)
        os.unlink(probe)
    except OSError as exc:
        raise InputError(
            f"{p}: output directory {parent} is not writable ({exc.strerror or exc})"
        ) from None
    return p


def frames_bytes(scene: Scene, n: int) -> int:
    """Bytes of the run file of n particles: every planned frame and the checkpoint slots."""
    d = scene.simulation.dimensions
    item = np.dtype(scene.output.precision).itemsize
    store_active = bool(scene.domain.open)
    per_frame = (
        n * (d * item * (2 if scene.output.velocities else 1) + 1 + (1 if store_active else 0))
        + 16
    )
    return frames_planned(scene.simulation.n_steps, scene.output.every) * per_frame + 2 * n * (
        d * 32 + 32
    )


def check_disk(path: Path, need: int) -> None:
    parent = path.parent if str(path.parent) else Path(".")
    try:
        free = shutil.disk_usage(parent).free
    except OSError:
        return
    if need > free:
        raise InputError(
            f"{path}: the run's frames need about {need / 2**30:.3g} GiB, but only "
            f"{free / 2**30:.3g} GiB are free there (store fewer frames: raise "
            'output.every, or use output.precision = "float32")'
        )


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


def preflight(
    scene: Scene,
    output: str | Path | None = None,
    *,
    overwrite: bool = False,
    resume: bool = False,
    scene_path: str = "",
    lock: bool = True,
) -> Preflight:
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


# ----------------------------------------------------------------- frames and checkpoints
def run_metadata(sim: Simulation, steps: int, scene_path: str = "") -> dict:
    """The attributes of a run's frame file: its scene (with the defaults filled in), solver,
    plan, box and sizes. ``steps``: the run's last step."""
    scene, a = sim.scene, sim.arrays
    return {
        "scene_json": json.dumps(effective_scene(scene), sort_keys=True),
        "scene_path": str(scene_path),
        "solver": sim.solver.name,
        "plan": sim.describe(),
        "dimensions": a.d,
        "kernel_radius": a.h,
        "dt": a.dt,
        "steps_planned": steps,
        "every": scene.output.every,
        "checkpoint_every": scene.output.checkpoint_every,
        "domain_min": a.domain_min,
        "domain_max": a.domain_max,
        "n_particles": a.n,
        "particle_mass": a.sph.particle_mass if a.sph is not None else a.particle_mass,
    }


class FrameOutput:
    """What ``mfsim run`` stores of a :class:`Simulation` as it steps, in one frame file.

    After step s (:meth:`store`): a frame when ``[output] every`` divides s and after the
    last step ``steps``; the XDMF index (ParaView's) at most once a second and after the last
    frame; a checkpoint when ``[output] checkpoint_every`` divides s. Made by :meth:`create`
    (a new file, under a temporary name until :meth:`start` publishes it) or :meth:`resume`
    (an existing file: the simulation continues from its newest checkpoint). A context
    manager that closes the file.
    """

    def __init__(
        self,
        sim: Simulation,
        writer: FrameWriter,
        path: Path,
        steps: int,
        last_checkpoint: int = -1,
    ):
        self.sim, self.writer, self.path, self.steps = sim, writer, Path(path), int(steps)
        self.every = sim.scene.output.every
        self.checkpoint_every = sim.scene.output.checkpoint_every
        self.store_active = writer.active is not None
        self.last_checkpoint = last_checkpoint  #: step of the newest checkpoint written (-1: none)
        self._t_index = time.perf_counter()

    @classmethod
    def create(
        cls, sim: Simulation, path: str | Path, *, steps: int | None = None, scene_path: str = ""
    ) -> "FrameOutput":
        """A new frame file for a run to step ``steps`` (default: the scene's)."""
        a, out = sim.arrays, sim.scene.output
        steps = sim.n_steps if steps is None else int(steps)
        writer = FrameWriter.create(
            path,
            run_metadata(sim, steps, scene_path),
            _fluid_columns(a),
            n_particles=a.n,
            dimensions=a.d,
            frames=frames_planned(steps, out.every),
            precision=out.precision,
            store_velocities=out.velocities,
            store_active=a.has_open_sides,  # can leave
            state_template=sim.solver.state(),
        )
        return cls(sim, writer, Path(path), steps)

    @classmethod
    def resume(cls, sim: Simulation, path: str | Path) -> "FrameOutput":
        """Open ``path`` and restore ``sim`` from its newest checkpoint; the frames after it
        are marked incomplete (they are written again)."""
        writer = FrameWriter.open_existing(path)
        got = writer.checkpoints.latest() if writer.checkpoints is not None else None
        if got is None:
            writer.close()
            raise InputError(f"{path}: cannot resume: no complete checkpoint in the file")
        state, _extra = got
        sim.solver.set_state(state)
        start = sim.step_index
        writer.discard_frames_from(_frames_at(start, sim.n_steps, sim.scene.output.every))
        write_xdmf(path, h5file=writer.file)  # ParaView index of the frames kept
        writer.set_status("running")
        return cls(sim, writer, Path(path), sim.n_steps, last_checkpoint=start)

    def start(self) -> None:
        """Frame 0 and the checkpoint of step 0; then the file takes its name."""
        self._frame(self.sim.step_index)
        self.checkpoint(self.sim.step_index)
        self.writer.publish()
        self.index()

    def store(self, step: int) -> None:
        """What is due after ``step``: a frame (and the index), a checkpoint."""
        if frame_index(step, self.steps, self.every) is not None:
            self._frame(step)
            now = time.perf_counter()
            if step == self.steps or now - self._t_index > 1.0:  # at most once a second
                self.index()
        if self.checkpoint_every and step % self.checkpoint_every == 0:
            self.checkpoint(step)

    def _frame(self, step: int) -> None:
        x, v, lab = self.sim.frame(self.writer.dtype)
        self.writer.write_frame(
            step, self.sim.time, x, v, lab, active=self.sim.active if self.store_active else None
        )

    def index(self) -> None:
        """Write the XDMF index of the frames stored so far."""
        write_xdmf(self.path, h5file=self.writer.file)
        self._t_index = time.perf_counter()

    def checkpoint(self, step: int) -> None:
        """The simulation's state, unless the checkpoint of ``step`` is written already."""
        if self.last_checkpoint != step:
            self.writer.checkpoint(self.sim.solver.state(), {"frames": self.writer.n_frames})
            self.last_checkpoint = step

    def finish(self) -> int:
        """The last checkpoint and the status "complete"; returns the frames stored."""
        self.checkpoint(self.sim.step_index)
        self.writer.set_status("complete")
        return self.writer.n_frames

    def close(self) -> None:
        self.writer.close()

    def __enter__(self) -> "FrameOutput":
        return self

    def __exit__(self, *exc) -> None:
        self.close()


def step_and_store(
    sim: Simulation,
    output: FrameOutput,
    until: int,
    *,
    stop: "_StopSignals | None" = None,
    progress: bool = False,
    after_step: Callable[[int], None] | None = None,
    timed: bool = False,
) -> float:
    """The stepping loop of ``mfsim run``: step ``sim`` up to step ``until``, storing what is
    due after each step (:meth:`FrameOutput.store`), with a progress bar if asked.

    ``after_step(step)`` runs after each step is stored; a signal number it returns stops the
    run as that signal would (how Dask workers stop a run). ``timed``: time every pass, the
    guards and the output (as the pass "output": frames, index, checkpoints) into
    ``sim.pass_seconds``. Returns the wall seconds of the loop. A guard that trips marks the
    file failed and raises :class:`BlowUpError` (saying what the file keeps); a signal seen by
    ``stop`` checkpoints the step just done and raises :class:`RunInterrupted`.
    """
    start, n, out, writer = sim.step_index, sim.arrays.n, output.path, output.writer
    bar = progress_bar(until, initial=start, unit="step", enabled=progress, desc="run")
    t_loop = t_post = time.perf_counter()
    try:
        for s in sim.iter_steps(until, timed=timed):
            t_out = time.perf_counter()
            output.store(s)
            if timed:  # beside the solver's passes and the guards: frames with checkpoints
                sim.add_seconds("output", time.perf_counter() - t_out)
            bar.update(1)
            if after_step is not None:
                asked = after_step(s)  # a signal number: stop as that signal does
                if asked and stop is not None and stop.signum is None:
                    stop.signum = int(asked)
            if stop is not None and stop.signum is not None:
                output.checkpoint(s)
                name = signal.Signals(stop.signum).name
                msg = (
                    f"interrupted by {name} after step {s} of {until}; checkpoint written "
                    f"to {out}; resume with: mfsim resume {out}"
                )
                output.index()
                writer.set_status(f"interrupted: by {name} after step {s}")
                raise RunInterrupted(msg, stop.signum, s)
            now = time.perf_counter()
            if progress and now - t_post > 0.5:
                bar.set_postfix_str(f"{n * (s - start) / (now - t_loop):.3g} particle-steps/s")
                t_post = now
    except BlowUpError as exc:  # named by seeding index (Simulation.check)
        bar.close()
        output.index()
        writer.set_status(f"failed: {exc}")
        ck = output.last_checkpoint
        kept = f"; the {writer.n_frames} frame(s) before it are kept in {out}"
        if ck >= 0:
            kept += f", with the last good checkpoint (step {ck})"
        raise BlowUpError(str(exc) + kept, exc.step, exc.particles) from None
    except KeyboardInterrupt:
        bar.close()
        output.index()
        s, ck = sim.step_index, output.last_checkpoint
        writer.set_status(f"interrupted: after step {s} (checkpoint of step {ck})")
        signum = (stop.signum if stop is not None else None) or signal.SIGINT
        raise RunInterrupted(
            f"interrupted after step {s} of {until}; the last checkpoint (step {ck}) is in "
            f"{out}; resume with: mfsim resume {out}",
            signum,
            s,
        ) from None
    bar.close()
    return time.perf_counter() - t_loop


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
        return _run_locked(
            scene,
            pre,
            say,
            progress=progress,
            scene_path=scene_path,
            handle_signals=handle_signals,
            after_step=after_step,
            verbose=verbose,
        )
    finally:
        pre.lock.release()


def _run_locked(
    scene: Scene,
    pre: Preflight,
    say,
    *,
    progress: bool,
    scene_path: str,
    handle_signals: bool,
    after_step,
    verbose: bool,
) -> RunResult:
    """:func:`run_scene` once the checks have passed and the output is locked."""
    out, resuming = pre.out, pre.resuming
    steps = scene.simulation.n_steps
    if resuming and pre.done is not None:
        say(f"{out} is already complete ({steps} steps, {pre.done} frames); nothing to do")
        return RunResult(out, 0, 0, pre.done, 0.0, 0.0, resumed_from=steps)

    # seeded, solver built, guards set (the one stepper)
    sim = Simulation(scene, arrays=build_arrays(scene, progress=progress), warm_up=False)
    arrays = sim.arrays
    n = arrays.n
    store_active = arrays.has_open_sides  # frames/active: only when particles can leave
    counts = ", ".join(
        f"{name} {int((arrays.labels == k).sum())}" for k, name in enumerate(arrays.fluid_names)
    )
    say(f"{n} particles ({counts}), {arrays.d}D, {steps} steps of dt = {arrays.dt:g}")
    say(f"plan: {sim.describe()}")
    for hint in seeding_hints(scene) + mass_hints(scene):
        say(hint)

    compile_s = sim.warm_up()
    say(
        f"kernels ready in {compile_s:.1f} s (the first run compiles them; later runs load a cache)"
    )

    stop = _StopSignals(handle_signals)
    with stop:
        if resuming:
            store = FrameOutput.resume(sim, out)
            start = sim.step_index
            say(
                f"resuming {out} from the checkpoint of step {start} "
                f"({steps - start} steps to go, {store.writer.n_frames} frames kept)"
            )
        else:
            store = FrameOutput.create(sim, out, scene_path=scene_path)
            start = 0
        with store:
            if not resuming:
                store.start()
            seconds = step_and_store(
                sim,
                store,
                steps,
                stop=stop,
                progress=progress,
                after_step=after_step,
                timed=verbose,
            )
            frames = store.finish()
    result = RunResult(
        out, n, steps - start, frames, seconds, compile_s, resumed_from=start if resuming else None
    )
    say(
        f"wrote {frames} frames to {out} in {seconds:.1f} s "
        f"({result.particle_steps_per_second:.3g} particle-steps/s)"
    )
    if store_active:
        left = n - sim.n_active
        say(
            f"outflow: {left} of {n} particles left through {', '.join(arrays.open_side_names())}"
            f"; {n - left} remain"
        )
    if verbose and steps > start:
        say(f"time per step by pass: {sim.pass_split()}")
        if sim.neighbour_summary():
            say(sim.neighbour_summary())
    return result


def _check_resumable(scene: Scene, out: Path, src: str) -> int | None:
    """Refuse to resume ``out`` with a different scene. Returns its frame count if complete."""
    with RunFile(out) as run:
        if run.format_version < 2:
            raise InputError(
                f"{out}: cannot resume: format version {run.format_version} files "
                "have no checkpoints"
            )
        stored = run.scene
        try:  # re-validate with this mfsim: keys added since then compare at their defaults
            from mfsim.config import scene_from_dict

            stored = json.loads(
                json.dumps(effective_scene(scene_from_dict(stored, str(out))), sort_keys=True)
            )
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

        print(
            f"warning: {out} was written with other versions ({', '.join(changed)}); "
            "resumed frames may differ in the last bits",
            file=sys.stderr,
        )
    return None


def _decode_attr(v) -> str:
    return v.decode() if isinstance(v, bytes) else str(v)


def resume_run(path: str | Path, **kwargs) -> RunResult:
    """Continue the frame file ``path`` from its newest checkpoint, with its stored scene."""
    from mfsim.config import scene_from_dict

    p = Path(path)
    with RunFile(p) as run:
        if run.format_version < 2:
            raise InputError(
                f"{p}: cannot resume: format version {run.format_version} files "
                "have no checkpoints"
            )
        scene = scene_from_dict(run.scene, f"{p} (stored scene)")
        scene_path = _decode_attr(run.attrs.get("scene_path", ""))
    kwargs.setdefault("scene_path", scene_path)
    return run_scene(scene, p, resume=True, **kwargs)
