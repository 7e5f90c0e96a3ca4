"""What a run stores: the frame file's metadata, frames, checkpoints and XDMF index
(:class:`FrameOutput`)."""

from __future__ import annotations

import json
import time
from pathlib import Path

from mfsim.driver.resume import effective_scene
from mfsim.errors import InputError
from mfsim.io.hdf5 import FrameWriter, frame_index, frames_planned
from mfsim.io.xdmf import write_xdmf
from mfsim.scene.build import SceneArrays
from mfsim.simulation import Simulation


def _fluid_columns(a: SceneArrays) -> dict:
    return {
        "names": a.fluid_names,
        "rest_density": a.rest_density,
        "tension": a.tension,
        "viscosity": a.viscosity,
        "quadratic_viscosity": a.quadratic_viscosity,
        "colors": a.colors,
        # the mass density each fluid's particles carry (SPH: its rho0)
        "density": a.sph.rest_density if a.sph is not None else a.mass_density,
    }


def _frames_at(step: int, steps: int, every: int) -> int:
    """Frames a run of fixed steps has stored once ``step`` is done."""
    if step >= steps:
        return frames_planned(steps, every)
    return step // every + 1


def planned_frames(sim: Simulation, steps: int) -> int:
    """Frames a run stores: by steps (fixed), by frame times (adaptive)."""
    if sim.frame_times is not None:
        return sim.frame_times.count
    return frames_planned(steps, sim.scene.output.every)


def run_metadata(sim: Simulation, steps: int, scene_path: str = "") -> dict:
    """The attributes of a run's frame file: its scene (with the defaults filled in), solver,
    plan, box and sizes. ``steps``: the run's last step (-1 with adaptive steps, whose count
    is not known in advance)."""
    scene, a = sim.scene, sim.arrays
    adaptive = sim.adaptive
    return {
        "scene_json": json.dumps(effective_scene(scene), sort_keys=True),
        "scene_path": str(scene_path),
        "solver": sim.solver.name,
        "plan": sim.describe(),
        "dimensions": a.d,
        "kernel_radius": a.h,
        "dt": a.dt,
        "time_step": a.time_step,
        "cfl": a.cfl if adaptive else 0.0,
        "end_time": a.end_time,
        "interval": a.interval if adaptive else 0.0,
        "steps_planned": -1 if adaptive else steps,
        "every": 0 if adaptive else scene.output.every,
        "checkpoint_every": scene.output.checkpoint_every,
        "domain_min": a.domain_min,
        "domain_max": a.domain_max,
        "n_particles": a.n,
        "n_seeded": a.n_seeded,
        "particle_mass": a.sph.particle_mass if a.sph is not None else a.particle_mass,
        **_mesh_attrs(a),
    }


def _mesh_attrs(a: SceneArrays) -> dict:
    """``obstacle_meshes``: JSON, per mesh obstacle its index, file, SHA-256, transform and
    SDF grid; only when the scene has mesh obstacles."""
    if not a.obstacle_meshes:
        return {}
    recs = [{k: v for k, v in r.items() if k != "cache"} for r in a.obstacle_meshes]
    return {"obstacle_meshes": json.dumps(recs, sort_keys=True)}


