"""Emitters (``[[emitters]]``): the schedule, the spacing along the flow, no overlap, pauses,
masses, the drain's bookkeeping, frames of the particles that exist, exact resume.

The hand-computed schedule: an emitter of speed 1.5 and spacing 0.5 is due a layer every
0.5 / 1.5 = 1/3 time units (3 layers per time unit) from its start, in [start, end); a 2D
segment of radius 0.8 at spacing 0.5 holds the particles at offsets -0.5, 0, 0.5 (3 a layer).
"""

from __future__ import annotations

import copy
import math

import h5py
import numpy as np
import pytest
from click.testing import CliRunner

from mfsim.cli import main
from mfsim.config import load_scene, scene_from_dict
from mfsim.driver import resume_run, run_scene
from mfsim.io import open_run
from mfsim.scene import build_arrays
from mfsim.scene.emitters import CLEARANCE
from mfsim.simulation import Simulation
from mfsim.solvers import make_solver

EMITTER = {
    "fluid": "water",
    "center": [2.0, 8.0],
    "direction": [1.0, 0.0],
    "radius": 0.8,
    "speed": 1.5,
    "spacing": 0.5,
}


def _scene(base2d, solver="ddr", **em) -> dict:
    d = copy.deepcopy(base2d)
    d["simulation"].update(dt=0.1, steps=30, gravity=[0.0, 0.0], solver=solver)
    d["blocks"] = [{"fluid": "water", "min": [0.0, 0.0], "max": [10.0, 1.0], "spacing": 0.5}]
    if solver == "sph":
        d["sph"] = {"stiffness": 5.0}
    d["emitters"] = [{**EMITTER, **em}]
    return d


def _layers(t: float, start=0.0, end=3.0) -> int:
    """Hand schedule: layers due by time t, 3 per time unit from start, none from end on
    (1e-9: a layer falling on a step's end counts, as the sum of the steps may round below)."""
    if t < start - 1e-9:
        return 0
    return min(math.floor((t - start) * 3.0 + 1e-9) + 1, math.ceil((end - start) * 3.0 - 1e-9))


def _emitted(sim) -> int:
    return sim.n_exist - sim.arrays.n_seeded


@pytest.mark.parametrize("solver", ["ddr", "sph"])
def test_emitted_count_follows_the_schedule(base2d, solver):
    sim = Simulation(scene_from_dict(_scene(base2d, solver)))
    a = sim.arrays
    assert a.n - a.n_seeded == 27  # 9 layers (t = 0, 1/3, ..., 8/3) of 3 reserved
    assert _emitted(sim) == 3  # the layer due at t = 0, before the first frame
    seen = {}
    for _ in range(30):
        sim.step()
        assert _emitted(sim) == 3 * _layers(sim.time), sim.time
        seen[round(sim.time, 6)] = _emitted(sim)
    assert seen[0.3] == 3 and seen[0.4] == 6 and seen[1.0] == 12 and seen[3.0] == 27
    assert sim.n_active == sim.n_exist == a.n  # closed box: every emitted particle is in


def test_adaptive_steps_follow_the_schedule(base2d):
    d = _scene(base2d)
    d["simulation"].update(time_step="adaptive", end_time=3.0, dt=0.25, cfl=0.4)
    d["simulation"].pop("steps")
    d["output"] = {"interval": 0.7}
    sim = Simulation(scene_from_dict(d))
    dts = set()
    while not sim.finished:
        sim.step()
        dts.add(round(sim.dt, 12))
        assert _emitted(sim) == 3 * _layers(sim.time), sim.time
    assert len(dts) > 1 and _emitted(sim) == 27  # steps of several lengths; all 9 layers


