"""The Python API that the command line is built on, for notebooks and scripts.

    import mfsim
    scene = mfsim.load_scene("configs/three_fluids.toml")   # or mfsim.scene_from_dict({...})
    sim = mfsim.Simulation(scene)                            # seeded, kernels compiled
    sim.step(100)                                            # advance 100 steps
    sim.run(300, callback=print_it, every=50, timed=True)    # on to step 400, times by pass
    print(sim.pass_split())                                  # "relax 12.3 ms (40 %), ..."
    x, v, labels = sim.positions, sim.velocities, sim.labels # numpy arrays, seeding order
    mfsim.run_scene(scene, "out.h5", overwrite=True)         # what `mfsim run` does
    with mfsim.open_run("out.h5") as run:                    # read frames back
        frame = run.frame(run.n_frames - 1)                  # .positions .velocities .labels .step .time

:class:`mfsim.Simulation` (:mod:`mfsim.simulation`) is the one stepper: ``mfsim run`` steps
through it too, adding frames, checkpoints and signal handling around it.

Everything here raises :class:`mfsim.errors.InputError` (bad input) or
:class:`mfsim.errors.BlowUpError` (a numerical guard tripped) with one-line messages.
"""

from __future__ import annotations

from mfsim.config import load_scene, scene_from_dict
from mfsim.config.schema import Scene
from mfsim.driver import run_scene
from mfsim.io.hdf5 import open_run
from mfsim.simulation import Simulation

__all__ = ["Scene", "Simulation", "load_scene", "open_run", "run_scene", "scene_from_dict"]
