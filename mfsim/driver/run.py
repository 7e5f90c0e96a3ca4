"""The one driver loop (:func:`step_and_store`) and the runs around it: :func:`run_scene`
(``mfsim run``) and :func:`resume_run` (``mfsim resume``). See :mod:`mfsim.driver`."""

from __future__ import annotations

import signal
import sys
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Callable

from mfsim.config.schema import Scene
from mfsim.driver.checks import Preflight, preflight
from mfsim.driver.hints import seeding_hints
from mfsim.driver.output import FrameOutput
from mfsim.driver.resume import decode_attr
from mfsim.driver.signals import RunInterrupted, StopSignals
from mfsim.errors import BlowUpError, InputError
from mfsim.io.hdf5 import RunFile
from mfsim.progress import progress_bar
from mfsim.scene.build import build_arrays
from mfsim.scene.masses import mass_hints
from mfsim.simulation import Simulation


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


def step_and_store(
    sim: Simulation,
    output: FrameOutput,
    until: int | None,
    *,
    stop: StopSignals | None = None,
    progress: bool = False,
    after_step: Callable[[int], None] | None = None,
    timed: bool = False,
) -> float:
    """The stepping loop of ``mfsim run``: step ``sim`` up to step ``until`` (None: to the
    scene's end, end_time with adaptive steps), storing what is due after each step
    (:meth:`FrameOutput.store`), with a progress bar if asked (of steps; of frames with
    adaptive steps, whose count is not known in advance).

    ``after_step(step)`` runs after each step is stored; a signal number it returns stops the
    run as that signal would (how Dask workers stop a run). ``timed``: time every pass, the
    guards and the output (as the pass "output": frames, index, checkpoints) into
    ``sim.pass_seconds``. Returns the wall seconds of the loop. A guard that trips marks the
    file failed and raises :class:`BlowUpError` (saying what the file keeps); a signal seen by
    ``stop`` checkpoints the step just done and raises :class:`RunInterrupted`.
    """
    start, n, out, writer = sim.step_index, sim.arrays.n, output.path, output.writer
    adaptive = sim.adaptive
    if adaptive:
        bar = progress_bar(
            writer.frames_planned,
            initial=writer.n_frames,
            unit="frame",
            enabled=progress,
            desc="run",
        )
        of = f" (t = {{t:.6g}} of {sim.arrays.end_time:g})"
    else:
        until = sim.n_steps if until is None else until
        bar = progress_bar(until, initial=start, unit="step", enabled=progress, desc="run")
        of = f" of {until}"
    t_loop = t_post = time.perf_counter()
    try:
        for s in sim.iter_steps(until, timed=timed):
            t_out = time.perf_counter()
            frames = writer.n_frames
            output.store(s)
            if timed:  # beside the solver's passes and the guards: frames with checkpoints
                sim.add_seconds("output", time.perf_counter() - t_out)
            if not adaptive:
                bar.update(1)
            elif writer.n_frames > frames:
                bar.update(writer.n_frames - frames)
            if after_step is not None:
                asked = after_step(s)  # a signal number: stop as that signal does
                if asked and stop is not None and stop.signum is None:
                    stop.signum = int(asked)
            if stop is not None and stop.signum is not None:
                output.checkpoint(s)
                name = signal.Signals(stop.signum).name
                msg = (
                    f"interrupted by {name} after step {s}{of.format(t=sim.time)}; checkpoint "
                    f"written to {out}; resume with: mfsim resume {out}"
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
            f"interrupted after step {s}{of.format(t=sim.time)}; the last checkpoint (step "
            f"{ck}) is in {out}; resume with: mfsim resume {out}",
            signum,
            s,
        ) from None
    bar.close()
    return time.perf_counter() - t_loop


