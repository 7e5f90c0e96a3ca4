"""How many threads a step runs on: fixed, or chosen as the run goes (``threads = "auto"``).

A parallel step runs dozens of parallel regions (each pair pass sweeps the even slabs, then
the odd ones: :mod:`mfsim.solvers.ddr`), and every region ends at a barrier that waits for its
slowest thread. On a machine that other processes share, the OS takes a core away from one of
the threads now and then, and every barrier then waits for it: two threads sharing two cores
with one busy process step several times slower than one thread does beside it.

:class:`ThreadGovernor` watches the steps and picks the thread count that steps fastest, from
1 up to numba's thread count in force when a step starts (:func:`numba.get_num_threads`: what
``NUMBA_NUM_THREADS``, ``mfsim run --threads`` or the caller's ``numba.set_num_threads`` set):

- after every step it adds the step's wall time and the process's CPU time (all its threads);
  over a window of steps, a CPU time well under ``threads x wall`` means the threads did not
  get their cores, and it *probes* fewer threads (as many as the CPU time says the process
  got, at least one fewer);
- while on fewer threads than the ceiling it probes more now and then (every ``up_every``
  seconds of stepping, doubled after every probe that loses, up to ``up_every_max``; while
  the kernel's count of runnable threads, /proc/loadavg, leaves no core free, only every
  ``up_every_max``), so that the threads come back when the load leaves;
- a probe runs a few steps at the other count and compares their median wall time with the
  median of the steps just before it at the current count. More threads are kept only if
  they are faster by a margin, and so are fewer threads, unless the kernel's count of
  runnable threads showed other processes running over the window: then fewer threads are
  kept if they are not slower (at the same speed they leave a core to the processes that took
  it, and their steps wait at no barrier for a descheduled thread; without such processes a
  low CPU share comes from the step's serial parts, and the margin keeps noise from dropping
  threads that are faster). A probe whose first step is far slower stops after that step.

Results do not depend on the thread count (the slabs of one parity share no particle, and each
slab runs in index order), so switching mid-run changes no frame; only the wall time changes.
Each switch is said once, in one line, through ``log``.
"""

from __future__ import annotations

import os
import statistics
import time
from typing import Callable

import numba


def resolve_threads(value) -> int | None:
    """A ``threads`` setting as the stepper takes it: None for ``"auto"`` (the governor), else
    the fixed count (an int of at least 1)."""
    if value is None or value == "auto":
        return None
    return max(1, int(value))


