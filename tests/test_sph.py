"""The MSKG05 SPH baseline: kernel normalisation, hand-computed pairs, a brute-force oracle of
every force, momentum conservation, a rest lattice, the plan, [sph] validation, walls."""

import math

import numpy as np
import pytest

from mfsim.config import scene_from_dict
from mfsim.errors import InputError
from mfsim.scene import build_arrays
from mfsim.solvers import SOLVERS, make_solver
from mfsim.solvers import sph_kernels as K
from mfsim.solvers.sph import SPHSolver


def lattice(d, s, k):
    r = s * np.arange(-k, k + 1)
    return np.stack(np.meshgrid(*([r] * d), indexing="ij"), axis=-1).reshape(-1, d)


# ------------------------------------------------------------ kernels, on a fine lattice
@pytest.mark.parametrize("d", [2, 3])
def test_kernel_normalisation_on_a_lattice(d):
    """sum_j V W_poly6 = 1; sum_j V (x_j - x_i) (x) grad W = I for poly6 and spiky;
    sum_j V lap W_poly6 = 0 and sum_j V r^2 lap W = 2d for poly6 and the viscosity kernel."""
    h = 1.0
    s = 0.05 if d == 2 else 0.1
    y = lattice(d, s, int(h / s) + 1)  # x_j - x_i with x_i at the origin
    r = np.linalg.norm(y, axis=1)
    y, r = y[r < h], r[r < h]
    V = s**d
    c_poly, c_pgrad, c_plap, la, lb, c_spiky, c_visc = K.kernel_constants(d, h)
    u = h * h - r * r
    assert V * np.sum(c_poly * u**3) == pytest.approx(1.0, abs=2e-3)
    # gradients with respect to x_i, at r_vec = x_i - x_j = -y
    grad_poly = -c_pgrad * (u**2)[:, None] * (-y)
    nz = r > 0
    grad_spiky = np.zeros_like(y)
    grad_spiky[nz] = -c_spiky * ((h - r[nz]) ** 2 / r[nz])[:, None] * (-y[nz])
    for g in (grad_poly, grad_spiky):
        np.testing.assert_allclose(V * y.T @ g, np.eye(d), atol=1e-2)
    lap_poly = -c_plap * u * (la * h * h - lb * r * r)
    assert V * np.sum(lap_poly) == pytest.approx(
        0.0, abs=2e-3 * V * np.sum(np.abs(lap_poly)) + 0.03
    )
    assert V * np.sum(r**2 * lap_poly) == pytest.approx(2 * d, rel=1e-2)
    assert V * np.sum(r**2 * c_visc * (h - r)) == pytest.approx(2 * d, rel=1e-2)
    # the 2D trap: the spiky value constant 10/(pi h^5) in the gradient is 3x too weak
    if d == 2:
        wrong = 10.0 / (math.pi * h**5)
        assert abs(V * np.sum(r * wrong * (h - r) ** 2) - d) > 1.0


@pytest.mark.parametrize("d", [2, 3])
def test_lattice_sum_used_for_masses(d):
    c_poly = K.kernel_constants(d, 1.0)[0]
    for s in (0.5, 1 / 3):
        pts = lattice(d, s, 4)
        r2 = np.einsum("ij,ij->i", pts, pts)
        brute = np.sum(c_poly * np.clip(1.0 - r2, 0.0, None) ** 3)
        assert K.lattice_poly6_sum(s, 1.0, d, c_poly) == pytest.approx(brute, rel=1e-12)
        assert K.lattice_poly6_sum(s, 1.0, d, c_poly) * s**d == pytest.approx(1.0, abs=0.02)


# ------------------------------------------------------------ scenes
def sph_scene(
    d=2, sph=None, blocks=None, fluids=None, gravity=None, lo=-50.0, hi=50.0, dt=0.01, **sim
):
    data = {
        "simulation": {
            "solver": "sph",
            "dimensions": d,
            "dt": dt,
            "kernel_radius": 1.0,
            "gravity": gravity if gravity is not None else [0.0] * d,
            "seed": 2,
            **sim,
        },
        "sph": sph or {},
        "domain": {"min": [lo] * d, "max": [hi] * d},
        "fluids": fluids or [{"name": "w", "rest_density": 2.0}],
        "blocks": blocks or [{"fluid": "w", "min": [0.0] * d, "max": [2.0] * d, "spacing": 0.5}],
    }
    return scene_from_dict(data, "test")


