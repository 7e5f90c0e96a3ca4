"""Files that other tools read, extraction that does not depend on how it is called, and the
messages and progress reports of the commands."""

from __future__ import annotations

import json
import xml.etree.ElementTree as ET

import h5py
import meshio
import numpy as np
import pytest
from click.testing import CliRunner

from mfsim.cli import main
from mfsim.config import scene_from_dict
from mfsim.driver import run_scene


@pytest.fixture(scope="module")
def runs(tmp_path_factory, write_run):
    d = tmp_path_factory.mktemp("runs")
    write_run(d / "r3.h5", 3, 3)
    write_run(d / "r2.h5", 2, 2)
    return d


def _extract(*args):
    r = CliRunner().invoke(main, ["extract", *map(str, args)])
    assert r.exit_code == 0, r.output
    return r


@pytest.fixture(scope="module")
def meshes(runs):
    out = {}
    for dims in (2, 3):
        o = runs / f"m{dims}"
        _extract(
            runs / f"r{dims}.h5", "-o", o, "--spacing", "0.25", "--format", "obj,vtk,vtu", "-q"
        )
        out[dims] = o
    return out


# ----------------------------------------------------------------- files other tools read
def test_legacy_vtk_has_no_meshio_type_names(meshes):
    for dims in (2, 3):
        for f in meshes[dims].glob("*.vtk"):
            data = f.read_bytes()
            assert b"vtktype" not in data and b"DATASET UNSTRUCTURED_GRID" in data, f


def _vtk_arrays(data, kind):
    from vtk.util.numpy_support import vtk_to_numpy

    d = data.GetCellData() if kind == "cell" else data.GetPointData()
    return {d.GetArrayName(i): vtk_to_numpy(d.GetArray(i)) for i in range(d.GetNumberOfArrays())}


@pytest.mark.parametrize("dims", [2, 3])
def test_vtk_readers_open_the_meshes_with_their_labels(meshes, dims):
    vtk = pytest.importorskip("vtk")
    files = sorted(meshes[dims].glob("0001_*.vtk"))
    assert len(files) >= 3
    for f in files:
        ref = meshio.read(f)
        cell = "triangle" if dims == 3 else "line"
        for reader, path in (
            (vtk.vtkUnstructuredGridReader(), f),
            (vtk.vtkXMLUnstructuredGridReader(), f.with_suffix(".vtu")),
        ):
            reader.SetFileName(str(path))
            reader.Update()
            g = reader.GetOutput()
            assert g.GetNumberOfPoints() == len(ref.points) > 0, path
            assert g.GetNumberOfCells() == len(ref.cells_dict[cell]), path
            cells = _vtk_arrays(g, "cell")
            points = _vtk_arrays(g, "point")
            assert set(np.unique(cells["label_a"])) == set(ref.cell_data["label_a"][0]), path
            assert set(np.unique(cells["label_b"])) == set(ref.cell_data["label_b"][0]), path
            assert np.array_equal(points["kind"], ref.point_data["kind"]), path
            assert cells["label_a"].dtype.kind == "i" and points["kind"].dtype.kind == "i"
            from vtk.util.numpy_support import vtk_to_numpy

            pts = vtk_to_numpy(g.GetPoints().GetData())
            assert np.array_equal(pts, ref.points.astype(np.float32)), path
        obj = vtk.vtkOBJReader()
        obj.SetFileName(str(f.with_suffix(".obj")))
        obj.Update()
        o = obj.GetOutput()
        assert o.GetNumberOfPoints() == len(ref.points)
        if dims == 3:
            assert o.GetNumberOfPolys() == len(ref.cells_dict["triangle"])
        else:
            assert o.GetNumberOfLines() == len(ref.cells_dict["line"])


def test_meshio_reads_2d_vtk_curves(meshes):
    from mfsim.extract.writers import read_vtk_polylines

    f = meshes[2] / "0000_water-oil.vtk"
    m = meshio.read(f)
    assert {"label_a", "label_b", "curve"} <= set(m.cell_data) and "kind" in m.point_data
    segs = m.cells_dict["line"]
    curve = m.cell_data_dict["curve"]["line"]
    # segments run in order along each curve: each one starts where the one before ended
    same = curve[1:] == curve[:-1]
    assert np.array_equal(segs[1:, 0][same], segs[:-1, 1][same])
    pts, lines = read_vtk_polylines(f)
    assert sum(len(line) - 1 for line in lines) == len(segs) and len(lines) == len(set(curve))
    obj = [
        ln.split()[1:]
        for ln in f.with_suffix(".obj").read_text().splitlines()
        if ln.startswith("l ")
    ]
    assert {tuple(int(i) - 1 for i in ln) for ln in obj} == {tuple(sg) for sg in segs.tolist()}
    vtu = meshio.read(f.with_suffix(".vtu"))
    assert np.array_equal(np.sort(vtu.cells_dict["line"], axis=None), np.sort(segs, axis=None))


