"""Adaptive time steps (``[simulation] time_step = "adaptive"``, mfsim.solvers.timestep).

* ``time_step = "fixed"`` gives the frames of a scene without the key, bit for bit, and every
  pass reads the step's dt: stepping with dt passed explicitly gives the frames of a scene whose
  fixed dt is that value (DDR with every pass, both orders, 2D and 3D; SPH);
* adaptive frames land on k * interval exactly (and on end_time), record their dt, and every
  step keeps dt <= the scene's dt, dt v_max <= cfl h on the state before it, and the solver's
  bound;
* a resumed adaptive run is bit-identical to an uninterrupted one;
* a dam break 4x the shipped height that blows up at a fixed large dt completes with adaptive
  steps under the same largest dt.

The bad-input cases are files of tests/bad_scenes (adaptive_*.toml, time_step_*.toml), run by
tests/test_bad_input.py.
"""

from __future__ import annotations

import copy
import math
import tomllib
from pathlib import Path

import numpy as np
import pytest

from mfsim.config import scene_from_dict
from mfsim.driver import resume_run, run_scene
from mfsim.errors import BlowUpError, InputError
from mfsim.io import open_run
from mfsim.simulation import Simulation
from mfsim.solvers.timestep import STEP_TOLERANCE, FrameTimes, cfl_dt, max_speed, next_step

ROOT = Path(__file__).resolve().parents[1]


def _busy(d: int, order: str = "sequential") -> dict:
    """Two fluids moving fast into an obstacle and the walls, with every DDR pass (gravity per
    fluid, interface, viscosity, relaxation, obstacles, walls)."""
    return {
        "simulation": {
            "dimensions": d,
            "dt": 0.2,
            "steps": 30,
            "kernel_radius": 1.0,
            "gravity": [0.0, -0.1, 0.0][:d],
            "order": order,
            "seed": 3,
        },
        "ddr": {"stiffness": 1.0, "near_stiffness": 2.5, "interface_strength": 0.2},
        "domain": {"min": [0.0] * d, "max": [10.0, 8.0, 3.0][:d]},
        "fluids": [
            {"name": "a", "rest_density": 3.0, "viscosity": 0.3, "quadratic_viscosity": 0.1},
            {"name": "b", "rest_density": 2.0, "viscosity": 0.1},
        ],
        "blocks": [
            {
                "fluid": "a",
                "min": [0.5, 0.5, 0.5][:d],
                "max": [4.0, 4.0, 2.5][:d],
                "spacing": [0.42, 0.52][d - 2],
                "jitter": 0.1,
                "velocity": [1.5, 0.5, 0.0][:d],
            },
            {
                "fluid": "b",
                "min": [5.0, 0.5, 0.5][:d],
                "max": [8.0, 3.0, 2.5][:d],
                "spacing": [0.45, 0.55][d - 2],
                "velocity": [-1.0, 0.0, 0.0][:d],
            },
        ],
        "obstacles": [
            {"shape": "sphere", "center": [4.5, 5.0, 1.5][:d], "radius": 1.0, "friction": 0.2}
        ],
        "output": {"every": 5, "precision": "float64", "checkpoint_every": 7},
    }


def _sph(d: int = 2) -> dict:
    data = _busy(d)
    data["simulation"]["solver"] = "sph"
    data["simulation"]["dt"] = 0.05
    data["obstacles"] = []
    data["sph"] = {
        "stiffness": 20.0,
        "viscosity": 0.5,
        "surface_tension": 0.05,
        "interface_tension": 0.05,
    }
    return data


def _adaptive(data: dict, end_time: float, interval: float, cfl: float = 0.4) -> dict:
    out = copy.deepcopy(data)
    sim = out["simulation"]
    sim.pop("steps", None)
    sim.update(time_step="adaptive", end_time=end_time, cfl=cfl)
    out["output"].pop("every", None)
    out["output"]["interval"] = interval
    return out


def _frames(path):
    with open_run(path) as run:
        return [run.frame(k) for k in range(run.n_frames)], run.status


def _same_frames(a, b):
    fa, sa = _frames(a)
    fb, sb = _frames(b)
    assert sa == sb == "complete"
    assert len(fa) == len(fb) > 2
    for x, y in zip(fa, fb):
        assert x.step == y.step and x.time == y.time and x.dt == y.dt, x.index
        assert np.array_equal(x.positions, y.positions), f"frame {x.index} positions"
        assert np.array_equal(x.velocities, y.velocities), f"frame {x.index} velocities"
        assert np.array_equal(x.labels, y.labels)