class FrameOutput:
    """What ``mfsim run`` stores of a :class:`Simulation` as it steps, in one frame file.

    After step s (:meth:`store`): a frame when ``[output] every`` divides s and after the
    last step ``steps`` (adaptive steps: when the step ends on a frame time, a multiple of
    ``[output] interval`` or end_time); the XDMF index (ParaView's) at most once a second and after the last
    frame; a checkpoint when ``[output] checkpoint_every`` divides s. Made by :meth:`create`
    (a new file, under a temporary name until :meth:`start` publishes it) or :meth:`resume`
    (an existing file: the simulation continues from its newest checkpoint). A context
    manager that closes the file.
    """

    def __init__(
        self,
        sim: Simulation,
        writer: FrameWriter,
        path: Path,
        steps: int,
        last_checkpoint: int = -1,
    ):
        self.sim, self.writer, self.path, self.steps = sim, writer, Path(path), int(steps)
        self.every = sim.scene.output.every
        self.frame_times = sim.frame_times  # adaptive steps: frames by time
        self.checkpoint_every = sim.scene.output.checkpoint_every
        self.store_active = writer.active is not None
        self.last_checkpoint = last_checkpoint  #: step of the newest checkpoint written (-1: none)
        self._t_index = time.perf_counter()

    @classmethod
    def create(
        cls, sim: Simulation, path: str | Path, *, steps: int | None = None, scene_path: str = ""
    ) -> "FrameOutput":
        """A new frame file for a run to step ``steps`` (default: the scene's)."""
        a, out = sim.arrays, sim.scene.output
        steps = sim.n_steps if steps is None else int(steps)
        writer = FrameWriter.create(
            path,
            run_metadata(sim, steps, scene_path),
            _fluid_columns(a),
            n_particles=a.n,
            dimensions=a.d,
            frames=planned_frames(sim, steps),
            precision=out.precision,
            store_velocities=out.velocities,
            store_active=a.has_open_sides,  # can leave
            store_count=a.emitters is not None,  # enter as the run goes
            state_template=sim.state(),
        )
        return cls(sim, writer, Path(path), steps)

    @classmethod
    def resume(cls, sim: Simulation, path: str | Path) -> "FrameOutput":
        """Open ``path`` and restore ``sim`` from its newest checkpoint; the frames after it
        are marked incomplete (they are written again)."""
        writer = FrameWriter.open_existing(path)
        got = writer.checkpoints.latest() if writer.checkpoints is not None else None
        if got is None:
            writer.close()
            raise InputError(f"{path}: cannot resume: no complete checkpoint in the file")
        state, _extra = got
        sim.set_state(state)
        start = sim.step_index
        if sim.frame_times is not None:
            kept = sim.frame_times.done_by(sim.time)
        else:
            kept = _frames_at(start, sim.n_steps, sim.scene.output.every)
        writer.discard_frames_from(kept)
        write_xdmf(path, h5file=writer.file)  # ParaView index of the frames kept
        writer.set_status("running")
        return cls(sim, writer, Path(path), sim.n_steps, last_checkpoint=start)

    def start(self) -> None:
        """Frame 0 and the checkpoint of step 0; then the file takes its name."""
        self._frame(self.sim.step_index)
        self.checkpoint(self.sim.step_index)
        self.writer.publish()
        self.index()

    def store(self, step: int) -> None:
        """What is due after ``step``: a frame (and the index), a checkpoint."""
        if self.frame_times is not None:
            k = self.frame_times.index(self.sim.time)
            due, last = k is not None, k == self.frame_times.count - 1
        else:
            due, last = frame_index(step, self.steps, self.every) is not None, step == self.steps
        if due:
            self._frame(step)
            now = time.perf_counter()
            if last or now - self._t_index > 1.0:  # at most once a second
                self.index()
        if self.checkpoint_every and step % self.checkpoint_every == 0:
            self.checkpoint(step)

    def _frame(self, step: int) -> None:
        x, v, lab = self.sim.frame(self.writer.dtype)
        self.writer.write_frame(
            step,
            self.sim.time,
            x,
            v,
            lab,
            active=self.sim.active if self.store_active else None,  # of those that exist
            dt=self.sim.dt if step > 0 else 0.0,  # frame 0: no step made it
        )

    def index(self) -> None:
        """Write the XDMF index of the frames stored so far."""
        write_xdmf(self.path, h5file=self.writer.file)
        self._t_index = time.perf_counter()

    def checkpoint(self, step: int) -> None:
        """The simulation's state, unless the checkpoint of ``step`` is written already."""
        if self.last_checkpoint != step:
            self.writer.checkpoint(self.sim.state(), {"frames": self.writer.n_frames})
            self.last_checkpoint = step

    def finish(self) -> int:
        """The last checkpoint and the status "complete"; returns the frames stored."""
        self.checkpoint(self.sim.step_index)
        self.writer.set_status("complete")
        return self.writer.n_frames

    def close(self) -> None:
        self.writer.close()

    def __enter__(self) -> "FrameOutput":
        return self

    def __exit__(self, *exc) -> None:
        self.close()
