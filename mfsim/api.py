"""The Python API that the command line is built on, for notebooks and scripts.

    import mfsim
    scene = mfsim.load_scene("configs/three_fluids.toml")   # or mfsim.scene_from_dict({...})
    sim = mfsim.Simulation(scene)                            # seeded, kernels compiled
    sim.step(100)                                            # advance 100 steps
    x, v, labels = sim.positions, sim.velocities, sim.labels # numpy arrays, seeding order
    mfsim.run_scene(scene, "out.h5", overwrite=True)         # what `mfsim run` does
    with mfsim.open_run("out.h5") as run:                    # read frames back
        frame = run.frame(run.n_frames - 1)                  # .positions .velocities .labels .step .time

Everything here raises :class:`mfsim.errors.InputError` (bad input) or
:class:`mfsim.errors.BlowUpError` (a numerical guard tripped) with one-line messages.
"""

from __future__ import annotations

import numpy as np

from mfsim.config import load_scene, scene_from_dict
from mfsim.config.schema import Scene
from mfsim.driver import run_scene
from mfsim.io.hdf5 import open_run
from mfsim.scene import build_arrays
from mfsim.solvers import make_solver
from mfsim.solvers.guards import Guard


class Simulation:
    """A scene being stepped in memory, with the same numerical guards as ``mfsim run``.

    ``scene`` is a validated :class:`Scene` or a TOML-shaped dict.
    """

    def __init__(self, scene: Scene | dict):
        self.scene = scene if isinstance(scene, Scene) else scene_from_dict(scene)
        self.arrays = build_arrays(self.scene)
        self.solver = make_solver(self.arrays, self.scene.simulation.solver)
        self.solver.warm_up()
        a = self.arrays
        self._guard = Guard(self.solver.x, self.solver.v, self.solver.labels, a.gravity,
                            a.domain_min, a.domain_max, a.h, a.dt)

    def step(self, n: int = 1) -> "Simulation":
        """Advance n steps (checking the guards after each); returns self."""
        for _ in range(n):
            self.solver.step()
            self._guard.check(*self.solver.active_state(), self.solver.step_index)
        return self

    @property
    def step_index(self) -> int:
        return self.solver.step_index

    @property
    def time(self) -> float:
        return self.solver.time

    @property
    def positions(self) -> np.ndarray:
        """(n, d) positions in seeding order (a copy)."""
        return np.array(self.solver.frame_arrays()[0])

    @property
    def velocities(self) -> np.ndarray:
        """(n, d) velocities in seeding order (a copy)."""
        return np.array(self.solver.frame_arrays()[1])

    @property
    def labels(self) -> np.ndarray:
        """(n,) fluid index of each particle, seeding order (a copy)."""
        return np.array(self.solver.frame_arrays()[2])

    @property
    def active(self) -> np.ndarray:
        """(n,) bool, seeding order: False for particles that left through an open side
        (``[domain] open``; their positions and velocities stay where they left)."""
        return self.solver.active_mask()

    @property
    def n_active(self) -> int:
        """Particles still in the simulation."""
        return int(self.solver.n_active)

    @property
    def fluid_names(self) -> list[str]:
        return list(self.arrays.fluid_names)


__all__ = ["Scene", "Simulation", "load_scene", "open_run", "run_scene", "scene_from_dict"]
