"""Density walls, ``[domain] walls = "density"`` (docs/method.md (M22)): the half-space
integrals, a particle at rest near a wall against the hand-computed wall terms, a settled column
with no pinned layer and the bulk's density at the wall, free slip, and the default left as it
was."""

from __future__ import annotations

import math

import numpy as np
import pytest

from mfsim.config import scene_from_dict
from mfsim.errors import InputError
from mfsim.scene.build import build_arrays
from mfsim.scene.calibrate import spacing_at_rest
from mfsim.simulation import Simulation
from mfsim.solvers import make_solver
from mfsim.solvers import sph_kernels as SK
from mfsim.solvers import walls as W
from mfsim.solvers.neighbours import NeighbourList

P = np.polynomial.Polynomial


def closed_form_3d(kind: str, u: float) -> float:
    """The 3D half-space integrals by exact polynomial integration of their polar forms:
    dV = 2 pi rho (rho - u) drho, (z / |y|) dV = pi (rho^2 - u^2) drho over rho in (u, 1)."""
    r = P([0.0, 1.0])
    w = {
        "I2": (1 - r) ** 2,
        "I3": (1 - r) ** 3,
        "G1": 1 - r,
        "G2": (1 - r) ** 2,
        "Sp": (1 - r * r) ** 3,
        "Sg": (1 - r) ** 2,
    }[kind]
    normal = kind in ("G1", "G2", "Sg")
    a = math.pi * (r * r - u * u) if normal else 2.0 * math.pi * r * (r - u)
    f = (w * a).integ()
    return float(f(1.0) - f(u))


@pytest.mark.parametrize("kind", ["I2", "I3", "G1", "G2", "Sp", "Sg"])
def test_half_space_integrals_3d_closed_form(kind):
    for u in (0.0, 0.1, 0.37, 0.8, 0.99):
        assert W.half_space(3, u, kind) == pytest.approx(closed_form_3d(kind, u), rel=1e-10)
    assert W.half_space(3, 1.0, kind) == 0.0


def test_half_space_integrals_2d():
    # at the wall: half the disc, int (1-r)^n 2 pi r dr / 2 = pi n! / (n+2)!
    assert W.half_space(2, 0.0, "I2") == pytest.approx(math.pi / 12.0, rel=1e-12)
    assert W.half_space(2, 0.0, "I3") == pytest.approx(math.pi / 20.0, rel=1e-12)
    # elsewhere: a midpoint sum over cells of the region z > u (its straight edge exact to
    # O(dx^2); the integrands vanish on the circle, so its ragged edge adds little: the sums
    # agree to 1e-7)
    n = 2000
    for u in (0.2, 0.55):
        dz = (1.0 - u) / n
        z = u + (np.arange(n) + 0.5) * dz
        x = -1.0 + (np.arange(2 * n) + 0.5) / n
        X, Z = np.meshgrid(x, z)
        R = np.hypot(X, Z)
        m = R < 1.0
        for kind, val in (
            ("I2", (1 - R[m]) ** 2),
            ("G1", (1 - R[m]) * Z[m] / R[m]),
            ("Sp", (1 - R[m] ** 2) ** 3),
        ):
            assert W.half_space(2, u, kind) == pytest.approx(val.sum() * dz / n, rel=1e-6)


def test_table_interpolation():
    t = W.ddr_table(3)
    for u in (0.0, 0.123, 0.5, 0.999):
        want = [closed_form_3d(k, u) for k in ("I2", "I3", "G1", "G2")]
        got = [np.interp(u, np.linspace(0, 1, t.shape[0]), t[:, c]) for c in range(4)]
        # linear interpolation at 1024 intervals: f'' du^2 / 8 ~ 1e-6 of the value at u = 0
        assert got == pytest.approx(want, abs=2e-6)


def ddr_data(d=3, walls="density", size=6.0, blocks=None, gravity=None, **sim):
    return {
        "simulation": {
            "dimensions": d,
            "dt": 0.2,
            "steps": 10,
            "kernel_radius": 1.0,
            "gravity": gravity if gravity is not None else [0.0] * d,
            "order": "sequential",
            **sim,
        },
        "ddr": {"stiffness": 1.0, "near_stiffness": 2.5},
        "domain": {"min": [0.0] * d, "max": [size] * d, "walls": walls},
        "fluids": [{"name": "w", "rest_density": 3.0}],
        "blocks": blocks or [{"fluid": "w", "min": [2.0] * d, "max": [4.0] * d, "spacing": 0.5}],
    }


