"""What every solver shares: the :class:`Solver` protocol and a plan of passes run in order.

A solver builds its plan once from the scene (PySPH's "scheme" idea): only the passes the scene
needs, each bound to the kernel variant that fits it. :class:`PlanSolver` runs it, times it on
request and describes it. :class:`Solver` names what the stepper
(:class:`mfsim.simulation.Simulation`), the driver and checkpoints rely on; every solver of
:data:`mfsim.solvers.SOLVERS` provides all of it.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Callable, Protocol, runtime_checkable

import numpy as np

if TYPE_CHECKING:
    from mfsim.scene.build import SceneArrays
    from mfsim.solvers.neighbours import NeighbourList


@dataclass
class Pass:
    """One entry of a solver plan: a name, what it computes, and the call that runs it."""

    name: str
    detail: str
    run: Callable[[], None] = field(repr=False)


@runtime_checkable
class Solver(Protocol):
    """What every solver provides (n particles, d dimensions; scene units).

    State, in the solver's current order: ``x``, ``v`` (n, d) float64, ``labels`` (n,) int32,
    ``ids`` (n,) int64 (current index -> seeding index); the particles still in the simulation
    are the first ``n_active`` (fewer than n only when the box has open sides). Progress:
    ``step_index`` (steps done), ``time`` (step_index dt with fixed steps, the sum of the steps'
    dt with adaptive ones), ``dt`` (the last step's; the passes read it as they run). ``pass_seconds``: wall seconds per
    pass name, summed over the steps timed so far (``step(timed=True)``; callers add their own
    entries beside the passes). ``plan``: the passes one step runs. ``neighbours``: the
    neighbour lists, for their statistics (``builds``, ``offsets``), or None for a solver
    without any. ``arrays``: the scene's arrays the solver was built on.
    """

    name: str
    arrays: SceneArrays
    x: np.ndarray
    v: np.ndarray
    labels: np.ndarray
    ids: np.ndarray
    n_active: int
    step_index: int
    time: float
    dt: float
    pass_seconds: dict[str, float]
    plan: list[Pass]
    neighbours: NeighbourList | None

    def step(
        self, timed: bool = False, dt: float | None = None, t_after: float | None = None
    ) -> None:
        """Advance one time step (adding each pass's wall time to ``pass_seconds`` if
        ``timed``): of the scene's dt, or of ``dt`` with ``t_after`` the time after it."""

    def stable_dt(self, v_max: float) -> float:
        """The solver's own bound on dt (stability) when the fastest particle moves at
        ``v_max`` (:mod:`mfsim.solvers.timestep`)."""

    def gravity_max(self) -> float:
        """The largest |g| a particle feels (for the CFL bound)."""

    def warm_up(self) -> None:
        """Compile (or load from cache) every kernel the plan may call; the state is left as
        it was."""

    def describe(self) -> str:
        """One line naming the plan's passes."""

    def frame_arrays(self, dtype=None) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(x (n, d), v (n, d), labels (n,)) in seeding order, x and v of float type
        ``dtype`` (default float64) where they are copied anyway."""

    def active_mask(self) -> np.ndarray:
        """(n,) bool in seeding order: True for the particles still in the simulation."""

    def active_state(self) -> tuple[np.ndarray, np.ndarray]:
        """(x, v) (n_active, d) of the particles still in the simulation (for the guards)."""

    def state(self) -> dict:
        """Everything needed to continue the run bit for bit (copies of arrays, scalars)."""

    def set_state(self, state: dict) -> None:
        """Restore a :meth:`state`."""


class PlanSolver:
    """Base of the solvers: subclasses set ``plan``, ``arrays``, ``step_index``, ``time``,
    ``pass_seconds`` and a ``_summary()`` for :meth:`describe`; ``ids`` (current index ->
    seeding index) and ``n_active`` (the particles still in the simulation are the first
    ``n_active`` of the current order; fewer than n only when the box has open sides)."""

    plan: list[Pass]
    n_active: int
    ids: np.ndarray
    #: the emitters' progress (:class:`mfsim.solvers.emit.Emission`), None without emitters
    emission = None

    @property
    def n_exist(self) -> int:
        """Particles that exist (all n but those the emitters have not emitted yet): the first
        ``n_exist`` of the seeding order."""
        return self.emission.n_exist if self.emission is not None else int(self.ids.shape[0])

    def _start_emission(self) -> None:
        """With emitters: the emission's state, and the layers due at time 0 (call once the
        plan is made)."""
        em = self.arrays.emitters  # type: ignore[attr-defined]
        if em is not None:
            from mfsim.solvers.emit import Emission

            self.emission = Emission(em)
            self.emission.emit(self)

    def _emitted(self, n_before: int) -> None:
        """Particles were emitted behind the ``n_before`` active ones: lists rebuilt, plan
        re-made over the longer prefix."""
        self._set_active(self.n_active)

    def active_mask(self) -> np.ndarray:
        """(n,) bool in seeding order: True for the particles still in the simulation."""
        mask = np.zeros(self.ids.shape[0], dtype=np.bool_)
        mask[self.ids[: self.n_active]] = True
        return mask

    def _set_active(self, n_active: int) -> None:
        """A new active count (after particles left): the neighbour lists are rebuilt at the
        next refresh and the plan is re-made over the shorter prefix (empty when none is left).
        """
        self.n_active = n_active
        self.neighbours.invalidate()  # type: ignore[attr-defined]
        self.plan = self._make_plan() if n_active > 0 else []  # type: ignore[attr-defined]

    def active_state(self) -> tuple[np.ndarray, np.ndarray]:
        """Views (x, v) of the active particles, in the solver's order (for the guards)."""
        na = self.n_active
        return self.x[:na], self.v[:na]  # type: ignore[attr-defined]

    @property
    def active_terms(self) -> list[str]:
        """Names of the physics passes in the plan (bookkeeping passes left out)."""
        return [p.name for p in self.plan if p.name != "neighbours"]

    def _summary(self) -> str:
        return ""

    def describe(self) -> str:
        """One line listing the plan, e.g. for the start-of-run log."""
        passes = " -> ".join(f"{p.name} ({p.detail})" for p in self.plan if p.name != "neighbours")
        if self.emission is not None:
            em = self.emission.em
            passes += (
                f" -> emit ({em.count} emitter(s), up to {em.capacity} particles, layers timed "
                "from the simulated time)"
            )
        return f"{passes}; {self._summary()}" if self._summary() else passes

    def step(
        self, timed: bool = False, dt: float | None = None, t_after: float | None = None
    ) -> None:
        """Advance one time step by running the plan in order (timing each pass if asked).

        Without ``dt`` the step is the scene's dt and the time after it ``step_index`` dt (fixed
        steps); with it (adaptive steps) the step is ``dt`` long and the time after it
        ``t_after`` (default: time + dt), so that a step ending on a frame ends there exactly.
        """
        self.dt = self.arrays.dt if dt is None else float(dt)
        if timed:
            for p in self.plan:
                t0 = time.perf_counter()
                p.run()
                self.pass_seconds[p.name] = self.pass_seconds.get(p.name, 0.0) + (
                    time.perf_counter() - t0
                )
        else:
            for p in self.plan:
                p.run()
        self.step_index += 1
        if dt is None:
            self.time = self.step_index * self.arrays.dt
        else:
            self.time = self.time + self.dt if t_after is None else float(t_after)
        if self.emission is not None:  # the layers due by the time after the step
            t0 = time.perf_counter()
            self.emission.emit(self)
            if timed:
                self.pass_seconds["emit"] = self.pass_seconds.get("emit", 0.0) + (
                    time.perf_counter() - t0
                )