@pytest.mark.parametrize("adaptive", [False, True], ids=["fixed", "adaptive"])
def test_layers_are_one_spacing_apart_along_the_flow(base2d, adaptive):
    """Without forces between particles (k = k_near = 0, no gravity) an emitted particle
    streams at the emitter's speed, so the layers stay where the schedule put them: exactly
    one spacing apart along the flow, the newest within a spacing of the opening."""
    d = _scene(base2d)
    d["ddr"] = {"stiffness": 0.0, "near_stiffness": 0.0}
    if adaptive:
        d["simulation"].update(time_step="adaptive", end_time=3.0, dt=0.25)
        d["simulation"].pop("steps")
        d["output"] = {"interval": 0.7}
    sim = Simulation(scene_from_dict(d))
    checked = 0
    while not sim.finished:
        sim.step()
        x = sim.positions[sim.arrays.n_seeded :]
        if x.shape[0] < 6:
            continue
        cols = np.unique(np.round(x[:, 0], 9))
        # 1e-9: positions are sums of steps, each rounded; the layers' times are products
        np.testing.assert_allclose(np.diff(cols), 0.5, atol=1e-9)
        # the newest layer was due less than a spacing ago (at the end, t = 3, none is due)
        assert 2.0 <= cols[0] < 2.5 or (cols[0] == 2.5 and sim.time > 3.0 - 1e-9)
        np.testing.assert_allclose(np.unique(np.round(x[:, 1], 9)), [7.5, 8.0, 8.5])
        assert cols.shape[0] * 3 == x.shape[0]
        checked += 1
    assert checked > 3


def _min_distance(new: np.ndarray, x: np.ndarray) -> float:
    r = new[:, None, :] - x[None, :, :]
    dist = np.sqrt(np.einsum("ijk,ijk->ij", r, r))
    dist[dist == 0.0] = np.inf  # a new particle against itself
    return float(dist.min())


@pytest.mark.parametrize("solver", ["ddr", "sph"])
def test_no_emitted_particle_overlaps_another(solver):
    """The shipped pour scene (two emitters, a pool, a drain): every particle, at the step it
    enters, keeps CLEARANCE spacings from every other particle in the simulation."""
    scene = load_scene("configs/pour.toml")
    data = scene.model_dump(mode="json", exclude_none=True)
    data["simulation"].update(steps=120, solver=solver)
    if solver == "sph":
        data["sph"] = {"stiffness": 5.0, "viscosity": 0.5}
        data["simulation"]["dt"] = 0.1
    sim = Simulation(scene_from_dict(data))
    em = sim.solver.emission
    entered = 0
    for _ in range(120):
        sim.step()
        k = em.last_count
        if k:
            s = sim.solver
            na = s.n_active
            new = s.x[na - k : na]
            assert _min_distance(new, s.x[:na]) >= CLEARANCE * 0.45 - 1e-12  # 1e-12: sqrt rounding
            entered += k
    assert entered > 100


def test_blocked_emitter_pauses_says_so_once_and_restarts(base2d, capsys):
    """A block covers the opening and falls away under gravity: the emitter waits, says so
    once, and restarts at the opening once it is clear, its schedule shifted to that time."""
    d = _scene(base2d)
    d["simulation"].update(gravity=[0.0, -0.5], steps=40)
    d["blocks"].append({"fluid": "water", "min": [1.0, 7.0], "max": [4.0, 9.0], "spacing": 0.5})
    d["emitters"][0]["center"] = [2.25, 8.25]  # on the block's lattice points
    sim = Simulation(scene_from_dict(d))
    em = sim.solver.emission
    first = None
    for _ in range(40):
        sim.step()
        if first is None and _emitted(sim):
            first = sim.time
            x = sim.positions[sim.arrays.n_seeded :]
            # restarted at the opening itself (no lag), not where the schedule had it
            np.testing.assert_array_equal(x, em.em.points[0])
        if first is not None and not em.paused[0]:
            assert _emitted(sim) <= 3 * _layers(sim.time, start=first, end=4.0)
    assert first is not None and first > 0.2  # it waited
    assert _emitted(sim) < 3 * _layers(sim.time)  # fewer than the unblocked schedule
    notes = [n for n in em.notes if n.startswith("emitters[0]: paused")]
    assert len(notes) == 1
    assert capsys.readouterr().err.count("emitters[0]: paused") == 1


