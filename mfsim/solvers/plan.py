"""What every solver shares: a plan of passes, run in order each step.

A solver builds its plan once from the scene (PySPH's "scheme" idea): only the passes the scene
needs, each bound to the kernel variant that fits it. :class:`PlanSolver` runs it, times it on
request and describes it.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from typing import Callable

import numpy as np


@dataclass
class Pass:
    """One entry of a solver plan: a name, what it computes, and the call that runs it."""

    name: str
    detail: str
    run: Callable[[], None] = field(repr=False)


class PlanSolver:
    """Base of the solvers: subclasses set ``plan``, ``arrays``, ``step_index``, ``time``,
    ``pass_seconds`` and a ``_summary()`` for :meth:`describe`; ``ids`` (current index ->
    seeding index) and ``n_active`` (the particles still in the simulation are the first
    ``n_active`` of the current order; fewer than n only when the box has open sides)."""

    plan: list[Pass]
    n_active: int
    ids: np.ndarray

    def active_mask(self) -> np.ndarray:
        """(n,) bool in seeding order: True for the particles still in the simulation."""
        mask = np.zeros(self.ids.shape[0], dtype=np.bool_)
        mask[self.ids[:self.n_active]] = True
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
        return f"{passes}; {self._summary()}" if self._summary() else passes

    def step(self, timed: bool = False) -> None:
        """Advance one time step by running the plan in order (timing each pass if asked)."""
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
        self.time = self.step_index * self.arrays.dt
