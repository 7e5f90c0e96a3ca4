"""Mesh obstacles (``[[obstacles]] shape = "mesh"``): reading, checking and the cached SDF.

A mesh file (OBJ, STL or PLY, read with meshio) becomes a closed, outward-oriented triangle
mesh (:func:`read_mesh`), scaled and translated into the scene, and then a signed distance
field on a grid (:mod:`mfsim.scene.sdf`) that the collision passes sample. The grid covers the
mesh's bounding box (clipped to the domain) with a margin of :data:`MARGIN_CELLS` cells, at
``sdf_spacing`` (default h/4); it may hold at most :data:`MAX_POINTS` points.

The field is computed once and cached in ``.mfsim_cache/`` beside the scene file (or in the
folder ``MFSIM_SDF_CACHE`` names), under a name
made of the SHA-256 of the mesh file's bytes and of every grid parameter (:func:`cache_key`).
A cache file is written to a temporary name and renamed (atomic), and is checked when read:
its magic line, its key, its size and the SHA-256 of its values. A file that fails any check
is recomputed (and replaced only if it is an mfsim cache file; anything else there is left
alone and nothing is cached).

Every error is an :class:`~mfsim.errors.InputError` naming the key, ``obstacles[k].file: ...``.
"""

from __future__ import annotations

import hashlib
import json
import os
import tempfile
import warnings
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from mfsim.config.schema import Scene
from mfsim.errors import InputError

#: file name endings meshio reads as triangle meshes, and its format names
FORMATS = {".obj": "obj", ".stl": "stl", ".ply": "ply"}
#: the most grid points one mesh's SDF may have (64 MiB of float64 values)
MAX_POINTS = 2**23
#: cells of grid around the mesh's bounding box
MARGIN_CELLS = 4
#: distances are exact within this many cells of the surface (pass 1 of mfsim.scene.sdf)
BAND_CELLS = 3
#: bumped whenever the computed field would change, so old cache files are not used
ALGORITHM = 1
CACHE_DIR = ".mfsim_cache"
#: names another folder for the cache files (one for every scene)
CACHE_ENV = "MFSIM_SDF_CACHE"
MAGIC = b"mfsim-sdf 1\n"


@dataclass
class Mesh:
    """A closed triangle mesh in scene coordinates: verts (nv, 3) float64, tris (nt, 3) int64
    (counter-clockwise seen from outside); sha256 of the file's bytes; path as resolved."""

    verts: np.ndarray
    tris: np.ndarray
    sha256: str
    path: Path


@dataclass
class MeshGrid:
    """The SDF grid of one mesh: origin (3,), spacing, dims (nx, ny, nz), band (exact
    within)."""

    origin: np.ndarray
    spacing: float
    dims: tuple[int, int, int]
    band: float

    @property
    def points(self) -> int:
        return int(np.prod(self.dims))

    @property
    def upper(self) -> np.ndarray:
        return self.origin + (np.asarray(self.dims) - 1) * self.spacing

    def describe(self) -> str:
        nx, ny, nz = self.dims
        mb = self.points * 8 / 2**20
        return (
            f"SDF grid {nx} x {ny} x {nz} = {self.points} points at spacing {self.spacing:g} "
            f"({mb:.1f} MB)"
        )


@dataclass
class MeshSDF:
    """A mesh obstacle's field: values (nx, ny, nz) float64 (negative inside), its grid, the
    mesh, and where it came from (``cache``: "read from cache", "computed", ...)."""

    values: np.ndarray
    grid: MeshGrid
    mesh: Mesh
    file: str
    scale: float
    translate: list[float]
    cache: str

    def record(self) -> dict:
        """What a run file records of the obstacle: file, hash, transform and grid."""
        g = self.grid
        return {
            "file": self.file,
            "sha256": self.mesh.sha256,
            "scale": self.scale,
            "translate": self.translate,
            "triangles": int(self.mesh.tris.shape[0]),
            "sdf_origin": [float(v) for v in g.origin],
            "sdf_spacing": g.spacing,
            "sdf_dims": [int(v) for v in g.dims],
        }


def _key(k: int) -> str:
    return f"obstacles[{k}].file"


def mesh_path(scene: Scene, k: int) -> Path:
    """The file of ``obstacles[k]``, relative paths from the scene's folder."""
    p = Path(scene.obstacles[k].file).expanduser()
    return p if p.is_absolute() else scene.base_dir / p


