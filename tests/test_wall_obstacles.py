"""Density walls and ``[[obstacles]]`` (docs/method.md (M22)): with ``walls = "density"`` an
obstacle within h of a particle counts as the half-space behind the tangent plane of its
nearest surface point, as a side of the box does. Checked on the signed distances of the
analytic shapes, on a plane obstacle against the box's own floor (the same terms), on a mesh box
against the analytic box, and on a short run around a sphere."""

from __future__ import annotations

import math

import numpy as np
import pytest

from mfsim.config import scene_from_dict
from mfsim.scene.build import build_arrays
from mfsim.scene.shapes import box_mesh, write_obj
from mfsim.solvers import make_solver
from mfsim.solvers.obstacles import surface_distance


def _arrays(kind, oa, ob, radius):
    return (
        np.array([kind], dtype=np.int64),
        np.array([oa], dtype=np.float64),
        np.array([ob], dtype=np.float64),
        np.array([radius], dtype=np.float64),
        np.zeros(0),
        np.zeros(1, dtype=np.int64),
        np.zeros((1, 3), dtype=np.int64),
    )


def _dist(x, obs):
    return surface_distance(np.array([x], dtype=np.float64), 0, 0, *obs)


def test_surface_distance_of_the_analytic_shapes():
    sphere = _arrays(0, [0.0, 0.0, 0.0], [0.0, 0.0, 0.0], 1.0)
    assert _dist([2.0, 0.0, 0.0], sphere) == pytest.approx((1.0, 1.0, 0.0, 0.0))
    assert _dist([0.0, 0.6, 0.8], sphere) == pytest.approx((0.0, 0.0, 0.6, 0.8))
    assert _dist([0.0, 0.0, -0.5], sphere) == pytest.approx((-0.5, 0.0, 0.0, -1.0))
    box = _arrays(1, [0.0, 0.0, 0.0], [1.0, 1.0, 1.0], 0.0)
    # outside past an edge: the distance to the edge, the normal towards the point
    r = math.sqrt(0.5**2 + 1.0**2)
    assert _dist([1.5, 0.5, 2.0], box) == pytest.approx((r, 0.5 / r, 0.0, 1.0 / r))
    # outside a face, and inside near the top face
    assert _dist([0.5, -0.25, 0.5], box) == pytest.approx((0.25, 0.0, -1.0, 0.0))
    assert _dist([0.5, 0.9, 0.4], box) == pytest.approx((-0.1, 0.0, 1.0, 0.0))
    plane = _arrays(2, [0.0, 1.0, 0.0], [0.0, 1.0, 0.0], 0.0)
    assert _dist([5.0, 1.3, -2.0], plane) == pytest.approx((0.3, 0.0, 1.0, 0.0))
    # in 2D the third component is 0
    disc = _arrays(0, [0.0, 0.0], [0.0, 0.0], 1.0)
    got = surface_distance(np.array([[0.0, 3.0]]), 0, 0, *disc)
    assert got == pytest.approx((2.0, 0.0, 1.0, 0.0))


def lone_particle(solver: str, y: float, obstacles=(), tmp_path=None) -> tuple:
    """One particle at (3, y, 3) in a 6^3 box with density walls, after one relaxation (DDR)
    or the density and pressure passes (SPH): (its displacement, DDR) or (density, force)."""
    data = {
        "simulation": {
            "dimensions": 3,
            "dt": 0.2 if solver == "ddr" else 0.01,
            "steps": 10,
            "kernel_radius": 1.0,
            "gravity": [0.0, 0.0, 0.0],
            "order": "sequential",
            "solver": solver,
        },
        "domain": {"min": [0.0] * 3, "max": [6.0] * 3, "walls": "density"},
        "fluids": [{"name": "w", "rest_density": 3.0}],
        "blocks": [{"fluid": "w", "min": [2.8, 4.8, 2.8], "max": [3.2, 5.2, 3.2], "spacing": 0.6}],
        "obstacles": list(obstacles),
    }
    if solver == "ddr":
        data["ddr"] = {"stiffness": 1.0, "near_stiffness": 2.5}
    else:
        data["sph"] = {"stiffness": 20.0}
    base = tmp_path if tmp_path is not None else None
    s = make_solver(build_arrays(scene_from_dict(data, base_dir=base)), solver)
    assert s.arrays.n == 1
    s.x[0] = [3.0, y, 3.0]
    x0 = s.x.copy()
    s.neighbours.refresh(s.x)
    if solver == "ddr":
        next(p for p in s.plan if p.name == "relax").run()
        return (s.x[0] - x0[0],)
    names = [p.name for p in s.plan]
    for p in s.plan[: names.index("wall pressure") + 1]:
        p.run()
    return s.rho[0], s.f[0].copy()