# ---------------------------------------------------------------------------- fixed steps
def test_fixed_is_bit_identical_to_the_default(tmp_path):
    """A shipped scene (shortened) with time_step = "fixed" and without the key: the same
    frames, times, steps and dt, bit for bit."""
    data = tomllib.loads((ROOT / "configs" / "three_fluids.toml").read_text())
    data["simulation"]["steps"] = 25
    data["output"].update(every=6, checkpoint_every=0)
    fixed = copy.deepcopy(data)
    fixed["simulation"]["time_step"] = "fixed"
    run_scene(scene_from_dict(data), tmp_path / "default.h5", progress=False)
    run_scene(scene_from_dict(fixed), tmp_path / "fixed.h5", progress=False)
    _same_frames(tmp_path / "default.h5", tmp_path / "fixed.h5")
    frames, _ = _frames(tmp_path / "fixed.h5")
    assert [f.step for f in frames] == [0, 6, 12, 18, 24, 25]
    assert [f.time for f in frames] == [s * 0.2 for s in (0, 6, 12, 18, 24, 25)]
    assert [f.dt for f in frames] == [0.0] + [0.2] * 5
    with open_run(tmp_path / "fixed.h5") as run:
        assert run.attrs["time_step"] == "fixed" and run.attrs["steps_planned"] == 25


def _stepped(data: dict, dt: float | None, steps: int):
    """x, v after ``steps`` steps of the solver, each of ``dt`` passed explicitly (None: the
    scene's fixed dt)."""
    sim = Simulation(data, guards=False)
    for _ in range(steps):
        if dt is None:
            sim.solver.step()
        else:
            sim.solver.step(dt=dt)
    x, v, _ = sim.frame()
    return np.array(x), np.array(v), sim.time


@pytest.mark.parametrize(
    "case",
    [
        "ddr-2d-sequential",
        "ddr-2d-parallel",
        "ddr-3d-parallel",
        "ddr-2d-mass",
        "sph-2d-sequential",
    ],
)
def test_every_pass_reads_the_steps_dt(case):
    """Stepping with dt = 0.1 passed each step gives the frames of the same scene at a fixed
    dt of 0.1, bit for bit: no pass keeps the scene's own dt."""
    solver, d, order = case.split("-")
    if solver == "sph":
        data = _sph(2)
    else:
        data = _busy(int(d[0]), "parallel" if order == "parallel" else "sequential")
        if order == "mass":  # the mass-split kernels
            data["ddr"]["particle_mass"] = "density"
            data["fluids"][1]["density"] = 1.0
            data["fluids"][0]["density"] = 3.0
    small = copy.deepcopy(data)
    dt = data["simulation"]["dt"] / 2.0
    small["simulation"]["dt"] = dt
    xa, va, ta = _stepped(small, None, 12)
    xb, vb, tb = _stepped(data, dt, 12)
    assert np.array_equal(xa, xb) and np.array_equal(va, vb)
    assert math.isclose(ta, tb, rel_tol=1e-12)  # step_index dt against a sum of steps
    # and the scene's own dt does something else (the comparison can fail)
    xc, _, _ = _stepped(data, None, 12)
    assert not np.array_equal(xa, xc)


# ------------------------------------------------------------------------- adaptive steps
def test_frame_times():
    f = FrameTimes(0.1, 0.3)
    assert f.times == [0.0, 0.1, 0.2, 0.3]  # 3 * 0.1 > 0.3 in floating point: end_time
    assert FrameTimes(2.0, 7.0).times == [0.0, 2.0, 4.0, 6.0, 7.0]
    assert FrameTimes(2.0, 1.0).times == [0.0, 1.0]
    assert FrameTimes(0.7, 7.0).count == 11
    assert f.next_after(0.0) == 0.1 and f.next_after(0.15) == 0.2 and f.next_after(0.3) == 0.3
    assert f.index(0.2) == 2 and f.index(0.3) == 3 and f.index(0.25) is None
    assert f.done_by(0.0) == 1 and f.done_by(0.25) == 3 and f.done_by(0.3) == 4


