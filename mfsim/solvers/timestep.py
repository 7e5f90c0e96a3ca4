"""Adaptive time steps (``[simulation] time_step = "adaptive"``): the bounds on each step's dt
and the frame times the steps land on.

Before every step the stepper (:class:`mfsim.simulation.Simulation`) takes the smallest of

* ``dt`` of the scene, the largest step allowed;
* the CFL bound, from the fastest particle still in the simulation: dt (v_max + a dt) <=
  cfl h, so that no particle moves more than ``cfl`` h in the step, with a the larger of
  gravity (which a particle at rest picks up within the step) and the largest acceleration
  of the last step, max_i |v_i - v_i before| / dt (where particles collide, the relaxation's
  push shows there a step before it would throw them: :attr:`Simulation.accel_max`, kept in
  checkpoints);
* the solver's own stability bound (:meth:`stable_dt` of the solver, below);
* the time left to the next frame: it is cut into the fewest equal steps under the other
  bounds, n = ceil(left / bound), recounted before every step, so the steps to a frame take
  no more steps than the bounds need, leave no sliver before it and the last one ends on the
  frame time exactly.

DDR (:func:`ddr_stable_dt`), docs/time_steps.md: Clavet's relaxation displaces a pair by
dt^2 (P (1 - q) + P_near (1 - q)^2) with P = k_tension k (rho - rho0) and P_near = k_tension
k_near rho_near, and a free surface or wall, where rho is far below rho0, pulls with P near
-k rho0, so a step is stable while k rho0 dt^2 (and k_near rho0 dt^2) stay below constants
times h. Measured (``scripts/relax_stability.py``: the largest stable dt of hydrostatic
columns at rest density 2-10, k_near / k 0.5-5, in 2D and 3D) the limit is k_tension k rho0
dt^2 / h between 0.16 (3D, rest density 10) and 0.48, and with the near pressure alone
(k_near / k = 20, 100) k_tension k_near rho0 dt^2 / h between 0.96 and 1.9; the bound keeps
below the smallest of each:

    dt <= sqrt(RELAX_K h / (k_tension k rho0)),  dt <= sqrt(RELAX_NEAR h / (k_tension k_near rho0))

over the fluids (the largest k_tension rho0), and, with the mass model's unequal masses, by
the largest share of a pair's displacement a particle takes (up to twice the unit model's
half). Viscosity (Clavet's impulses): one step's impulse must not reverse a pair's approach,
dt (alpha + beta u) <= 1 for the fastest approach u <= 2 v_max.

SPH (:func:`sph_stable_dt`), the usual weakly compressible bounds (Monaghan 1992; Morris et
al. 1997; Brackbill et al. 1992): acoustic dt <= 0.4 h / (c + v_max) with the sound speed
c = sqrt(k) of p = k (rho - rho0), viscous dt <= 0.125 h^2 rho0 / mu, and capillary
dt <= 0.25 sqrt(rho0 h^3 / (2 pi sigma)).

Every bound is a function of the state a checkpoint holds (velocities, time) and the scene's
parameters, so a resumed run takes the same steps as an uninterrupted one.
"""

from __future__ import annotations

import bisect
import math

import numpy as np

#: DDR relaxation: k_tension k rho0 dt^2 / h below this (measured limits 0.19-0.48)
RELAX_K = 0.15
#: DDR near pressure alone: k_tension k_near rho0 dt^2 / h below this (measured 0.96-1.9)
RELAX_NEAR = 0.8
#: SPH: acoustic CFL number, viscous and capillary factors
SOUND_CFL = 0.4
VISCOUS = 0.125
CAPILLARY = 0.25
#: a multiple of the interval this close to end_time (a fraction of the interval) is end_time
FRAME_TOLERANCE = 1e-9
#: steps to the next frame are counted as ceil(left / bound (1 - this)): a frame a whole
#: number of bounds away, up to rounding, takes that many steps
STEP_TOLERANCE = 1e-9


def max_speed(v: np.ndarray) -> float:
    """The largest |v_i| of v (m, d); 0 for no particle."""
    if v.shape[0] == 0:
        return 0.0
    return math.sqrt(float(np.max(np.einsum("ij,ij->i", v, v))))


def cfl_dt(v_max: float, g_max: float, h: float, cfl: float) -> float:
    """The largest dt with dt (v_max + g_max dt) <= cfl h (inf when nothing moves or falls)."""
    c = cfl * h
    if g_max <= 0.0:
        return c / v_max if v_max > 0.0 else math.inf
    # the positive root of g dt^2 + v dt - c, in the form that does not cancel
    return 2.0 * c / (v_max + math.sqrt(v_max * v_max + 4.0 * g_max * c))


