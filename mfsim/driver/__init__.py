"""A run: scene -> arrays -> solver steps -> HDF5 frames and checkpoints.

:func:`run_scene` is what ``mfsim run`` (and ``mfsim resume``) calls and what scripts and
notebooks can call directly. A run:

1. checks, before computing or writing anything (:func:`~mfsim.driver.checks.preflight`, which
   ``mfsim validate`` runs too), that the scene fits in memory, that the output can be written
   or, when resuming, that the file's stored scene is the scene given
   (:mod:`mfsim.driver.resume`), then takes the output's lock (:mod:`mfsim.io.lock`; held to
   the end) and checks that the disk holds the frames;
2. seeds the particles, builds the solver and compiles its kernels
   (:class:`mfsim.simulation.Simulation`, the one stepper, which also holds the guards), and
   logs the seeding hints (:mod:`mfsim.driver.hints`);
3. creates the frame file under a temporary name, writes frame 0 and the checkpoint of step 0,
   and renames it into place (or, resuming, restores the newest valid checkpoint and marks the
   frames after it incomplete; :mod:`mfsim.driver.output`);
4. steps, checking every step with the numerical guards, storing a frame every
   ``[output] every`` steps and a checkpoint every ``[output] checkpoint_every`` steps
   (:func:`~mfsim.driver.run.step_and_store`);
5. on SIGINT or SIGTERM finishes the current step, writes a checkpoint and stops with
   :class:`RunInterrupted` (exit code 130 or 143; :mod:`mfsim.driver.signals`).

A resumed run's frames are bit-identical to an uninterrupted run's: a checkpoint holds
everything the solver's ``state()`` says it needs, and the guard's energy bound is computed
from the seeded state, not the checkpoint.

Modules, in the order a run uses them: :mod:`~mfsim.driver.checks` (memory, output path, disk:
:func:`preflight`), :mod:`~mfsim.driver.resume` (the stored scene against the given one),
:mod:`~mfsim.driver.hints` (seeding warnings), :mod:`~mfsim.driver.output` (frames,
checkpoints, index), :mod:`~mfsim.driver.signals` (SIGINT / SIGTERM), :mod:`~mfsim.driver.run`
(the loop, :func:`run_scene`, :func:`resume_run`).
"""

from mfsim.driver.checks import Preflight, preflight
from mfsim.driver.run import RunResult, resume_run, run_scene
from mfsim.driver.signals import RunInterrupted

__all__ = ["Preflight", "RunInterrupted", "RunResult", "preflight", "resume_run", "run_scene"]
