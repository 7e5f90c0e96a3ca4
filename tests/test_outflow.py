"""Open sides of the box (``[domain] open``): outflow.

* a particle that crosses an open side leaves at that step, and is frozen from then on; closed
  sides still project (DDR in both orders, and the SPH baseline);
* particles are conserved (active + left = n) and never come back, frame by frame;
* open sides nobody reaches change nothing: bit-identical frames with and without them;
* resume after particles have left is bit-identical to an uninterrupted run;
* ``mfsim extract``, ``preview``, ``info`` and the XDMF index respect ``/frames/active``;
* one and two threads give bit-identical frames with outflow in the parallel order.
"""

from __future__ import annotations

import copy
import tomllib
from pathlib import Path

import h5py
import numba
import numpy as np
import pytest
from click.testing import CliRunner

from mfsim.cli import main
from mfsim.config import scene_from_dict
from mfsim.driver import resume_run, run_scene
from mfsim.errors import BlowUpError
from mfsim.io import open_run
from mfsim.io.checkpoint import CheckpointSlots
from mfsim.io.hdf5 import FrameWriter
from mfsim.scene import build_arrays
from mfsim.solvers import make_solver
from mfsim.solvers.guards import Guard

ROOT = Path(__file__).resolve().parents[1]

# three lone particles (spacing = h: one per block, far apart, no gravity): 0 heads for the open
# side x_max, 1 for the closed side x_min, 2 stays put
SINGLES = {
    "simulation": {
        "dimensions": 2,
        "dt": 0.2,
        "steps": 30,
        "kernel_radius": 1.0,
        "gravity": [0.0, 0.0],
        "order": "sequential",
    },
    "ddr": {"stiffness": 1.0, "near_stiffness": 2.5},
    "sph": {"stiffness": 20.0},
    "domain": {"min": [0.0, 0.0], "max": [10.0, 10.0], "open": ["x_max"]},
    "fluids": [{"name": "water", "rest_density": 3.0}],
    "blocks": [
        {
            "fluid": "water",
            "min": [7.0, 2.0],
            "max": [8.0, 3.0],
            "spacing": 1.0,
            "velocity": [1.0, 0.0],
        },
        {
            "fluid": "water",
            "min": [2.0, 6.0],
            "max": [3.0, 7.0],
            "spacing": 1.0,
            "velocity": [-1.0, 0.0],
        },
        {"fluid": "water", "min": [5.0, 8.0], "max": [6.0, 9.0], "spacing": 1.0},
    ],
    "output": {"every": 1, "precision": "float64", "checkpoint_every": 5},
}

SOLVERS = [("ddr", "sequential"), ("ddr", "parallel"), ("sph", "sequential")]


def singles(solver="ddr", order="sequential", open_sides=("x_max",)) -> dict:
    d = copy.deepcopy(SINGLES)
    d["simulation"].update(solver=solver, order=order)
    d["domain"]["open"] = list(open_sides)
    return d


def outflow_scene(order="parallel", steps=60) -> dict:
    """configs/outflow.toml (a tank draining through its floor and out of the open bottom),
    shortened."""
    d = tomllib.loads((ROOT / "configs" / "outflow.toml").read_text())
    d["simulation"].update(steps=steps, order=order)
    d["output"] = {"every": 3, "precision": "float64", "checkpoint_every": 7}
    return d


def history(d: dict, steps: int):
    """(x, v, active) in seeding order after each step 0..steps, and n_active per step."""
    a = build_arrays(scene_from_dict(d))
    solver = make_solver(a, d["simulation"]["solver"])
    out = []
    for k in range(steps + 1):
        if k:
            solver.step()
        x, v, _ = solver.frame_arrays()
        out.append((x.copy(), v.copy(), solver.active_mask(), solver.n_active))
    return out


