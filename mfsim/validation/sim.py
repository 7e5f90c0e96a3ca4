"""Step a scene in-process for validation cases (no HDF5 files), keeping snapshots.

:func:`simulate` validates a scene dict and steps it through :class:`mfsim.simulation.Simulation`
(seeding, solver, warmed kernels, the numerical guards), handing every ``every``-th state (in
seeding order) to a list. Seeding order matters: the cases identify particles (a droplet, a
bubble) by the order the blocks seeded them.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from typing import Callable

import numpy as np

from mfsim.config import scene_from_dict
from mfsim.errors import BlowUpError
from mfsim.scene.build import SceneArrays, build_arrays
from mfsim.simulation import Simulation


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


def simulate(
    data: dict,
    every: int = 10,
    steps: int | None = None,
    edit: Callable[[SceneArrays], None] | None = None,
) -> Run:
    """Run a scene dict (TOML-shaped) for ``steps`` (default: the scene's), keeping a snapshot
    every ``every`` steps and the last one. ``edit(arrays)`` may change the seeded arrays in
    place before the solver is built (e.g. re-seed an interface). A guard failure ends the run
    early with ``Run.failed`` set instead of raising."""
    scene = scene_from_dict(data)
    arrays = build_arrays(scene)
    if edit is not None:
        edit(arrays)
    sim = Simulation(scene, arrays=arrays)  # compiles the kernels outside the timed loop
    n_steps = arrays.n_steps if steps is None else int(steps)
    run = Run(arrays=arrays, labels=sim.labels)

    def keep(s: Simulation) -> None:
        x, v, _ = s.frame()
        run.snapshots.append(
            Snapshot(s.step_index, s.time, np.array(x, copy=True), np.array(v, copy=True))
        )

    keep(sim)
    t0 = time.perf_counter()
    try:
        sim.run(n_steps, keep, every)
    except BlowUpError as exc:
        run.failed = str(exc)
    run.seconds = time.perf_counter() - t0
    return run
