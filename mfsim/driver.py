"""The one driver loop: scene -> arrays -> solver steps -> HDF5 frames and checkpoints.

:func:`run_scene` is what ``mfsim run`` (and ``mfsim resume``) calls and what scripts and
notebooks can call directly. A run:

1. checks, before computing or writing anything, that the scene fits in memory, that the
   output can be written (and that the disk holds it), or, when resuming, that the file's
   stored scene is the scene given;
2. seeds the particles, builds the solver and compiles its kernels
   (:class:`mfsim.simulation.Simulation`, the one stepper, which also holds the guards);
3. creates the frame file under a temporary name, writes frame 0 and the checkpoint of step 0,
   and renames it into place (or, resuming, restores the newest valid checkpoint and marks the
   frames after it incomplete);
4. steps, checking every step with the numerical guards, storing a frame every
   ``[output] every`` steps and a checkpoint every ``[output] checkpoint_every`` steps
   (:func:`step_and_store` with a :class:`FrameOutput`; scripts/bench_run.py times the same);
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
from tqdm import tqdm

from mfsim.config.schema import Scene
from mfsim.errors import BlowUpError, InputError, MfsimError
from mfsim.io.hdf5 import FrameWriter, RunFile, frame_index, frames_planned, versions
from mfsim.io.xdmf import write_xdmf
from mfsim.scene.build import SceneArrays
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


def seeding_hints(scene: Scene) -> list[str]:
    """Warnings for DDR blocks seeded far from their fluid's rest density.

    Two references bound where a lattice of a given spacing settles: its kernel sum
    (:func:`lattice_density`; walls and free surfaces pull a fluid towards it) and the rest
    density at which its bulk pressure vanishes with the near pressure counted
    (:func:`rest_density_at_rest`). Warn when the fluid's rest_density lies outside both by more
    than half, and name the spacing of zero bulk pressure.
    """
    if scene.simulation.solver != "ddr" or scene.ddr.stiffness <= 0.0:
        return []
    d, h = scene.simulation.dimensions, scene.simulation.kernel_radius
    k, kn = scene.ddr.stiffness, scene.ddr.near_stiffness
    rho0 = {f.name: f.rest_density for f in scene.fluids}
    out = []
    for b, blk in enumerate(scene.blocks):
        spacing = blk.spacing if blk.spacing is not None else 0.5 * h
        if spacing >= h:
            continue
        lattice = lattice_density(spacing, h, d)
        at_rest = rest_density_at_rest(spacing, h, d, k, kn)
        want = rho0[blk.fluid]
        lo, hi = min(lattice, at_rest) / 1.5, max(lattice, at_rest) * 1.5
        if not lo <= want <= hi:
            verb = "expand" if want < lo else "collapse"
            try:
                better = f"spacing {spacing_at_rest(want, h, d, k, kn):.3g} starts near rest"
            except ValueError:
                better = "no spacing between 0.15 h and 0.95 h starts at rest"
            out.append(
                f"warning: blocks[{b}]: spacing {spacing:g} seeds kernel-sum density "
                f"{lattice:.3g} (bulk at rest for rest_density {at_rest:.3g}), but "
                f"{blk.fluid!r} has rest_density {want:g}: it will {verb} at the start ({better})"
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


def check_output_path(path: str | Path, overwrite: bool) -> Path:
    """Fail early, before anything is computed or written, if ``path`` cannot be written."""
    p = Path(path)
    if p.is_dir():
        raise InputError(f"{p}: output path is a directory; give a file name such as out.h5")
    if p.exists() and not overwrite:
        raise InputError(f"{p}: output file exists; pass --overwrite to replace it "
                         "(or --resume to continue it)")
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

    def __init__(self, sim: Simulation, writer: FrameWriter, path: Path, steps: int,
                 last_checkpoint: int = -1):
        self.sim, self.writer, self.path, self.steps = sim, writer, Path(path), int(steps)
        self.every = sim.scene.output.every
        self.checkpoint_every = sim.scene.output.checkpoint_every
        self.store_active = writer.active is not None
        self.last_checkpoint = last_checkpoint  #: step of the newest checkpoint written (-1: none)
        self._t_index = time.perf_counter()

    @classmethod
    def create(cls, sim: Simulation, path: str | Path, *, steps: int | None = None,
               scene_path: str = "") -> "FrameOutput":
        """A new frame file for a run to step ``steps`` (default: the scene's)."""
        a, out = sim.arrays, sim.scene.output
        steps = sim.n_steps if steps is None else int(steps)
        writer = FrameWriter.create(
            path, run_metadata(sim, steps, scene_path), _fluid_columns(a), n_particles=a.n,
            dimensions=a.d, frames=frames_planned(steps, out.every), precision=out.precision,
            store_velocities=out.velocities, store_active=a.has_open_sides,  # can leave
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
        self.writer.write_frame(step, self.sim.time, x, v, lab,
                                active=self.sim.active if self.store_active else None)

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


def step_and_store(sim: Simulation, output: FrameOutput, until: int, *,
                   stop: "_StopSignals | None" = None, progress: bool = False,
                   after_step: Callable[[int], None] | None = None,
                   timed: bool = False) -> float:
    """The stepping loop of ``mfsim run``: step ``sim`` up to step ``until``, storing what is
    due after each step (:meth:`FrameOutput.store`), with a progress bar if asked.

    ``after_step(step)`` runs after each step is stored. ``timed``: time every pass, the
    guards and the output (as the pass "output": frames, index, checkpoints) into
    ``sim.pass_seconds``. Returns the wall seconds of the loop. A guard that trips marks the
    file failed and raises :class:`BlowUpError` (saying what the file keeps); a signal seen by
    ``stop`` checkpoints the step just done and raises :class:`RunInterrupted`.
    """
    start, n, out, writer = sim.step_index, sim.arrays.n, output.path, output.writer
    bar = tqdm(total=until, initial=start, unit="step", disable=not progress,
               dynamic_ncols=True, mininterval=0.5, leave=False)
    t_loop = t_post = time.perf_counter()
    try:
        for s in sim.iter_steps(until, timed=timed):
            t_out = time.perf_counter()
            output.store(s)
            if timed:  # beside the solver's passes and the guards: frames with checkpoints
                sim.add_seconds("output", time.perf_counter() - t_out)
            bar.update(1)
            if after_step is not None:
                after_step(s)
            if stop is not None and stop.signum is not None:
                output.checkpoint(s)
                name = signal.Signals(stop.signum).name
                msg = (f"interrupted by {name} after step {s} of {until}; checkpoint written "
                       f"to {out}; resume with: mfsim resume {out}")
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
            f"{out}; resume with: mfsim resume {out}", signum, s) from None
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
    is stored (for tests and monitoring). ``verbose`` times every pass and logs the split at
    the end. Raises :class:`InputError` before writing anything if
    the input or output is bad, :class:`BlowUpError` (after marking the file's status) if a
    numerical guard trips, :class:`RunInterrupted` after SIGINT or SIGTERM.
    """
    say = log or (lambda msg: None)
    src = scene_path or "scene"
    out = Path(output if output is not None else scene.output.path)
    if resume and overwrite:
        raise InputError(f"{out}: give --resume or --overwrite, not both")
    check_memory(scene, src)
    resuming = resume and out.exists()
    steps, every = scene.simulation.n_steps, scene.output.every
    if resuming:
        done = _check_resumable(scene, out, src)
        if done is not None:
            say(f"{out} is already complete ({steps} steps, {done} frames); nothing to do")
            return RunResult(out, 0, 0, done, 0.0, 0.0, resumed_from=steps)
    else:
        out = check_output_path(out, overwrite)

    sim = Simulation(scene, warm_up=False)  # seeded, solver built, guards set
    arrays = sim.arrays
    n = arrays.n
    n_frames_planned = frames_planned(steps, every)
    store_active = arrays.has_open_sides  # frames/active: only when particles can leave
    if not resuming:
        item = np.dtype(scene.output.precision).itemsize
        per_frame = n * (arrays.d * item * (2 if scene.output.velocities else 1) + 1
                         + (1 if store_active else 0)) + 16
        check_disk(out, n_frames_planned * per_frame + 2 * n * (arrays.d * 32 + 32))
    counts = ", ".join(
        f"{name} {int((arrays.labels == k).sum())}" for k, name in enumerate(arrays.fluid_names)
    )
    say(f"{n} particles ({counts}), {arrays.d}D, {steps} steps of dt = {arrays.dt:g}")
    say(f"plan: {sim.describe()}")
    for hint in seeding_hints(scene) + mass_hints(scene):
        say(hint)

    compile_s = sim.warm_up()
    say(f"kernels ready in {compile_s:.1f} s (the first run compiles them; later runs load a cache)")

    stop = _StopSignals(handle_signals)
    with stop:
        if resuming:
            store = FrameOutput.resume(sim, out)
            start = sim.step_index
            say(f"resuming {out} from the checkpoint of step {start} "
                f"({steps - start} steps to go, {store.writer.n_frames} frames kept)")
        else:
            store = FrameOutput.create(sim, out, scene_path=scene_path)
            start = 0
        with store:
            if not resuming:
                store.start()
            seconds = step_and_store(sim, store, steps, stop=stop, progress=progress,
                                     after_step=after_step, timed=verbose)
            frames = store.finish()
    result = RunResult(out, n, steps - start, frames, seconds, compile_s,
                       resumed_from=start if resuming else None)
    say(
        f"wrote {frames} frames to {out} in {seconds:.1f} s "
        f"({result.particle_steps_per_second:.3g} particle-steps/s)"
    )
    if store_active:
        left = n - sim.n_active
        say(f"outflow: {left} of {n} particles left through {', '.join(arrays.open_side_names())}"
            f"; {n - left} remain")
    if verbose and steps > start:
        say(f"time per step by pass: {sim.pass_split()}")
        if sim.neighbour_summary():
            say(sim.neighbour_summary())
    return result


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