def test_hdf5_datasets_carry_units_and_meaning(tmp_path, base2d):
    out = tmp_path / "r.h5"
    run_scene(scene_from_dict(base2d), out, progress=False)
    with h5py.File(out, "r") as f:
        assert f["frames/positions"].attrs["units"] == "scene length"
        assert f["frames/velocities"].attrs["units"] == "scene length / scene time"
        assert f["frames/time"].attrs["units"] == "scene time"
        assert f["frames/labels"].attrs["fluids"] == "/fluids"
        assert f[f["frames/labels"].attrs["fluids"]].shape == (1,)
        assert "-1" in f["frames/step"].attrs["description"]


# ----------------------------------------------------------------- extraction, however called
def test_one_frame_alone_equals_the_same_frame_in_a_range(runs, tmp_path):
    _extract(runs / "r3.h5", "-o", tmp_path / "alone", "--frames", "2", "--spacing", "0.25", "-q")
    _extract(
        runs / "r3.h5", "-o", tmp_path / "range", "--frames", "0:3:2", "--spacing", "0.25", "-q"
    )
    alone = sorted((tmp_path / "alone").glob("0002_*"))
    assert len(alone) >= 6
    for f in alone:
        assert f.read_bytes() == (tmp_path / "range" / f.name).read_bytes(), f.name
    rec = [json.loads((tmp_path / d / "extraction.json").read_text()) for d in ("alone", "range")]
    assert rec[0]["threshold"] == rec[1]["threshold"] > 0
    assert rec[0]["threshold_from"].startswith("auto")
    # the recorded value given explicitly reproduces the meshes
    _extract(
        runs / "r3.h5",
        "-o",
        tmp_path / "given",
        "--frames",
        "2",
        "--spacing",
        "0.25",
        "-q",
        "--threshold",
        repr(rec[0]["threshold"]),
    )
    for f in alone:
        assert f.read_bytes() == (tmp_path / "given" / f.name).read_bytes(), f.name


def test_reextracting_replaces_a_frame_and_clean_removes_others(runs, tmp_path):
    out = tmp_path / "m"
    _extract(runs / "r3.h5", "-o", out, "--spacing", "0.25", "-q")
    first = {p.name for p in out.iterdir()}
    assert any(n.startswith("0000_") for n in first) and any(n.startswith("0002_") for n in first)
    r = CliRunner().invoke(
        main, ["extract", str(runs / "r3.h5"), "-o", str(out), "--frames", "1", "-q"]
    )
    assert r.exit_code == 2 and "--clean" in r.output
    assert {p.name for p in out.iterdir()} == first
    # vtk only this time: frame 1's obj and vtu files of before go, frames 0 and 2 go (--clean)
    _extract(runs / "r3.h5", "-o", out, "--frames", "1", "--clean", "-q", "--format", "vtk")
    names = {p.name for p in out.iterdir()}
    assert names and all(
        n.startswith("0001_") and n.endswith(".vtk") for n in names if n[0].isdigit()
    )
    assert "interfaces.pvd" not in names
    _extract(runs / "r3.h5", "-o", out, "--frames", "1", "-q")
    pvd = ET.parse(out / "interfaces.pvd").getroot()
    listed = {d.get("file") for d in pvd.findall("./Collection/DataSet")}
    assert listed == {n for n in (p.name for p in out.iterdir()) if n.endswith(".vtu")}


def test_extract_says_it_compiles_before_the_first_frame(runs, tmp_path):
    r = _extract(runs / "r2.h5", "-o", tmp_path / "m", "--frames", "0")
    lines = r.output.splitlines()
    notice = next(i for i, ln in enumerate(lines) if "loads the extraction kernels" in ln)
    first = next(i for i, ln in enumerate(lines) if ln.startswith("frame "))
    assert notice < first
    assert "threshold" in lines[-1] and "(auto, from frame 0)" in lines[-1]


# ----------------------------------------------------------------- messages and progress
def test_preview_names_the_file_it_writes(runs, tmp_path, monkeypatch):
    pytest.importorskip("matplotlib")
    monkeypatch.chdir(tmp_path)
    r = CliRunner().invoke(main, ["preview", str(runs / "r2.h5"), "-o", "p"])
    assert r.exit_code == 0, r.output
    assert r.output.startswith("wrote p.png ")
    assert (tmp_path / "p.png").read_bytes()[:4] == b"\x89PNG"
    assert not (tmp_path / "p").exists()