@pytest.mark.parametrize("solver", ["ddr", "sph"])
def test_frames_land_on_multiples_of_the_interval(tmp_path, solver):
    data = _busy(2) if solver == "ddr" else _sph(2)
    interval, end = (0.7, 4.5) if solver == "ddr" else (0.3, 1.3)
    sc = scene_from_dict(_adaptive(data, end, interval))
    out = tmp_path / "a.h5"
    res = run_scene(sc, out, progress=False)
    frames, status = _frames(out)
    assert status == "complete"
    want = [k * interval for k in range(int(end / interval) + 1)] + [end]
    assert [f.time for f in frames] == want  # exactly, not approximately
    assert res.frames == len(want)
    steps = [f.step for f in frames]
    assert steps == sorted(steps) and len(set(steps)) == len(steps)
    assert res.steps == steps[-1]
    assert frames[0].dt == 0.0
    dmax = data["simulation"]["dt"]
    assert all(0.0 < f.dt <= dmax * (1.0 + STEP_TOLERANCE) for f in frames[1:])
    with open_run(out) as run:
        at = run.attrs
        assert at["time_step"] == "adaptive" and at["interval"] == interval
        assert at["end_time"] == end and at["steps_planned"] == -1
        assert at["frames_planned"] == len(want)


@pytest.mark.parametrize(
    "solver, d, order", [("ddr", 2, "sequential"), ("ddr", 3, "parallel"), ("sph", 2, "")]
)
def test_each_step_respects_the_bounds(solver, d, order):
    """Every step: dt <= the scene's dt, dt v_max <= cfl h with v_max measured on the state
    before it, dt <= the solver's bound, and the steps add up to the time at frames. The
    scenes are fast (DDR) or stiff (SPH) enough that a bound below dt sets most steps (so the
    test can fail)."""
    data = _busy(d, order) if solver == "ddr" else _sph(2)
    data["simulation"]["dt"] = dmax = 0.2
    cfl, h = 0.25, 1.0
    sim = Simulation(_adaptive(data, 3.0, 0.5, cfl=cfl))
    limited, steps, total = 0, 0, 0.0
    while not sim.finished:
        _, v = sim.solver.active_state()
        v_max = max_speed(v)
        stable = sim.solver.stable_dt(v_max)
        t0 = sim.time
        sim.step()
        dt = sim.dt
        total += dt
        steps += 1
        # a step may exceed a bound by rounding (STEP_TOLERANCE) where the next frame is a
        # whole number of bounds away: it ends on the frame instead of leaving a sliver
        tol = 1.0 + STEP_TOLERANCE
        assert 0.0 < dt <= dmax * tol
        assert dt * v_max <= cfl * h * tol
        assert dt <= stable * tol
        assert sim.time - t0 == pytest.approx(dt, rel=1e-12, abs=1e-15)
        limited += min(cfl_dt(v_max, 0.0, h, cfl), stable) < dmax
        if sim.frame_times.index(sim.time) is not None:
            assert sim.time == pytest.approx(total, rel=1e-12)
    assert sim.time == 3.0
    assert limited > steps // 2


def test_steps_to_a_frame_are_equal_and_fewest():
    f = FrameTimes(1.0, 3.0)
    t, dts = 0.0, []
    while t < 1.0:  # a steady bound of 0.3: ceil(1 / 0.3) = 4 steps of 0.25
        dt, t = next_step(t, 0.3, f)
        dts.append(dt)
    assert t == 1.0 and len(dts) == 4 and all(d == pytest.approx(0.25) for d in dts)
    t, n = 1.0, 0
    while t < 2.0:  # a bound that divides the interval: 5 steps of 0.2, no sliver
        _, t = next_step(t, 0.2, f)
        n += 1
    assert t == 2.0 and n == 5
    assert next_step(2.5, 1.0, f) == (0.5, 3.0)  # the last frame, end_time
    assert next_step(3.0, 0.4, f) == (0.4, 3.4)  # stepping on past the end


def test_cfl_bound_includes_gravity():
    h, cfl, g = 1.0, 0.4, 0.05
    assert cfl_dt(0.0, 0.0, h, cfl) == math.inf
    assert cfl_dt(2.0, 0.0, h, cfl) == pytest.approx(0.2)
    dt = cfl_dt(1.0, g, h, cfl)
    assert dt * (1.0 + g * dt) == pytest.approx(cfl * h)
    assert cfl_dt(0.0, g, h, cfl) == pytest.approx(math.sqrt(cfl * h / g))


class _Die(Exception):
    pass


def _die_at(step):
    def hook(s):
        if s == step:
            raise _Die

    return hook