def ddr_stable_dt(
    h: float,
    stiffness: float,
    near_stiffness: float,
    tension: np.ndarray,
    rest_density: np.ndarray,
    viscosity: np.ndarray,
    quadratic_viscosity: np.ndarray,
    v_max: float,
    mass_share: float = 0.5,
) -> float:
    """DDR's stability bound (module docstring). tension, rest_density, viscosity,
    quadratic_viscosity (f,) per fluid; ``mass_share``: the largest share of a pair's
    displacement one particle takes (1/2 with equal masses)."""
    load = float(np.max(tension * rest_density)) * 2.0 * mass_share
    dt = math.inf
    if stiffness > 0.0 and load > 0.0:
        dt = min(dt, math.sqrt(RELAX_K * h / (stiffness * load)))
    if near_stiffness > 0.0 and load > 0.0:
        dt = min(dt, math.sqrt(RELAX_NEAR * h / (near_stiffness * load)))
    visc = float(np.max(viscosity + quadratic_viscosity * 2.0 * v_max))
    if visc > 0.0:
        dt = min(dt, 1.0 / visc)
    return dt


def sph_stable_dt(
    h: float,
    stiffness: float,
    rest_density: np.ndarray,
    viscosity: np.ndarray,
    surface_tension: np.ndarray,
    interface_tension: np.ndarray,
    v_max: float,
) -> float:
    """The SPH baseline's bounds (module docstring); per-fluid arrays (f,), interface_tension
    (f, f)."""
    rho = float(np.min(rest_density))
    dt = SOUND_CFL * h / (math.sqrt(stiffness) + v_max)
    mu = float(np.max(viscosity))
    if mu > 0.0:
        dt = min(dt, VISCOUS * h * h * rho / mu)
    sigma = max(float(np.max(surface_tension)), float(np.max(interface_tension, initial=0.0)))
    if sigma > 0.0:
        dt = min(dt, CAPILLARY * math.sqrt(rho * h**3 / (2.0 * math.pi * sigma)))
    return dt


class FrameTimes:
    """The frame times of an adaptive run: 0, interval, 2 interval, ... (each k * interval,
    as floating point computes it) below end_time, then end_time itself. A multiple of the
    interval within ``FRAME_TOLERANCE`` intervals of end_time is end_time."""

    def __init__(self, interval: float, end_time: float):
        self.interval, self.end_time = float(interval), float(end_time)
        last = self.end_time - FRAME_TOLERANCE * self.interval
        times, k = [], 0
        while k * self.interval < last:
            times.append(k * self.interval)
            k += 1
        times.append(self.end_time)
        self.times: list[float] = times

    @property
    def count(self) -> int:
        """Number of frames (frame 0, at time 0, included)."""
        return len(self.times)

    def next_after(self, t: float) -> float:
        """The first frame time after t (end_time at or after the end)."""
        k = bisect.bisect_right(self.times, t)
        return self.times[k] if k < len(self.times) else self.end_time

    def index(self, t: float) -> int | None:
        """The frame at time t exactly, or None."""
        k = bisect.bisect_left(self.times, t)
        return k if k < len(self.times) and self.times[k] == t else None

    def done_by(self, t: float) -> int:
        """Frames whose time is at or before t (what a run that reached t has stored)."""
        return bisect.bisect_right(self.times, t)


def next_step(
    time: float,
    bound: float,
    frames: FrameTimes,
) -> tuple[float, float]:
    """The step from ``time`` under ``bound`` (the smallest of the scene's dt, CFL and
    stability bounds): (dt, time after it). The time left to the next frame is cut into the
    fewest equal steps under the bound, n = ceil(left / bound), and this step is one of them
    (the last ends on the frame time exactly). A step may exceed the bound by rounding, by at
    most ``STEP_TOLERANCE`` of it, where the frame is a whole number of bounds away. At or
    after end_time (a caller stepping on past the end) the step is the bound."""
    target = frames.next_after(time)
    left = target - time
    if left <= 0.0:  # at or past end_time (stepping on by hand): steps of the bound
        return bound, time + bound
    n = max(1, math.ceil(left / bound * (1.0 - STEP_TOLERANCE)))
    if n == 1:
        return left, target
    dt = left / n
    return dt, time + dt