@pytest.mark.parametrize("solver,order", SOLVERS, ids=lambda s: s)
def test_crossing_an_open_side_removes_at_that_step_and_freezes(solver, order):
    steps = 25
    got = history(singles(solver, order), steps)
    closed = history(singles(solver, order, open_sides=()), steps)
    lo, hi = 0.0, 10.0
    leave = next(k for k, (x, _, _, _) in enumerate(got) if x[0, 0] > hi)
    assert 5 < leave < steps - 5
    for k, (x, v, active, n_active) in enumerate(got):
        assert n_active == (3 if k < leave else 2), k
        assert active.tolist() == [k < leave, True, True], k
        if k < leave:  # until it leaves, the open side changes nothing
            assert np.array_equal(x, closed[k][0]) and np.array_equal(v, closed[k][1]), k
            assert lo <= x[0, 0] <= hi
        else:  # frozen where it left (beyond the side), position and velocity
            assert np.array_equal(x[0], got[leave][0][0]) and np.array_equal(
                v[0], got[leave][1][0]
            ), k
            assert x[0, 0] > hi
        # the closed side x_min still projects: particle 1 as in the closed box
        assert np.array_equal(x[1:], closed[k][0][1:]) and np.array_equal(
            v[1:], closed[k][1][1:]
        ), k
    assert closed[-1][0][1, 0] == lo and got[-1][0][1, 0] == lo  # stopped at the closed wall
    assert closed[-1][0][0, 0] == hi  # the closed box projects what the open one lets go
    assert closed[-1][3] == 3


@pytest.mark.parametrize("solver,order", SOLVERS, ids=lambda s: s)
def test_every_particle_may_leave(solver, order, tmp_path):
    """Open on both x sides, the third particle moved next to x_max: all three leave, and the
    run goes on to the end with no particle left."""
    d = singles(solver, order, open_sides=("x_min", "x_max"))
    d["blocks"][2].update(min=[9.2, 8.0], max=[10.0, 8.8], spacing=0.8, velocity=[0.5, 0.0])
    d["simulation"]["steps"] = 40
    out = tmp_path / "all.h5"
    res = run_scene(scene_from_dict(d), out, progress=False)
    assert res.frames == 41
    with open_run(out) as run:
        counts = [run.frame(k).n_active for k in range(run.n_frames)]
        assert counts[0] == 3 and counts[-1] == 0
        assert all(a >= b for a, b in zip(counts, counts[1:]))
        last = run.frame(run.n_frames - 1)
        assert last.positions[0, 0] > 10.0 and last.positions[1, 0] < 0.0


@pytest.mark.parametrize("solver,order", SOLVERS, ids=lambda s: s)
def test_warm_up_undoes_a_particle_leaving_in_its_step(solver, order):
    d = singles(solver, order)
    d["fluids"].append({"name": "oil", "rest_density": 2.0})  # other mass, rest density
    d["blocks"].insert(
        0,
        {
            "fluid": "oil",
            "min": [9.5, 4.0],
            "max": [10.0, 4.5],
            "spacing": 0.5,
            "velocity": [2.0, 0.0],
        },
    )  # leaves in step 1
    warm = make_solver(build_arrays(scene_from_dict(d)), solver)
    plain = make_solver(build_arrays(scene_from_dict(d)), solver)
    warm.warm_up()
    assert warm.n_active == 4 and warm.step_index == 0
    for k in range(16):
        warm.step()
        plain.step()
        for u, w in zip(warm.frame_arrays(), plain.frame_arrays()):
            assert np.array_equal(u, w), k
        assert np.array_equal(warm.active_mask(), plain.active_mask())
    assert warm.n_active == 2
    if solver == "sph":
        assert np.array_equal(warm.mass, plain.mass) and np.array_equal(warm.rest, plain.rest)