def read_mesh(path: Path, key: str) -> tuple[np.ndarray, np.ndarray, str]:
    """(verts (nv, 3) float64, tris (nt, 3) int64, sha256 of the bytes) of a closed mesh file,
    duplicate vertices merged, zero-area triangles dropped, oriented outward. Raises
    :class:`InputError` starting with ``key`` for a missing, unreadable, empty, open or
    inconsistently oriented mesh."""
    import meshio

    fmt = FORMATS.get(path.suffix.lower())
    if fmt is None:
        raise InputError(
            f"{key}: {path}: unknown mesh format {path.suffix or '(no suffix)'!s} "
            "(OBJ, STL or PLY: .obj, .stl, .ply)"
        )
    if not path.exists():
        raise InputError(f"{key}: {path}: no such file")
    if not path.is_file():
        raise InputError(f"{key}: {path}: not a file")
    try:
        raw = path.read_bytes()
    except OSError as exc:
        raise InputError(f"{key}: {path}: cannot read it ({exc.strerror})") from None
    if not raw.strip():
        raise InputError(f"{key}: {path}: the file is empty")
    try:
        with warnings.catch_warnings():  # meshio warns on some malformed files; we say why
            warnings.simplefilter("ignore")
            m = meshio.read(path, file_format=fmt)
        pts = np.asarray(m.points, dtype=np.float64)
        faces = []
        for block in m.cells:
            data = np.asarray(block.data, dtype=np.int64)
            if block.type == "triangle":
                faces.append(data)
            elif block.type == "quad":
                faces.append(data[:, [0, 1, 2]])
                faces.append(data[:, [0, 2, 3]])
    except Exception as exc:  # meshio raises many kinds on malformed files
        why = str(exc).splitlines()[0][:120] if str(exc) else type(exc).__name__
        raise InputError(f"{key}: {path}: not a readable {fmt.upper()} mesh ({why})") from None
    if not faces or sum(f.shape[0] for f in faces) == 0:
        raise InputError(f"{key}: {path}: the file holds no triangles (a mesh needs faces)")
    tris = np.concatenate(faces)
    if pts.ndim != 2 or pts.shape[1] < 3:
        raise InputError(f"{key}: {path}: not a 3D mesh (its points have fewer than 3 entries)")
    pts = pts[:, :3]
    if tris.min() < 0 or tris.max() >= pts.shape[0]:
        raise InputError(f"{key}: {path}: a face names a vertex the file does not have")
    if not np.isfinite(pts[np.unique(tris)]).all():
        raise InputError(f"{key}: {path}: a vertex has a non-finite coordinate")
    uniq, inv = np.unique(pts, axis=0, return_inverse=True)
    tris = inv.reshape(-1)[tris]
    a, b, c = uniq[tris[:, 0]], uniq[tris[:, 1]], uniq[tris[:, 2]]
    area = np.linalg.norm(np.cross(b - a, c - a), axis=1)
    tris = tris[area > 0.0]
    if tris.shape[0] == 0:
        raise InputError(f"{key}: {path}: every triangle has zero area")
    check_closed(tris, uniq.shape[0], f"{key}: {path}")
    a, b, c = uniq[tris[:, 0]], uniq[tris[:, 1]], uniq[tris[:, 2]]
    volume = np.einsum("ij,ij->", a, np.cross(b, c)) / 6.0
    if not volume != 0.0:
        raise InputError(f"{key}: {path}: the mesh encloses no volume")
    if volume < 0.0:  # inward-facing triangles: turn them outward
        tris = tris[:, [0, 2, 1]]
    return uniq, np.ascontiguousarray(tris), hashlib.sha256(raw).hexdigest()


def check_closed(tris: np.ndarray, nv: int, where: str) -> None:
    """Raise :class:`InputError` unless every directed edge (u, v) of the triangles appears
    once and its reverse (v, u) once: a closed (watertight), manifold, consistently oriented
    surface, which the sign of the distance needs."""
    src = tris.reshape(-1)
    dst = tris[:, [1, 2, 0]].reshape(-1)
    key = np.sort(src * nv + dst)
    dup = int(np.count_nonzero(key[1:] == key[:-1]))
    if dup:
        raise InputError(
            f"{where}: the mesh is not consistently oriented or not manifold ({dup} edges "
            "are shared by more than two triangles or by two facing the same way)"
        )
    twin = np.isin(dst * nv + src, key, assume_unique=False)
    open_edges = int(np.count_nonzero(~twin))
    if open_edges:
        raise InputError(
            f"{where}: the mesh is not closed ({open_edges} edges border only one triangle); "
            "a mesh obstacle needs a closed (watertight) surface"
        )


_MESHES: dict[tuple, tuple] = {}  # (path, size, mtime) -> read_mesh result: one read per run


