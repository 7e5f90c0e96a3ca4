"""The assembled DDR step: exact reduction to Clavet 2005, conservation, and the plan."""

import math

import numpy as np
import pytest

from mfsim.scene import build_arrays
from mfsim.solvers import DDRSolver


def clavet_step(x, v, g, h, dt, k, k_near, rho0, sigma, beta, lo, hi):
    """Clavet, Beaudoin, Poulin 2005, Algorithms 1, 2 and 5, written plainly (the oracle).

    Brute-force neighbours on the current positions; pairs and particles in index order.
    """
    n, d = x.shape
    v += dt * g  # Algorithm 1: gravity
    for i in range(n):  # Algorithm 5: applyViscosity, each pair i < j once
        for j in range(i + 1, n):
            r = math.dist(x[i], x[j])
            q = r / h
            if q < 1:
                rhat = (x[j] - x[i]) / r
                u = float(np.dot(v[i] - v[j], rhat))
                if u > 0:
                    imp = dt * (1 - q) * (sigma * u + beta * u * u) * rhat
                    v[i] -= imp / 2
                    v[j] += imp / 2
    x_prev = x.copy()
    x += dt * v
    for i in range(n):  # Algorithm 2: doubleDensityRelaxation
        rho = rho_near = 0.0
        for j in range(n):
            if j != i:
                q = math.dist(x[i], x[j]) / h
                if q < 1:
                    rho += (1 - q) ** 2
                    rho_near += (1 - q) ** 3
        p = k * (rho - rho0)
        p_near = k_near * rho_near
        dx = np.zeros(d)
        for j in range(n):
            if j != i:
                r = math.dist(x[i], x[j])
                q = r / h
                if q < 1:
                    D = dt * dt * (p * (1 - q) + p_near * (1 - q) ** 2) * (x[j] - x[i]) / r
                    x[j] += D / 2
                    dx -= D / 2
        x[i] += dx
    np.clip(x, lo, hi, out=x)  # resolveCollisions with the box
    v[...] = (x - x_prev) / dt
    return x, v


def one_fluid_scene(d, make_scene):
    lo, hi = [0.0] * d, [4.0] * d
    return make_scene(
        {
            "simulation": {
                "dimensions": d,
                "dt": 0.25,
                "gravity": [0.0, -0.3] + [0.0] * (d - 2),
                "seed": 3,
                "order": "sequential",
            },
            "ddr": {"stiffness": 0.5, "near_stiffness": 1.0, "interface_strength": 0.0},
            "domain": {"min": lo, "max": hi},
            "fluids": [
                {
                    "name": "w",
                    "rest_density": 2.0,
                    "tension": 1.0,
                    "viscosity": 0.4,
                    "quadratic_viscosity": 0.2,
                }
            ],
            "blocks": [
                {
                    "fluid": "w",
                    "min": [0.0] * d,
                    "max": [2.0, 1.6, 1.2][:d],
                    "spacing": 0.4,
                    "jitter": 0.2,
                    "velocity": [0.3, 0.1, -0.2][:d],
                }
            ],
        }
    )


@pytest.mark.parametrize("d", [2, 3])
def test_one_fluid_step_is_clavets_algorithm(d, make_scene):
    arrays = build_arrays(one_fluid_scene(d, make_scene))
    solver = DDRSolver(arrays)
    assert [p.name for p in solver.plan if p.name != "neighbours"] == [
        "gravity",
        "viscosity",
        "predict",
        "relax",
        "walls",
        "velocity",
    ]
    x, v = arrays.positions.copy(), arrays.velocities.copy()
    g = arrays.gravity[0]
    for step in range(6):
        solver.step()
        x, v = clavet_step(
            x,
            v,
            g,
            arrays.h,
            arrays.dt,
            arrays.stiffness,
            arrays.near_stiffness,
            arrays.rest_density[0],
            arrays.viscosity[0],
            arrays.quadratic_viscosity[0],
            arrays.domain_min,
            arrays.domain_max,
        )
        np.testing.assert_allclose(solver.x, x, rtol=0, atol=1e-12, err_msg=f"step {step}")
        np.testing.assert_allclose(solver.v, v, rtol=0, atol=1e-11, err_msg=f"step {step}")
    assert np.abs(x - arrays.positions).max() > 0.05  # the oracle case really moved