def test_plan_has_outflow_only_with_open_sides():
    closed = make_solver(build_arrays(scene_from_dict(singles(open_sides=()))), "ddr")
    assert "outflow" not in closed.active_terms
    assert "walls (closed box)" in closed.describe()
    opened = make_solver(
        build_arrays(scene_from_dict(singles(open_sides=("x_max", "y_min")))), "ddr"
    )
    assert opened.active_terms[-2:] == ["velocity", "outflow"]
    assert "walls (box open at x_max, y_min)" in opened.describe()
    sph = make_solver(build_arrays(scene_from_dict(singles("sph"))), "sph")
    assert sph.active_terms[-2:] == ["walls", "outflow"]


@pytest.mark.parametrize("order", ["parallel", "sequential"])
def test_particles_are_conserved_and_never_come_back(order, tmp_path):
    d = outflow_scene(order, steps=120)
    out = tmp_path / "o.h5"
    run_scene(scene_from_dict(d), out, progress=False)
    with open_run(out) as run:
        assert run.has_active
        n = run.attrs["n_particles"]
        lo, hi = run.domain_min, run.domain_max
        frames = [run.frame(k) for k in range(run.n_frames)]
    first_gone = {}
    for fr in frames:
        assert fr.active.dtype == np.bool_ and fr.active.shape == (n,)
        assert fr.n_active + int((~fr.active).sum()) == n
        # active particles are inside the box; those that left are beyond its open side
        assert np.all((fr.positions[fr.active] >= lo) & (fr.positions[fr.active] <= hi))
        assert np.all(fr.positions[~fr.active, 1] < lo[1])
        for i in np.flatnonzero(~fr.active):
            first_gone.setdefault(int(i), fr)
        for i, fr0 in first_gone.items():  # never back, and frozen
            assert not fr.active[i]
            assert np.array_equal(fr.positions[i], fr0.positions[i])
            assert np.array_equal(fr.velocities[i], fr0.velocities[i])
        np.testing.assert_array_equal(fr.labels, frames[0].labels)
    assert frames[0].n_active == n and 0 < frames[-1].n_active < n - 50


@pytest.mark.parametrize("order,d", [("parallel", 2), ("sequential", 2), ("parallel", 3)])
def test_open_sides_nobody_reaches_change_nothing(order, d, tmp_path):
    """A tank whose fluid never reaches its sides or top: opening them gives the same frames
    bit for bit (and a frames/active of ones, absent from the closed run's file)."""
    sc = {
        "simulation": {
            "dimensions": d,
            "dt": 0.2,
            "steps": 40,
            "kernel_radius": 1.0,
            "gravity": [0.0, -0.05, 0.0][:d],
            "order": order,
            "seed": 3,
        },
        "ddr": {"stiffness": 1.0, "near_stiffness": 2.5, "interface_strength": 0.3},
        "domain": {"min": [-4.0, 0.0, -3.0][:d], "max": [10.0, 12.0, 6.0][:d]},
        "fluids": [
            {"name": "a", "rest_density": 3.0, "viscosity": 0.3},
            {"name": "b", "rest_density": 2.0, "viscosity": 0.1},
        ],
        "blocks": [
            {
                "fluid": "a",
                "min": [1.0, 0.0, 0.0][:d],
                "max": [5.0, 3.0, 3.0][:d],
                "spacing": [0.42, 0.52][d - 2],
                "jitter": 0.2,
            },
            {
                "fluid": "b",
                "shape": "sphere",
                "center": [3.0, 2.0, 1.5][:d],
                "radius": 0.9,
                "spacing": [0.45, 0.55][d - 2],
            },
        ],
        "output": {"every": 4, "precision": "float64", "checkpoint_every": 10},
    }
    sides = ["x_min", "x_max", "y_max"] + (["z_min", "z_max"] if d == 3 else [])
    opened = copy.deepcopy(sc)
    opened["domain"]["open"] = sides
    a, b = tmp_path / "closed.h5", tmp_path / "open.h5"
    run_scene(scene_from_dict(sc), a, progress=False)
    run_scene(scene_from_dict(opened), b, progress=False)
    with h5py.File(a, "r") as fa, h5py.File(b, "r") as fb:
        assert "active" not in fa["frames"] and fb["frames/active"].dtype == np.uint8
        assert np.all(fb["frames/active"][()] == 1)
        for key in ("positions", "velocities", "labels", "time", "step"):
            assert np.array_equal(fa["frames"][key][()], fb["frames"][key][()]), key
        moved = np.abs(fa["frames/positions"][-1] - fa["frames/positions"][0]).max()
        assert moved > 0.1
        sa, sb = CheckpointSlots(fa).latest()[0], CheckpointSlots(fb).latest()[0]
        for key in ("x", "v", "labels", "ids", "x_ref"):
            assert np.array_equal(sa[key], sb[key]), key
    with open_run(a) as run:
        assert not run.has_active and run.frame(1).active.all()
    assert 'Name="active"' not in a.with_suffix(".xdmf").read_text()
    assert 'Name="active"' in b.with_suffix(".xdmf").read_text()


