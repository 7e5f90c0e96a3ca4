"""The HDF5 frame file written by ``mfsim run`` (format ``mfsim-frames``, version 2).

Layout (all readable with plain h5py)::

    /                     attrs: format, format_version, mfsim_version, numpy_version,
                          numba_version, h5py_version, hdf5_version, python_version, created,
                          scene_json (the validated scene, defaults filled in), scene_path,
                          solver, plan (the passes run each step), dimensions, kernel_radius,
                          dt, time_step ("fixed" or "adaptive"), cfl, end_time, interval
                          (cfl, interval: 0 with fixed steps), steps_planned (-1 with
                          adaptive steps), every (0 with adaptive steps), checkpoint_every,
                          frames_planned,
                          domain_min, domain_max, n_particles (rows of a frame), n_seeded
                          (the particles the blocks seed; the rest are emitted), particle_mass
                          (the mass model: DDR "unit" or "density", SPH "spacing" or
                          "lattice"),
                          obstacle_meshes (JSON, only with mesh obstacles: per mesh its
                          obstacle index, file, sha256 of the file, scale, translate,
                          triangles, sdf_origin, sdf_spacing, sdf_dims)
    /status               scalar |S1024: "running" (or killed), "complete", "failed: ...",
                          "interrupted: ..."
    /fluids               compound table, one row per fluid (row index = particle label):
                          name, rest_density, tension, viscosity, quadratic_viscosity, color[3],
                          density (mass density: [[fluids]] density, the SPH baseline's rho0;
                          absent in files written before it)
    /frames/positions     (F, n, d) float32 (or float64, [output] precision); F = frames_planned
    /frames/velocities    (F, n, d) same type (absent when [output] velocities = false)
    /frames/labels        (F, n) uint8, index into /fluids
    /frames/active        (F, n) uint8: 1 = still in the simulation, 0 = left through an open
                          side (frozen where it left); only when the scene has open sides
                          ([domain] open); absent: every particle is active
    /frames/count         (F,) int64: the particles that exist in frame k, the first count[k]
                          rows (the rest are unwritten); only when the scene has emitters
                          ([[emitters]]: particles get their seeding index as they are
                          emitted); absent: every row exists
    /frames/time          (F,) float64
    /frames/dt            (F,) float64: the length of the step that ended at the frame (0
                          for frame 0); absent in files written before it
    /frames/step          (F,) int64: -1 until frame k is complete (written last)

Each dataset carries attributes saying what it holds (:data:`DATASET_ATTRS`): ``units`` of
positions (scene length), velocities (scene length / scene time) and time, ``fluids =
"/fluids"`` on labels (the table its values index), the meaning of ``step = -1``.
    /checkpoint/data      (2, capacity) uint8 and /checkpoint/meta (2,): two checkpoint slots
                          (see :mod:`mfsim.io.checkpoint`)

**Crash safety.** Every dataset is allocated, contiguously, when the file is created (unwritten
frames are holes, so the file does not take its full size on disk until they are written), and
the file is only renamed to its final name once the metadata, frame 0 and the checkpoint of step
0 are on disk. After that a run writes nothing but raw bytes at fixed places: a frame's arrays,
a flush, then its ``time`` and ``step`` entries; a checkpoint's arrays into the older slot, then
its record. HDF5's own structures (object headers, B-trees, heaps) never change again, so a
process killed at any moment leaves a file h5py opens, whose frames with ``step >= 0`` are
complete, and whose newest valid checkpoint slot continues the run (``mfsim resume``).

Particles are stored in seeding order in every frame (with emitters: those that exist, the
first ``/frames/count`` rows). Version 1 files (one group per frame,
``/frames/000000``, status as a root attribute, no checkpoints) are still read.
"""

from __future__ import annotations

import json
import math
import os
import platform
from dataclasses import dataclass
from datetime import datetime, timezone
from pathlib import Path

import h5py
import numpy as np

from mfsim.errors import InputError
from mfsim.io.checkpoint import CheckpointSlots, contiguous_dataset, fsync_file

FORMAT = "mfsim-frames"
FORMAT_VERSION = 2
STATUS_BYTES = 1024


