"""OBJ materials for Blender: ``mfsim extract`` writes ``materials.mtl`` beside the OBJ files (one
material per fluid with its colour from the run file, one for empty space) and every OBJ names
the library and its first side's material, while staying readable by meshio and plain parsers."""

from __future__ import annotations

from pathlib import Path

import meshio
import numpy as np
import pytest
from click.testing import CliRunner

from mfsim.cli import main
from mfsim.extract.writers import read_mtl
from mfsim.io.hdf5 import FrameWriter

NAMES = ["water", "olive oil", "syrup"]  # "olive oil": the material is "olive_oil"
COLORS = [[0.1, 0.3, 0.9], [0.8, 0.7, 0.05], [0.55, 0.2, 0.1]]
MATERIAL = {1: "water", 2: "olive_oil", 3: "syrup", 0: "air"}  # extraction label -> material


def _blob(dims: int):
    """A water ball holding an oil ball, with a syrup cap on top breaking the surface."""
    ax = np.arange(-3.0, 3.0 + 1e-9, 0.5)
    g = np.stack(np.meshgrid(*([ax] * dims), indexing="ij"), axis=-1).reshape(-1, dims)
    x = g[np.linalg.norm(g, axis=1) <= 3.0] + 5.0
    lab = np.zeros(len(x), np.uint8)
    centre = np.full(dims, 5.0)
    oil = centre.copy()
    oil[0] -= 0.8
    lab[np.linalg.norm(x - oil, axis=1) < 1.3] = 1
    top = centre.copy()
    top[-1] += 2.4
    lab[np.linalg.norm(x - top, axis=1) < 1.2] = 2
    return x, lab


def _write_run(path: Path, dims: int) -> Path:
    x, lab = _blob(dims)
    fluids = dict(
        names=NAMES,
        rest_density=[3.0, 2.0, 1.0],
        tension=[1.0] * 3,
        viscosity=[0.1] * 3,
        quadratic_viscosity=[0.0] * 3,
        colors=COLORS,
    )
    meta = dict(
        dimensions=dims,
        kernel_radius=1.0,
        domain_min=np.zeros(dims),
        domain_max=np.full(dims, 10.0),
        scene_json="{}",
    )
    with FrameWriter.create(
        path, meta, fluids, n_particles=len(x), dimensions=dims, frames=1
    ) as w:
        w.write_frame(0, 0.0, x, None, lab)
        w.publish()
    return path


def _extract(run: Path, out: Path, fmt: str, spacing: str):
    r = CliRunner().invoke(
        main,
        ["extract", str(run), "-o", str(out), "--spacing", spacing, "--format", fmt, "-q"],
        catch_exceptions=False,
    )
    assert r.exit_code == 0, r.output


def _label_pair(obj_text: str) -> tuple[int, int]:
    line = next(ln for ln in obj_text.splitlines() if "mfsim-interface labels" in ln)
    a, b = line.split("labels", 1)[1].split()[:2]
    return int(a), int(b)


@pytest.fixture(scope="module")
def meshes3(tmp_path_factory):
    base = tmp_path_factory.mktemp("mat3")
    out = base / "m"
    _extract(_write_run(base / "run.h5", 3), out, "obj,vtu", "0.35")
    return out


def test_mtl_has_a_material_per_fluid_with_its_colour(meshes3):
    mtl = read_mtl(meshes3 / "materials.mtl")
    assert set(mtl) == {"water", "olive_oil", "syrup", "air"}
    for name, rgb in zip(["water", "olive_oil", "syrup"], COLORS):
        assert np.allclose([float(v) for v in mtl[name]["Kd"]], rgb, atol=1e-6), name
        assert float(mtl[name]["d"][0]) == 1.0
    assert float(mtl["air"]["d"][0]) == 0.0  # empty space: transparent


def test_every_obj_names_the_library_and_its_first_sides_material(meshes3):
    objs = sorted(meshes3.glob("*.obj"))
    # water-olive_oil, water-syrup, olive_oil-syrup, water-air, syrup-air
    assert len(objs) >= 4
    mtl = read_mtl(meshes3 / "materials.mtl")
    for path in objs:
        text = path.read_text()
        lines = text.splitlines()
        assert "mtllib materials.mtl" in lines[:3], path.name
        use = [i for i, ln in enumerate(lines) if ln.startswith("usemtl ")]
        assert len(use) == 1, path.name
        material = lines[use[0]].split()[1]
        assert material in mtl
        a, _b = _label_pair(text)
        assert material == MATERIAL[a], path.name
        # usemtl sits after the last vertex and before the first face
        last_v = max(i for i, ln in enumerate(lines) if ln.startswith("v "))
        first_f = min(i for i, ln in enumerate(lines) if ln.startswith("f "))
        assert last_v < use[0] < first_f, path.name


def test_objs_still_read_the_same_as_the_vtu(meshes3):
    for path in sorted(meshes3.glob("*.obj")):
        obj = meshio.read(path)
        vtu = meshio.read(path.with_suffix(".vtu"))
        assert np.array_equal(obj.points.astype(np.float32), vtu.points)
        assert np.array_equal(obj.cells_dict["triangle"], vtu.cells_dict["triangle"])
        # a plain parser sees every face once, all 1-based indices in range
        faces = [ln.split()[1:] for ln in path.read_text().splitlines() if ln.startswith("f ")]
        assert len(faces) == len(vtu.cells_dict["triangle"])
        idx = np.array(faces, dtype=np.int64)
        assert idx.min() >= 1 and idx.max() <= len(vtu.points)


def test_two_d_lines_get_materials_and_vtu_only_writes_no_mtl(tmp_path):
    run = _write_run(tmp_path / "run2.h5", 2)
    out = tmp_path / "m2"
    _extract(run, out, "obj", "0.2")
    objs = sorted(out.glob("*.obj"))
    assert objs and (out / "materials.mtl").exists()
    for path in objs:
        lines = path.read_text().splitlines()
        a, _b = _label_pair("\n".join(lines))
        use = [ln for ln in lines if ln.startswith("usemtl ")]
        assert use == [f"usemtl {MATERIAL[a]}"]
        assert sum(ln.startswith("l ") for ln in lines) > 3
    only_vtu = tmp_path / "m3"
    _extract(run, only_vtu, "vtu", "0.2")
    assert not (only_vtu / "materials.mtl").exists()
