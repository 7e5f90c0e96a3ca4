"""Drive the DDR solver in-process for validation cases (no HDF5 files).

:func:`simulate` validates a scene dict, seeds it, builds the solver and steps it, checking the
numerical guards, and hands every ``every``-th state (in seeding order) to a callback or keeps
it. Seeding order matters: the cases identify particles (a droplet, a bubble) by the order the
blocks seeded them.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field

import numpy as np

from mfsim.config import scene_from_dict
from mfsim.errors import BlowUpError
from mfsim.scene.build import SceneArrays, build_arrays
from mfsim.solvers import make_solver
from mfsim.solvers.guards import Guard


@dataclass
class Snapshot:
    step: int
    time: float
    x: np.ndarray  #: (n, d) positions, seeding order (a copy)
    v: np.ndarray  #: (n, d) velocities, seeding order (a copy)


@dataclass
class Run:
    arrays: SceneArrays
    labels: np.ndarray  #: (n,) seeding order
    snapshots: list[Snapshot] = field(default_factory=list)
    seconds: float = 0.0
    failed: str | None = None  #: the guard's message when the run blew up

    @property
    def particle_steps(self) -> int:
        return self.arrays.n * (self.snapshots[-1].step if self.snapshots else 0)


def simulate(data: dict, every: int = 10, steps: int | None = None) -> Run:
    """Run a scene dict (TOML-shaped) for ``steps`` (default: the scene's), keeping a snapshot
    every ``every`` steps and the last one. A guard failure ends the run early with
    ``Run.failed`` set instead of raising."""
    scene = scene_from_dict(data)
    arrays = build_arrays(scene)
    solver = make_solver(arrays, scene.simulation.solver)
    n_steps = arrays.n_steps if steps is None else int(steps)
    solver.warm_up()  # compile (or load) the kernels outside the timed loop
    guard = Guard(solver.x, solver.v, solver.labels, arrays.gravity, arrays.domain_min,
                  arrays.domain_max, arrays.h, arrays.dt)
    x, v, lab = solver.frame_arrays()
    run = Run(arrays=arrays, labels=np.array(lab, copy=True))
    run.snapshots.append(Snapshot(0, 0.0, np.array(x, copy=True), np.array(v, copy=True)))
    t0 = time.perf_counter()
    for s in range(1, n_steps + 1):
        solver.step()
        try:
            guard.check(*solver.active_state(), s)  # the particles still in (open sides)
        except BlowUpError as exc:
            run.failed = str(exc)
            break
        if s % every == 0 or s == n_steps:
            x, v, _ = solver.frame_arrays()
            run.snapshots.append(Snapshot(s, solver.time, np.array(x, copy=True),
                                          np.array(v, copy=True)))
    run.seconds = time.perf_counter() - t0
    return run
