"""``mfsim extract`` end to end: files, names, shared junction vertices across files, real
frames of the shipped scenes, and bad input (one line, exit code 2, nothing written)."""

from __future__ import annotations

import tomllib
import xml.etree.ElementTree as ET
from pathlib import Path

import h5py
import meshio
import numpy as np
import pytest
from click.testing import CliRunner

from mfsim.cli import main
from mfsim.extract.density import make_grid
from mfsim.extract.mesh import check_interfaces
from mfsim.extract.pipeline import extract_frame
from mfsim.extract.writers import read_vtk_polylines
from mfsim.io.hdf5 import open_run

ROOT = Path(__file__).resolve().parent.parent


@pytest.fixture(scope="module")
def run3(tmp_path_factory, write_run):
    p = tmp_path_factory.mktemp("run") / "blob.h5"
    write_run(p, 3, 2)
    return p


def invoke(*args):
    return CliRunner().invoke(main, ["extract", *map(str, args)], catch_exceptions=False)


def test_extract_writes_named_meshes_and_pvd(run3, tmp_path):
    out = tmp_path / "m"
    r = invoke(run3, "-o", out, "--spacing", "0.25", "--format", "obj,vtk,vtu", "--check")
    assert r.exit_code == 0, r.output
    assert "frame    1  step 10" in r.output and "triangles" in r.output
    names = {p.name for p in out.iterdir()}
    # fluid "air" exists, so empty space is called "empty"
    for pair in ("water-oil", "water-air", "oil-air", "water-empty", "air-empty"):
        for ext in ("obj", "vtk", "vtu"):
            assert f"0000_{pair}.{ext}" in names
    assert not any(n.startswith(".") for n in names)
    pvd = ET.parse(out / "interfaces.pvd").getroot()
    sets = pvd.findall("./Collection/DataSet")
    assert {d.get("timestep") for d in sets} == {"0.0", "0.5"}
    assert all((out / d.get("file")).exists() for d in sets)
    # formats agree, and carry the pair's labels
    obj = meshio.read(out / "0001_water-oil.obj")
    vtk = meshio.read(out / "0001_water-oil.vtk")
    vtu = meshio.read(out / "0001_water-oil.vtu")
    assert np.array_equal(obj.points.astype(np.float32), vtk.points)
    assert np.array_equal(vtk.points, vtu.points)
    assert np.array_equal(obj.cells_dict["triangle"], vtk.cells_dict["triangle"])
    assert set(vtk.cell_data["label_a"][0]) == {1} and set(vtk.cell_data["label_b"][0]) == {2}
    assert "mfsim-interface labels 1 2" in (out / "0001_water-oil.obj").read_text()[:200]


def test_junction_vertices_identical_across_files(run3, tmp_path):
    out = tmp_path / "m"
    assert (
        invoke(
            run3,
            "-o",
            out,
            "--frames",
            "1",
            "--spacing",
            "0.25",
            "--smooth",
            "2",
            "--format",
            "obj,vtk",
        ).exit_code
        == 0
    )
    meshes = {p.stem.split("_", 1)[1]: meshio.read(p) for p in out.glob("0001_*.vtk")}
    objs = {p.stem.split("_", 1)[1]: meshio.read(p) for p in out.glob("0001_*.obj")}
    ww = meshes["water-air"]
    junction = ww.points[ww.point_data["kind"] >= 3]
    assert len(junction) > 10
    for other in ("water-empty", "air-empty"):
        # the bubble of fluid "air" breaks the surface: water-air and each free surface share
        # exactly the water/air/empty junction vertices, bit for bit, in both formats
        for files in (meshes, objs):
            a = {tuple(p) for p in files["water-air"].points.astype(np.float32)}
            b = {tuple(p) for p in files[other].points.astype(np.float32)}
            kinds = meshes[other].point_data["kind"]
            expect = {tuple(p) for p, k in zip(meshes[other].points, kinds) if k >= 3} & a
            assert a & b == expect and len(expect) > 10


