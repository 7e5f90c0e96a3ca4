"""Shared test set-up.

Numba's on-disk cache goes to a fresh directory per test session, so the suite always compiles
the kernels it tests (a stale cache cannot hide a broken kernel) and never writes into the
source tree; so do the mesh obstacles' cached distance fields. This runs before anything imports numba.
"""

from __future__ import annotations

import copy
import json
import math
import os
import tempfile
import xml.etree.ElementTree as ET
from pathlib import Path

_CACHE = tempfile.mkdtemp(prefix="mfsim-numba-cache-")
os.environ["NUMBA_CACHE_DIR"] = _CACHE
# mesh obstacles' distance fields too (not .mfsim_cache/ beside the shipped scenes)
os.environ["MFSIM_SDF_CACHE"] = tempfile.mkdtemp(prefix="mfsim-sdf-cache-")

import h5py  # noqa: E402
import numpy as np  # noqa: E402
import pytest  # noqa: E402

from mfsim.config import scene_from_dict  # noqa: E402
from mfsim.io.hdf5 import FrameWriter  # noqa: E402

BASE_2D = {
    "simulation": {
        "dimensions": 2,
        "dt": 0.2,
        "steps": 10,
        "kernel_radius": 1.0,
        "gravity": [0.0, -0.05],
    },
    "ddr": {"stiffness": 1.0, "near_stiffness": 2.5},
    "domain": {"min": [0.0, 0.0], "max": [10.0, 10.0]},
    "fluids": [{"name": "water", "rest_density": 3.0}],
    "blocks": [{"fluid": "water", "min": [1.0, 1.0], "max": [4.0, 4.0], "spacing": 0.4}],
    "output": {"every": 5},
}


@pytest.fixture(scope="session")
def scene_2d():
    """``scene_2d()``: a fresh deep copy of the small valid 2D scene dict (for fixtures of a
    module's scope, which cannot take :func:`base2d`)."""
    return lambda: copy.deepcopy(BASE_2D)


@pytest.fixture
def base2d(scene_2d) -> dict:
    """A small valid 2D scene as a dict (a fresh deep copy per test)."""
    return scene_2d()


@pytest.fixture
def make_scene():
    """Build a Scene from a dict, failing the test with the one-line message if invalid."""
    return lambda d: scene_from_dict(d, "test")


def _two_fluid_dict(d: int, order: str = "parallel") -> dict:
    """Two fluids (a block of a, a sphere of b inside it) with viscosity, tension and an
    interface, moving: every DDR pass has work."""
    return {
        "simulation": {
            "dimensions": d,
            "dt": 0.2,
            "gravity": [0.0, -0.05] + [0.0] * (d - 2),
            "order": order,
            "seed": 2,
            # the slab test moves particles up to 0.09 h off the positions the
            # lists were built on: within half of this skin
            "neighbour_skin": 0.25,
        },
        "ddr": {"stiffness": 1.0, "near_stiffness": 2.5, "interface_strength": 0.3},
        "domain": {"min": [0.0] * d, "max": [8.0, 6.0, 3.0][:d]},
        "fluids": [
            {"name": "a", "rest_density": 3.0, "viscosity": 0.5, "quadratic_viscosity": 0.1},
            {"name": "b", "rest_density": 2.0, "viscosity": 0.2, "tension": 0.8},
        ],
        "blocks": [
            {
                "fluid": "a",
                "min": [0.0] * d,
                "max": [8.0, 3.0, 3.0][:d],
                "spacing": [0.37, 0.5][d - 2],
                "jitter": 0.2,
                "velocity": [0.1] * d,
            },
            {
                "fluid": "b",
                "shape": "sphere",
                "center": [4.0, 1.5, 1.5][:d],
                "radius": 1.0,
                "spacing": [0.45, 0.55][d - 2],
            },
        ],
    }


@pytest.fixture
def two_fluid_scene():
    """``two_fluid_scene(d, order="parallel")``: the Scene of :func:`_two_fluid_dict`."""
    return lambda d, order="parallel": scene_from_dict(_two_fluid_dict(d, order), "test")


def _toml(d: dict) -> str:
    """Tiny TOML writer for the test scenes (tables, arrays of tables, scalars, lists)."""

    def val(v):
        return json.dumps(v)

    lines = []
    for key, table in d.items():
        if isinstance(table, list):
            for item in table:
                lines.append(f"[[{key}]]")
                lines += [f"{k} = {val(v)}" for k, v in item.items()]
        else:
            lines.append(f"[{key}]")
            lines += [f"{k} = {val(v)}" for k, v in table.items()]
    return "\n".join(lines) + "\n"


@pytest.fixture
def toml_text():
    """``toml_text(scene_dict)``: the scene as TOML text."""
    return _toml


def _relax_oracle(x, labels, rho0, kt, k, kn, h, dt, stop_after=None):
    """Multi-fluid relaxation written plainly (Sakamoto eqs. (1)-(4)): per-label sums,
    brute-force neighbours, particles in index order (the first ``stop_after`` only, if given).
    x (n, d) is moved in place and returned."""
    n, d = x.shape
    for i in range(n if stop_after is None else stop_after):
        rho_l = {}
        rho_near = 0.0
        for j in range(n):
            if j == i:
                continue
            r = math.dist(x[i], x[j])
            if r < h:
                q = r / h
                rho_l[labels[j]] = rho_l.get(labels[j], 0.0) + (1 - q) ** 2  # eq. (1)
                rho_near += (1 - q) ** 3
        rho = sum(rho_l.values())  # eq. (2)
        if rho == 0.0:
            continue
        p = kt[labels[i]] * k * (rho - sum(rl * rho0[lab] for lab, rl in rho_l.items()) / rho)
        pn = kt[labels[i]] * kn * rho_near  # eq. (4)
        dx = np.zeros(d)
        for j in range(n):
            if j == i:
                continue
            r = math.dist(x[i], x[j])
            if r < h:
                q = r / h
                D = dt * dt * (p * (1 - q) + pn * (1 - q) ** 2) * (x[j] - x[i]) / r
                x[j] += D / 2
                dx -= D / 2
        x[i] += dx
    return x


