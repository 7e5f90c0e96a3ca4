"""The checks ``mfsim run`` makes before it seeds a particle (:func:`preflight`): memory, the
output path (or the file to resume), the output's lock, the disk. ``mfsim validate`` makes them
too and then reports what the run would be (:func:`validation_report`). All raise
:class:`mfsim.errors.InputError` with a one-line message.
"""

from __future__ import annotations

import math
import os
import shutil
import tempfile
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from mfsim.config.schema import Scene
from mfsim.driver.resume import check_resumable
from mfsim.errors import InputError
from mfsim.io.hdf5 import frames_planned
from mfsim.memory import available_memory
from mfsim.scene.meshes import check_meshes


def block_particle_counts(scene: Scene) -> list[int]:
    """Upper bounds of the particles each block seeds (no arrays are allocated)."""
    d, h = scene.simulation.dimensions, scene.simulation.kernel_radius
    out = []
    for blk in scene.blocks:
        s = blk.spacing if blk.spacing is not None else 0.5 * h
        if blk.shape == "box":
            c = 1
            for lo, hi in zip(blk.min, blk.max):
                c *= max(1, int(math.floor((hi - lo) / s + 1e-9)))
        else:
            k = int(math.floor(blk.radius / s + 1e-9))
            ball = (math.pi if d == 2 else 4.0 / 3.0 * math.pi) * (blk.radius / s + 1.0) ** d
            c = int(min((2 * k + 1) ** d, math.ceil(ball)))
        out.append(c)
    return out


def bytes_per_particle(scene: Scene, spacing: float) -> float:
    """Rough peak bytes one particle costs: seeding, solver arrays, neighbour lists, output."""
    d, h = scene.simulation.dimensions, scene.simulation.kernel_radius
    cutoff = h * (1.0 + scene.simulation.neighbour_skin)
    ball = (math.pi if d == 2 else 4.0 / 3.0 * math.pi) * (cutoff / spacing) ** d
    neighbours = 4.0 * ball  # int32 Verlet list entries
    return neighbours + 150.0 * d + 120.0


def emitter_bytes(scene: Scene) -> float:
    """Rough bytes of the particles the emitters' schedule reserves (0 without emitters)."""
    from mfsim.scene.emitters import emitter_capacity, emitter_spacing

    return sum(
        c * bytes_per_particle(scene, emitter_spacing(scene, em))
        for em, c in zip(scene.emitters, emitter_capacity(scene))
    )


def check_memory(scene: Scene, source: str = "scene") -> float:
    """Refuse (InputError naming ``blocks``) a scene whose particles cannot fit in memory.

    Returns the estimate in bytes. Runs before any particle array is allocated.
    """
    counts = block_particle_counts(scene)
    h = scene.simulation.kernel_radius
    need = 0.0
    for blk, c in zip(scene.blocks, counts):
        need += c * bytes_per_particle(scene, blk.spacing if blk.spacing is not None else 0.5 * h)
    need += emitter_bytes(scene)
    have = available_memory()
    if need > 0.9 * have:
        big = int(np.argmax(counts))
        raise InputError(
            f"{source}: blocks: about {sum(counts):.3g} particles need about "
            f"{need / 2**30:.3g} GiB of memory, more than the {have / 2**30:.3g} GiB available "
            f"(largest: blocks[{big}] with {counts[big]:.3g}; use larger spacings or smaller "
            "blocks)"
        )
    return need


#: suffixes an output run file may have
RUN_SUFFIXES = (".h5", ".hdf5")


def _same_file(a: Path, b: Path) -> bool:
    try:
        return a.exists() and b.exists() and os.path.samefile(a, b)
    except OSError:
        return os.path.abspath(a) == os.path.abspath(b)


def _is_hdf5(path: Path) -> bool:
    """Whether ``path`` starts with the HDF5 signature (at 0, 512, 1024, ...: a user block)."""
    from mfsim.io.hdf5 import HDF5_SIGNATURE

    try:
        with open(path, "rb") as f:
            for off in (0, 512, 1024, 2048, 4096):
                f.seek(off)
                if f.read(8) == HDF5_SIGNATURE:
                    return True
    except OSError:
        return False
    return False


def _is_xdmf(path: Path) -> bool:
    try:
        with open(path, "rb") as f:
            head = f.read(512)
    except OSError:
        return False
    return head.lstrip().startswith(b"<?xml") and b"<Xdmf" in head