def test_tension_scales_clavet_pressure(make_scene):
    """One fluid with k_tension = 2 equals Clavet with k and k_near doubled, eqs. (3)-(4)."""
    sc = one_fluid_scene(2, make_scene)
    a1 = build_arrays(sc)
    sc2 = sc.model_copy(deep=True)
    sc2.fluids[0].tension = 2.0
    sc2.ddr.stiffness, sc2.ddr.near_stiffness = 0.25, 0.5
    a2 = build_arrays(sc2)
    s1, s2 = DDRSolver(a1), DDRSolver(a2)
    for _ in range(4):
        s1.step()
        s2.step()
    np.testing.assert_allclose(s1.x, s2.x, rtol=0, atol=1e-13)


def test_pair_terms_conserve_momentum(make_scene):
    """No gravity, walls far away: interface, viscosity and relaxation move pairs by equal and
    opposite amounts, so total momentum (unit masses) stays put to round-off."""
    rng_v = [0.05, -0.02, 0.03]
    sc = make_scene(
        {
            "simulation": {"dimensions": 3, "dt": 0.2, "gravity": [0.0, 0.0, 0.0], "seed": 1},
            "ddr": {"stiffness": 0.5, "near_stiffness": 1.0, "interface_strength": 0.2},
            "domain": {"min": [-50.0] * 3, "max": [50.0] * 3},
            "fluids": [
                {"name": "a", "rest_density": 3.0, "viscosity": 0.5, "quadratic_viscosity": 0.2},
                {"name": "b", "rest_density": 1.5, "viscosity": 0.1, "tension": 0.5},
            ],
            "blocks": [
                {
                    "fluid": "a",
                    "min": [0.0] * 3,
                    "max": [3.0] * 3,
                    "spacing": 0.5,
                    "jitter": 0.2,
                    "velocity": rng_v,
                },
                {
                    "fluid": "b",
                    "shape": "sphere",
                    "center": [1.5] * 3,
                    "radius": 0.9,
                    "spacing": 0.6,
                    "velocity": [-0.1, 0.0, 0.05],
                },
            ],
        }
    )
    solver = DDRSolver(build_arrays(sc))
    assert {"interface", "viscosity", "relax"} <= set(solver.active_terms)
    assert "gravity" not in solver.active_terms
    p0 = solver.v.sum(axis=0)
    for _ in range(25):
        solver.step()
    assert np.abs(solver.x).max() < 40  # never near a wall
    np.testing.assert_allclose(solver.v.sum(axis=0), p0, rtol=0, atol=1e-11)
    assert np.abs(solver.v - build_arrays(sc).velocities).max() > 1e-3  # dynamics happened


# ------------------------------------------------------------------- the plan
def _plan(make_scene, base, **changes):
    for path, value in changes.items():
        node = base
        keys = path.split("__")
        for key in keys[:-1]:
            node = node[int(key)] if key.isdigit() else node[key]
        node[keys[-1]] = value
    return DDRSolver(build_arrays(make_scene(base))).active_terms


def test_plan_has_only_the_terms_a_scene_needs(make_scene, base2d):
    import copy

    b = copy.deepcopy
    # one fluid, no viscosity, no interface: Clavet's bare relaxation
    assert _plan(make_scene, b(base2d)) == ["gravity", "predict", "relax", "walls", "velocity"]
    assert _plan(make_scene, b(base2d), simulation__gravity=[0.0, 0.0]) == [
        "predict",
        "relax",
        "walls",
        "velocity",
    ]
    assert "viscosity" in _plan(make_scene, b(base2d), fluids__0__quadratic_viscosity=0.1)
    assert "interface" in _plan(make_scene, b(base2d), ddr__interface_strength=0.1)
    two = b(base2d)
    two["fluids"].append({"name": "oil", "rest_density": 2.0})
    two["blocks"].append({"fluid": "oil", "min": [5.0, 1.0], "max": [7.0, 3.0], "spacing": 0.4})
    assert "interface" not in _plan(make_scene, b(two))
    assert "interface" in _plan(make_scene, b(two), ddr__interface_strength=0.2)
    # a per-pair table alone switches the pass on
    assert "interface" in _plan(
        make_scene, b(two), ddr__interface_pairs=[{"fluids": ["water", "oil"], "strength": 0.1}]
    )


