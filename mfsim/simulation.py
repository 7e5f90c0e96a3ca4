"""The one stepper: a scene's arrays, its solver, warmed kernels, the guards and pass times.

:class:`Simulation` is what everything that steps a scene uses: ``mfsim run``
(:func:`mfsim.driver.run_scene`, which adds frames, checkpoints and signals around it), the
Python API (``mfsim.Simulation``), :mod:`mfsim.validation` and the scripts. It

1. validates the scene (a :class:`~mfsim.config.schema.Scene` or a TOML-shaped dict) and seeds
   its arrays (:func:`mfsim.scene.build_arrays`), unless given arrays seeded (and perhaps
   edited) beforehand;
2. builds the solver the scene names (:data:`mfsim.solvers.SOLVERS`; any
   :class:`~mfsim.solvers.plan.Solver`);
3. compiles (or loads from numba's cache) every kernel the solver may call, outside any timed
   step, and keeps the seconds that took (:attr:`Simulation.compile_seconds`);
4. steps, checking the numerical guards (:class:`~mfsim.solvers.guards.Guard`, whose energy
   bound comes from the seeded state) after every step; a guard that trips raises
   :class:`~mfsim.errors.BlowUpError` naming the particles by seeding index, as frames do;
5. on request times every pass, and the guards beside them (:attr:`Simulation.pass_seconds`,
   :meth:`Simulation.pass_split`).

Three ways to step, all through the same guarded step::

    sim = Simulation(scene)                  # seeded, solver built, kernels compiled
    sim.step(100)                            # 100 steps; returns sim
    for step in sim.iter_steps(400):         # up to step index 400, one step at a time
        x, v, labels = sim.frame()           # (n, d), (n, d), (n,) in seeding order
    seconds = sim.run(200, callback=lambda s: print(s.step_index, s.time), every=50)

Timing the passes of a stretch of steps (what ``mfsim run -v`` and scripts/bench_run.py report)::

    sim.step()                               # an untimed step first, if the start is not wanted
    sim.reset_timers()
    sim.run(100, timed=True)
    sim.pass_seconds_per_step()              # {"relax": 0.012, "guards": 0.0004, ...} seconds
    print(sim.pass_split())                  # "relax 12 ms (40 %), neighbours ..."

A scene whose seeded arrays a script edits (a perturbed interface, two particles moved onto
each other) is built from those arrays: ``arrays = build_arrays(scene); edit(arrays);
Simulation(scene, arrays=arrays)``. ``guards=False`` leaves the guards out (for scripts that
check every step themselves); ``warm_up=False`` leaves compiling to :meth:`Simulation.warm_up`
(or to the first step).

A script with its own per-step checks that times the stepping alone (a sweep of solvers and
dt, say) steps through the same loop and reads the solver's own arrays::

    sim = Simulation(data, guards=False)     # data: a scene dict, any solver
    stepping = 0.0
    t0 = time.perf_counter()
    for step in sim.iter_steps():            # to the scene's steps (or end_time)
        stepping += time.perf_counter() - t0 # the step alone, compiled kernels
        x, v = sim.solver.active_state()     # solver order; sim.frame() for seeding order
        if not np.isfinite(v).all():         # the script's own stability test
            break
        t0 = time.perf_counter()
    rho = sim.solver.rho                     # solver-specific state (SPH: densities)

Adaptive time steps (``[simulation] time_step = "adaptive"``, :mod:`mfsim.solvers.timestep`):
before each step :meth:`Simulation.next_step` takes the smallest of the scene's dt, the CFL
bound of the fastest particle and the solver's stability bound, shortened to land on the next
frame time (``[output] interval``) exactly; :meth:`Simulation.iter_steps` and
:meth:`Simulation.run` go to ``end_time``, and :attr:`Simulation.frame_times` says when frames
fall::

    sim = Simulation(scene)                  # time_step = "adaptive"
    for step in sim.iter_steps():            # to end_time
        if sim.frame_times.index(sim.time) is not None:
            x, v, labels = sim.frame()       # a frame time: 0, interval, ..., end_time
    sim.dt_bounds()                          # {"dt": 0.2, "cfl": 0.9, "stability": 0.22, ...}

The solver is any :class:`~mfsim.solvers.plan.Solver`; ``sim.arrays`` holds the scene's
parameters and ``sim.step_index``, ``sim.time``, ``sim.dt`` (the last step's) the progress.
"""