def solver_for(**kw) -> SPHSolver:
    return make_solver(build_arrays(sph_scene(**kw)), "sph")


# ------------------------------------------------------------ two particles by hand
def test_two_particle_pair_forces_by_hand():
    """Density, pressure and viscosity of one pair in 2D, from the paper's formulas written out."""
    sc = sph_scene(
        d=2,
        sph={"stiffness": 7.0, "viscosity": 0.3, "particle_mass": "spacing"},
        blocks=[
            {
                "fluid": "w",
                "min": [0.0, 0.0],
                "max": [1.2, 0.5],
                "spacing": 0.6,
                "velocity": [0.0, 0.0],
            }
        ],
    )
    s = make_solver(build_arrays(sc), "sph")
    assert s.x.shape == (2, 2)
    s.v[:] = [[0.1, -0.2], [-0.3, 0.05]]
    m = 2.0 * 0.6**2  # rho0 spacing^2
    r = 0.6
    poly = lambda q: 4.0 / (math.pi) * (1.0 - q * q) ** 3  # noqa: E731  (h = 1)
    rho = m * poly(0.0) + m * poly(r)
    p = 7.0 * (rho - 2.0)
    V = m / rho
    # f_0 = -V p grad W_spiky(x_0 - x_1), grad W_spiky = -30/pi (h - r)^2 (x_0 - x_1)/r
    f_p0 = V * p * 30.0 / math.pi * (1.0 - r) ** 2 * np.array([-1.0, 0.0])
    f_v0 = V * 0.3 * 40.0 / math.pi * (1.0 - r) * (s.v[1] - s.v[0])
    v0 = s.v.copy()
    for ps in s.plan:
        if ps.name in ("neighbours", "density", "pressure", "viscosity"):
            ps.run()
    np.testing.assert_allclose(s.rho, [rho, rho], rtol=1e-13)
    np.testing.assert_allclose(s.p, [p, p], rtol=1e-12)
    np.testing.assert_allclose(s.f[0], f_p0 + f_v0, rtol=1e-12, atol=1e-14)
    np.testing.assert_allclose(s.f[1], -(f_p0 + f_v0), rtol=1e-12, atol=1e-14)
    assert p < 0 and f_p0[0] > 0  # an isolated pair is under-dense: unclamped p attracts
    # and the rest of the step: symplectic Euler
    x0 = s.x.copy()
    s.plan[-2].run()
    v1 = v0 + 0.01 * s.f / rho
    np.testing.assert_allclose(s.v, v1, rtol=1e-13)
    np.testing.assert_allclose(s.x, x0 + 0.01 * v1, rtol=1e-13)


# ------------------------------------------------------------ brute-force oracle
def oracle_forces(x, v, lab, mass, rho0, mu, sig_s, sig_i, k, thr, h, variant):
    """MSKG05 eqs. (2), (5), (7), (9), (11), (12) with O(n^2) numpy (pair colour fields)."""
    n, d = x.shape
    c_poly, c_pgrad, c_plap, la, lb, c_spiky, c_visc = K.kernel_constants(d, h)
    rv = x[:, None, :] - x[None, :, :]  # r_vec_ij = x_i - x_j
    r2 = np.einsum("ijk,ijk->ij", rv, rv)
    r = np.sqrt(r2)
    near = r2 < h * h
    u = np.where(near, h * h - r2, 0.0)
    W = c_poly * u**3
    m = mass[lab]
    if variant == "mass":
        rho = W @ m
        vol = m / rho
    else:
        delta = W.sum(axis=1)
        rho = m * delta
        vol = 1.0 / delta
    p = k * (rho - rho0[lab])
    off = near & (r > 0)
    rs = np.where(off, r, 1.0)
    gs = np.where(off, -c_spiky * (h - r) ** 2 / rs, 0.0)[:, :, None] * rv  # grad W_spiky
    f = -np.einsum("j,ij,ijk->ik", vol, 0.5 * (p[:, None] + p[None, :]), gs)
    lv = np.where(off, c_visc * (h - r), 0.0)
    mub = 0.5 * (mu[lab][:, None] + mu[lab][None, :])
    f += np.einsum("j,ij,ij,ijk->ik", vol, mub, lv, v[None, :, :] - v[:, None, :])
    gp = -c_pgrad * (u**2)[:, :, None] * rv  # grad W_poly6, zero on the diagonal
    lp = np.where(near, -c_plap * u * (la * h * h - lb * r2), 0.0)
    nf = sig_s.shape[0]
    G = np.stack([np.einsum("j,ijk->ik", vol * (lab == L), gp) for L in range(nf)], axis=1)
    Lp = np.stack([(lp * (vol * (lab == L))[None, :]).sum(axis=1) for L in range(nf)], axis=1)
    for i in range(n):
        a = lab[i]
        ns, ls = G[i].sum(axis=0), Lp[i].sum()
        if sig_s[a] > 0 and np.linalg.norm(ns) > thr:
            f[i] += -sig_s[a] * ls * ns / np.linalg.norm(ns)
        for b in range(nf):
            if b != a and sig_i[a, b] > 0:
                nab = 0.5 * (G[i, b] - G[i, a])
                lab_ = 0.5 * (Lp[i, b] - Lp[i, a])
                if np.linalg.norm(nab) > thr:
                    f[i] += -sig_i[a, b] * lab_ * nab / np.linalg.norm(nab)
    return rho, p, f