@pytest.fixture
def relax_oracle():
    """``relax_oracle(x, labels, rho0, kt, k, kn, h, dt, stop_after=None)``: see
    :func:`_relax_oracle`."""
    return _relax_oracle


def _lattice_blob(centre, radius, spacing, dims):
    """The points of a cubic lattice of ``spacing`` within ``radius`` of centre (dims,)."""
    ax = np.arange(-radius, radius + 1e-9, spacing)
    g = np.stack(np.meshgrid(*([ax] * dims), indexing="ij"), axis=-1).reshape(-1, dims)
    return g[np.linalg.norm(g, axis=1) <= radius] + centre


def _write_run(path, dims, frames):
    """A run file through the project's writer: 'water' ball holding an 'oil' ball and an 'air'
    (a fluid named air, so empty space must get another name) bubble touching the surface."""
    names = ["water", "oil", "air"]
    fluids = dict(
        names=names,
        rest_density=[3.0, 2.0, 1.0],
        tension=[1.0] * 3,
        viscosity=[0.1] * 3,
        quadratic_viscosity=[0.0] * 3,
        colors=[[0, 0, 1], [1, 1, 0], [1, 1, 1]],
    )
    meta = dict(
        dimensions=dims,
        kernel_radius=1.0,
        domain_min=np.zeros(dims),
        domain_max=np.full(dims, 10.0),
        scene_json="{}",
    )
    n = len(_lattice_blob(np.full(dims, 5.0), 3.0, 0.5, dims))
    with FrameWriter.create(
        path, meta, fluids, n_particles=n, dimensions=dims, frames=frames
    ) as w:
        for k in range(frames):
            c = np.full(dims, 5.0)
            x = _lattice_blob(c, 3.0, 0.5, dims)
            lab = np.zeros(len(x), np.uint8)
            oil = c.copy()
            oil[0] -= 1.0 - 0.2 * k
            lab[np.linalg.norm(x - oil, axis=1) < 1.3] = 1
            top = c.copy()
            top[-1] += 2.4
            lab[np.linalg.norm(x - top, axis=1) < 1.2] = 2
            w.write_frame(10 * k, 0.5 * k, x, None, lab)
        w.publish()


@pytest.fixture(scope="session")
def write_run():
    """``write_run(path, dims, frames)``: a run file of a three-fluid ball (see _write_run)."""
    return _write_run


# An XDMF reader written from the XDMF specification, independent of mfsim.io.xdmf.
_NUMPY = {
    ("Float", "4"): "f4",
    ("Float", "8"): "f8",
    ("UChar", "1"): "u1",
    ("Char", "1"): "i1",
    ("Int", "4"): "i4",
    ("Int", "8"): "i8",
    ("UInt", "4"): "u4",
}


def _data_item(item: ET.Element, folder: Path, files: dict) -> np.ndarray:
    dims = [int(x) for x in item.get("Dimensions").split()]
    if item.get("ItemType") == "HyperSlab":
        sel_item, src_item = list(item)
        sel = _data_item(sel_item, folder, files).astype(np.int64).reshape(3, -1)
        src = _data_item(src_item, folder, files)
        index = tuple(slice(s, s + st * c, st) for s, st, c in zip(*sel))
        return src[index].reshape(dims)
    kind = item.get("NumberType", item.get("DataType", "Float"))
    dtype = np.dtype(_NUMPY[(kind, item.get("Precision", "4"))])
    fmt = item.get("Format", "XML")
    if fmt == "XML":
        return np.array(item.text.split(), dtype=dtype).reshape(dims)
    assert fmt == "HDF", fmt
    file, dataset = item.text.strip().split(":", 1)
    full = folder / file
    if full not in files:
        files[full] = h5py.File(full, "r")
    data = files[full][dataset][()]
    assert data.dtype == dtype, (data.dtype, dtype)
    assert list(data.shape) == dims
    return data


def _read_xdmf(path: Path) -> list[dict]:
    """[{time, points (n, d), velocity, label}] of the temporal collection, in file order."""
    root = ET.parse(path).getroot()
    assert root.tag == "Xdmf"
    collection = root.find("Domain/Grid")
    assert collection.get("GridType") == "Collection"
    assert collection.get("CollectionType") == "Temporal"
    files: dict = {}
    out = []
    try:
        for grid in collection.findall("Grid"):
            frame = {"time": float(grid.find("Time").get("Value")), "name": grid.get("Name")}
            topo = grid.find("Topology")
            assert topo.get("TopologyType") == "Polyvertex"
            geo = grid.find("Geometry")
            pts = _data_item(geo.find("DataItem"), path.parent, files)
            assert pts.shape[1] == len(geo.get("GeometryType"))  # "XY" or "XYZ"
            assert int(topo.get("NumberOfElements")) == pts.shape[0]
            frame["points"] = pts
            for attr in grid.findall("Attribute"):
                assert attr.get("Center") == "Node"
                frame[attr.get("Name")] = _data_item(attr.find("DataItem"), path.parent, files)
            out.append(frame)
    finally:
        for f in files.values():
            f.close()
    return out


@pytest.fixture
def read_xdmf():
    """``read_xdmf(path)``: the frames of an XDMF index, read without mfsim (see _read_xdmf)."""
    return _read_xdmf