def test_masses_of_emitted_particles(base2d):
    """DDR particle_mass = "density": an emitted particle weighs its fluid's density times
    its emitter's spacing^d (here unlike the block's, so the mass-split kernels run); SPH:
    its fluid's mass (a fluid only an emitter brings takes that emitter's spacing)."""
    d = _scene(base2d)
    d["ddr"]["particle_mass"] = "density"
    d["fluids"] = [{"name": "water", "rest_density": 3.0, "density": 2.0}]
    d["blocks"][0]["spacing"] = 0.4
    sim = Simulation(scene_from_dict(d))
    sim.step(12)
    s, a = sim.solver, sim.arrays
    assert s.mass is not None  # unequal masses: the mass kernels
    ids = s.ids[: s.n_active]
    seed = s._mass_seed  # by seeding index
    np.testing.assert_array_equal(s.mass[: s.n_active], seed[ids])
    emitted = ids[ids >= a.n_seeded]
    assert emitted.shape[0] == 3 * _layers(sim.time)
    np.testing.assert_array_equal(seed[emitted], 2.0 * 0.5**2)
    np.testing.assert_array_equal(seed[: a.n_seeded], 2.0 * 0.4**2)

    d = _scene(base2d, "sph")
    d["fluids"].append({"name": "oil", "rest_density": 2.0, "density": 1.5})
    d["emitters"][0]["fluid"] = "oil"
    sim = Simulation(scene_from_dict(d))
    sim.step(12)
    s = sim.solver
    na = s.n_active
    oil = s.labels[:na] == 1
    assert oil.sum() == 3 * _layers(sim.time)
    np.testing.assert_array_equal(s.mass[:na][oil], 1.5 * 0.5**2)
    np.testing.assert_array_equal(s.rest[:na][oil], 1.5)


def _pour(steps=150, solver="ddr", order="parallel") -> dict:
    scene = load_scene("configs/pour.toml")
    data = scene.model_dump(mode="json", exclude_none=True)
    data["simulation"].update(steps=steps, order=order, solver=solver)
    data["output"].update(every=5, checkpoint_every=7, precision="float64")
    if solver == "sph":
        data["sph"] = {"stiffness": 5.0, "viscosity": 0.5}
        data["simulation"]["dt"] = 0.1
    return data


def test_drain_keeps_the_count_emitted_equals_active_plus_left(tmp_path):
    """Every frame holds the particles that exist, seeded + emitted by the hand schedule (the
    pour scene's emitters are never blocked), of which some have left through the drain."""
    data = _pour(150)
    out = tmp_path / "pour.h5"
    run_scene(scene_from_dict(data), out, progress=False)
    sc = scene_from_dict(data)
    a = build_arrays(sc)
    per = a.emitters.per_layer()
    with open_run(out) as run, h5py.File(out, "r") as f:
        assert run.has_count and f["frames/positions"].shape[1] == a.n
        left_any = False
        for k in range(run.n_frames):
            fr = run.frame(k)
            due = sum(
                int(per[e])
                * min(
                    math.floor((fr.time - a.emitters.start[e]) / a.emitters.interval[e] + 1e-9)
                    + 1,
                    int(a.emitters.layers[e]),
                )
                for e in range(a.emitters.count)
            )
            assert int(f["frames/count"][k]) == fr.labels.shape[0] == a.n_seeded + due
            assert fr.positions.shape == (a.n_seeded + due, 2) == fr.velocities.shape
            assert fr.active.shape[0] == fr.n_active + int((~fr.active).sum())
            left_any |= not fr.active.all()
        assert left_any  # the drain let some out
        # labels of the emitted particles: the emitters' fluids, in emission order
        assert set(np.unique(fr.labels[a.n_seeded :])) == {0, 1}
    r = CliRunner().invoke(main, ["info", str(out)])
    assert r.exit_code == 0 and f"emitters: 2, room for {a.n - a.n_seeded} particles" in r.output
    png = tmp_path / "p.png"
    r = CliRunner().invoke(main, ["preview", str(out), "--frame", "5", "-o", str(png)])
    assert r.exit_code == 0 and png.stat().st_size > 0