class _Die(Exception):
    pass


def _die_at(step):
    def hook(s):
        if s == step:
            raise _Die

    return hook


@pytest.mark.parametrize("order", ["parallel", "sequential"])
def test_resume_after_particles_left_is_bit_identical(order, tmp_path):
    d = outflow_scene(order, steps=100)
    sc = scene_from_dict(d)
    ref, cut = tmp_path / "ref.h5", tmp_path / "cut.h5"
    run_scene(sc, ref, progress=False)
    with pytest.raises(_Die):
        run_scene(sc, cut, progress=False, after_step=_die_at(90))
    with h5py.File(cut, "r") as f:
        state = CheckpointSlots(f).latest()[0]
        assert state["step"] == 84 and 0 < state["n_active"] < f.attrs["n_particles"]
    res = resume_run(cut, progress=False)
    assert res.resumed_from == 84
    with open_run(ref) as ra, open_run(cut) as rb:
        assert ra.n_frames == rb.n_frames == 35 and rb.status == "complete"
        for k in range(ra.n_frames):
            fa, fb = ra.frame(k), rb.frame(k)
            for key in ("positions", "velocities", "labels", "active"):
                assert np.array_equal(getattr(fa, key), getattr(fb, key)), (k, key)
        assert ra.frame(34).n_active < state["n_active"]  # more left after the resume


def test_sph_outflow_resume_is_bit_identical(tmp_path):
    d = _sph_outflow_scene()
    d["output"].update(every=4, checkpoint_every=11)
    sc = scene_from_dict(d)
    ref, cut = tmp_path / "ref.h5", tmp_path / "cut.h5"
    run_scene(sc, ref, progress=False)
    with pytest.raises(_Die):
        run_scene(sc, cut, progress=False, after_step=_die_at(50))
    with h5py.File(cut, "r") as f:
        state = CheckpointSlots(f).latest()[0]
        assert state["step"] == 44 and state["n_active"] < f.attrs["n_particles"]
    resume_run(cut, progress=False)
    with open_run(ref) as ra, open_run(cut) as rb:
        for k in range(ra.n_frames):
            fa, fb = ra.frame(k), rb.frame(k)
            for key in ("positions", "velocities", "active"):
                assert np.array_equal(getattr(fa, key), getattr(fb, key)), (k, key)


def _sph_outflow_scene() -> dict:
    d = singles("sph")
    d["blocks"].append(
        {
            "fluid": "water",
            "min": [6.0, 4.0],
            "max": [9.0, 6.0],
            "spacing": 0.5,
            "velocity": [0.5, 0.0],
        }
    )
    d["sph"] = {"stiffness": 5.0, "viscosity": 0.5}
    d["simulation"].update(dt=0.05, steps=60)
    return d