def versions() -> dict[str, str]:
    """Versions of mfsim and the libraries that shape its results."""
    import numba

    from mfsim import __version__

    return {
        "mfsim_version": __version__,
        "numpy_version": np.__version__,
        "numba_version": numba.__version__,
        "h5py_version": h5py.__version__,
        "hdf5_version": h5py.version.hdf5_version,
        "python_version": platform.python_version(),
    }


def frames_planned(steps: int, every: int) -> int:
    """Number of frames a run of ``steps`` stores: step 0, every ``every``-th, and the last."""
    return steps // every + 1 + (1 if steps % every else 0)


def frame_index(step: int, steps: int, every: int) -> int | None:
    """Index of the frame stored after ``step`` (None if that step stores none)."""
    if step % every == 0:
        return step // every
    if step == steps:
        return steps // every + 1
    return None


def _fluid_table(
    names, rest_density, tension, viscosity, quadratic_viscosity, colors, density=None
):
    """The /fluids rows; ``density`` (f,) the mass densities (default: rest_density, the
    default of ``[[fluids]] density``)."""
    dt = np.dtype(
        [
            ("name", h5py.string_dtype()),
            ("rest_density", "f8"),
            ("tension", "f8"),
            ("viscosity", "f8"),
            ("quadratic_viscosity", "f8"),
            ("color", "f8", (3,)),
            ("density", "f8"),
        ]
    )
    if density is None:
        density = rest_density
    table = np.zeros(len(names), dtype=dt)
    for i, name in enumerate(names):
        table[i] = (
            name,
            rest_density[i],
            tension[i],
            viscosity[i],
            quadratic_viscosity[i],
            colors[i],
            density[i],
        )
    return table


#: attributes of the datasets (written at creation, with the rest of the file's metadata)
DATASET_ATTRS = {
    "frames/positions": {
        "units": "scene length",
        "axes": "frame, particle, axis (x, y[, z])",
        "order": "particles in seeding order in every frame",
    },
    "frames/velocities": {
        "units": "scene length / scene time",
        "axes": "frame, particle, axis (x, y[, z])",
    },
    "frames/labels": {
        "fluids": "/fluids",
        "description": "row of /fluids (the fluid) of each particle",
    },
    "frames/active": {
        "description": "1: in the simulation; 0: left through an open side "
        "(position and velocity frozen where it left)"
    },
    "frames/count": {
        "description": "particles that exist in the frame (emitters emit as the run goes): "
        "the first count rows of positions, velocities, labels and active"
    },
    "frames/time": {"units": "scene time"},
    "frames/dt": {
        "units": "scene time",
        "description": "length of the step that ended at the frame (0 for frame 0); with "
        "adaptive steps a step that reaches a frame time is shortened to end on it",
    },
    "frames/step": {
        "description": "step of each frame; -1: the frame is not complete (not "
        "written yet, or discarded by a resume)"
    },
    "fluids": {"description": "one row per fluid; row k is label k of /frames/labels"},
    "status": {"description": "running, complete, failed: ..., interrupted: ..."},
}


def _describe(f: h5py.File) -> None:
    for name, attrs in DATASET_ATTRS.items():
        if name in f:
            for k, v in attrs.items():
                f[name].attrs[k] = v


def _decode(v) -> str:
    if isinstance(v, (bytes, np.bytes_)):
        return bytes(v).rstrip(b"\x00").decode("utf-8", "replace")
    return str(v)


def _remove_stale_parts(path: Path) -> None:
    """Delete ``.NAME.PID.part`` files left by runs killed while creating ``path``."""
    parent = path.parent if str(path.parent) else Path(".")
    for part in parent.glob(f".{path.name}.*.part"):
        pid = part.name[len(path.name) + 2 : -len(".part")]
        if not pid.isdigit():
            continue
        try:
            os.kill(int(pid), 0)
        except ProcessLookupError:
            part.unlink(missing_ok=True)
        except OSError:
            pass


HDF5_SIGNATURE = b"\x89HDF\r\n\x1a\n"