def load_mesh(scene: Scene, k: int) -> Mesh:
    """``obstacles[k]``'s mesh, read (:func:`read_mesh`), scaled and translated."""
    obs = scene.obstacles[k]
    path = mesh_path(scene, k)
    try:
        st = path.stat()
        memo = (str(path.resolve()), st.st_size, st.st_mtime_ns)
    except OSError:
        memo = None
    if memo is not None and memo in _MESHES:
        verts, tris, sha = _MESHES[memo]
    else:
        verts, tris, sha = read_mesh(path, _key(k))
        if memo is not None:
            _MESHES.clear()  # keep one: a scene's meshes are read once each by check and build
            _MESHES[memo] = (verts, tris, sha)
    scale = obs.scale if obs.scale is not None else 1.0
    shift = np.asarray(obs.translate if obs.translate is not None else [0.0, 0.0, 0.0])
    return Mesh(verts * scale + shift, tris, sha, path)


def mesh_grid(scene: Scene, k: int, mesh: Mesh) -> MeshGrid:
    """The SDF grid of ``obstacles[k]``: the mesh's bounding box and :data:`MARGIN_CELLS`
    cells, clipped to the domain and the same margin. Raises :class:`InputError` if the mesh
    lies outside the domain or the grid has more than :data:`MAX_POINTS` points."""
    obs = scene.obstacles[k]
    h = scene.simulation.kernel_radius
    s = float(obs.sdf_spacing) if obs.sdf_spacing is not None else h / 4.0
    pad = MARGIN_CELLS * s
    dlo = np.asarray(scene.domain.min, dtype=np.float64)
    dhi = np.asarray(scene.domain.max, dtype=np.float64)
    lo = np.maximum(mesh.verts.min(axis=0) - pad, dlo - pad)
    hi = np.minimum(mesh.verts.max(axis=0) + pad, dhi + pad)
    if (hi - lo <= 2 * pad).any():
        raise InputError(
            f"{_key(k)}: {mesh.path.name}: the mesh (after scale and translate) lies outside "
            "the domain"
        )
    cells = np.ceil((hi - lo) / s - 1e-9)
    points = float(np.prod(cells + 1))
    if points > MAX_POINTS:
        key = f"obstacles[{k}].sdf_spacing"
        raise InputError(
            f"{key}: the SDF grid of {mesh.path.name} would have "
            f"{' x '.join(str(int(c + 1)) for c in cells)} = {points:.3g} points (more than "
            f"{MAX_POINTS}, {MAX_POINTS * 8 // 2**20} MB); give a larger sdf_spacing "
            f"(now {s:g})"
        )
    dims = tuple(int(c) + 1 for c in cells)
    return MeshGrid(lo, s, dims, BAND_CELLS * s)


def cache_key(mesh: Mesh, obs, grid: MeshGrid) -> str:
    """SHA-256 (hex) of the mesh file's bytes' hash, the transform and the grid."""
    spec = {
        "algorithm": ALGORITHM,
        "mesh_sha256": mesh.sha256,
        "scale": repr(float(obs.scale if obs.scale is not None else 1.0)),
        "translate": [repr(float(v)) for v in (obs.translate or [0.0, 0.0, 0.0])],
        "origin": [repr(float(v)) for v in grid.origin],
        "spacing": repr(float(grid.spacing)),
        "dims": list(grid.dims),
        "band": repr(float(grid.band)),
    }
    return hashlib.sha256(json.dumps(spec, sort_keys=True).encode()).hexdigest()


def cache_path(scene: Scene, key: str) -> Path:
    """Where the field of cache key ``key`` is kept: ``.mfsim_cache/`` beside the scene, or
    the folder the environment variable ``MFSIM_SDF_CACHE`` names."""
    folder = os.environ.get(CACHE_ENV, "").strip()
    base = Path(folder) if folder else scene.base_dir / CACHE_DIR
    return base / f"sdf-{key}.bin"


def read_cache(path: Path, key: str, dims: tuple[int, int, int]) -> np.ndarray | None:
    """The field stored at ``path`` if it is a whole, intact cache file of ``key`` and
    ``dims``; else None."""
    try:
        with open(path, "rb") as f:
            if f.read(len(MAGIC)) != MAGIC:
                return None
            header = json.loads(f.readline(4096).decode("utf-8"))
            raw = f.read()
    except (OSError, ValueError):
        return None
    n = int(np.prod(dims))
    if (
        not isinstance(header, dict)
        or header.get("key") != key
        or header.get("dims") != list(dims)
        or len(raw) != 8 * n
        or header.get("sha256") != hashlib.sha256(raw).hexdigest()
    ):
        return None
    values = np.frombuffer(raw, dtype="<f8").astype(np.float64).reshape(dims)
    return values if np.isfinite(values).all() else None