@pytest.mark.parametrize("solver", ["ddr", "sph"])
def test_a_plane_obstacle_acts_as_the_floor(solver):
    """A particle 0.3 h above a plane obstacle in the middle of the box gets the terms it gets
    0.3 h above the box's floor: the same half-space."""
    floor = lone_particle(solver, 0.3)
    plane = {"shape": "plane", "point": [0.0, 2.5, 0.0], "normal": [0.0, 1.0, 0.0]}
    over = lone_particle(solver, 2.8, [plane])
    # 2.8 - 2.5 is 0.3 to round-off only
    for a, b in zip(floor, over):
        assert np.asarray(b) == pytest.approx(np.asarray(a), rel=1e-9, abs=1e-15)
    # and the terms are there: without the obstacle the particle feels nothing
    alone = lone_particle(solver, 2.8)
    if solver == "ddr":
        assert abs(floor[0][1]) > 1e-6 and np.all(alone[0] == 0.0)
    else:
        assert floor[0] > alone[0] and np.all(alone[1] == 0.0)


@pytest.mark.parametrize("solver", ["ddr", "sph"])
def test_a_mesh_box_acts_as_the_analytic_box(solver, tmp_path):
    """0.3 h above the top face of a box given as a mesh: the mesh's field is linear across the
    face, so its trilinear sample is exact and the terms equal the analytic box's."""
    lo, hi = [1.5, 1.0, 1.5], [4.5, 2.5, 4.5]
    write_obj(tmp_path / "box.obj", *box_mesh(lo, hi))
    exact = lone_particle(solver, 2.8, [{"shape": "box", "min": lo, "max": hi}])
    mesh = lone_particle(solver, 2.8, [{"shape": "mesh", "file": "box.obj"}], tmp_path)
    for a, b in zip(exact, mesh):
        assert np.asarray(b) == pytest.approx(np.asarray(a), rel=1e-6, abs=1e-12)
    assert np.any(np.asarray(exact[-1]) != 0.0)


def test_density_walls_around_a_sphere_keep_particles_out_and_off_its_surface():
    """Fluid settling onto a sphere with density walls: no particle inside, and none pinned on
    its surface (with the projection alone a layer sits at distance 0)."""
    d = 2
    data = {
        "simulation": {
            "dimensions": d,
            "dt": 0.2,
            "steps": 120,
            "kernel_radius": 1.0,
            "gravity": [0.0, -0.05],
            "order": "parallel",
        },
        "ddr": {"stiffness": 1.0, "near_stiffness": 2.5},
        "domain": {"min": [0.0, 0.0], "max": [12.0, 12.0], "walls": "density"},
        "fluids": [{"name": "w", "rest_density": 3.0}],
        "blocks": [{"fluid": "w", "min": [0.2, 0.2], "max": [11.8, 7.0], "spacing": 0.426}],
        "obstacles": [{"shape": "sphere", "center": [6.0, 3.0], "radius": 1.5}],
    }
    out = {}
    for walls in ("projection", "density"):
        data["domain"]["walls"] = walls
        s = make_solver(build_arrays(scene_from_dict(data)), "ddr")
        for _ in range(120):
            s.step()
        r = np.linalg.norm(s.x - np.array([6.0, 3.0]), axis=1) - 1.5
        assert r.min() >= -1e-9, walls
        near = r < 1.0
        out[walls] = float(np.mean(r[near] < 0.05))  # share of the near particles on it
    # measured: 27 of the 85 particles within h of the sphere sit on it (0.32) with the
    # projection alone; with density walls none does (the nearest is 0.14 h off). A tenth of
    # the projection's share leaves room for a particle or two at another resolution
    assert out["projection"] > 0.2, out
    assert out["density"] < 0.1 * out["projection"], out