def _superblock(path: Path) -> tuple[int, int] | None:
    """(offset of the superblock, end-of-file address it records), or None if no signature.

    The signature may follow a user block (at 0, 512, 1024, 2048, ...)."""
    try:
        with open(path, "rb") as f:
            off = 0
            while off <= 1 << 16:
                f.seek(off)
                head = f.read(64)
                if head[:8] == HDF5_SIGNATURE:
                    v = head[8]
                    if v in (0, 1):  # sizes at 13, addresses after 24 (+4 in version 1)
                        so, at = head[13], 24 + (4 if v == 1 else 0)
                    else:  # versions 2, 3: sizes at 9, addresses from 12
                        so, at = head[9], 12
                    eof = int.from_bytes(head[at + 2 * so : at + 3 * so], "little")
                    return off, eof
                off = 512 if off == 0 else 2 * off
    except (OSError, IndexError):
        return None
    return None


class _Padded:
    """A read-only file object that shows a truncated file at its recorded length, the
    missing tail read as zeros (to read what survives of a truncated HDF5 file)."""

    def __init__(self, path: Path, size: int):
        self.f = open(path, "rb")
        self.real = os.fstat(self.f.fileno()).st_size
        self.size = max(size, self.real)
        self.pos = 0

    def seek(self, pos: int, whence: int = 0) -> int:
        self.pos = pos if whence == 0 else (self.pos + pos if whence == 1 else self.size + pos)
        return self.pos

    def tell(self) -> int:
        return self.pos

    def read(self, n: int = -1) -> bytes:
        n = self.size - self.pos if n < 0 else min(n, self.size - self.pos)
        self.f.seek(self.pos)
        got = self.f.read(max(n, 0))
        out = got + b"\x00" * (max(n, 0) - len(got))
        self.pos += len(out)
        return out

    def readinto(self, b) -> int:
        data = self.read(len(b))
        b[: len(data)] = data
        return len(data)

    def close(self) -> None:
        self.f.close()


def recoverable_frames(path: str | Path) -> list[int] | None:
    """Frames of a truncated run file whose every byte is still in the file and that were
    complete (``step >= 0``) when it was cut; None if even its structure is lost."""
    path = Path(path)
    sb = _superblock(path)
    if sb is None:
        return None
    raw = _Padded(path, sb[0] + sb[1])
    try:
        with h5py.File(raw, "r") as f:
            g = f["frames"]
            real = raw.real

            def within(ds, k: int) -> bool:
                off = ds.id.get_offset()
                if off is None:
                    return False
                row = ds.dtype.itemsize * int(np.prod(ds.shape[1:], dtype=np.int64))
                return off + (k + 1) * row <= real

            steps = g["step"]
            out = []
            parts = [
                g[name]
                for name in ("positions", "velocities", "labels", "active", "count", "time", "dt")
                if name in g
            ]
            for k in range(int(steps.shape[0])):
                if not within(steps, k) or int(steps[k]) < 0:
                    break
                if not all(within(ds, k) for ds in parts):
                    break
                out.append(k)
            return out
    except Exception:  # noqa: BLE001 - whatever HDF5 makes of the damage: nothing to recover
        return None
    finally:
        raw.close()


def _frames_text(frames: list[int] | None) -> str:
    if not frames:
        return "no frame can be recovered from it"
    if len(frames) == 1:
        return "frame 0 is complete in it (recoverable)"
    return f"frames 0..{frames[-1]} are complete in it (recoverable)"


def diagnose(path: Path, exc: BaseException) -> str:
    """One line saying why HDF5 could not open ``path``: a run still writing it, another
    program's HDF5 lock, not an HDF5 file, truncated (with the frames still complete in it),
    or corrupt."""
    from mfsim.io.lock import writer_pid

    pid = writer_pid(path)
    if pid is not None and pid != os.getpid():
        who = f"process {pid}" if pid else "another process"
        return (
            f"{path}: {who} is writing this run file (mfsim run or resume); wait for it to finish"
        )
    text = str(exc)
    if "unable to lock file" in text.lower():
        return (
            f"{path}: another program holds it open for writing (HDF5 file lock); close it "
            "there first"
        )
    sb = _superblock(path)
    if sb is None:
        return f"{path}: not an HDF5 file (expected the output of mfsim run)"
    size = path.stat().st_size
    if size < sb[0] + sb[1]:
        return (
            f"{path}: truncated HDF5 file ({size} of its {sb[0] + sb[1]} bytes); "
            f"{_frames_text(recoverable_frames(path))}"
        )
    return f"{path}: corrupt HDF5 file (HDF5 cannot read its structure); it cannot be read"