def _ours_or_absent(path: Path) -> bool:
    """Whether ``path`` may be (re)written: absent, or a regular file that starts as an mfsim
    cache file does (or is shorter than that start)."""
    if not os.path.lexists(path):
        return True
    if path.is_symlink() or not path.is_file():
        return False
    try:
        with open(path, "rb") as f:
            head = f.read(len(MAGIC))
    except OSError:
        return False
    return MAGIC.startswith(head)


def write_cache(path: Path, key: str, values: np.ndarray) -> str | None:
    """Store ``values`` at ``path`` atomically (a temporary file, then a rename). Returns None
    on success, else why nothing was written (the run goes on without a cache)."""
    folder = path.parent
    try:
        if os.path.lexists(folder) and not folder.is_dir():
            return f"{folder} is not a folder"
        folder.mkdir(exist_ok=True)
    except OSError as exc:
        return f"cannot create {folder} ({exc.strerror})"
    if not _ours_or_absent(path):
        return f"{path} exists and is not an mfsim cache file"
    raw = np.ascontiguousarray(values, dtype="<f8").tobytes()
    header = {"key": key, "dims": list(values.shape), "sha256": hashlib.sha256(raw).hexdigest()}
    try:
        fd, tmp = tempfile.mkstemp(prefix=".sdf-", suffix=".part", dir=folder)
    except OSError as exc:
        return f"cannot write in {folder} ({exc.strerror})"
    try:
        umask = os.umask(0)
        os.umask(umask)
        os.chmod(tmp, 0o666 & ~umask)  # mkstemp's 0600 would hide the cache from other users
        with os.fdopen(fd, "wb") as f:
            f.write(MAGIC + json.dumps(header, sort_keys=True).encode() + b"\n" + raw)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except OSError as exc:
        Path(tmp).unlink(missing_ok=True)
        return f"cannot write {path} ({exc.strerror})"
    return None


def check_meshes(scene: Scene) -> list[str]:
    """Read and check every mesh obstacle's file and grid (no field is computed); one line
    per mesh for ``mfsim validate``. Raises :class:`InputError` naming the key."""
    out = []
    for k, obs in enumerate(scene.obstacles):
        if obs.shape != "mesh":
            continue
        mesh = load_mesh(scene, k)
        grid = mesh_grid(scene, k, mesh)
        out.append(
            f"obstacles[{k}]: mesh {obs.file}, {mesh.tris.shape[0]} triangles; {grid.describe()}"
        )
    return out


def mesh_sdf(scene: Scene, k: int) -> MeshSDF:
    """The signed distance field of mesh obstacle ``obstacles[k]``, from the cache when it
    holds an intact copy, else computed (and cached)."""
    from mfsim.scene.sdf import signed_distance

    obs = scene.obstacles[k]
    mesh = load_mesh(scene, k)
    grid = mesh_grid(scene, k, mesh)
    key = cache_key(mesh, obs, grid)
    where = cache_path(scene, key)
    values = read_cache(where, key, grid.dims)
    if values is not None:
        status = f"read from the cache {where}"
    else:
        values = signed_distance(
            mesh.verts, mesh.tris, grid.origin, grid.spacing, grid.dims, grid.band
        )
        why = write_cache(where, key, values)
        status = f"computed, cached in {where}" if why is None else f"computed (not cached: {why})"
    return MeshSDF(
        values=values,
        grid=grid,
        mesh=mesh,
        file=str(obs.file),
        scale=float(obs.scale if obs.scale is not None else 1.0),
        translate=[float(v) for v in (obs.translate or [0.0, 0.0, 0.0])],
        cache=status,
    )


def mesh_arrays(scene: Scene, oa: np.ndarray, ob: np.ndarray, radius: np.ndarray):
    """The mesh obstacles as the collision kernels take them (:mod:`mfsim.solvers.obstacles`):
    fills their rows of oa, ob (m, 3) with their grid's origin and far corner and of radius
    (m,) with its spacing, and returns (sdf (total,) float64, sdf_start (m,) int64, sdf_dims
    (m, 3) int64, records: per mesh :meth:`MeshSDF.record` with "obstacle" and "cache")."""
    m = len(scene.obstacles)
    parts, start, dims, records = [], np.zeros(m, np.int64), np.zeros((m, 3), np.int64), []
    at = 0
    for k, obs in enumerate(scene.obstacles):
        if obs.shape != "mesh":
            continue
        f = mesh_sdf(scene, k)
        oa[k], ob[k], radius[k] = f.grid.origin, f.grid.upper, f.grid.spacing
        start[k], dims[k] = at, f.grid.dims
        at += f.values.size
        parts.append(f.values.reshape(-1))
        records.append({"obstacle": k, **f.record(), "cache": f.cache})
    sdf = np.concatenate(parts) if parts else np.zeros(0)
    return sdf, start, dims, records