@pytest.mark.parametrize("case", ["ddr-parallel", "ddr-sequential", "sph"])
def test_state_round_trip_at_every_step_while_particles_leave(case):
    """state() / set_state() into a fresh solver, at steps where particles leave: checkpoints
    right after a removal (before the lists are rebuilt) and with lists built over fewer
    particles, the first few of each kind the run has, plus a stretch from the first removal;
    five more steps give the uninterrupted run's state exactly."""
    if case == "sph":
        d, last = _sph_outflow_scene(), 80
    else:
        d, last = outflow_scene(case.split("-")[1], steps=200), 200
    name = d["simulation"].get("solver", "ddr")
    a = build_arrays(scene_from_dict(d))
    ref = make_solver(a, name)
    states, frames, kind = {}, {}, {}
    for k in range(1, last + 6):
        ref.step()
        st = states[k] = ref.state()
        frames[k] = tuple(np.array(u) for u in ref.frame_arrays()[:2]) + (ref.active_mask(),)
        kind[k] = (st["n_active"] < a.n, int(st.get("lists_built", len(st["x_ref"]) > 0)))
    removed = [k for k in range(1, last + 1) if kind[k] == (True, 0)]
    built = [k for k in range(1, last + 1) if kind[k] == (True, 1)]
    assert removed and built, kind  # both kinds occur
    for k in sorted(set(removed[:3] + built[:3] + list(range(removed[0], removed[0] + 4)))):
        solver = make_solver(build_arrays(scene_from_dict(d)), name)
        solver.set_state(states[k])
        for _ in range(5):
            solver.step()
        got = tuple(np.array(u) for u in solver.frame_arrays()[:2]) + (solver.active_mask(),)
        for u, w in zip(got, frames[k + 5]):
            assert np.array_equal(u, w), k


@pytest.mark.skipif(numba.config.NUMBA_NUM_THREADS < 2, reason="needs two threads")
def test_one_and_two_threads_bit_identical_with_outflow(two_fluid_scene):
    def make():
        sc = two_fluid_scene(3).model_dump(mode="json")
        sc["domain"]["open"] = ["x_max", "y_max"]
        return scene_from_dict(sc)

    frames = {}
    for threads in (1, 2):
        numba.set_num_threads(threads)
        try:
            solver = make_solver(build_arrays(make()), "ddr")
            out = []
            for _ in range(30):
                solver.step()
                x, v, _ = solver.frame_arrays()
                out.append((x.copy(), v.copy(), solver.active_mask()))
            frames[threads] = (out, solver.n_active, solver.arrays.n)
        finally:
            numba.set_num_threads(numba.config.NUMBA_NUM_THREADS)
    (one, n_one, n), (two, n_two, _) = frames[1], frames[2]
    assert n_one == n_two and 0 < n_one < n  # some left
    for k, (a, b) in enumerate(zip(one, two)):
        for u, w in zip(a, b):
            assert np.array_equal(u, w), f"step {k + 1}"


def test_guards_check_active_particles_by_name():
    x = np.full((3, 2), 0.5)
    v = np.zeros((3, 2))
    g = Guard(x, v, np.zeros(3, np.int32), np.zeros((1, 2)), np.zeros(2), np.ones(2), 1.0, 0.1)
    x[1, 0] = 1.5
    with pytest.raises(BlowUpError, match="step 4: particle 9 outside the domain"):
        g.check(x, v, 4, names=np.array([2, 9, 11]))
    g.check(x[[0, 2]], v[[0, 2]], 5, names=np.array([2, 11]))  # the one outside left: fine


# ----------------------------------------------------------------- consumers