THREE = [
    {"name": "a", "rest_density": 3.0},
    {"name": "b", "rest_density": 1.0},
    {"name": "c", "rest_density": 2.0},
]


@pytest.mark.parametrize("d,variant", [(2, "mass"), (3, "number")])
def test_forces_match_brute_force_oracle(d, variant):
    sph = {
        "stiffness": 5.0,
        "density": variant,
        "viscosity": {"a": 0.4, "b": 0.1, "c": 0.2},
        "surface_tension": {"a": 0.3, "c": 0.1},
        "interface_tension": 0.2,
        "interface_pairs": [{"fluids": ["a", "c"], "tension": 0.5}],
        "normal_threshold": 0.05,
    }
    blocks = [
        {
            "fluid": "a",
            "min": [0.0] * d,
            "max": [2.0] * d,
            "spacing": 0.45,
            "jitter": 0.3,
            "velocity": [0.1, -0.2, 0.05][:d],
        },
        {"fluid": "b", "shape": "sphere", "center": [1.0] * d, "radius": 0.6, "spacing": 0.4},
        {
            "fluid": "c",
            "min": [0.0] * d,
            "max": [2.0, 0.6, 2.0][:d],
            "spacing": 0.4,
            "jitter": 0.2,
        },
    ]
    s = solver_for(d=d, sph=sph, blocks=blocks, fluids=THREE, gravity=[0.0, -0.1, 0.0][:d])
    assert set(s.active_terms) == {
        "density",
        "pressure",
        "viscosity",
        "tension",
        "gravity",
        "integrate",
        "walls",
    }
    assert len(set(s.labels.tolist())) == 3
    rng = np.random.default_rng(0)
    s.v[:] = rng.normal(0.0, 0.2, s.v.shape)
    for step in range(3):
        P = s.params
        rho, p, f = oracle_forces(
            s.x,
            s.v,
            s.labels,
            P.mass,
            P.rest_density,
            P.viscosity,
            P.surface_tension,
            P.interface_tension,
            P.stiffness,
            P.normal_threshold,
            1.0,
            variant,
        )
        x_before, v_before = s.x.copy(), s.v.copy()
        s.step()
        np.testing.assert_allclose(s.rho, rho, rtol=1e-12)
        np.testing.assert_allclose(s.p, p, rtol=1e-10, atol=1e-11)
        np.testing.assert_allclose(s.f, f, rtol=1e-9, atol=1e-10 * np.abs(f).max())
        g = P.gravity
        v_new = v_before + 0.01 * (f / rho[:, None] + g)
        np.testing.assert_allclose(s.v, v_new, rtol=1e-12, atol=1e-13)
        np.testing.assert_allclose(s.x, x_before + 0.01 * v_new, rtol=1e-12, atol=1e-13)
    assert np.abs(f).max() > 1e-2  # a case with real forces