def _above_bar(say: Callable[[str], None]) -> Callable[[str], None]:
    """``say`` for lines that come while the progress bar runs (the thread count's changes):
    a terminal's bar is cleared for the line and drawn again below it."""
    from tqdm import tqdm

    def line(msg: str) -> None:
        with tqdm.external_write_mode(file=sys.stderr):
            say(msg)

    return line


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
    threads: int | str | None = None,
) -> RunResult:
    """Run a validated scene and store its frames and checkpoints.

    ``output`` overrides ``[output] path``. ``resume``: continue the output file from its
    newest checkpoint (a new run if the file does not exist; refused if its scene differs).
    ``log`` receives one-line status messages. ``after_step(step)`` is called after each step
    is stored (for tests and monitoring); a signal number it returns stops the run as that
    signal would (checkpoint, status, :class:`RunInterrupted`): how Dask workers stop. ``verbose`` times every pass and logs the split at
    the end. ``threads``: the thread count of every step, or ``"auto"`` (default: the scene's
    ``[simulation] threads``; see :class:`~mfsim.simulation.Simulation`). Raises :class:`InputError` before writing anything if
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
            threads=threads,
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
    threads: int | str | None = None,
) -> RunResult:
    """:func:`run_scene` once the checks have passed and the output is locked."""
    out, resuming = pre.out, pre.resuming
    steps = scene.simulation.n_steps
    adaptive = scene.simulation.adaptive
    if resuming and pre.done is not None:
        what = "" if adaptive else f"{steps} steps, "
        say(f"{out} is already complete ({what}{pre.done} frames); nothing to do")
        return RunResult(out, 0, 0, pre.done, 0.0, 0.0, resumed_from=None if adaptive else steps)

    # seeded, solver built, guards set (the one stepper)
    sim = Simulation(
        scene,
        arrays=build_arrays(scene, progress=progress),
        warm_up=False,
        threads=threads,
        log=_above_bar(say),
    )
    arrays = sim.arrays
    n = arrays.n
    store_active = arrays.has_open_sides  # frames/active: only when particles can leave
    counts = ", ".join(
        f"{name} {int((arrays.labels == k).sum())}" for k, name in enumerate(arrays.fluid_names)
    )
    if adaptive:
        say(
            f"{n} particles ({counts}), {arrays.d}D, adaptive steps of dt <= {arrays.dt:g} "
            f"(cfl {arrays.cfl:g}) to t = {arrays.end_time:g}, a frame every "
            f"{arrays.interval:g}"
        )
    else:
        say(f"{n} particles ({counts}), {arrays.d}D, {steps} steps of dt = {arrays.dt:g}")
    for line, rec in zip(pre.meshes, arrays.obstacle_meshes):
        say(f"{line}; field {rec['cache']}")
    say(f"plan: {sim.describe()}")
    for hint in seeding_hints(scene) + mass_hints(scene):
        say(hint)

    compile_s = sim.warm_up()
    say(
        f"kernels ready in {compile_s:.1f} s (the first run compiles them; later runs load a cache)"
    )

    stop = StopSignals(handle_signals)
    with stop:
        if resuming:
            store = FrameOutput.resume(sim, out)
            start = sim.step_index
            to_go = (
                f"t = {sim.time:.6g} of {arrays.end_time:g}"
                if adaptive
                else f"{steps - start} steps to go"
            )
            say(
                f"resuming {out} from the checkpoint of step {start} "
                f"({to_go}, {store.writer.n_frames} frames kept)"
            )
        else:
            store = FrameOutput.create(sim, out, scene_path=scene_path)
            start = 0
        t_start = sim.time
        with store:
            if not resuming:
                store.start()
            seconds = step_and_store(
                sim,
                store,
                None if adaptive else steps,
                stop=stop,
                progress=progress,
                after_step=after_step,
                timed=verbose,
            )
            frames = store.finish()
    result = RunResult(
        out,
        n,
        sim.step_index - start,
        frames,
        seconds,
        compile_s,
        resumed_from=start if resuming else None,
    )
    say(
        f"wrote {frames} frames to {out} in {seconds:.1f} s "
        f"({result.particle_steps_per_second:.3g} particle-steps/s)"
    )
    if arrays.emitters is not None:
        n = sim.n_exist  # those that exist
        say(f"emitters: {n - arrays.n_seeded} of up to {arrays.n - arrays.n_seeded} emitted")
    if store_active:
        left = n - sim.n_active
        say(
            f"outflow: {left} of {n} particles left through {', '.join(arrays.open_side_names())}"
            f"; {n - left} remain"
        )
    if adaptive:
        taken = sim.step_index - start
        say(
            f"adaptive steps: {taken} steps to t = {sim.time:g}"
            + (f", mean dt {(sim.time - t_start) / taken:.4g}" if taken else "")
        )
    if verbose and sim.step_index > start:
        say(f"time per step by pass: {sim.pass_split()}")
        if sim.neighbour_summary():
            say(sim.neighbour_summary())
    return result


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
        scene_path = decode_attr(run.attrs.get("scene_path", ""))
        # relative mesh files are found from the scene file's folder, as in the first run
        base = Path(scene_path).parent if scene_path else None
        scene = scene_from_dict(run.scene, f"{p} (stored scene)", base_dir=base)
    kwargs.setdefault("scene_path", scene_path)
    return run_scene(scene, p, resume=True, **kwargs)