def test_particle_at_rest_near_wall_gets_hand_computed_wall_terms():
    """One particle (no neighbours) at distance 0.3 h above the floor of a 3D box: the wall's
    density, near density and displacement of (M22) from the closed forms."""
    d, h, dt, k, kn, rho0 = 3, 1.0, 0.2, 1.0, 2.5, 3.0
    data = ddr_data(blocks=[{"fluid": "w", "min": [3.0, 0.0, 3.0], "max": [3.4, 0.4, 3.4]}])
    data["blocks"][0]["spacing"] = 0.6  # one particle, at the block's centre (3.2, 0.2, 3.2)
    s = make_solver(build_arrays(scene_from_dict(data)), "ddr")
    assert s.arrays.n == 1
    s.x[0] = [3.0, 0.3, 3.0]
    x0 = s.x.copy()
    relax = next(p for p in s.plan if p.name == "relax")
    assert "density walls" in relax.detail
    s.neighbours.refresh(s.x)
    relax.run()
    n0h = (h / spacing_at_rest(rho0, h, d, k, kn)) ** d
    u = 0.3
    rho = n0h * closed_form_3d("I2", u)
    rho_near = n0h * closed_form_3d("I3", u)
    pres, pres_near = k * (rho - rho0), kn * rho_near
    dy = dt * dt * n0h * (pres * closed_form_3d("G1", u) + pres_near * closed_form_3d("G2", u))
    # the table's interpolation (1024 intervals) is good to ~1e-6 of the values
    assert s.x[0, 1] - x0[0, 1] == pytest.approx(dy, rel=1e-5)
    assert s.x[0, 0] == x0[0, 0] and s.x[0, 2] == x0[0, 2]
    assert dy < 0.0  # under-dense: P < 0 pulls the lone particle onto the wall (cohesion)


def test_sph_particle_near_wall_gets_hand_computed_wall_terms():
    d, h = 3, 1.0
    data = ddr_data(blocks=[{"fluid": "w", "min": [3.0, 0.0, 3.0], "max": [3.4, 0.4, 3.4]}])
    data["simulation"]["solver"] = "sph"
    data["simulation"]["dt"] = 0.01
    data["blocks"][0]["spacing"] = 0.6
    data.pop("ddr")
    data["sph"] = {"stiffness": 20.0}
    s = make_solver(build_arrays(scene_from_dict(data)), "sph")
    s.x[0] = [3.0, 0.25, 3.0]
    names = [p.name for p in s.plan]
    assert names.index("wall density") == names.index("density") + 1
    assert names.index("wall pressure") == names.index("pressure") + 1
    for p in s.plan[: names.index("wall pressure") + 1]:
        p.run()
    c_poly, _, _, _, _, c_spiky, _ = SK.kernel_constants(d, h)
    m, rho0 = s.mass[0], s.rest[0]
    rho = m * c_poly + rho0 * c_poly * closed_form_3d("Sp", 0.25)
    assert s.rho[0] == pytest.approx(rho, rel=1e-5)
    fy = 20.0 * (rho - rho0) * c_spiky * closed_form_3d("Sg", 0.25)
    assert s.f[0] == pytest.approx([0.0, fy, 0.0], rel=1e-5)


def settle(data: dict, t_end: float) -> np.ndarray:
    sim = Simulation(data, source="test")
    ke_prev = 0.0
    for _ in range(int(round(t_end / data["simulation"]["dt"]))):
        sim.step()
        ke = float(np.einsum("ij,ij->", sim.solver.v, sim.solver.v))
        if ke < ke_prev:  # kinetic damping: the path to rest, not the state at rest
            sim.solver.v[...] = 0.0
            ke = 0.0
        ke_prev = ke
    return np.array(sim.frame()[0])


def column_data(walls: str) -> dict:
    s = spacing_at_rest(3.0, 1.0, 2, 1.0, 2.5)
    m, layers = 19, 14  # 8.1 h wide, 6 h deep
    return ddr_data(
        d=2,
        walls=walls,
        gravity=[0.0, -0.05],
        blocks=[{"fluid": "w", "min": [0.0, 0.0], "max": [m * s, layers * s], "spacing": s}],
    ) | {"domain": {"min": [0.0, 0.0], "max": [m * s, layers * s + 3.0], "walls": walls}}


def kernel_sums(x: np.ndarray, hi: np.ndarray, n0: float, walls: bool) -> np.ndarray:
    """DDR's rho_i, Sakamoto eq. (1), with the walls' term of (M22) when ``walls``."""
    nb = NeighbourList(1.0, 0.0)
    nb.build(x)
    rows = np.repeat(np.arange(x.shape[0]), np.diff(nb.offsets))
    dx = x[nb.indices.astype(np.int64)] - x[rows]
    out = np.zeros(x.shape[0])
    np.add.at(out, rows, np.clip(1.0 - np.sqrt(np.einsum("ij,ij->i", dx, dx)), 0.0, None) ** 2)
    if walls:
        for a in range(x.shape[1]):
            for dist in (x[:, a], hi[a] - x[:, a]):
                out += np.where(
                    dist < 1.0, n0 * np.array([W.half_space(2, v, "I2") for v in dist]), 0.0
                )
    return out


