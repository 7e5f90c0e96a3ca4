"""Step a scene in-process for validation cases (no HDF5 files), keeping snapshots.

:func:`simulate` validates a scene dict and steps it through :class:`mfsim.simulation.Simulation`
(seeding, solver, warmed kernels, the numerical guards), handing every ``every``-th state (in
seeding order) to a list. Seeding order matters: the cases identify particles (a droplet, a
bubble) by the order the blocks seeded them.
"""

from __future__ import annotations

import contextlib
import copy
import time
from dataclasses import dataclass, field
from typing import Callable, Iterator

import numpy as np

from mfsim.config import scene_from_dict
from mfsim.errors import BlowUpError
from mfsim.scene.build import SceneArrays, build_arrays
from mfsim.simulation import Simulation

#: A variant's offset of every particle from its lattice site, as a fraction of its block's
#: spacing (uniform in [-J, J] per component). It is small next to the spacing: a 5 % offset
#: changes a particle's kernel sum by a fraction of a percent (second order in the offset), so
#: the seeds sample the start's arbitrary lattice placement without a start-up kick.
SEED_JITTER = 0.05


@dataclass(frozen=True)
class Variant:
    """How a validation run differs from its scene as written: ``order`` ("parallel" or
    "sequential"; None: the scene's) and ``seed`` (None: every particle on its lattice site;
    an int: offsets of ``jitter`` spacings drawn from that seed)."""

    order: str | None = None
    seed: int | None = None
    jitter: float = SEED_JITTER

    @property
    def label(self) -> str:
        seed = "lattice" if self.seed is None else f"seed {self.seed}"
        return f"{self.order or 'scene order'}, {seed}"


_VARIANT: Variant | None = None


@contextlib.contextmanager
def variant(v: Variant | None) -> Iterator[None]:
    """Run every :func:`simulate` inside the block as the variant ``v`` (None: as written)."""
    global _VARIANT
    old, _VARIANT = _VARIANT, v
    try:
        yield
    finally:
        _VARIANT = old


def jitter_positions(arrays: SceneArrays, data: dict, seed: int, jitter: float) -> None:
    """Move every particle by up to ``jitter`` of its fluid's block spacing along each axis
    (uniform, from ``seed``), staying a tenth of a spacing inside the box. In place."""
    names = [f["name"] for f in data["fluids"]]
    h = data["simulation"].get("kernel_radius", 1.0)
    spacing = np.full(len(names), 0.5 * h)
    for b in reversed(data["blocks"]):  # the first block of a fluid sets its spacing
        spacing[names.index(b["fluid"])] = b.get("spacing", 0.5 * h)
    s = spacing[arrays.labels][:, None]
    rng = np.random.default_rng(seed)
    x = arrays.positions + jitter * s * rng.uniform(-1.0, 1.0, arrays.positions.shape)
    lo, hi = np.asarray(arrays.domain_min), np.asarray(arrays.domain_max)
    arrays.positions = np.ascontiguousarray(np.clip(x, lo + 0.1 * s, hi - 0.1 * s))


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
    early with ``Run.failed`` set instead of raising. Inside :func:`variant`, the run takes
    the variant's order and offsets."""
    v = _VARIANT
    if v is not None and v.order is not None:
        data = copy.deepcopy(data)
        data["simulation"]["order"] = v.order
    scene = scene_from_dict(data)
    arrays = build_arrays(scene)
    if edit is not None:
        edit(arrays)
    if v is not None and v.seed is not None and v.jitter > 0.0:
        jitter_positions(arrays, data, v.seed, v.jitter)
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
