"""Numerical guards: stop a run that blows up, saying at which step and which particles.

Checked after every step, in one O(n) pass (:func:`mfsim.solvers.ddr_kernels.state_check`):

* a non-finite position or velocity;
* a particle outside the domain (walls project every particle inside, so this means a bug or
  a NaN that slipped through);
* a particle moving more than ``MAX_STEP_MOTION`` = 2 kernel radii in one step (with adaptive
  time steps, each step's own dt): the method cannot resolve that (a particle jumps over its
  neighbours), so it is an explosion, not a flow;
* runaway kinetic energy: KE > 10 (KE_0 + PE_max) + n (h / dt)^2 / 2, where PE_max is the most
  potential energy gravity could release (every particle falling to the lowest wall) and the
  last term is what every particle moving one kernel radius per step would carry (unit
  particle mass, the scene's units; dt the scene's, with adaptive steps the largest).

Only particles still in the simulation are checked: with open sides (``[domain] open``) the
callers pass the active particles alone (those that left sit beyond the domain, frozen), and
the kinetic energy is theirs. The bound stays the one of the seeded state.
"""

from __future__ import annotations

import numpy as np

from mfsim.errors import BlowUpError
from mfsim.solvers.ddr_kernels import state_check


def kinetic_energy(v: np.ndarray) -> float:
    """Sum of 0.5 |v_i|^2 over particles (unit mass); v (n, d)."""
    return 0.5 * float(np.einsum("ij,ij->", v, v))


def releasable_potential(x, labels, grav, lo, hi) -> float:
    """Upper bound of the potential energy gravity can release: sum_i |g_i . (x_i - x_floor)|.

    x (n, d), labels (n,), grav (f, d) per-fluid gravity, lo/hi (d,) the box.
    """
    if x.shape[0] == 0:
        return 0.0
    g = grav[labels]  # (n, d)
    floor = np.where(g < 0.0, lo, hi)  # the wall each component of gravity pulls towards
    return float(np.sum(np.abs(g * (x - floor))))


MAX_STEP_MOTION = 2.0  # kernel radii per step


class Guard:
    """Holds the energy bound of one run and checks states against it."""

    def __init__(self, x, v, labels, grav, lo, hi, h, dt):
        n = x.shape[0]
        self.lo, self.hi = lo, hi
        self.h, self.dt = float(h), float(dt)
        self.limit = 10.0 * (kinetic_energy(v) + releasable_potential(x, labels, grav, lo, hi))
        self.limit += 0.5 * n * (h / dt) ** 2
        self.last_kinetic_energy = kinetic_energy(v)

    def check(
        self,
        x: np.ndarray,
        v: np.ndarray,
        step: int,
        names: np.ndarray | None = None,
        dt: float | None = None,
    ) -> None:
        """Raise :class:`BlowUpError` if the state after ``step`` is not sane.

        x, v (m, d): the particles to check (the active ones); ``names`` (m,) the index each
        is reported by (default: its row); ``dt`` the step's length (default: the run's dt;
        adaptive steps pass each step's).
        """
        ke, bad, out, vmax2, fastest = state_check(x, v, self.lo, self.hi)
        self.last_kinetic_energy = ke
        if names is not None and fastest >= 0:
            fastest = int(names[fastest])

        def name(rows: list[int]) -> list[int]:
            return rows if names is None else [int(names[r]) for r in rows]

        if bad >= 0:
            ids = name(_first(~np.all(np.isfinite(x) & np.isfinite(v), axis=1)))
            raise BlowUpError(
                f"step {step}: non-finite position or velocity in {_names(ids)}", step, ids
            )
        if out >= 0:
            ids = name(_first(np.any((x < self.lo) | (x > self.hi), axis=1)))
            raise BlowUpError(f"step {step}: {_names(ids)} outside the domain", step, ids)
        motion = np.sqrt(vmax2) * (self.dt if dt is None else dt) / self.h
        if motion > MAX_STEP_MOTION:
            raise BlowUpError(
                f"step {step}: particle {fastest} moved {motion:.3g} kernel radii in one step "
                f"(more than {MAX_STEP_MOTION:g}: an explosion; try a smaller simulation.dt, "
                "keeping stiffness * dt^2 fixed)",
                step,
                [int(fastest)],
            )
        if ke > self.limit:
            speed2 = np.einsum("ij,ij->i", v, v)
            ids = name([int(i) for i in np.argsort(-speed2, kind="stable")[:5]])
            raise BlowUpError(
                f"step {step}: runaway kinetic energy {ke:.4g} > bound {self.limit:.4g}; "
                f"fastest {_names(ids)} (try a smaller simulation.dt)",
                step,
                ids,
            )


def _first(mask: np.ndarray, k: int = 5) -> list[int]:
    return [int(i) for i in np.nonzero(mask)[0][:k]]


def _names(ids: list[int]) -> str:
    word = "particle" if len(ids) == 1 else "particles"
    return f"{word} {', '.join(str(i) for i in ids)}"