def test_plan_picks_one_fluid_kernels(make_scene, base2d):
    base2d["ddr"]["interface_strength"] = 0.1
    base2d["fluids"][0]["viscosity"] = 0.2
    solver = DDRSolver(build_arrays(make_scene(base2d)))
    detail = {p.name: p.detail for p in solver.plan}
    assert "one fluid" in detail["relax"] and "cohesion" in detail["interface"]
    assert "alpha=0.2" in detail["viscosity"] and detail["gravity"] == "uniform"
    base2d["fluids"].append({"name": "oil", "rest_density": 2.0, "viscosity": 0.2})
    base2d["blocks"].append({"fluid": "oil", "min": [5.0, 1.0], "max": [7.0, 3.0]})
    solver = DDRSolver(build_arrays(make_scene(base2d)))
    detail = {p.name: p.detail for p in solver.plan}
    assert "multi-fluid" in detail["relax"] and "per fluid" in detail["gravity"]
    assert "multi-fluid" in solver.describe()


def test_gravity_scaling(make_scene, base2d):
    base2d["fluids"].append({"name": "oil", "rest_density": 1.5})
    base2d["blocks"].append({"fluid": "oil", "min": [5.0, 1.0], "max": [7.0, 3.0]})
    a = build_arrays(make_scene(base2d))
    np.testing.assert_allclose(a.gravity, [[0.0, -0.05], [0.0, -0.025]])  # rho0 / densest
    base2d["ddr"]["reference_density"] = 1.5
    a = build_arrays(make_scene(base2d))
    np.testing.assert_allclose(a.gravity, [[0.0, -0.1], [0.0, -0.05]])
    base2d["ddr"]["gravity_scaling"] = "uniform"
    a = build_arrays(make_scene(base2d))
    np.testing.assert_allclose(a.gravity, [[0.0, -0.05], [0.0, -0.05]])


def test_state_check_finds_the_first_bad_and_outside_particle_and_the_fastest():
    """The guards' one pass (in parallel over blocks) against a plain numpy reading."""
    from mfsim.solvers.ddr_kernels import state_check

    rng = np.random.default_rng(4)
    n = 5000
    lo, hi = np.zeros(3), np.ones(3)
    x = rng.uniform(0.0, 1.0, (n, 3))
    v = rng.normal(0.0, 0.1, (n, 3))
    ke, bad, out, vmax2, fastest = state_check(x, v, lo, hi)
    s = (v**2).sum(axis=1)
    assert (bad, out) == (-1, -1)
    assert ke == pytest.approx(0.5 * s.sum(), rel=1e-12)
    assert vmax2 == s.max() and fastest == int(np.argmax(s))
    x[4100, 1] = 1.5  # outside (late block), then earlier ones
    x[2600, 2] = -0.1
    v[3900, 0] = np.nan  # non-finite
    v[1234, 2] = 7.0  # the fastest
    ke, bad, out, vmax2, fastest = state_check(x, v, lo, hi)
    assert (bad, out, fastest) == (3900, 2600, 1234)
    s = (v**2).sum(axis=1)
    assert ke == pytest.approx(0.5 * np.nansum(s), rel=1e-12)
    v[4800] = v[1234]  # the same top speed later on: the first keeps it
    v[1900, 1] = np.inf  # non-finite in an earlier block, twice in one block
    v[1910, 0] = np.nan
    x[700, 0] = 2.0  # outside, earlier still
    x[710, 0] = -1.0
    ke, bad, out, vmax2, fastest = state_check(x, v, lo, hi)
    assert (bad, out, fastest) == (1900, 700, 1234)