def check_output_path(
    path: str | Path,
    overwrite: bool,
    *,
    key: str = "output.path",
    scene_path: str | Path | None = None,
) -> Path:
    """Fail early, before anything is computed or written, if ``path`` cannot be written.

    ``key`` names where the path came from (``-o`` or ``output.path``) in the messages.
    Refused even with ``overwrite``: the scene file itself, a folder, a name without an
    HDF5 suffix (``.h5``, ``.hdf5``; its XDMF index would otherwise collide with it), an
    existing file that is not an mfsim run file, and an XDMF index name taken by another file.
    """
    text = str(path)
    p = Path(path)
    if text.endswith(("/", "\\")) or p.is_dir():
        raise InputError(
            f"{key}: {text} is a directory; give a file name such as {(p / 'out.h5').as_posix()}"
        )
    if scene_path and _same_file(p, Path(scene_path)):
        raise InputError(
            f"{key}: {text} is the scene file itself; give the run file another "
            "name (such as out.h5)"
        )
    if p.suffix.lower() not in RUN_SUFFIXES:
        raise InputError(
            f"{key}: {text} does not end in .h5 or .hdf5 (the run file is HDF5, "
            f"and its XDMF index goes beside it as {p.with_suffix('.xdmf').name})"
        )
    index = p.with_suffix(".xdmf")
    if scene_path and _same_file(index, Path(scene_path)):
        raise InputError(
            f"{key}: {text}'s XDMF index {index} would replace the scene file; "
            "give the run file another name"
        )
    if index.exists() and not _is_xdmf(index):
        raise InputError(
            f"{key}: {text}'s XDMF index {index} exists and is not an XDMF "
            "file; move it or give the run file another name"
        )
    if p.exists():
        if not overwrite:
            raise InputError(
                f"{p}: output file exists; pass --overwrite to replace it "
                "(or --resume to continue it)"
            )
        if not _is_hdf5(p):
            raise InputError(
                f"{p}: exists and is not an HDF5 file; --overwrite replaces only "
                "mfsim run files (move it, or give another output name)"
            )
        from mfsim.io.hdf5 import is_mfsim_file

        if is_mfsim_file(p) is False:
            raise InputError(
                f"{p}: is an HDF5 file not written by mfsim run; --overwrite "
                "replaces only mfsim run files (move it, or give another name)"
            )
    parent = p.parent if str(p.parent) else Path(".")
    if not parent.is_dir():
        raise InputError(f"{p}: output directory {parent} does not exist; create it first")
    try:  # os.access is no use as root or on read-only mounts: try it
        fd, probe = tempfile.mkstemp(prefix=f".{p.name}.", suffix=".probe", dir=parent)
        os.close(fd)
        os.unlink(probe)
    except OSError as exc:
        raise InputError(
            f"{p}: output directory {parent} is not writable ({exc.strerror or exc})"
        ) from None
    return p


def frames_bytes(scene: Scene, n: int) -> int:
    """Bytes of the run file of n particles: every planned frame and the checkpoint slots."""
    d = scene.simulation.dimensions
    item = np.dtype(scene.output.precision).itemsize
    store_active = bool(scene.domain.open)
    per_frame = (
        n * (d * item * (2 if scene.output.velocities else 1) + 1 + (1 if store_active else 0))
        + 16
        + (8 if scene.emitters else 0)
    )
    if scene.simulation.adaptive:
        from mfsim.solvers.timestep import FrameTimes

        frames = FrameTimes(scene.output.interval, scene.simulation.end_time).count
    else:
        frames = frames_planned(scene.simulation.n_steps, scene.output.every)
    return frames * per_frame + 2 * n * (d * 32 + 32)


def check_disk(path: Path, need: int) -> None:
    parent = path.parent if str(path.parent) else Path(".")
    try:
        free = shutil.disk_usage(parent).free
    except OSError:
        return
    if need > free:
        raise InputError(
            f"{path}: the run's frames need about {need / 2**30:.3g} GiB, but only "
            f"{free / 2**30:.3g} GiB are free there (store fewer frames: raise "
            'output.every or output.interval, or use output.precision = "float32")'
        )


@dataclass
class Preflight:
    """What :func:`preflight` found: the output path, whether an existing file is resumed
    (``done``: its frame count when it is already complete), particle upper bounds per block,
    the memory and disk estimates, and the lock (held when asked for)."""

    out: Path
    resuming: bool
    done: int | None
    counts: list[int]
    memory: float
    disk: int
    lock: object | None = None
    meshes: list[str] = field(default_factory=list)  #: one line per mesh obstacle


def preflight(
    scene: Scene,
    output: str | Path | None = None,
    *,
    overwrite: bool = False,
    resume: bool = False,
    scene_path: str = "",
    lock: bool = True,
) -> Preflight:
    """Every check ``mfsim run`` makes before it seeds a particle, in the order it makes them:
    the mesh obstacles' files (:func:`mfsim.scene.meshes.check_meshes`), memory (from the
    blocks' particle counts), the output path (or, resuming, the file's
    stored scene), the output's lock (``lock``), the disk. ``mfsim validate`` calls it with
    ``lock=False``. Allocates no particle array; raises :class:`InputError`.
    """
    from mfsim.io.lock import RunLock
    from mfsim.scene.emitters import emitter_capacity

    src = scene_path or "scene"
    key = "-o" if output is not None else "output.path"
    given = output if output is not None else scene.output.path
    out = Path(given)
    if resume and overwrite:
        raise InputError(f"{out}: give --resume or --overwrite, not both")
    meshes = check_meshes(scene)
    need = check_memory(scene, src)
    counts = block_particle_counts(scene)
    resuming = resume and out.exists()
    held = None
    if not resuming:
        out = check_output_path(given, overwrite, key=key, scene_path=scene_path or None)
    if lock:
        held = RunLock(out).acquire()
    try:
        done = check_resumable(scene, out, src) if resuming else None
        disk = 0 if resuming else frames_bytes(scene, sum(counts) + sum(emitter_capacity(scene)))
        if not resuming:
            check_disk(out, disk)
    except BaseException:
        if held is not None:
            held.release()
        raise
    return Preflight(out, resuming, done, counts, need, disk, held, meshes)


