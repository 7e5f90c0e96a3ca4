"""`mfsim run` end to end: the HDF5 layout, determinism, guards, and every shipped scene."""

import json
import tomllib
from pathlib import Path

import h5py
import numpy as np
import pytest

from mfsim.config import load_scene, scene_from_dict
from mfsim.driver import run_scene
from mfsim.errors import BlowUpError, InputError
from mfsim.io import open_run

_CONFIG_DIR = Path(__file__).resolve().parents[1].joinpath("configs")
#: every shipped scene; configs/sweeps/ holds sweep files, which test_docs checks
CONFIGS = sorted(p for p in _CONFIG_DIR.rglob("*.toml") if "sweeps" not in p.parts)


def datasets(path):
    out = {}
    with h5py.File(path, "r") as f:
        f.visititems(
            lambda name, obj: (
                out.__setitem__(name, obj[()]) if isinstance(obj, h5py.Dataset) else None
            )
        )
    return out


def test_hdf5_layout(tmp_path, make_scene, base2d):
    base2d["fluids"].append({"name": "oil", "rest_density": 2.0, "color": [0.1, 0.2, 0.3]})
    base2d["blocks"].append({"fluid": "oil", "min": [5.0, 1.0], "max": [7.0, 3.0]})
    base2d["simulation"]["steps"] = 12  # 12 is not a multiple of every = 5: last frame stored
    out = tmp_path / "run.h5"
    res = run_scene(make_scene(base2d), out, progress=False)
    assert res.frames == 4
    with h5py.File(out, "r") as f:
        a = f.attrs
        assert a["format"] == "mfsim-frames" and a["format_version"] == 2
        for key in ("mfsim_version", "numpy_version", "numba_version", "h5py_version"):
            assert a[key]
        assert f["status"][()].rstrip(b"\0") == b"complete"
        assert a["solver"] == "ddr" and a["dimensions"] == 2 and a["frames_planned"] == 4
        assert "relax" in a["plan"]
        scene = json.loads(a["scene_json"])
        assert scene["simulation"]["gravity"] == [0.0, -0.05]
        assert scene["blocks"][1]["spacing"] == 0.5  # default h / 2 written out
        table = f["fluids"][()]
        assert [n.decode() for n in table["name"]] == ["water", "oil"]
        np.testing.assert_array_equal(table["rest_density"], [3.0, 2.0])
        np.testing.assert_array_equal(table["color"][1], [0.1, 0.2, 0.3])
        g = f["frames"]
        assert list(g["step"][()]) == [0, 5, 10, 12]
        np.testing.assert_allclose(g["time"][()], [0, 1.0, 2.0, 2.4])
        n = a["n_particles"]
        assert g["positions"].shape == (4, n, 2) and g["positions"].dtype == np.float32
        assert g["velocities"].shape == (4, n, 2) and g["labels"].dtype == np.uint8
        assert set(np.unique(g["labels"][3])) == {0, 1}
        assert "data" in f["checkpoint"] and "meta" in f["checkpoint"]
    # the stored scene validates again as it is (a run is reproducible from its file)
    with open_run(out) as run:
        again = scene_from_dict(run.scene)
        assert again.simulation.n_steps == 12
        assert run.n_frames == 4 and run.fluid_names == ["water", "oil"]
        fr = run.frame(3)
        assert fr.step == 12 and fr.positions.shape == (run.attrs["n_particles"], 2)


def test_same_scene_gives_bit_identical_datasets(tmp_path, make_scene, base2d):
    base2d["blocks"][0]["jitter"] = 0.2
    base2d["fluids"][0]["viscosity"] = 0.3
    base2d["simulation"]["seed"] = 7
    base2d["output"]["precision"] = "float64"
    a, b = tmp_path / "a.h5", tmp_path / "b.h5"
    run_scene(make_scene(base2d), a, progress=False)
    run_scene(make_scene(base2d), b, progress=False)
    da, db = datasets(a), datasets(b)
    assert da.keys() == db.keys() and len(da) > 3
    for k in da:
        assert np.array_equal(da[k], db[k]), k
    base2d["simulation"]["seed"] = 8  # the seed matters (jitter)
    c = tmp_path / "c.h5"
    run_scene(make_scene(base2d), c, progress=False)
    assert not np.array_equal(datasets(c)["frames/positions"][0], da["frames/positions"][0])


