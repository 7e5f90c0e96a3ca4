"""The XDMF index beside a frame file (mfsim.io.xdmf): read back by readers that know nothing of
mfsim, they give the same particles as h5py.

meshio's ``xdmf.TimeSeriesReader`` cannot be used: it reads the geometry once (from the first
grid) and does not resolve ``ItemType="HyperSlab"`` DataItems. So the XML is resolved here by a
small reader written from the XDMF specification (HyperSlab start/stride/count over a
``file:/dataset`` HDF reference, relative to the XDMF file's folder), and, where the ``vtk``
package is installed, by VTK's own ``vtkXdmfReader`` (the one ParaView calls "Xdmf Reader").
"""

from __future__ import annotations

import copy
import shutil
from pathlib import Path

import h5py
import numpy as np
import pytest
from click.testing import CliRunner

import mfsim
from mfsim.cli.files import xdmf_command
from mfsim.errors import InputError
from mfsim.io.xdmf import write_xdmf

SCENE_3D = {
    "simulation": {
        "dimensions": 3,
        "dt": 0.2,
        "steps": 6,
        "kernel_radius": 1.0,
        "gravity": [0.0, 0.0, -0.05],
    },
    "ddr": {"stiffness": 1.0, "near_stiffness": 2.5},
    "domain": {"min": [0.0, 0.0, 0.0], "max": [6.0, 6.0, 6.0]},
    "fluids": [{"name": "water", "rest_density": 3.0}, {"name": "oil", "rest_density": 2.0}],
    "blocks": [
        {"fluid": "water", "min": [1.0, 1.0, 1.0], "max": [3.0, 3.0, 3.0], "spacing": 0.5},
        {"fluid": "oil", "min": [3.0, 1.0, 1.0], "max": [5.0, 3.0, 3.0], "spacing": 0.5},
    ],
    "output": {"every": 2},
}


def _run(tmp_path_factory, scene: dict, name: str) -> Path:
    path = tmp_path_factory.mktemp("xdmf") / name
    mfsim.run_scene(mfsim.scene_from_dict(copy.deepcopy(scene)), path, progress=False)
    return path


@pytest.fixture(scope="module")
def run3(tmp_path_factory) -> Path:
    return _run(tmp_path_factory, SCENE_3D, "three.h5")


@pytest.fixture(scope="module")
def run2(tmp_path_factory, scene_2d) -> Path:
    return _run(tmp_path_factory, scene_2d(), "two.h5")


def _h5(path: Path):
    with h5py.File(path, "r") as f:
        g = f["frames"]
        return (
            g["step"][()],
            g["time"][()],
            g["positions"][()],
            g["velocities"][()],
            g["labels"][()],
        )


# ---------------------------------------------------------------------------------------------


@pytest.mark.parametrize("which", ["run2", "run3"])
def test_xdmf_gives_the_frames_h5py_reads(which, request, read_xdmf):
    h5 = request.getfixturevalue(which)
    xdmf = write_xdmf(h5)
    assert xdmf == h5.with_suffix(".xdmf") and xdmf.exists()
    steps, times, pos, vel, lab = _h5(h5)
    assert np.all(steps >= 0) and len(steps) >= 3
    frames = read_xdmf(xdmf)
    assert len(frames) == len(steps)
    for k, fr in enumerate(frames):
        assert fr["time"] == times[k]
        assert fr["points"].dtype == pos.dtype
        assert np.array_equal(fr["points"], pos[k])
        assert np.array_equal(fr["velocity"], vel[k])
        assert fr["label"].dtype == np.uint8 and np.array_equal(fr["label"], lab[k])
    # the particles moved, so a reader stuck on one frame would fail above
    assert not np.array_equal(pos[0], pos[-1])
    text = xdmf.read_text()
    assert 'ItemType="HyperSlab"' in text and f">{h5.name}:/frames/positions<" in text
    assert str(h5.parent) not in text  # relative reference