# ------------------------------------------------------------ conservation and rest
def test_momentum_conserved_without_walls_and_tension():
    """Pressure and viscosity are pairwise antisymmetric: sum_i m_i v_i stays put (3D,
    two fluids of different mass, both density variants), while tension alone does not."""
    fl = [{"name": "a", "rest_density": 3.0}, {"name": "b", "rest_density": 1.0}]
    blocks = [
        {
            "fluid": "a",
            "min": [0.0] * 3,
            "max": [2.5] * 3,
            "spacing": 0.5,
            "jitter": 0.3,
            "velocity": [0.2, -0.1, 0.3],
        },
        {
            "fluid": "b",
            "shape": "sphere",
            "center": [1.25] * 3,
            "radius": 0.8,
            "spacing": 0.5,
            "velocity": [-0.3, 0.2, 0.0],
        },
    ]
    for variant in ("mass", "number"):
        s = solver_for(
            d=3,
            sph={"stiffness": 10.0, "viscosity": {"a": 0.5, "b": 0.2}, "density": variant},
            blocks=blocks,
            fluids=fl,
            dt=0.01,
        )
        assert "tension" not in s.active_terms and "gravity" not in s.active_terms
        p0 = s.momentum()
        for _ in range(30):
            s.step()
        assert np.abs(s.x).max() < 40
        np.testing.assert_allclose(s.momentum(), p0, rtol=0, atol=1e-12 * s.mass.sum())
        assert np.abs(s.v - s.arrays.velocities).max() > 1e-2
    s = solver_for(
        d=3, sph={"stiffness": 10.0, "interface_tension": 2.0}, blocks=blocks, fluids=fl, dt=0.01
    )
    p0 = s.momentum()
    for _ in range(5):
        s.step()
    assert np.abs(s.momentum() - p0).max() > 1e-8  # tension is not pairwise (MSKG05 sec. 4)


@pytest.mark.parametrize("d", [2, 3])
def test_rest_lattice_stays_at_rest(d):
    """A lattice seeded at rest density (particle_mass = "lattice"), no gravity: the bulk starts
    at rho0 exactly, the interior feels no force (symmetry), and nothing runs away."""
    side = 6.0
    s = solver_for(
        d=d,
        sph={"stiffness": 20.0, "particle_mass": "lattice", "viscosity": 0.5},
        blocks=[
            {
                "fluid": "w",
                "min": [0.0] * d,
                "max": [side] * d,
                "spacing": 0.5 if d == 3 else 1 / 3,
            }
        ],
        dt=0.01,
    )
    s.plan[0].run()
    s.plan[1].run()
    depth = np.min(np.minimum(s.x, side - s.x), axis=1)
    deep = depth > 1.0 + 1e-9
    assert deep.sum() > 8
    np.testing.assert_allclose(s.rho[deep], 2.0, rtol=1e-12)
    assert s.rho[~deep].min() < 1.9  # the surface is deficient (and so pulled in)
    s.step()
    # after one step only particles within 2h of the surface can feel it (density reaches h,
    # forces another h); deeper ones see a uniform pressure and a symmetric neighbourhood
    deeper = depth > 2.0 + 1e-9
    assert deeper.sum() > 4
    assert np.abs(s.v[deeper]).max() < 1e-11
    assert np.abs(s.v[~deeper]).max() > 1e-4
    for _ in range(49):
        s.step()
    # the free surface snaps inwards (corners most: a quarter kernel, p = k (rho - rho0) < 0,
    # not clamped), but nothing runs away and the kinetic energy stays small
    c = math.sqrt(20.0)
    assert np.all(np.isfinite(s.v)) and np.abs(s.v).max() < 0.25 * c
    assert np.sqrt(np.mean(np.einsum("ij,ij->i", s.v, s.v))) < 0.1 * c


# ------------------------------------------------------------ plan, registry, params
def test_plan_and_registry():
    assert SOLVERS["sph"] is SPHSolver
    s = solver_for()
    assert s.active_terms == ["density", "pressure", "integrate", "walls"]
    assert "eq. (2)" in s.describe()
    s = solver_for(sph={"density": "number", "surface_tension": 0.1}, gravity=[0.0, -1.0])
    assert s.active_terms == ["density", "pressure", "tension", "gravity", "integrate", "walls"]
    detail = {p.name: p.detail for p in s.plan}
    assert "Solenthaler" in detail["density"] and "surface eq. (12)" in detail["tension"]
    assert "interface" not in detail["tension"]
    # DDR arrays carry no [sph] arrays, and the SPH solver refuses them
    sc = sph_scene()
    ddr = sc.model_copy(deep=True)
    ddr.simulation.solver = "ddr"
    a = build_arrays(ddr)
    assert a.sph is None
    with pytest.raises(InputError):
        SPHSolver(a)