class ThreadGovernor:
    """Picks the thread count of each step (see the module's docstring).

    Use: ``t = gov.threads_for_step()`` before a step (set it with ``numba.set_num_threads``),
    ``gov.after_step(wall, cpu)`` after it with the step's wall and process CPU seconds.
    ``log(msg)`` receives one line per switch. The other arguments are the policy: ``window``
    steps of CPU over wall, a probe of ``probe_steps`` steps against the median of the last
    ``window`` at the current count, kept if faster than ``keep`` times it (a probe of fewer
    threads while other processes were runnable: not slower than ``keep_fewer`` times it); a
    probe stops after its first step if that is slower than ``abort`` times the median; a
    share of CPU under ``starved`` of the threads' asks for a probe of fewer. ``clock`` (seconds),
    ``runnable`` (the machine's runnable threads, or None: :func:`runnable_threads`) and
    ``cores`` (:func:`usable_cores`) are for tests.
    """

    def __init__(
        self,
        log: Callable[[str], None] | None = None,
        *,
        window: int = 4,
        probe_steps: int = 3,
        keep: float = 0.9,
        keep_fewer: float = 1.0,
        abort: float = 1.5,
        starved: float = 0.75,
        up_every: float = 2.0,
        up_every_max: float = 20.0,
        clock: Callable[[], float] = time.perf_counter,
        runnable: Callable[[], int | None] | None = None,
        cores: int | None = None,
    ):
        self.log = log
        self.runnable = runnable_threads if runnable is None else runnable
        self.cores = usable_cores() if cores is None else int(cores)
        self.window, self.probe_steps = int(window), int(probe_steps)
        self.keep, self.keep_fewer = keep, keep_fewer
        self.abort, self.starved = abort, starved
        self.up_every0, self.up_every_max = up_every, up_every_max
        self.clock = clock
        self.current: int | None = None  # threads of the steps between probes
        self.ceiling = 1
        self.probe: int | None = None  # the count being probed, if any
        self._others_seen = False  # other processes ran over the window before the probe
        self._probe_walls: list[float] = []
        self._walls: list[float] = []  # the last window steps' wall seconds at `current`
        self._cpus: list[float] = []
        self._others: list[int] = []  # runnable threads of other processes, after each step
        self._last_up = 0.0
        self._up_every = up_every
        self._down_every = 0.0  # after a down probe loses: wait this long before another
        self._next_up = 0.0  # clock time of the next probe of more threads
        self._next_down = 0.0
        self.switches = 0  # how many times the count changed (tests, reports)
        self.probes = 0
        self.history: list[tuple[int, int]] = []  # (steps seen, threads) at every switch
        self.steps = 0

    # -- the two calls around a step ------------------------------------------------------
    def threads_for_step(self) -> int:
        """The thread count of the next step (1 .. the ceiling in force now)."""
        ceiling = max(1, numba.get_num_threads())
        if self.current is None or ceiling != self.ceiling:
            # first step, or the caller changed numba's count: start again from the ceiling
            self.ceiling = ceiling
            self.current = ceiling if self.current is None else min(self.current, ceiling)
            self._reset_window()
            self.probe = None
            self._last_up = self.clock()
            self._next_up = self._last_up + self._up_every
        now = self.clock()
        if self.probe is None and self.current < self.ceiling and now >= self._next_up:
            if len(self._walls) >= self.window and (
                self._free_cores() > 0 or now - self._last_up >= self.up_every_max
            ):
                self._last_up = now
                self._start_probe(min(self.ceiling, 2 * self.current))
        return self.probe if self.probe is not None else self.current

    def _free_cores(self) -> float:
        """Cores the other processes left free over the window, by the kernel's count of
        runnable threads (/proc/loadavg); the cores not held by this process's threads when
        that count is unknown (every probe then runs)."""
        if not self._others:
            return float(self.cores - self.current)
        return self.cores - self.current - statistics.mean(self._others)

    def after_step(self, wall: float, cpu: float) -> None:
        """Record the step just run (its wall and process CPU seconds)."""
        self.steps += 1
        if self.probe is not None:
            self._probe_walls.append(wall)
            ref = statistics.median(self._walls)
            first_bad = len(self._probe_walls) == 1 and wall > self.abort * ref
            if first_bad or len(self._probe_walls) >= self.probe_steps:
                med = statistics.median(self._probe_walls)
                if self.probe < self.current and self._others_seen:
                    self._end_probe(med <= self.keep_fewer * ref)
                else:
                    self._end_probe(med < self.keep * ref)
            return
        self._walls.append(wall)
        self._cpus.append(cpu)
        running = self.runnable()
        if running is not None:
            # those of others: this thread is running as it reads the count
            self._others.append(max(0, running - 1))
        if len(self._walls) > self.window:
            del self._walls[0], self._cpus[0]
        if len(self._others) > self.window:
            del self._others[0]
        if self.current > 1 and len(self._walls) >= 2 and self.clock() >= self._next_down:
            got = sum(self._cpus) / max(sum(self._walls), 1e-12)  # cores the process had
            if got < self.starved * self.current:
                self._start_probe(max(1, min(self.current - 1, int(got + 0.5))))

    # -- probes -----------------------------------------------------------------------------
    def _start_probe(self, threads: int) -> None:
        # other processes runnable after at least half the window's steps (/proc/loadavg)
        self._others_seen = bool(self._others) and (
            sum(1 for o in self._others if o >= 1) * 2 >= len(self._others)
        )
        self.probes += 1
        self.probe = threads
        self._probe_walls = []

    def _end_probe(self, won: bool) -> None:
        old, new = self.current, self.probe
        self.probe = None
        now = self.clock()
        if won:
            self.current = new
            self.switches += 1
            self.history.append((self.steps, new))
            self._reset_window()
            self._up_every = self.up_every0
            self._next_up = now + self._up_every
            self._down_every = 0.0
            self._next_down = now
            if self.log is not None:
                if new < old:
                    self.log(
                        f"threads: {old} threads were not getting their cores (other "
                        f"processes busy): stepping on {new} (same results; "
                        "[simulation] threads or --threads fixes the count)"
                    )
                else:
                    self.log(f"threads: the cores are free again: stepping on {new} threads")
        elif new > old:  # more threads lost: try again later, less often
            self._up_every = min(self.up_every_max, 2.0 * self._up_every)
            self._next_up = now + self._up_every
        else:  # fewer threads lost although the CPU share was low: ask again later
            self._down_every = min(self.up_every_max, max(self.up_every0, 2 * self._down_every))
            self._next_down = now + self._down_every

    def _reset_window(self) -> None:
        self._walls, self._cpus, self._others = [], [], []


def usable_cores() -> int:
    """The CPUs this process may run on (its affinity mask where the OS has one)."""
    try:
        return len(os.sched_getaffinity(0))
    except (AttributeError, OSError):
        return os.cpu_count() or 1


def runnable_threads() -> int | None:
    """Threads runnable on the machine now, this one included (the kernel's count in
    /proc/loadavg, Linux); None where it cannot be read."""
    try:
        with open("/proc/loadavg") as f:
            return int(f.read().split()[3].split("/")[0])
    except (OSError, ValueError, IndexError):
        return None