def test_xdmf_lists_the_particles_that_exist(tmp_path, read_xdmf):
    from mfsim.io.xdmf import write_xdmf

    data = _pour(20)
    out = tmp_path / "pour.h5"
    run_scene(scene_from_dict(data), out, progress=False)
    frames = read_xdmf(write_xdmf(out))
    with open_run(out) as run:
        assert len(frames) == run.n_frames
        for k, fr in enumerate(frames):
            ref = run.frame(k)
            np.testing.assert_array_equal(fr["points"], ref.positions)
            np.testing.assert_array_equal(fr["label"], ref.labels)
        assert run.frame(0).labels.shape[0] < run.frame(run.n_frames - 1).labels.shape[0]


def _frames(path):
    with open_run(path) as run:
        return [run.frame(k) for k in range(run.n_frames)], run.status


class _Die(Exception):
    pass


@pytest.mark.parametrize(
    "case", ["ddr-parallel", "ddr-sequential", "sph", "ddr-adaptive", "ddr-density"]
)
def test_resume_mid_emission_is_bit_identical(tmp_path, case):
    solver, order = ("sph", "sequential") if case == "sph" else ("ddr", case.split("-")[1])
    if order not in ("parallel", "sequential"):
        order = "parallel"
    data = _pour(60, solver, order)
    if case == "ddr-adaptive":
        data["simulation"].update(time_step="adaptive", end_time=12.0)
        data["simulation"].pop("steps")
        data["output"].pop("every")
        data["output"]["interval"] = 1.0
    if case == "ddr-density":  # emitted masses differ from the pool's
        data["ddr"]["particle_mass"] = "density"
        data["ddr"].pop("gravity_scaling", None)
        data["emitters"][0]["spacing"] = 0.5
    sc = scene_from_dict(data)
    ref, cut = tmp_path / "ref.h5", tmp_path / "cut.h5"
    run_scene(sc, ref, progress=False)

    def die(s):
        if s == 40:
            raise _Die

    with pytest.raises(_Die):
        run_scene(sc, cut, progress=False, after_step=die)
    with open_run(cut) as run:
        assert run.checkpoint_steps()[0] == 35
        emitted_then = run.frame(run.n_frames - 1).labels.shape[0]
        assert run.attrs["n_seeded"] < emitted_then < run.attrs["n_particles"]
    res = resume_run(cut, progress=False)
    assert res.resumed_from == 35
    fa, sa = _frames(ref)
    fb, sb = _frames(cut)
    assert sa == sb == "complete" and len(fa) == len(fb) > 3
    for x, y in zip(fa, fb):
        assert x.step == y.step and x.time == y.time
        assert np.array_equal(x.positions, y.positions), f"frame {x.index} positions"
        assert np.array_equal(x.velocities, y.velocities), f"frame {x.index} velocities"
        assert np.array_equal(x.labels, y.labels) and np.array_equal(x.active, y.active)


def test_state_round_trip_into_a_fresh_solver_mid_emission(base2d):
    d = _scene(base2d)
    d["simulation"]["order"] = "parallel"
    a = build_arrays(scene_from_dict(d))
    ref = make_solver(a, "ddr")
    for _ in range(7):
        ref.step()
    st = ref.state()
    for _ in range(5):
        ref.step()
    fresh = make_solver(build_arrays(scene_from_dict(d)), "ddr")
    fresh.set_state(st)
    for _ in range(5):
        fresh.step()
    assert fresh.n_exist == ref.n_exist
    for u, w in zip(fresh.frame_arrays(), ref.frame_arrays()):
        assert np.array_equal(u, w)