def test_output_is_not_overwritten_without_flag(tmp_path, make_scene, base2d):
    out = tmp_path / "o.h5"
    out.write_text("precious")
    with pytest.raises(InputError, match="--overwrite"):
        run_scene(make_scene(base2d), out, progress=False)
    assert out.read_text() == "precious"
    # --overwrite replaces only run files: a file of another kind is never clobbered
    with pytest.raises(InputError, match="is not an HDF5 file; --overwrite replaces only"):
        run_scene(make_scene(base2d), out, overwrite=True, progress=False)
    assert out.read_text() == "precious"
    run = tmp_path / "r.h5"
    run_scene(make_scene(base2d), run, progress=False)
    first = run.stat().st_ino
    run_scene(make_scene(base2d), run, overwrite=True, progress=False)
    assert h5py.is_hdf5(run) and run.stat().st_ino != first


def test_blow_up_stops_with_step_and_particles_and_keeps_frames(tmp_path, make_scene, base2d):
    base2d["simulation"].update(dt=1.0, steps=50, gravity=[0.0, 0.0])
    base2d["ddr"].update(stiffness=50.0, near_stiffness=50.0)
    base2d["fluids"][0]["rest_density"] = 1.0
    base2d["blocks"][0].update(min=[4.0, 4.0], max=[6.0, 6.0], spacing=0.2)
    base2d["output"]["every"] = 1
    out = tmp_path / "boom.h5"
    with pytest.raises(BlowUpError) as err:
        run_scene(make_scene(base2d), out, progress=False)
    msg = str(err.value)
    assert msg.startswith(f"step {err.value.step}:") and "particle" in msg
    assert err.value.particles and "kept" in msg
    with open_run(out) as run:
        assert run.status.startswith("failed: step")
        assert run.n_frames == err.value.step  # frames 0 .. step-1, none from the bad step
        assert np.all(np.isfinite(run.frame(run.n_frames - 1).positions))


def test_guard_catches_nan_and_names_particle():
    from mfsim.solvers.guards import Guard

    x = np.zeros((4, 2)) + 0.5
    v = np.zeros((4, 2))
    g = Guard(x, v, np.zeros(4, np.int32), np.zeros((1, 2)), np.zeros(2), np.ones(2), 1.0, 0.1)
    v[2, 1] = np.nan
    with pytest.raises(BlowUpError, match=r"step 9: non-finite .* particle 2$"):
        g.check(x, v, 9)
    v[2, 1] = 0.0
    x[3, 0] = 1.5
    with pytest.raises(BlowUpError, match="particle 3 outside the domain"):
        g.check(x, v, 10)


def test_incomplete_frame_is_skipped_by_reader(tmp_path, make_scene, base2d):
    out = tmp_path / "r.h5"
    run_scene(make_scene(base2d), out, progress=False)
    with h5py.File(out, "a") as f:  # what a kill during a frame write could leave
        g = f["frames"]
        g["positions"][2] = np.nan  # half-written arrays, step marker not yet written
        g["step"][2] = -1
    with open_run(out) as run:
        assert run.n_frames == 2
        assert np.all(np.isfinite(run.frame(1).positions))


@pytest.mark.parametrize("path", CONFIGS, ids=lambda p: p.name)
def test_shipped_scene_validates_and_runs(path, tmp_path):
    """Every scene under configs/ loads, and runs a few steps (a scene cannot rot unseen)."""
    scene = load_scene(path)
    data = tomllib.loads(path.read_text())
    data.setdefault("simulation", {}).pop("end_time", None)
    data["simulation"]["steps"] = 3
    data.setdefault("output", {})["every"] = 1
    small = scene_from_dict(data, str(path), base_dir=path.parent)  # mesh files beside it
    res = run_scene(small, tmp_path / "smoke.h5", progress=False)
    assert res.frames == 4 and res.n_particles > 100
    assert scene.simulation.n_steps >= 100


def test_run_writes_an_xdmf_index_of_its_frames(tmp_path, make_scene, base2d):
    import xml.etree.ElementTree as ET

    out = tmp_path / "x.h5"
    res = run_scene(make_scene(base2d), out, progress=False)
    root = ET.parse(out.with_suffix(".xdmf")).getroot()
    grids = [g for g in root.iter("Grid") if g.get("GridType") != "Collection"]
    times = [float(g.find("Time").get("Value")) for g in grids]
    assert len(grids) == res.frames == 3 and times == [0.0, 1.0, 2.0]