def test_only_complete_frames_are_listed(run3, tmp_path, read_xdmf):
    h5 = tmp_path / "partial.h5"
    shutil.copy(run3, h5)
    with h5py.File(h5, "r+") as f:
        f["frames/step"][2:] = -1  # as a kill during frame 2 leaves it
    frames = read_xdmf(write_xdmf(h5))
    steps, times, pos, _, _ = _h5(run3)
    assert [fr["time"] for fr in frames] == list(times[:2])
    assert np.array_equal(frames[1]["points"], pos[1])


def test_pair_moves_together_and_other_folders_get_relative_paths(run2, tmp_path, read_xdmf):
    folder = tmp_path / "moved"
    folder.mkdir()
    h5 = folder / "run.h5"
    shutil.copy(run2, h5)
    write_xdmf(h5)
    elsewhere = tmp_path / "elsewhere"
    shutil.move(folder, elsewhere)
    frames = read_xdmf(elsewhere / "run.xdmf")
    assert np.array_equal(frames[-1]["points"], _h5(run2)[2][-1])
    # an XDMF in another folder names the HDF5 file relative to itself
    other = tmp_path / "views" / "a.xdmf"
    other.parent.mkdir()
    write_xdmf(elsewhere / "run.h5", other)
    assert ">../elsewhere/run.h5:/frames/positions<" in other.read_text()
    assert np.array_equal(read_xdmf(other)[0]["points"], _h5(run2)[2][0])


def test_write_is_atomic_and_reads_an_open_writer_handle(run3, tmp_path, read_xdmf):
    h5 = tmp_path / "w.h5"
    shutil.copy(run3, h5)
    x = h5.with_suffix(".xdmf")
    x.write_text("old")
    with h5py.File(h5, "r+") as f:  # as the run's FrameWriter holds it
        write_xdmf(h5, h5file=f)
    assert len(read_xdmf(x)) == 4
    assert sorted(p.name for p in tmp_path.iterdir()) == ["w.h5", "w.xdmf"]  # no temp left


def test_version_1_files_are_indexed_by_their_frame_groups(tmp_path, read_xdmf):
    h5 = tmp_path / "v1.h5"
    rng = np.random.default_rng(1)
    frames = [
        (
            rng.random((7, 3)).astype("f4"),
            rng.random((7, 3)).astype("f4"),
            rng.integers(0, 2, 7).astype("u1"),
        )
        for _ in range(3)
    ]
    with h5py.File(h5, "w") as f:
        f.attrs.update(format="mfsim-frames", format_version=1, dimensions=3)
        for k, (x, v, lab) in enumerate(frames):
            g = f.create_group(f"frames/{k:06d}")
            g.attrs.update(step=5 * k, time=0.25 * k)
            g["positions"], g["velocities"], g["labels"] = x, v, lab
    got = read_xdmf(write_xdmf(h5))
    assert [fr["time"] for fr in got] == [0.0, 0.25, 0.5]
    for fr, (x, v, lab) in zip(got, frames):
        assert np.array_equal(fr["points"], x) and np.array_equal(fr["velocity"], v)
        assert np.array_equal(fr["label"], lab)


def test_bad_input_is_one_line(tmp_path):
    with pytest.raises(InputError, match="not found"):
        write_xdmf(tmp_path / "nope.h5")
    foreign = tmp_path / "foreign.h5"
    with h5py.File(foreign, "w") as f:
        f["x"] = 1
    with pytest.raises(InputError, match="not an mfsim frame file"):
        write_xdmf(foreign)
    assert not (tmp_path / "foreign.xdmf").exists()
    with pytest.raises(InputError, match="the HDF5 file itself"):
        write_xdmf(foreign, foreign)
    assert h5py.File(foreign, "r")["x"][()] == 1


def test_xdmf_command(run2, tmp_path, read_xdmf):
    out = tmp_path / "c.xdmf"
    r = CliRunner().invoke(xdmf_command, [str(run2), "-o", str(out)])
    assert r.exit_code == 0, r.output
    assert len(read_xdmf(out)) == 3