def test_settled_column_has_the_bulk_density_at_the_walls_and_no_pinned_layer():
    s = spacing_at_rest(3.0, 1.0, 2, 1.0, 2.5)
    res = {}
    for walls in ("projection", "density"):
        data = column_data(walls)
        x = settle(data, 150.0)
        hi = np.asarray(data["domain"]["max"])
        side = np.minimum(x[:, 0], hi[0] - x[:, 0])
        wall = np.minimum(side, x[:, 1])
        pinned = np.sum(wall < 0.02) / np.sum(wall < 1.0)
        rho = kernel_sums(x, hi, 1.0 / s**2, walls == "density")
        # first layer at the floor (away from the sides) and the bulk just above it, 2-3 h up
        first = (side > 2.0) & (x[:, 1] < s)
        bulk = (side > 2.0) & (x[:, 1] > 2.0) & (x[:, 1] < 3.0)
        res[walls] = (
            pinned,
            np.mean(rho[first]) / np.mean(rho[bulk]),
            np.median(x[first, 1]) / s,
        )
    # projection walls pin about 40 % of the near-wall particles onto the walls (the contrast
    # that makes this test able to fail); density walls none
    assert res["projection"][0] > 0.2
    assert res["density"][0] == 0.0
    # the first layer sits about half a spacing above the floor, as in the bulk's lattice
    # (measured 0.43 s: the floor's layers are compressed by the weight above them); with
    # projection walls most of it lies on the floor
    assert 0.3 < res["density"][2] < 0.6
    assert res["projection"][2] < 0.1
    # the first layer's kernel sum against the bulk 2-3 h above it: hydrostatic compression
    # makes the floor denser than that bulk by a few % (DDR at k = 1 compresses by about 16 %
    # over a 12 h column); the continuum half-space stands for the lattice's missing
    # neighbours to about 2 % (scripts/walls.py: 0.98 of the bulk at the same height). This
    # column measures 1.02; 4 % holds both effects.
    assert res["density"][1] == pytest.approx(1.0, abs=0.04)


def test_walls_push_along_the_normal_only():
    """Free slip: a block sliding along the floor keeps its total tangential momentum (the
    pairs conserve it, and the walls push along their normal only)."""
    s = spacing_at_rest(3.0, 1.0, 2, 1.0, 2.5)
    data = ddr_data(
        d=2,
        size=40.0,
        gravity=[0.0, -0.05],
        blocks=[
            {
                "fluid": "w",
                "min": [10.0, 0.0],
                "max": [10.0 + 12 * s, 8 * s],
                "spacing": s,
                "velocity": [0.1, 0.0],
            }
        ],
    )
    sim = Simulation(data, source="test")
    p0 = float(np.sum(sim.solver.v[:, 0]))
    sim.step(40)
    v = sim.solver.v
    assert float(np.sum(v[:, 0])) == pytest.approx(p0, rel=1e-9)
    # the floor acted: the bottom layer is within h of it all along (its push is along y)
    assert np.min(sim.solver.x[:, 1]) < 1.0


def test_walls_act_only_within_h():
    """A block farther than h from every side moves exactly as with projection walls."""
    a = Simulation(ddr_data(d=2, walls="projection"), source="test").step(5)
    b = Simulation(ddr_data(d=2, walls="density"), source="test").step(5)
    assert np.array_equal(a.frame()[0], b.frame()[0])
    assert np.array_equal(a.frame()[1], b.frame()[1])


def test_default_is_projection_with_the_plan_unchanged():
    data = ddr_data(d=2)
    data["domain"].pop("walls")
    sim = Simulation(data, source="test")
    assert sim.arrays.walls == "projection"
    assert all("M22" not in p.detail for p in sim.solver.plan)
    proj = ddr_data(d=2, walls="projection", gravity=[0.0, -0.05])
    data["simulation"]["gravity"] = [0.0, -0.05]
    a = Simulation(data, source="test").step(10)
    b = Simulation(proj, source="test").step(10)
    assert np.array_equal(a.frame()[0], b.frame()[0])
    sph = ddr_data(d=2)
    sph["simulation"] |= {"solver": "sph", "dt": 0.01}
    sph["domain"].pop("walls")
    names = [p.name for p in Simulation(sph, source="test").solver.plan]
    assert "wall density" not in names and "wall pressure" not in names


def test_parallel_order_runs_density_walls():
    data = column_data("density")
    data["simulation"]["order"] = "parallel"
    x = settle(data, 20.0)
    assert np.all(np.isfinite(x))


def test_bad_walls_value_and_mass_model():
    data = ddr_data(d=2, walls="particles")
    with pytest.raises(Exception, match="domain.walls"):
        scene_from_dict(data)
    data = ddr_data(d=2)
    data["ddr"]["particle_mass"] = "density"
    data["fluids"].append({"name": "oil", "rest_density": 3.0, "density": 1.0})
    data["blocks"].append({"fluid": "oil", "min": [2.0, 4.5], "max": [4.0, 5.5], "spacing": 0.5})
    with pytest.raises(InputError, match="domain.walls"):
        make_solver(build_arrays(scene_from_dict(data)), "ddr")