def test_sph_params_to_arrays():
    fl = [{"name": "water", "rest_density": 3.0}, {"name": "oil", "rest_density": 1.5}]
    blocks = [
        {"fluid": "water", "min": [0.0, 0.0], "max": [2.0, 2.0], "spacing": 0.5},
        {"fluid": "oil", "min": [3.0, 0.0], "max": [5.0, 2.0], "spacing": 0.4},
    ]
    sph = {
        "viscosity": {"water": 3.5},
        "surface_tension": 0.2,
        "interface_tension": 0.1,
        "rest_density": {"oil": 1.2},
        "normal_threshold": 0.3,
    }
    a = build_arrays(sph_scene(sph=sph, blocks=blocks, fluids=fl)).sph
    np.testing.assert_allclose(a.rest_density, [3.0, 1.2])
    np.testing.assert_allclose(a.spacing, [0.5, 0.4])
    np.testing.assert_allclose(a.mass, [3.0 * 0.25, 1.2 * 0.16])
    np.testing.assert_allclose(a.viscosity, [3.5, 0.0])
    np.testing.assert_allclose(a.surface_tension, [0.2, 0.2])
    np.testing.assert_allclose(a.interface_tension, [[0.0, 0.1], [0.1, 0.0]])
    assert a.normal_threshold == pytest.approx(0.3) and a.density == "mass"
    a = build_arrays(
        sph_scene(sph={"particle_mass": "lattice", "spacing": 0.4}, blocks=blocks, fluids=fl)
    ).sph
    c = K.kernel_constants(2, 1.0)[0]
    np.testing.assert_allclose(a.mass, np.array([3.0, 1.5]) / K.lattice_poly6_sum(0.4, 1.0, 2, c))


@pytest.mark.parametrize(
    "sph,needle",
    [
        ({"viscosity": {"sand": 1.0}}, 'sph.viscosity.sand: unknown fluid "sand"'),
        ({"rest_density": {"w": -1.0}}, "sph.rest_density.w"),
        (
            {"interface_pairs": [{"fluids": ["w", "x"], "tension": 1.0}]},
            'sph.interface_pairs[0].fluids: unknown fluid "x"',
        ),
        ({"interface_pairs": [{"fluids": ["w", "w"], "tension": 1.0}]}, "two different fluids"),
        ({"density": "volume"}, "sph.density"),
        ({"stiffness": 0.0}, "sph.stiffness"),
        ({"wall_restitution": 1.5}, "sph.wall_restitution"),
        ({"stifness": 1.0}, "sph.stifness: unknown key"),
    ],
)
def test_bad_sph_values_are_one_line_errors(sph, needle):
    with pytest.raises(InputError) as e:
        sph_scene(sph=sph)
    assert needle in str(e.value) and "\n" not in str(e.value)


def test_walls_project_and_reflect():
    x = np.array([[-0.1, 0.5], [0.5, 1.2], [0.5, 0.5]])
    v = np.array([[-1.0, 0.3], [0.2, 2.0], [-1.0, 1.0]])
    K.box_walls(x, v, np.zeros(2), np.ones(2), 0.5)
    np.testing.assert_allclose(x, [[0.0, 0.5], [0.5, 1.0], [0.5, 0.5]])
    np.testing.assert_allclose(v, [[0.5, 0.3], [0.2, -1.0], [-1.0, 1.0]])


def test_mfsim_run_writes_sph_frames(tmp_path):
    """The driver runs the SPH solver on a scene file's dict and writes the usual HDF5 frames."""
    from mfsim.driver import run_scene
    from mfsim.io import open_run

    sc = sph_scene(
        sph={"stiffness": 20.0, "viscosity": 0.3}, gravity=[0.0, -0.05], lo=0.0, hi=4.0, steps=6
    )
    sc.output.every = 3
    res = run_scene(sc, tmp_path / "sph.h5", progress=False)
    assert res.frames == 3
    with open_run(tmp_path / "sph.h5") as run:
        assert run.n_frames == 3 and run.status == "complete"
        last = run.frame(2)
        assert last.step == 6 and last.positions.shape == (res.n_particles, 2)
        assert run.scene["simulation"]["solver"] == "sph"