def estimate_memory(n: int, d: int, candidates: float = 80.0) -> int:
    """Bytes the DDR solver holds for n particles in d dimensions (state, work arrays, lists).

    x, v, x_prev, x_ref and one work array of (n, d) float64; labels, ids and four index
    arrays; neighbour lists of about ``candidates`` int32 entries per particle, 25 % spare.
    """
    return int(n * (5 * d * 8 + 4 + 8 * 5) + n * candidates * 4 * 1.25)


def _mb(b: float) -> str:
    return f"{b / 2**20:.0f} MB" if b < 2**30 else f"{b / 2**30:.2f} GB"


def validation_report(
    scene: Scene,
    scene_path: str,
    output: str | Path | None = None,
    *,
    overwrite: bool = False,
    resume: bool = False,
) -> list[str]:
    """What ``mfsim validate`` prints of a loaded scene: particles per fluid, memory, disk,
    output, plan, a dt hint and the seeding hints.

    Makes the checks of :func:`preflight` (with the same options, ``lock=False``) before a
    particle is seeded; only then seeds the blocks (a bar on stderr when seeding takes a
    while) and plans the solver without compiling its kernels (a mesh obstacle's distance
    field is computed, or read from its cache, which compiles the field's kernels once).
    Raises :class:`InputError`.
    """
    from mfsim.driver.hints import dt_hint, seeding_hints
    from mfsim.scene import build_arrays
    from mfsim.scene.masses import mass_hints
    from mfsim.simulation import Simulation

    pre = preflight(
        scene, output, overwrite=overwrite, resume=resume, scene_path=scene_path, lock=False
    )
    sim = Simulation(scene, arrays=build_arrays(scene, progress=True), warm_up=False)
    a = sim.arrays
    if sim.adaptive:
        steps = (
            f"adaptive steps of dt <= {a.dt:g} to t = {a.end_time:g}, a frame every {a.interval:g}"
        )
        b = sim.dt_bounds()
        bounds = (
            f"  first step: dt {min(b['dt'], b['cfl'], b['stability']):.4g} (dt {b['dt']:g}, "
            f"cfl {b['cfl']:.4g}, {sim.solver.name} stability {b['stability']:.4g})"
        )
    else:
        steps, bounds = f"{a.n_steps} steps of dt = {a.dt:g}", None
    out = [f"{scene_path}: valid ({scene.simulation.solver}, {a.d}D, {steps}, h = {a.h:g})"]
    seeded = a.labels[: a.n_seeded]
    em = a.emitters
    for k, name in enumerate(a.fluid_names):
        line = f"  {name}: {int((seeded == k).sum())} particles"
        if em is not None and np.any(em.label == k):
            line += f", up to {int((a.labels[a.n_seeded :] == k).sum())} more emitted"
        out.append(line)
    if em is not None:
        per = em.per_layer()
        for e in range(em.count):
            out.append(
                f"  emitters[{e}]: {int(em.layers[e])} layers of {int(per[e])} particles "
                f"({em.speed[e] / em.spacing[e]:.4g} layers per time unit from t = "
                f"{em.start[e]:g} to {em.end[e]:g}, spacing {em.spacing[e]:g})"
            )
        total = (
            f"{a.n} particles ({a.n_seeded} seeded, up to {a.n - a.n_seeded} emitted; the "
            "arrays hold them all from the start)"
        )
    else:
        total = f"{a.n} particles"
    out.append(f"  total: {total}; solver arrays about {_mb(estimate_memory(a.n, a.d))}")
    if pre.resuming:
        what = (
            "complete: nothing to resume"
            if pre.done is not None
            else "resumable from its last checkpoint"
        )
        out.append(f"  output: {pre.out} exists, same scene, {what}")
    else:
        state = "replaced (--overwrite)" if pre.out.exists() else "new"
        out.append(f"  output: {pre.out} ({state}; frames and checkpoints about {_mb(pre.disk)})")
    for line, rec in zip(pre.meshes, a.obstacle_meshes):
        out.append(f"  {line}; field {rec['cache']}")
    out.append(f"  plan: {sim.describe()}")
    out.append(f"  {dt_hint(a)}")
    if bounds is not None:
        out.append(bounds)
    for hint in seeding_hints(scene) + mass_hints(scene):
        out.append(f"  {hint}")
    return out