def _open_h5(path: Path, mode: str) -> h5py.File:
    try:
        return h5py.File(path, mode)
    except (OSError, BlockingIOError) as exc:
        raise InputError(diagnose(path, exc)) from None


def is_mfsim_file(path: str | Path) -> bool | None:
    """True for an mfsim run file, False for another HDF5 file, None if HDF5 cannot open it
    (truncated, corrupt, or held by a writer)."""
    try:
        with h5py.File(path, "r") as f:
            return _decode(f.attrs.get("format", "")) == FORMAT
    except (OSError, RuntimeError, KeyError, ValueError):
        return None


class FrameWriter:
    """Writes one run's frames and checkpoints (format version 2). Use as a context manager.

    New runs: :meth:`create` writes the file under a temporary name in the same directory;
    :meth:`publish` renames it to ``path`` once frame 0 and the first checkpoint are in.
    Resumed runs: :meth:`open_existing`.
    """

    def __init__(self, file: h5py.File, path: Path, tmp_path: Path | None):
        self.file = file
        self.path = path
        self.tmp_path = tmp_path
        f = file
        self.frames = f["frames"]
        self.positions = self.frames["positions"]
        self.velocities = self.frames.get("velocities")
        self.labels = self.frames["labels"]
        self.active = self.frames.get("active")
        self.count = self.frames.get("count")  # scenes with emitters
        self.time = self.frames["time"]
        self.dts = self.frames.get("dt")  # absent in files written before it
        self.step = self.frames["step"]
        self.dtype = self.positions.dtype
        self.store_velocities = self.velocities is not None
        self.frames_planned = int(self.step.shape[0])
        steps = self.step[()]
        self.n_frames = int(np.argmin(steps >= 0)) if np.any(steps < 0) else len(steps)
        self.checkpoints = CheckpointSlots(f) if "checkpoint" in f else None

    # -- construction ---------------------------------------------------------------------
    @classmethod
    def create(
        cls,
        path: str | Path,
        meta: dict,
        fluids: dict,
        *,
        n_particles: int,
        dimensions: int,
        frames: int,
        precision: str = "float32",
        store_velocities: bool = True,
        store_active: bool = False,
        store_count: bool = False,
        state_template: dict | None = None,
    ) -> "FrameWriter":
        """A new file for ``frames`` frames of ``n_particles`` (written to a temporary name).

        ``store_active``: add ``/frames/active`` (for scenes whose particles can leave);
        ``store_count``: add ``/frames/count`` (for scenes whose particles are emitted).
        """
        path = Path(path)
        _remove_stale_parts(path)
        tmp = path.with_name(f".{path.name}.{os.getpid()}.part")
        try:
            f = h5py.File(tmp, "w", libver=("earliest", "v110"))
        except OSError as exc:
            raise InputError(f"{path}: cannot create the output file ({exc})") from None
        try:
            f.attrs["format"] = FORMAT
            f.attrs["format_version"] = FORMAT_VERSION
            for k, v in versions().items():
                f.attrs[k] = v
            f.attrs["created"] = datetime.now(timezone.utc).isoformat(timespec="seconds")
            for k, v in meta.items():
                f.attrs[k] = v
            f.attrs["frames_planned"] = frames
            contiguous_dataset(f, "status", (), f"S{STATUS_BYTES}")
            f["status"][()] = np.bytes_(b"running")
            f.create_dataset("fluids", data=_fluid_table(**fluids))
            g = f.create_group("frames")
            n, d, dt = n_particles, dimensions, np.dtype(precision)
            contiguous_dataset(g, "positions", (frames, n, d), dt)
            if store_velocities:
                contiguous_dataset(g, "velocities", (frames, n, d), dt)
            contiguous_dataset(g, "labels", (frames, n), np.uint8)
            if store_active:
                contiguous_dataset(g, "active", (frames, n), np.uint8)
            if store_count:
                contiguous_dataset(g, "count", (frames,), np.int64, fill=0)
            contiguous_dataset(g, "time", (frames,), np.float64, fill=np.nan)
            contiguous_dataset(g, "dt", (frames,), np.float64, fill=np.nan)
            contiguous_dataset(g, "step", (frames,), np.int64, fill=-1)
            _describe(f)
            if state_template is not None:
                CheckpointSlots.create(f, state_template, n)
            f.flush()
            return cls(f, path, tmp)
        except BaseException:
            f.close()
            tmp.unlink(missing_ok=True)
            raise

    def publish(self) -> None:
        """Put the (initialised) file in place under its final name, atomically."""
        if self.tmp_path is None:
            return
        fsync_file(self.file)
        os.replace(self.tmp_path, self.path)
        self.tmp_path = None
        try:
            dfd = os.open(self.path.parent if str(self.path.parent) else ".", os.O_RDONLY)
            try:
                os.fsync(dfd)
            finally:
                os.close(dfd)
        except OSError:  # pragma: no cover - directories that cannot be fsync-ed
            pass

    @classmethod
    def open_existing(cls, path: str | Path) -> "FrameWriter":
        """Open a version-2 frame file for appending (resume)."""
        path = Path(path)
        f = _open_h5(path, "r+")
        try:
            if f.attrs.get("format") != FORMAT:
                raise InputError(
                    f'{path}: not an mfsim frame file (no format = "{FORMAT}" attribute)'
                )
            version = int(f.attrs.get("format_version", 0))
            if version != FORMAT_VERSION:
                raise InputError(
                    f"{path}: format version {version} cannot be resumed by this mfsim "
                    f"(version {FORMAT_VERSION} files only; version 1 files have no checkpoints)"
                )
            try:
                return cls(f, path, None)
            except (KeyError, ValueError, TypeError, OSError, RuntimeError) as exc:
                raise InputError(
                    f"{path}: damaged mfsim frame file ({_short_error(exc)})"
                ) from None
        except BaseException:
            f.close()
            raise

    # -- writing --------------------------------------------------------------------------
    def write_frame(
        self,
        step: int,
        time: float,
        x: np.ndarray,
        v: np.ndarray | None,
        labels: np.ndarray,
        active: np.ndarray | None = None,
        dt: float | None = None,
    ) -> None:
        """Store frame ``self.n_frames``: positions x (m, d), velocities v, labels (m,),
        (files with ``/frames/active``) ``active`` (m,) bool, None meaning all active, and
        ``dt`` the length of the step that ended at it (files with ``/frames/dt``). m: every
        particle, or (files with ``/frames/count``) those that exist, the first m rows."""
        k = self.n_frames
        if k >= self.frames_planned:
            raise ValueError(f"frame {k} beyond the {self.frames_planned} planned")
        m = labels.shape[0]
        rows = np.s_[k] if self.count is None else np.s_[k, :m]
        self.positions[rows] = x.astype(self.dtype, copy=False)
        if self.store_velocities and v is not None:
            self.velocities[rows] = v.astype(self.dtype, copy=False)
        self.labels[rows] = labels.astype(np.uint8, copy=False)
        if self.count is not None:
            self.count[k] = m
        if self.active is not None:
            self.active[rows] = (
                np.ones(labels.shape[0], np.uint8)
                if active is None
                else np.asarray(active).astype(np.uint8, copy=False)
            )
        self.file.flush()
        self.time[k] = float(time)
        if self.dts is not None and dt is not None:
            self.dts[k] = float(dt)
        self.file.flush()
        self.step[k] = int(step)  # last: marks the frame complete
        self.file.flush()
        self.n_frames = k + 1

    def discard_frames_from(self, k: int) -> None:
        """Mark frames k, k+1, ... incomplete (before they are written again on resume)."""
        if k < self.frames_planned:
            self.step[k:] = -1
            fsync_file(self.file)
        self.n_frames = min(self.n_frames, k)

    def checkpoint(self, state: dict, extra: dict | None = None) -> int:
        if self.checkpoints is None:
            raise ValueError("this file has no checkpoint slots")
        return self.checkpoints.write(state, extra)

    def set_status(self, status: str) -> None:
        raw = status.encode("utf-8")[:STATUS_BYTES]
        self.file["status"][()] = np.bytes_(raw)
        self.file.flush()

    def close(self) -> None:
        if self.file.id.valid:
            self.file.close()
        if self.tmp_path is not None:  # never published: nothing of it stays behind
            self.tmp_path.unlink(missing_ok=True)
            self.tmp_path = None

    def __enter__(self) -> "FrameWriter":
        return self

    def __exit__(self, *exc) -> None:
        self.close()


