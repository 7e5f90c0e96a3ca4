"""The one stepper (mfsim.Simulation) and the Solver protocol every solver satisfies."""

import copy

import numpy as np
import pytest

import mfsim
from mfsim.config import scene_from_dict
from mfsim.errors import BlowUpError
from mfsim.scene import build_arrays
from mfsim.simulation import Simulation
from mfsim.solvers import SOLVERS, make_solver
from mfsim.solvers.plan import Solver


def two_fluids(solver="ddr", order="parallel", steps=12, open_sides=()):
    """A small 2D scene of two fluids (an SPH table when solver = "sph")."""
    data = {
        "simulation": {
            "solver": solver,
            "dimensions": 2,
            "dt": 0.2 if solver == "ddr" else 0.05,
            "steps": steps,
            "kernel_radius": 1.0,
            "gravity": [0.0, -0.05],
            "order": order,
        },
        "ddr": {"stiffness": 1.0, "near_stiffness": 2.5, "interface_strength": 0.2},
        "domain": {"min": [0.0, 0.0], "max": [8.0, 8.0], "open": list(open_sides)},
        "fluids": [
            {"name": "water", "rest_density": 3.0, "viscosity": 0.3},
            {"name": "oil", "rest_density": 2.0, "viscosity": 0.1},
        ],
        "blocks": [
            {
                "fluid": "water",
                "min": [0.0, 0.0],
                "max": [4.0, 3.0],
                "spacing": 0.37,
                "jitter": 0.05,
            },
            {"fluid": "oil", "min": [4.0, 0.0], "max": [8.0, 3.0], "spacing": 0.4, "jitter": 0.05},
        ],
        "output": {"every": 4},
    }
    if solver == "sph":
        data["sph"] = {"stiffness": 5.0, "viscosity": 0.1, "interface_tension": 0.05}
    return data


@pytest.mark.parametrize(
    "name,order", [("ddr", "parallel"), ("ddr", "sequential"), ("sph", "sequential")]
)
def test_every_solver_satisfies_the_solver_protocol(name, order):
    solver = make_solver(build_arrays(scene_from_dict(two_fluids(name, order))), name)
    assert isinstance(solver, Solver) and isinstance(solver, SOLVERS[name])
    assert set(SOLVERS) == {"ddr", "sph"}  # a new solver gets a case here

    class NoCheckpoints:  # a solver without state()/set_state() is not one
        pass

    partial = NoCheckpoints()
    for member in (
        "name",
        "arrays",
        "x",
        "v",
        "labels",
        "ids",
        "n_active",
        "step_index",
        "time",
        "dt",
        "pass_seconds",
        "plan",
        "neighbours",
        "step",
        "stable_dt",
        "gravity_max",
        "warm_up",
        "describe",
        "frame_arrays",
        "active_mask",
        "active_state",
    ):
        setattr(partial, member, getattr(solver, member))
    assert not isinstance(partial, Solver)
    partial.state, partial.set_state = solver.state, solver.set_state
    assert isinstance(partial, Solver)


def test_step_iter_steps_and_run_are_the_same_guarded_steps():
    data = two_fluids(steps=9)
    a = mfsim.Simulation(data).step(9)  # from a dict
    b = Simulation(scene_from_dict(copy.deepcopy(data)))  # from a Scene
    assert list(b.iter_steps()) == list(range(1, 10)) and list(b.iter_steps()) == []
    c = Simulation(data, warm_up=False)
    assert c.compile_seconds == 0.0 and a.compile_seconds > 0.0
    seen = []
    seconds = c.run(callback=lambda s: seen.append((s.step_index, s.time)), every=4)
    assert seconds > 0.0 and [s for s, _ in seen] == [4, 8, 9]
    assert seen[-1][1] == pytest.approx(9 * 0.2, abs=1e-12)
    for sim in (b, c):
        assert sim.step_index == 9
        np.testing.assert_array_equal(sim.positions, a.positions)
        np.testing.assert_array_equal(sim.velocities, a.velocities)
    c.run(2)  # past the scene's steps when asked
    assert c.step_index == 11


@pytest.mark.parametrize("name", ["ddr", "sph"])
def test_timed_steps_report_every_pass_and_the_guards_without_changing_results(name):
    plain = Simulation(two_fluids(name), warm_up=False).step(6)
    timed = Simulation(two_fluids(name))
    timed.step(2)  # untimed: not counted
    timed.step(4, timed=True)
    np.testing.assert_array_equal(timed.positions, plain.positions)
    assert timed.timed_steps == 4
    per = timed.pass_seconds_per_step()
    assert {p.name for p in timed.solver.plan} | {"guards"} == set(per)
    assert all(v >= 0.0 for v in per.values()) and list(per.values()) == sorted(
        per.values(), reverse=True
    )
    split = timed.pass_split()
    assert split.count(" ms (") == len(per) and "guards" in split
    assert per["guards"] == pytest.approx(timed.pass_seconds["guards"] / 4)
    timed.reset_timers()
    assert timed.pass_seconds == {} and timed.pass_split() == "" and timed.timed_steps == 0


def test_guard_names_particles_by_seeding_index():
    """In parallel order the solver re-sorts its particles: the guard's message and its
    particle list use the seeding index (the row of the frames), not the current row."""
    sim = Simulation(two_fluids(order="parallel")).step(3)
    ids = sim.solver.ids
    row = int(np.flatnonzero(ids != np.arange(ids.shape[0]))[0])  # a particle that moved rows
    k = int(ids[row])
    sim.solver.v[row] = np.nan
    with pytest.raises(BlowUpError, match=rf"step 3: non-finite .* particle {k}$") as err:
        sim.check()
    assert err.value.particles == [k] and k != row


def test_a_step_that_throws_a_particle_is_stopped_naming_it_by_seeding_index():
    sim = Simulation(two_fluids(order="parallel")).step(3)
    s = sim.solver
    moved = np.flatnonzero(s.ids != np.arange(s.ids.shape[0]))
    row = int(moved[np.argmin(s.x[moved, 0])])  # far from the right wall
    k = int(s.ids[row])
    s.v[row] = [50.0, 0.0]  # 10 h in one step: far more than the guard's 2 h
    with pytest.raises(BlowUpError, match=rf"step 4: particle {k} moved .* kernel radii"):
        sim.step()


def test_guards_off_and_arrays_edited_before_the_solver():
    scene = scene_from_dict(two_fluids(order="sequential"))
    arrays = build_arrays(scene)
    arrays.positions[0] = arrays.positions[1]  # two particles at one place
    sim = Simulation(scene, arrays=arrays, guards=False)
    np.testing.assert_array_equal(sim.positions, arrays.positions)  # the edited state
    assert sim.guard is None
    sim.solver.x[2] = np.inf
    sim.check()  # no guards: nothing raised
    guarded = Simulation(scene, arrays=build_arrays(scene), warm_up=False)
    guarded.solver.x[2] = np.inf
    with pytest.raises(BlowUpError, match="particle 2"):
        guarded.check()


def test_outflow_counts_and_active_mask():
    """Open sides: n_active and the active mask follow the particles that leave."""
    data = two_fluids(steps=40, open_sides=["x_max"])
    data["blocks"][1]["velocity"] = [1.0, 0.0]  # the oil runs out of the open side
    sim = Simulation(data).step(40)
    assert 0 < sim.n_active < sim.arrays.n
    assert int(sim.active.sum()) == sim.n_active
    gone = ~sim.active
    assert np.all(sim.positions[gone, 0] > sim.arrays.domain_max[0])