@pytest.mark.parametrize("which", ["run2", "run3"])
def test_vtk_xdmf_reader_gives_the_same_positions(which, request):
    vtk = pytest.importorskip("vtk")
    from vtkmodules.util.numpy_support import vtk_to_numpy

    h5 = request.getfixturevalue(which)
    xdmf = write_xdmf(h5)
    steps, times, pos, vel, lab = _h5(h5)
    d = pos.shape[2]
    reader = vtk.vtkXdmfReader()
    reader.SetFileName(str(xdmf))
    reader.UpdateInformation()
    key = vtk.vtkStreamingDemandDrivenPipeline.TIME_STEPS()
    got_times = reader.GetOutputInformation(0).Get(key)
    assert np.allclose(got_times, times)
    for k, t in enumerate(got_times):
        reader.UpdateTimeStep(t)
        grid = reader.GetOutputDataObject(0)
        assert grid.GetNumberOfPoints() == pos.shape[1]
        assert grid.GetNumberOfCells() == pos.shape[1]  # one vertex cell per particle
        p = vtk_to_numpy(grid.GetPoints().GetData())
        assert np.array_equal(p[:, :d], pos[k]) and not np.any(p[:, d:])
        pd = grid.GetPointData()
        v = vtk_to_numpy(pd.GetArray("velocity"))
        assert np.array_equal(v[:, :d], vel[k])
        assert pd.GetVectors().GetName() == "velocity"
        assert np.array_equal(vtk_to_numpy(pd.GetArray("label")), lab[k])


_PVBATCH_SCRIPT = r"""
import sys
import numpy as np
from paraview import servermanager as sm
from paraview.simple import XDMFReader
from vtkmodules.util.numpy_support import vtk_to_numpy

out = {}
reader = XDMFReader(FileNames=[sys.argv[1]])
reader.UpdatePipelineInformation()
times = list(reader.TimestepValues)
out["times"] = np.array(times)
for k, t in enumerate(times):
    reader.UpdatePipeline(t)
    grid = sm.Fetch(reader)
    out[f"points{k}"] = vtk_to_numpy(grid.GetPoints().GetData())
    out[f"velocity{k}"] = vtk_to_numpy(grid.GetPointData().GetArray("velocity"))
    out[f"label{k}"] = vtk_to_numpy(grid.GetPointData().GetArray("label"))
    out[f"cells{k}"] = np.array(grid.GetNumberOfCells())
np.savez(sys.argv[2], **out)
"""


@pytest.mark.parametrize("which", ["run2", "run3"])
def test_paraview_xdmf_reader_gives_the_same_positions(which, request, tmp_path):
    """ParaView itself (its "Xdmf Reader"), where ``pvbatch`` is installed."""
    import subprocess

    pvbatch = shutil.which("pvbatch")
    if pvbatch is None:
        pytest.skip("ParaView's pvbatch is not installed")
    h5 = request.getfixturevalue(which)
    xdmf = write_xdmf(h5)
    script = tmp_path / "read.py"
    script.write_text(_PVBATCH_SCRIPT)
    result = tmp_path / "got.npz"
    r = subprocess.run(
        [pvbatch, str(script), str(xdmf.resolve()), str(result)],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert r.returncode == 0 and result.exists(), r.stdout + r.stderr
    got = np.load(result)
    steps, times, pos, vel, lab = _h5(h5)
    d = pos.shape[2]
    assert np.allclose(got["times"], times)
    for k in range(len(times)):
        p = got[f"points{k}"]
        assert np.array_equal(p[:, :d], pos[k]) and not np.any(p[:, d:])
        assert np.array_equal(got[f"velocity{k}"][:, :d], vel[k])
        assert np.array_equal(got[f"label{k}"], lab[k])
        assert int(got[f"cells{k}"]) == pos.shape[1]