from __future__ import annotations

import logging
import time
from typing import Callable, Iterator

import numba
import numpy as np

from mfsim.config import scene_from_dict
from mfsim.config.schema import Scene
from mfsim.errors import BlowUpError
from mfsim.jit import start_threads
from mfsim.scene.build import SceneArrays, build_arrays
from mfsim.solvers import make_solver
from mfsim.solvers.guards import Guard
from mfsim.solvers.neighbours import SortedNeighbourList
from mfsim.solvers.plan import Solver
from mfsim.solvers.timestep import FrameTimes, cfl_dt, max_speed
from mfsim.solvers.timestep import next_step as _next_step
from mfsim.threads import ThreadGovernor, resolve_threads


def _log_threads(msg: str) -> None:
    """Where a :class:`Simulation` says that it changed its thread count, by default."""
    logging.getLogger("mfsim").warning("mfsim: %s", msg)


class Simulation:
    """A scene being stepped in memory, with the same numerical guards as ``mfsim run``.

    ``scene``: a validated :class:`Scene` or a TOML-shaped dict (validated here; ``source``
    names it in error messages). ``arrays``: the scene's seeded arrays, if built (and edited)
    beforehand. ``guards``: check every step (default). ``warm_up``: compile the kernels now
    (default). ``threads``: the thread count of every step, or ``"auto"`` (default: the
    scene's ``[simulation] threads``, itself ``"auto"`` by default): from 1 up to numba's
    count in force at each step, the count that steps fastest as the run goes
    (:class:`~mfsim.threads.ThreadGovernor`); results are the same for any count. ``log``
    receives one line at each change of the thread count (default: a warning of the
    ``mfsim`` logger; None: silent).

    Attributes: ``scene``, ``arrays`` (:class:`~mfsim.scene.build.SceneArrays`), ``solver``
    (a :class:`~mfsim.solvers.plan.Solver`), ``guard`` (None without guards),
    ``compile_seconds`` (of :meth:`warm_up`; 0 before it), ``timed_steps`` (steps timed since
    the last :meth:`reset_timers`), ``threads`` (the fixed count, or None) and ``governor``
    (the :class:`~mfsim.threads.ThreadGovernor` of ``"auto"`` in the parallel order, else
    None).
    """

    def __init__(
        self,
        scene: Scene | dict,
        *,
        arrays: SceneArrays | None = None,
        guards: bool = True,
        warm_up: bool = True,
        source: str = "scene",
        threads: int | str | None = None,
        log: Callable[[str], None] | None = _log_threads,
    ):
        self.scene = scene if isinstance(scene, Scene) else scene_from_dict(scene, source)
        #: the fixed thread count of every step, or None: chosen as the run goes
        #: (:class:`~mfsim.threads.ThreadGovernor`, ``threads = "auto"``)
        self.threads = resolve_threads(
            self.scene.simulation.threads if threads is None else threads
        )
        self.governor: ThreadGovernor | None = None
        sim = self.scene.simulation
        # only DDR's parallel order runs its passes on several threads: nothing to govern else
        governed = self.threads is None and sim.solver == "ddr" and sim.order == "parallel"
        # before anything asks numba for its threads: governed steps spin while they wait
        # (the governor drops threads while the cores are taken), fixed counts sleep
        start_threads("spin" if governed else "passive")
        self.arrays = a = build_arrays(self.scene) if arrays is None else arrays
        self.solver: Solver = make_solver(a, sim.solver)
        if governed:
            self.governor = ThreadGovernor(log)
        # the energy bound of the seeded state: a resumed run checks exactly what a whole one does
        self.guard = (
            Guard(
                a.positions,
                a.velocities,
                a.labels,
                a.gravity,
                a.domain_min,
                a.domain_max,
                a.h,
                a.dt,
            )
            if guards
            else None
        )
        #: adaptive steps: the frame times the steps land on (None with fixed steps)
        self.frame_times = FrameTimes(a.interval, a.end_time) if self.adaptive else None
        #: adaptive steps: the largest acceleration of the last step, max_i |dv_i| / dt (0
        #: before the first), and the velocities before a step by seeding index (to take it)
        self.accel_max = 0.0
        self._v_before = np.zeros((a.n, a.d)) if self.adaptive else None
        self.compile_seconds = 0.0
        self.timed_steps = 0
        if warm_up:
            self.warm_up()

    # -- set-up ---------------------------------------------------------------------------
    def warm_up(self) -> float:
        """Compile (or load) every kernel the solver may call, leaving the state as it is;
        returns the seconds it took (also in :attr:`compile_seconds`)."""
        t0 = time.perf_counter()
        emission = getattr(self.solver, "emission", None)
        if emission is not None:  # the warm-up step's notes are not the run's
            emission.quiet = True
        try:
            self.solver.warm_up()
        finally:
            if emission is not None:
                emission.quiet = False
        if emission is not None:
            from mfsim.solvers.emit import too_close
            from mfsim.solvers.neighbours import seeding_order

            s = self.solver
            too_close(s.x[:0], s.x[:0], 1.0)
            for dt in (np.float64, np.float32):  # frames are re-ordered once some are emitted
                seeding_order(s.ids, s.x, s.v, s.labels, dt)
        self.compile_seconds = time.perf_counter() - t0
        return self.compile_seconds

    # -- stepping -------------------------------------------------------------------------
    def step(self, n: int = 1, timed: bool = False) -> "Simulation":
        """Advance n steps, checking the guards after each (``timed``: add each pass's and the
        guards' wall time to :attr:`pass_seconds`); returns self."""
        for _ in range(n):
            self._step(timed)
        return self

    def iter_steps(self, until: int | None = None, timed: bool = False) -> Iterator[int]:
        """Step up to step index ``until`` (default: the scene's :attr:`n_steps`; adaptive
        steps: to ``end_time``, and never past it), yielding the step index after each guarded
        step (none if the simulation is there already)."""
        if self.adaptive:
            while not self.finished and (until is None or self.solver.step_index < until):
                self._step(timed)
                yield self.solver.step_index
            return
        end = self.n_steps if until is None else int(until)
        while self.solver.step_index < end:
            self._step(timed)
            yield self.solver.step_index

    def run(
        self,
        steps: int | None = None,
        callback: Callable[["Simulation"], None] | None = None,
        every: int = 1,
        timed: bool = False,
    ) -> float:
        """Step ``steps`` more steps (default: up to the scene's :attr:`n_steps`; adaptive
        steps: to ``end_time``), calling ``callback(self)`` after every step whose index is a
        multiple of ``every``, and after the last. Returns the wall seconds of the loop,
        callbacks included."""
        if steps is None:
            end = None if self.adaptive else self.n_steps
        else:
            end = self.solver.step_index + int(steps)
        t0 = time.perf_counter()
        last = None
        for s in self.iter_steps(end, timed=timed):
            last = s
            if callback is not None and s % every == 0:
                callback(self)
        if callback is not None and last is not None and last % every != 0:
            callback(self)  # after the last step
        return time.perf_counter() - t0

    @property
    def adaptive(self) -> bool:
        """Whether steps are adaptive (``[simulation] time_step = "adaptive"``)."""
        return self.arrays.time_step == "adaptive"

    @property
    def finished(self) -> bool:
        """Whether the run is at its end: the scene's steps done (fixed), end_time reached
        (adaptive)."""
        if self.adaptive:
            return self.solver.time >= self.arrays.end_time
        return self.solver.step_index >= self.n_steps

    def dt_bounds(self) -> dict[str, float]:
        """The bounds on the next adaptive step, from the current state: ``dt`` (the
        scene's, the largest), ``cfl`` (dt (v_max + a dt) <= cfl h: the fastest particle's
        speed and the largest acceleration a, gravity's or the last step's, :attr:`accel_max`),
        ``stability`` (the solver's) and ``frame`` (the time to the next frame); ``v_max`` the
        fastest speed."""
        s, a = self.solver, self.arrays
        v_max = max_speed(s.active_state()[1])
        accel = max(s.gravity_max(), self.accel_max)
        out = {
            "dt": float(a.dt),
            "cfl": cfl_dt(v_max, accel, a.h, a.cfl),
            "stability": float(s.stable_dt(v_max)),
            "v_max": v_max,
        }
        if self.frame_times is not None:
            out["frame"] = self.frame_times.next_after(s.time) - s.time
        return out

    def next_step(self) -> tuple[float, float]:
        """(dt, time after it) of the next adaptive step: under the smallest of the scene's
        dt, the CFL and the stability bound, one of the fewest equal steps to the next frame
        time, the last of which ends on it exactly (:func:`mfsim.solvers.timestep.next_step`)."""
        b = self.dt_bounds()
        bound = min(b["dt"], b["cfl"], b["stability"])
        return _next_step(self.solver.time, bound, self.frame_times)

    def _step(self, timed: bool) -> None:
        gov, before = self.governor, numba.get_num_threads()
        if gov is not None:
            threads = gov.threads_for_step()
        elif self.threads is not None:
            # a fixed count, at most numba's (a scene may name more threads than a machine has)
            threads = min(self.threads, numba.config.NUMBA_NUM_THREADS)
        else:
            threads = before  # "auto" in the sequential order: one thread's passes
        if threads != before:
            numba.set_num_threads(threads)
        nb = self.solver.neighbours
        if isinstance(nb, SortedNeighbourList):
            nb.reschedule(threads)  # lists built at another count: spread the slabs again
        w0, c0 = time.perf_counter(), time.process_time()
        try:
            self._step_at(timed)
        finally:
            if threads != before:
                numba.set_num_threads(before)  # the caller's count, as it was
        if gov is not None:
            gov.after_step(time.perf_counter() - w0, time.process_time() - c0)

    def _step_at(self, timed: bool) -> None:
        if self.adaptive:
            t0 = time.perf_counter()
            s = self.solver
            dt, t_after = self.next_step()
            na, vb = s.n_active, self._v_before
            vb[s.ids[:na]] = s.v[:na]  # by seeding index: a step may re-order the particles
            if timed:
                self.add_seconds("timestep", time.perf_counter() - t0)
            s.step(timed=timed, dt=dt, t_after=t_after)
            t0 = time.perf_counter()
            na = s.n_active  # those still in: particles that left do not count
            emission = getattr(s, "emission", None)
            if emission is not None:  # nor those emitted after the step (at the prefix's end)
                na -= emission.last_count
            dv = s.v[:na] - vb[s.ids[:na]]
            self.accel_max = max_speed(dv) / s.dt
            if timed:
                self.add_seconds("timestep", time.perf_counter() - t0)
        else:
            self.solver.step(timed=timed)
        if timed:
            self.timed_steps += 1
            if self.guard is not None:
                t0 = time.perf_counter()
                self.check()
                self.add_seconds("guards", time.perf_counter() - t0)
        elif self.guard is not None:
            self.check()

    def check(self) -> None:
        """Check the particles still in the simulation with the guards (after a step).

        Raises :class:`BlowUpError` naming particles by seeding index, as frames do."""
        if self.guard is None:
            return
        s = self.solver
        try:
            self.guard.check(*s.active_state(), s.step_index, dt=s.dt)
        except BlowUpError as exc:
            # the guard names rows of the solver's current order; say it again by seeding index
            x, v, _ = s.frame_arrays()
            names = None
            if s.n_active < self.arrays.n:  # only those still in the simulation
                names = np.flatnonzero(s.active_mask())
                x, v = x[names], v[names]
            try:
                self.guard.check(x, v, exc.step, names, dt=s.dt)
            except BlowUpError as again:
                raise again from None
            raise

    # -- pass times -----------------------------------------------------------------------
    @property
    def pass_seconds(self) -> dict[str, float]:
        """Wall seconds per pass name over the timed steps (with "guards", and what callers
        add with :meth:`add_seconds`)."""
        return self.solver.pass_seconds

    def add_seconds(self, name: str, seconds: float) -> None:
        """Count ``seconds`` under ``name`` beside the passes (e.g. "output" for frames)."""
        ps = self.solver.pass_seconds
        ps[name] = ps.get(name, 0.0) + seconds

    def reset_timers(self) -> None:
        """Forget the pass times and the count of timed steps."""
        self.solver.pass_seconds.clear()
        self.timed_steps = 0

    def pass_seconds_per_step(self) -> dict[str, float]:
        """Seconds per timed step of every pass, longest first ({} before any timed step)."""
        n = self.timed_steps
        if n == 0:
            return {}
        return {k: v / n for k, v in sorted(self.pass_seconds.items(), key=lambda kv: -kv[1])}

    def pass_split(self) -> str:
        """The time per step by pass, longest first: ``"relax 12.3 ms (40 %), ..."``."""
        per = self.pass_seconds_per_step()
        total = sum(per.values()) or 1.0
        return ", ".join(f"{k} {v * 1e3:.3g} ms ({100 * v / total:.0f} %)" for k, v in per.items())

    def neighbour_summary(self) -> str:
        """One line of neighbour-list statistics ("" for a solver without lists)."""
        nb = self.solver.neighbours
        if nb is None:
            return ""
        patched = ""
        if isinstance(nb, SortedNeighbourList) and nb.patches:
            patched = f", {nb.patches} patches ({nb.patched_pairs} missing pairs found)"
        return (
            f"neighbour lists: {nb.builds} builds{patched}, "
            f"{int(nb.offsets[-1]) / max(self.arrays.n, 1):.0f} candidates per particle"
        )

    # -- state ----------------------------------------------------------------------------
    def state(self) -> dict:
        """What a checkpoint holds to continue exactly: the solver's :meth:`state` and, with
        adaptive steps, :attr:`accel_max` (the last step's acceleration, which bounds the
        next step)."""
        st = self.solver.state()
        if self.adaptive:
            st["accel_max"] = self.accel_max
        return st

    def set_state(self, state: dict) -> None:
        """Restore a :meth:`state`."""
        self.solver.set_state(state)
        self.accel_max = float(state.get("accel_max", 0.0))

    def frame(self, dtype=None) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(x (m, d), v (m, d), labels (m,)) in seeding order, of the m = :attr:`n_exist`
        particles that exist, without copying where the solver keeps that order (do not
        change them); x and v of float type ``dtype``."""
        x, v, lab = self.solver.frame_arrays(dtype)
        m = self.n_exist
        if m < x.shape[0]:
            return x[:m], v[:m], lab[:m]
        return x, v, lab

    @property
    def n_exist(self) -> int:
        """Particles that exist: all but those the emitters have not emitted yet (the first
        n_exist of the seeding order)."""
        return int(getattr(self.solver, "n_exist", self.arrays.n))

    def describe(self) -> str:
        """One line naming the solver's plan of passes."""
        return self.solver.describe()

    @property
    def n_steps(self) -> int:
        """The scene's planned steps (adaptive steps: the fewest the run can take; it runs
        to end_time)."""
        return self.arrays.n_steps

    @property
    def step_index(self) -> int:
        return self.solver.step_index

    @property
    def time(self) -> float:
        return self.solver.time

    @property
    def dt(self) -> float:
        """The last step's dt (the scene's before the first step)."""
        return self.solver.dt

    @property
    def positions(self) -> np.ndarray:
        """(m, d) positions in seeding order of the m particles that exist (a copy)."""
        return np.array(self.frame()[0])

    @property
    def velocities(self) -> np.ndarray:
        """(m, d) velocities in seeding order of the m particles that exist (a copy)."""
        return np.array(self.frame()[1])

    @property
    def labels(self) -> np.ndarray:
        """(m,) fluid index of each particle that exists, seeding order (a copy)."""
        return np.array(self.frame()[2])

    @property
    def active(self) -> np.ndarray:
        """(m,) bool, seeding order, the particles that exist: False for particles that left through an open side
        (``[domain] open``; their positions and velocities stay where they left)."""
        return self.solver.active_mask()[: self.n_exist]

    @property
    def n_active(self) -> int:
        """Particles still in the simulation."""
        return int(self.solver.n_active)

    @property
    def fluid_names(self) -> list[str]:
        return list(self.arrays.fluid_names)
