"""[[obstacles]]: projection out of spheres, boxes and planes, with friction and restitution."""

import numpy as np
import pytest

from mfsim.config import scene_from_dict
from mfsim.errors import InputError
from mfsim.scene import build_arrays
from mfsim.solvers import DDRSolver
from mfsim.solvers import ddr_kernels as K


def arrays_for(obstacles, base2d):
    base2d["obstacles"] = obstacles
    return build_arrays(scene_from_dict(base2d))


def collide(a, x, x_prev, dt=0.5):
    K.obstacle_collisions(
        x,
        x_prev,
        dt,
        a.obstacle_kind,
        a.obstacle_a,
        a.obstacle_b,
        a.obstacle_radius,
        a.obstacle_friction,
        a.obstacle_restitution,
        a.obstacle_sdf,
        a.obstacle_sdf_start,
        a.obstacle_sdf_dims,
    )
    return x, (x - x_prev) / dt


def test_plane_restitution_and_friction(base2d):
    a = arrays_for(
        [
            {
                "shape": "plane",
                "point": [0.0, 2.0],
                "normal": [0.0, 2.0],
                "restitution": 0.5,
                "friction": 0.25,
            }
        ],
        base2d,
    )
    # moved from (1, 2.2) to (1.4, 1.8) in dt = 0.5: u = (0.8, -0.8), 0.2 below the plane
    x, u = collide(a, np.array([[1.4, 1.8]]), np.array([[1.0, 2.2]]))
    np.testing.assert_allclose(x, [[1.4, 2.0]], atol=1e-15)
    np.testing.assert_allclose(u, [[0.8 * 0.75, 0.4]], atol=1e-12)
    # above the plane: untouched
    x, u = collide(a, np.array([[1.0, 2.5]]), np.array([[1.0, 2.6]]))
    np.testing.assert_allclose(x, [[1.0, 2.5]])


def test_sph_pass_applies_the_same_rule_to_velocities(base2d):
    from mfsim.solvers.obstacles import obstacle_collisions_velocity

    a = arrays_for(
        [
            {
                "shape": "plane",
                "point": [0.0, 2.0],
                "normal": [0.0, 2.0],
                "restitution": 0.5,
                "friction": 0.25,
            }
        ],
        base2d,
    )
    x, v = np.array([[1.4, 1.8], [1.0, 2.5]]), np.array([[0.8, -0.8], [0.3, -0.1]])
    obstacle_collisions_velocity(x, v, *a.obstacle_args())
    # 0.2 below the plane, moving into it: out to the plane, v_n -> -0.5 v_n, v_t -> 0.75 v_t
    np.testing.assert_allclose(x, [[1.4, 2.0], [1.0, 2.5]], atol=1e-15)
    np.testing.assert_allclose(v, [[0.8 * 0.75, 0.4], [0.3, -0.1]], atol=1e-15)


def test_sphere_and_box_push_to_the_nearest_surface(base2d):
    a = arrays_for(
        [
            {"shape": "sphere", "center": [5.0, 5.0], "radius": 1.0},
            {"shape": "box", "min": [1.0, 1.0], "max": [2.0, 3.0], "friction": 1.0},
        ],
        base2d,
    )
    x, u = collide(a, np.array([[5.0, 5.6], [1.9, 2.0]]), np.array([[5.0, 5.9], [1.5, 2.2]]))
    np.testing.assert_allclose(x[0], [5.0, 6.0], atol=1e-14)  # radially out, normal speed 0
    np.testing.assert_allclose(u[0], [0.0, 0.0], atol=1e-12)
    np.testing.assert_allclose(x[1], [2.0, 2.0], atol=1e-14)  # out through the nearest face
    np.testing.assert_allclose(u[1], [0.8, 0.0], atol=1e-12)  # friction 1: no sliding


def test_obstacle_pass_in_plan_and_no_particle_ends_inside(base2d):
    base2d["simulation"]["steps"] = 60
    base2d["blocks"][0].update(min=[3.0, 5.0], max=[7.0, 9.0])
    a = arrays_for([{"shape": "sphere", "center": [5.0, 2.5], "radius": 1.5}], base2d)
    s = DDRSolver(a)
    assert "obstacles" in s.active_terms
    for _ in range(60):
        s.step()
    r = np.linalg.norm(s.x - [5.0, 2.5], axis=1)
    assert r.min() >= 1.5 - 1e-9
    assert s.x[:, 1].min() < 2.5  # the fluid flowed around the sphere to the floor


@pytest.mark.parametrize(
    "obs,msg",
    [
        (
            {"shape": "sphere", "center": [1.0, 1.0]},
            "obstacles[0].radius: a sphere obstacle needs",
        ),
        ({"shape": "box", "min": [1.0, 1.0], "max": [0.0, 2.0]}, "obstacles[0].max[0]"),
        ({"shape": "plane", "point": [0.0, 0.0], "normal": [0.0, 0.0]}, "obstacles[0].normal"),
        (
            {"shape": "plane", "point": [0.0], "normal": [0.0, 1.0]},
            "obstacles[0].point: expected 2",
        ),
        (
            {"shape": "sphere", "center": [1.0, 1.0], "radius": 1.0, "min": [0.0, 0.0]},
            "obstacles[0].min: not used",
        ),
        ({"shape": "cone"}, "obstacles[0].shape"),
    ],
)
def test_bad_obstacles(base2d, obs, msg):
    base2d["obstacles"] = [obs]
    with pytest.raises(InputError, match=msg.replace("[", r"\[").replace("]", r"\]")):
        scene_from_dict(base2d)