@dataclass
class Frame:
    """One stored frame: positions (n, d), velocities (n, d) or None, labels (n,) int, and
    active (n,) bool: False for particles that left through an open side (their positions are
    where they left); all True in files without ``/frames/active``."""

    index: int
    step: int
    time: float
    positions: np.ndarray
    velocities: np.ndarray | None
    labels: np.ndarray
    active: np.ndarray | None = None
    #: length of the step that ended at this frame (0 for frame 0); None in files without
    #: ``/frames/dt``
    dt: float | None = None

    def __post_init__(self) -> None:
        if self.active is None:
            self.active = np.ones(self.labels.shape[0], dtype=np.bool_)

    @property
    def n_active(self) -> int:
        """Particles still in the simulation in this frame."""
        return int(np.count_nonzero(self.active))


def _short_error(exc: BaseException) -> str:
    """An exception as a short phrase (KeyError's repr of its key is not one)."""
    if isinstance(exc, KeyError) and exc.args:
        return f"no {exc.args[0]}"
    text = str(exc).split("(")[0].strip() or type(exc).__name__
    return text[:80]


#: root attributes every reader of a frame file needs
ROOT_ATTRS = ("dimensions", "kernel_radius", "domain_min", "domain_max", "scene_json")


def _missing_items(
    f: h5py.File, version: int, attrs: tuple = ROOT_ATTRS, tables: bool = True
) -> str | None:
    """The first attribute or dataset a readable frame file of ``version`` lacks, or None.
    ``tables``: also ask for /fluids and /status (the XDMF index needs neither)."""
    for key in attrs:
        if key not in f.attrs:
            return f"the root attribute {key}"
    if tables:
        if not isinstance(f.get("fluids"), h5py.Dataset):
            return "/fluids"
        names = f["fluids"].dtype.names or ()
        for col in ("name", "color"):
            if col not in names:
                return f"the column {col} of /fluids"
    if not isinstance(f.get("frames"), h5py.Group):
        return "/frames"
    if version >= 2:
        if tables and not isinstance(f.get("status"), h5py.Dataset):
            return "/status"
        for name in ("positions", "labels", "time", "step"):
            if not isinstance(f["frames"].get(name), h5py.Dataset):
                return f"/frames/{name}"
    return None