@pytest.mark.parametrize(
    "solver, order", [("ddr", "sequential"), ("ddr", "parallel"), ("sph", "sequential")]
)
def test_resumed_adaptive_run_is_bit_identical(tmp_path, solver, order):
    data = _busy(2, order) if solver == "ddr" else _sph(2)
    sc = scene_from_dict(_adaptive(data, 4.0 if solver == "ddr" else 1.2, 0.4))
    ref, cut = tmp_path / "ref.h5", tmp_path / "cut.h5"
    full = run_scene(sc, ref, progress=False)
    assert full.steps > 20
    with pytest.raises(_Die):
        run_scene(sc, cut, progress=False, after_step=_die_at(17))
    with open_run(cut) as run:
        assert run.checkpoint_steps() == [14, 7]
    res = resume_run(cut, progress=False)
    assert res.resumed_from == 14 and res.steps == full.steps - 14
    _same_frames(ref, cut)


def test_checkpointed_state_gives_the_same_next_step():
    """The state a checkpoint holds (the solver's, and the last step's acceleration, which
    bounds the next step) makes a fresh Simulation take the same next step, at every step of
    a run where that acceleration limits some steps."""
    data = _adaptive(_busy(2, "parallel"), 3.0, 0.5, cfl=0.25)
    a, b = Simulation(data), Simulation(data)
    by_accel = 0
    while not a.finished:
        a.step()
        st = a.state()
        assert "accel_max" in st
        b.set_state(st)
        assert b.next_step() == a.next_step()
        bounds = a.dt_bounds()  # the CFL bound with gravity alone would be longer
        by_accel += cfl_dt(bounds["v_max"], a.solver.gravity_max(), 1.0, 0.25) > bounds["cfl"]
    assert by_accel > 5


def test_adaptive_key_rules():
    """The schema's rules, from a dict (the corpus in tests/bad_scenes checks the command
    line)."""
    base = _busy(2)
    cases = [
        (lambda d: d["output"].update(interval=1.0), "output.interval: only used with"),
        (lambda d: d["simulation"].update(cfl=0.5), "simulation.cfl: only used with"),
    ]
    for edit, want in cases:
        d = copy.deepcopy(base)
        edit(d)
        with pytest.raises(InputError, match=want):
            scene_from_dict(d)
    good = _adaptive(base, 2.0, 0.5)
    cases = [
        (lambda d: d["output"].update(every=3), "output.every: not used with"),
        (lambda d: d["output"].pop("interval"), "output.interval: required with"),
        (lambda d: d["simulation"].update(cfl=0.0), "simulation.cfl:"),
        (lambda d: d["simulation"].update(cfl=1.5), "simulation.cfl:"),
        (lambda d: d["simulation"].update(cfl=math.nan), "simulation.cfl:"),
        (lambda d: d["output"].update(interval=math.inf), "output.interval:"),
        (lambda d: d["simulation"].update(end_time=0.0), "simulation.end_time: must be"),
        (lambda d: d["simulation"].pop("end_time"), "simulation.end_time: required with"),
        (
            lambda d: d["simulation"].update(steps=10, end_time=None),
            "simulation.steps: not used with",
        ),
    ]
    for edit, want in cases:
        d = copy.deepcopy(good)
        edit(d)
        with pytest.raises(InputError, match=want):
            scene_from_dict(d)


# ---------------------------------------------------------------------- a run that blows up
def _tall_dam_break(dt: float, end_time: float) -> dict:
    """configs/dam_break.toml with the water column and the box 4x as tall."""
    data = tomllib.loads((ROOT / "configs" / "dam_break.toml").read_text())
    data["domain"]["max"][1] *= 4.0
    data["blocks"][0]["max"][1] *= 4.0
    sim = data["simulation"]
    sim.pop("steps")
    sim.update(dt=dt, end_time=end_time)
    return data


@pytest.mark.slow
def test_tall_dam_break_blows_up_fixed_and_completes_adaptive(tmp_path):
    """At dt = 0.4 the fixed run's guard stops it as the column hits the far wall; with
    adaptive steps of at most 0.4 the same scene runs to the end, shorter steps where the
    flow is fast."""
    end = 30.0
    with pytest.raises(BlowUpError):
        Simulation(_tall_dam_break(0.4, end)).step(int(end / 0.4))
    data = _adaptive(_tall_dam_break(0.4, end), end, 5.0)
    res = run_scene(scene_from_dict(data), tmp_path / "tall.h5", progress=False)
    frames, status = _frames(tmp_path / "tall.h5")
    assert status == "complete" and frames[-1].time == end
    assert res.steps > end / 0.4
    v_max = max(float(np.sqrt((f.velocities**2).sum(axis=1)).max()) for f in frames)
    assert v_max * 0.4 > 0.4  # fast enough that dt = 0.4 would break the CFL bound