def test_two_d_run_gives_closed_polylines(tmp_path, write_run):
    p = tmp_path / "run2d.h5"
    write_run(p, 2, 1)
    out = tmp_path / "m2"
    r = invoke(p, "-o", out, "--spacing", "0.1", "--format", "vtk,obj,vtu", "--check")
    assert r.exit_code == 0, r.output
    assert "segments" in r.output
    # the "air" bubble breaks the water surface, so some curves are open: each open curve
    # ends on a triple point, which is the end of exactly three curves (same float32 coords)
    ends = []
    for f in out.glob("0000_*.vtk"):
        pts, lines = read_vtk_polylines(f)
        ends += [
            tuple(pts[i]) for line in lines if line[0] != line[-1] for i in (line[0], line[-1])
        ]
    assert len(ends) >= 6
    assert set(np.unique(np.array(ends), axis=0, return_counts=True)[1]) == {3}
    pts, lines = read_vtk_polylines(out / "0000_air-empty.vtk")
    assert len(lines) == 1 and len(lines[0]) > 10  # the bubble's cap
    assert (out / "0000_water-oil.obj").read_text().count("\nl ") > 10


def _real_run(tmp_path, config, steps, every):
    from mfsim.config import scene_from_dict
    from mfsim.driver import run_scene

    data = tomllib.loads((ROOT / "configs" / config).read_text())
    data["simulation"]["steps"] = steps
    data.setdefault("output", {})["every"] = every
    out = tmp_path / (config + ".h5")
    run_scene(scene_from_dict(data), out, overwrite=True, progress=False)
    return out


@pytest.mark.parametrize("config", ["three_fluids.toml", "bubbles.toml"])
def test_real_frames_are_consistent(tmp_path, config):
    if not (ROOT / "configs" / config).exists():
        pytest.skip(f"configs/{config} not shipped")
    # 12 steps (frames at steps 0, 6, 12) move the particles off their starting lattice; the
    # guarantees checked here hold frame by frame, so a longer run would check nothing more
    path = _real_run(tmp_path, config, 12, 6)
    with open_run(path) as run:
        grid = make_grid(run.domain_min, run.domain_max, run.kernel_radius, spacing=0.2)
        nf = len(run.fluid_names)
        assert run.n_frames == 3
        moved = np.abs(run.frame(2).positions - run.frame(0).positions).max()
        assert moved > 0.05 * run.kernel_radius
        for k in range(run.n_frames):
            fr = run.frame(k)
            res = extract_frame(
                fr.positions, fr.labels, nf, run.kernel_radius, grid, relax=2, smooth_iterations=2
            )
            m = res.interfaces
            assert m.n_cells > 1000
            assert check_interfaces(m) == []
            assert len(m.pairs()) >= nf  # every fluid has a free surface or a neighbour


def test_missing_and_foreign_files_fail_with_exit_2(tmp_path):
    r = CliRunner().invoke(main, ["extract", str(tmp_path / "nope.h5"), "-o", str(tmp_path / "o")])
    assert r.exit_code == 2 and r.output.count("\n") == 1 and "not found" in r.output
    foreign = tmp_path / "foreign.h5"
    with h5py.File(foreign, "w") as f:
        f["x"] = 1
    r = CliRunner().invoke(main, ["extract", str(foreign), "-o", str(tmp_path / "o")])
    assert r.exit_code == 2 and "not an mfsim frame file" in r.output
    assert not (tmp_path / "o").exists()


@pytest.mark.parametrize(
    "args,words",
    [
        (["--frames", "0:5"], "outside"),
        (["--frames", "7"], "outside"),
        (["--resolution", "4000,4000,4000"], "GiB"),
        (["--resolution", "10,10"], "3 cell counts"),
        (["--format", "stl"], "choose from"),
        (["--threshold", "-1"], "positive"),
    ],
)
def test_bad_options_fail_before_writing(run3, tmp_path, args, words):
    out = tmp_path / "never"
    r = CliRunner().invoke(main, ["extract", str(run3), "-o", str(out), *args])
    assert r.exit_code == 2, r.output
    assert words in r.output and r.output.count("\n") == 1
    assert not out.exists()