class RunFile:
    """Read access to an ``mfsim run`` output file (see :func:`open_run`)."""

    def __init__(self, path: str | Path):
        self.path = Path(path)
        if not self.path.exists():
            raise InputError(f"{self.path}: file not found")
        if self.path.is_dir():
            raise InputError(f"{self.path}: is a directory, expected an mfsim frame file")
        self.file = _open_h5(self.path, "r")
        try:
            self._read_layout()
        except InputError:
            self.file.close()
            raise
        except (KeyError, ValueError, TypeError, OSError, RuntimeError, IndexError) as exc:
            self.file.close()
            raise InputError(
                f"{self.path}: damaged mfsim frame file ({_short_error(exc)})"
            ) from None

    def _read_layout(self) -> None:
        f = self.file
        if _decode(f.attrs.get("format", "")) != FORMAT:
            raise InputError(
                f'{self.path}: not an mfsim frame file (no format = "{FORMAT}" attribute)'
            )
        self.format_version = int(f.attrs.get("format_version", 0))
        if self.format_version > FORMAT_VERSION:
            raise InputError(
                f"{self.path}: format version {self.format_version} is newer than this "
                f"mfsim reads ({FORMAT_VERSION}); upgrade mfsim"
            )
        missing = _missing_items(f, self.format_version)
        if missing:
            raise InputError(f"{self.path}: damaged mfsim frame file: {missing} is missing")
        self.dimensions = int(f.attrs["dimensions"])
        if self.dimensions not in (2, 3):
            raise InputError(
                f"{self.path}: damaged mfsim frame file: attribute dimensions is "
                f"{self.dimensions}, not 2 or 3"
            )
        self.kernel_radius = float(f.attrs["kernel_radius"])
        self.domain_min = np.asarray(f.attrs["domain_min"], dtype=np.float64)
        self.domain_max = np.asarray(f.attrs["domain_max"], dtype=np.float64)
        if (
            self.domain_min.shape != (self.dimensions,)
            or self.domain_max.shape != (self.dimensions,)
            or not np.all(np.isfinite(self.domain_min))
            or not np.all(self.domain_max > self.domain_min)
            or not (math.isfinite(self.kernel_radius) and self.kernel_radius > 0)
        ):
            raise InputError(
                f"{self.path}: damaged mfsim frame file: domain_min, domain_max or "
                "kernel_radius is not a valid box and radius"
            )
        table = f["fluids"][()]
        self.fluid_names = [n.decode() if isinstance(n, bytes) else str(n) for n in table["name"]]
        self.fluid_colors = np.asarray(table["color"], dtype=np.float64)
        self.fluids = table
        if self.format_version >= 2:
            self.status = _decode(f["status"][()])
            g = f["frames"]
            nf = int(g["step"].shape[0])
            for name in ("positions", "velocities", "labels", "active", "count", "time", "dt"):
                if name in g and (g[name].ndim < 1 or int(g[name].shape[0]) != nf):
                    raise InputError(
                        f"{self.path}: damaged mfsim frame file: /frames/{name} "
                        f"holds {g[name].shape[0] if g[name].ndim else 0} frames, "
                        f"/frames/step {nf}"
                    )
            pos = g["positions"]
            if (
                pos.ndim != 3
                or int(pos.shape[2]) != self.dimensions
                or g["labels"].shape != pos.shape[:2]
            ):
                raise InputError(
                    f"{self.path}: damaged mfsim frame file: /frames/positions "
                    f"{tuple(pos.shape)} and /frames/labels "
                    f"{tuple(g['labels'].shape)} do not fit {self.dimensions}D "
                    "frames"
                )
            steps = g["step"][()]
            self._n = int(np.argmin(steps >= 0)) if np.any(steps < 0) else len(steps)
            self._names: list[str] = []
        else:
            self.status = str(f.attrs.get("status", ""))
            self._names = sorted(
                k for k, g in f["frames"].items() if "step" in g.attrs and "positions" in g
            )
            self._n = len(self._names)

    @property
    def scene(self) -> dict:
        """The validated scene the run used, as a dict (TOML-shaped)."""
        try:
            data = json.loads(_decode(self.file.attrs["scene_json"]))
        except (KeyError, ValueError) as exc:
            raise InputError(
                f"{self.path}: damaged mfsim frame file: its stored scene "
                f"(attribute scene_json) is not JSON ({_short_error(exc)})"
            ) from None
        if not isinstance(data, dict):
            raise InputError(
                f"{self.path}: damaged mfsim frame file: its stored scene "
                "(attribute scene_json) is not a table"
            )
        return data

    @property
    def attrs(self) -> dict:
        """The root attributes, plus ``status`` (a dataset in version 2 files)."""
        out = dict(self.file.attrs)
        out["status"] = self.status
        return out

    @property
    def n_frames(self) -> int:
        """Number of complete frames."""
        return self._n

    @property
    def has_active(self) -> bool:
        """Whether the file records which particles are active (``/frames/active``: a scene
        with open sides)."""
        return self.format_version >= 2 and "active" in self.file["frames"]

    @property
    def has_count(self) -> bool:
        """Whether frames hold only the particles that exist (``/frames/count``: a scene with
        emitters)."""
        return self.format_version >= 2 and "count" in self.file["frames"]

    def count(self, k: int) -> int:
        """The particles that exist in frame k: the first count(k) rows (all rows but in
        files of scenes with emitters, ``/frames/count``)."""
        g = self.file["frames"]
        n = int(g["positions"].shape[1]) if self.format_version >= 2 else -1
        if self.format_version < 2 or "count" not in g:
            return n if n >= 0 else int(self.file["frames"][self._names[k]]["labels"].shape[0])
        c = int(g["count"][k])
        if not 0 <= c <= n:
            raise ValueError(f"/frames/count[{k}] = {c} is not in [0, {n}]")
        return c

    def checkpoint_steps(self) -> list[int]:
        """Steps of the valid checkpoints in the file, newest first (empty for version 1)."""
        if self.format_version < 2 or "checkpoint" not in self.file:
            return []
        try:
            return CheckpointSlots(self.file).valid_steps()
        except (KeyError, ValueError, TypeError, OSError, RuntimeError):
            return []  # damaged slots hold no valid checkpoint

    def frame(self, k: int) -> Frame:
        """Frame k (0 <= k < n_frames), read into numpy arrays."""
        if not 0 <= k < self._n:
            raise InputError(f"{self.path}: frame {k} out of range (file has {self.n_frames})")
        try:
            fr = self._read_frame(k)
        except (KeyError, ValueError, TypeError, OSError, RuntimeError) as exc:
            raise InputError(
                f"{self.path}: frame {k} cannot be read (damaged file: {_short_error(exc)})"
            ) from None
        nf = len(self.fluid_names)
        if fr.labels.size and (int(fr.labels.max()) >= nf or int(fr.labels.min()) < 0):
            raise InputError(
                f"{self.path}: frame {k} has fluid labels up to "
                f"{int(fr.labels.max())}, but the /fluids table has {nf} row"
                f"{'s' if nf != 1 else ''} (a damaged file)"
            )
        return fr

    def check_labels(self, frames: list[int]) -> None:
        """Raise InputError if a frame of ``frames`` has labels past the /fluids table (reads
        the labels only: tools that write one file per frame check before writing any)."""
        nf = len(self.fluid_names)
        for k in frames:
            if not 0 <= k < self._n:
                continue
            try:
                lab = (
                    self.file["frames"]["labels"][k, : self.count(k)]
                    if self.format_version >= 2
                    else self.file["frames"][self._names[k]]["labels"][()]
                )
            except (KeyError, ValueError, TypeError, OSError, RuntimeError) as exc:
                raise InputError(
                    f"{self.path}: frame {k} cannot be read (damaged file: {_short_error(exc)})"
                ) from None
            if lab.size and int(lab.max()) >= nf:
                raise InputError(
                    f"{self.path}: frame {k} has fluid labels up to "
                    f"{int(lab.max())}, but the /fluids table has {nf} row"
                    f"{'s' if nf != 1 else ''} (a damaged file)"
                )

    def _read_frame(self, k: int) -> Frame:
        if self.format_version >= 2:
            g = self.file["frames"]
            rows = np.s_[k] if "count" not in g else np.s_[k, : self.count(k)]
            return Frame(
                index=k,
                step=int(g["step"][k]),
                time=float(g["time"][k]),
                positions=g["positions"][rows],
                velocities=g["velocities"][rows] if "velocities" in g else None,
                labels=g["labels"][rows].astype(np.int32),
                active=g["active"][rows].astype(np.bool_) if "active" in g else None,
                dt=float(g["dt"][k]) if "dt" in g else None,
            )
        g = self.file["frames"][self._names[k]]
        return Frame(
            index=k,
            step=int(g.attrs["step"]),
            time=float(g.attrs["time"]),
            positions=g["positions"][()],
            velocities=g["velocities"][()] if "velocities" in g else None,
            labels=g["labels"][()].astype(np.int32),
        )

    def close(self) -> None:
        if self.file.id.valid:
            self.file.close()

    def __enter__(self) -> "RunFile":
        return self

    def __exit__(self, *exc) -> None:
        self.close()


def open_run(path: str | Path) -> RunFile:
    """Open an ``mfsim run`` output for reading; raises :class:`InputError` if it is not one."""
    return RunFile(path)


__all__ = [
    "FORMAT",
    "FORMAT_VERSION",
    "Frame",
    "FrameWriter",
    "RunFile",
    "frame_index",
    "frames_planned",
    "open_run",
    "versions",
]