def _two_blobs(path: Path, dims: int = 2) -> None:
    """A run file with two water blobs; in frame 1 the right one has left (active 0)."""
    ax = np.arange(-1.5, 1.51, 0.4)
    blob = np.stack(np.meshgrid(*([ax] * dims), indexing="ij"), -1).reshape(-1, dims)
    left, right = blob + 3.0, blob + np.array([9.0] + [3.0] * (dims - 1))
    x = np.concatenate([left, right])
    n = len(x)
    fluids = dict(
        names=["water"],
        rest_density=[3.0],
        tension=[1.0],
        viscosity=[0.0],
        quadratic_viscosity=[0.0],
        colors=[[0, 0, 1]],
    )
    meta = dict(
        dimensions=dims,
        kernel_radius=1.0,
        domain_min=np.zeros(dims),
        domain_max=np.full(dims, 12.0),
        scene_json='{"domain": {"open": ["x_max"]}}',
        n_particles=n,
    )
    active = np.ones(n, bool)
    active[len(left) :] = False
    with FrameWriter.create(
        path, meta, fluids, n_particles=n, dimensions=dims, frames=2, store_active=True
    ) as w:
        w.write_frame(0, 0.0, x, np.zeros_like(x), np.zeros(n, np.uint8))
        w.write_frame(10, 1.0, x, np.zeros_like(x), np.zeros(n, np.uint8), active=active)
        w.publish()


def test_extract_ignores_particles_that_left(tmp_path):
    import meshio

    run = tmp_path / "blobs.h5"
    _two_blobs(run)
    r = CliRunner().invoke(
        main,
        [
            "extract",
            str(run),
            "-o",
            str(tmp_path / "m"),
            "--format",
            "vtu",
            "--spacing",
            "0.25",
            "-q",
        ],
        catch_exceptions=False,
    )
    assert r.exit_code == 0, r.output
    x0 = meshio.read(tmp_path / "m" / "0000_water-air.vtu").points
    x1 = meshio.read(tmp_path / "m" / "0001_water-air.vtu").points
    assert x0[:, 0].max() > 9.0 and x0[:, 0].min() < 3.0  # both blobs
    assert x1[:, 0].max() < 6.0 and x1[:, 0].min() < 3.0  # the one that left is gone
    assert 0.3 < len(x1) / len(x0) < 0.7


def test_xdmf_info_preview_and_api_see_active(tmp_path, read_xdmf):
    from mfsim.io.xdmf import write_xdmf

    run = tmp_path / "blobs.h5"
    _two_blobs(run)
    frames = read_xdmf(write_xdmf(run))
    with open_run(run) as rf:
        for k, fr in enumerate(frames):
            assert fr["active"].dtype == np.uint8
            np.testing.assert_array_equal(fr["active"].astype(bool), rf.frame(k).active)
    assert frames[1]["active"].sum() == len(frames[1]["active"]) // 2
    try:  # VTK's own reader (ParaView's "Xdmf Reader"), where vtk is installed
        import vtk
        from vtkmodules.util.numpy_support import vtk_to_numpy
    except ImportError:
        vtk = None
    if vtk is not None:
        reader = vtk.vtkXdmfReader()
        reader.SetFileName(str(run.with_suffix(".xdmf")))
        reader.UpdateInformation()
        times = reader.GetOutputInformation(0).Get(
            vtk.vtkStreamingDemandDrivenPipeline.TIME_STEPS()
        )
        for k, t in enumerate(times):
            reader.UpdateTimeStep(t)
            pd = reader.GetOutputDataObject(0).GetPointData()
            np.testing.assert_array_equal(vtk_to_numpy(pd.GetArray("active")), frames[k]["active"])

    d = singles()
    out = tmp_path / "s.h5"
    run_scene(scene_from_dict(d), out, progress=False)
    r = CliRunner().invoke(main, ["info", str(out)])
    assert r.exit_code == 0, r.output
    assert "fluid 0 water: rest_density 3, 2 particles" in r.output
    assert (
        "outflow: open at x_max; 2 of 3 particles remain in the last frame (step 30), "
        "1 left" in r.output
    )
    pytest.importorskip("matplotlib")
    png = tmp_path / "p.png"
    r = CliRunner().invoke(main, ["preview", str(out), "-o", str(png)])
    assert r.exit_code == 0 and png.stat().st_size > 2000, r.output

    import mfsim

    sim = mfsim.Simulation(scene_from_dict(d)).step(30)
    assert sim.n_active == 2 and sim.active.tolist() == [False, True, True]
    assert sim.positions[0, 0] > 10.0