def test_schema_output_is_reported(tmp_path):
    out = tmp_path / "s.json"
    r = CliRunner().invoke(main, ["schema", "-o", str(out)])
    assert r.exit_code == 0 and r.output == f"wrote the scene schema to {out}\n"
    assert "properties" in json.loads(out.read_text())


def test_progress_is_plain_lines_when_stderr_is_not_a_terminal(
    tmp_path, base2d, toml_text, monkeypatch
):
    import mfsim.progress as progress

    base2d["simulation"]["steps"] = 30
    scene = tmp_path / "s.toml"
    scene.write_text(toml_text(base2d))
    real = progress.LineProgress

    def often(*a, **k):  # a line at every update, to see several
        k["interval"] = 0.0
        return real(*a, **k)

    monkeypatch.setattr(progress, "LineProgress", often)
    r = CliRunner().invoke(main, ["run", str(scene), "-o", str(tmp_path / "r.h5")])
    assert r.exit_code == 0, r.output
    assert "\r" not in r.output
    lines = [ln for ln in r.output.splitlines() if ln.startswith("run: ")]
    assert len(lines) >= 30 and lines[-1].startswith("run: 30/30 steps (100 %)")


def test_line_progress_waits_for_its_delay():
    import io

    from mfsim.progress import LineProgress

    buf = io.StringIO()
    bar = LineProgress(10, unit="block", desc="seeding", delay=60.0, interval=0.0, file=buf)
    for _ in range(10):
        bar.update(1)
    bar.close()
    assert buf.getvalue() == ""  # shorter than its delay: nothing shown, not even at the end


# ----------------------------------------------------------------- seeding
def _seed_pairwise(scene):
    """The plain definition: each block removes the earlier particles inside its shape."""
    from mfsim.scene import seeding as sd

    d, h = scene.simulation.dimensions, scene.simulation.kernel_radius
    rng = np.random.Generator(np.random.PCG64(scene.simulation.seed))
    xs, ls = [], []
    for b, blk in enumerate(scene.blocks):
        s = blk.spacing if blk.spacing is not None else 0.5 * h
        x = (
            sd._lattice_box(blk.min, blk.max, s)
            if blk.shape == "box"
            else sd._lattice_sphere(blk.center, blk.radius, s)
        )
        if blk.jitter > 0:
            x = x + rng.uniform(-blk.jitter * s, blk.jitter * s, size=x.shape)
        for k in range(len(xs)):
            keep = ~sd._inside(blk, xs[k])
            xs[k], ls[k] = xs[k][keep], ls[k][keep]
        xs.append(x)
        ls.append(np.full(len(x), b))
    pos = np.clip(np.concatenate(xs).reshape(-1, d), scene.domain.min, scene.domain.max)
    return pos, np.concatenate(ls)


def test_binned_seeding_equals_the_pairwise_definition():
    from mfsim.scene import seeding as sd
    from mfsim.scene.seeding import seed_blocks

    overlapped = 0
    for seed in range(12):
        rnd = np.random.default_rng(seed)
        d = 2 + seed % 2
        blocks = []
        for _ in range(int(rnd.integers(2, 14))):
            if rnd.random() < 0.3:
                r = float(rnd.uniform(0.5, 2.0))
                blocks.append(
                    {
                        "fluid": "a",
                        "shape": "sphere",
                        "radius": r,
                        "center": [float(rnd.uniform(r, 10 - r)) for _ in range(d)],
                        "spacing": float(rnd.uniform(0.3, 0.7)),
                        "jitter": float(rnd.choice([0.0, 0.3])),
                    }
                )
            else:
                lo = [float(rnd.uniform(0, 7)) for _ in range(d)]
                blocks.append(
                    {
                        "fluid": "a",
                        "min": lo,
                        "max": [a + float(rnd.uniform(0.5, 10 - a)) for a in lo],
                        "spacing": float(rnd.uniform(0.3, 0.7)),
                        "jitter": float(rnd.choice([0.0, 0.3])),
                    }
                )
        scene = scene_from_dict(
            {
                "simulation": {"dimensions": d, "seed": seed},
                "domain": {"min": [0.0] * d, "max": [10.0] * d},
                "fluids": [{"name": "a"}],
                "blocks": blocks,
            }
        )
        pos, _, _ = seed_blocks(scene)
        ref, _ = _seed_pairwise(scene)
        assert np.array_equal(pos, ref), seed
        seeded = sum(
            len(
                sd._lattice_box(b.min, b.max, b.spacing)
                if b.shape == "box"
                else sd._lattice_sphere(b.center, b.radius, b.spacing)
            )
            for b in scene.blocks
        )
        overlapped += len(ref) < seeded
    assert overlapped >= 6  # most of the random scenes exercise the removal