def test_validate_says_how_many_particles_the_run_holds(tmp_path):
    r = CliRunner().invoke(main, ["validate", "configs/pour.toml", "-o", str(tmp_path / "o.h5")])
    assert r.exit_code == 0, r.output
    assert "emitters[0]: 67 layers of 5 particles" in r.output
    assert "total: 882 particles (212 seeded, up to 670 emitted" in r.output
    assert "solver arrays about" in r.output
    assert list(tmp_path.iterdir()) == []


def test_emitter_after_the_run_emits_nothing(base2d):
    sim = Simulation(scene_from_dict(_scene(base2d, start=5.0, end=6.0)), warm_up=False)
    assert sim.arrays.n == sim.arrays.n_seeded and sim.n_exist == sim.arrays.n


def test_openings_in_3d_lie_across_the_flow():
    from mfsim.config.schema import Emitter
    from mfsim.scene.emitters import flow_basis, opening_points

    rect = Emitter(
        fluid="w",
        shape="rect",
        center=[1.0, 5.0, 2.0],
        direction=[0.0, -1.0, 0.0],
        size=[2.0, 1.5],
        speed=1.0,
    )
    p = opening_points(rect, 0.5)  # 4 points along x (width 2), 3 along z (width 1.5)
    assert p.shape == (12, 3) and np.all(p[:, 1] == 5.0)
    np.testing.assert_allclose(np.unique(p[:, 0]), [0.25, 0.75, 1.25, 1.75])
    np.testing.assert_allclose(np.unique(p[:, 2]), [1.5, 2.0, 2.5])
    disc = Emitter(
        fluid="w", center=[0.0, 0.0, 0.0], direction=[1.0, 1.0, 0.5], radius=0.8, speed=1.0
    )
    q = opening_points(disc, 0.5)  # the 3 x 3 offsets of -0.5, 0, 0.5 lie within 0.8
    u, across = flow_basis(disc.direction)
    assert q.shape == (9, 3)
    np.testing.assert_allclose(q @ u, 0.0, atol=1e-12)  # 1e-12: rounding of the basis
    np.testing.assert_allclose(across @ across.T, np.eye(2), atol=1e-12)
    assert np.max(np.linalg.norm(q, axis=1)) <= 0.8


def test_a_3d_scene_pours():
    d = {
        "simulation": {"dimensions": 3, "dt": 0.2, "steps": 12, "gravity": [0.0, -0.05, 0.0]},
        "ddr": {"stiffness": 1.0, "near_stiffness": 2.5},
        "domain": {"min": [0.0, 0.0, 0.0], "max": [6.0, 6.0, 4.0]},
        "fluids": [{"name": "water", "rest_density": 3.0}],
        "blocks": [{"fluid": "water", "min": [0.0, 0.0, 0.0], "max": [6.0, 1.0, 4.0]}],
        "emitters": [
            {
                "fluid": "water",
                "center": [3.0, 5.0, 2.0],
                "direction": [0.0, -1.0, 0.0],
                "radius": 0.6,
                "speed": 1.0,
            }
        ],
    }
    sim = Simulation(scene_from_dict(d))
    per = sim.arrays.emitters.per_layer()[0]
    assert per == 5  # spacing h/2 = 0.5: the centre and its 4 axis neighbours lie within 0.6
    sim.step(12)
    # 2 layers per time unit; by t = 2.4 the layers of t = 0, 0.5, ..., 2.0 (the jet slows,
    # as DDR pulls a thin stream together, but keeps more than half a spacing: no pause)
    assert sim.solver.emission.notes == []
    assert _emitted(sim) == per * 5
