"""Surface tension, measured (mfsim.validation.tension, docs/surface_tension.md): the pressure
of docs/method.md (M21) against a hydrostatic column's known answer, and Laplace's law's sign
and 1/R scaling on two small 2D drops."""

from __future__ import annotations

import math

import numpy as np
import pytest

from mfsim.validation import tension as T


def test_column_stress_is_the_weight_above():
    """A settled 2D column: the vertical normal stress (M21) at each height equals the weight
    above per unit width, to 5 %. The residual at the shipped dt = 0.2 is about 2 % (the
    sweep moves particles while their pairs exchange momentum, a term of order dt^2 that the
    replay books at the positions of the moment; 0.4 % at dt = 0.1); the tolerance leaves room
    for the sampling of this short run. Evaluating the pair forces on the end-of-step positions
    instead (no replay) gives about 0.8, far outside it. (Two fluids, one of them empty: the
    multi-fluid kernels the drop tests compile anyway.)"""
    c = T.hydrostatic_column(
        2, 0.2, width=6.0, depth=6.0, t_settle=70.0, t_avg=20.0, empty_fluid=True
    )
    ratio = np.asarray(c.p_yy) / np.asarray(c.weight)
    assert len(ratio) >= 1
    assert np.all(np.abs(ratio - 1.0) < 0.05), ratio
    assert np.all(np.asarray(c.p_yy_formula) / np.asarray(c.weight) < 0.9)


def test_replay_is_the_step():
    """measured_step advances the simulation exactly as a plain step does (it checks its
    replays against the solver itself), in both particle orders, with every DDR pass."""
    from mfsim.simulation import Simulation

    scene = T.drop_scene(T.Fluid(interface_strength=0.3), 2.0, "interface", 0.2, seed=3)
    for order in ("parallel", "sequential"):
        scene["simulation"]["order"] = order
        a, b = Simulation(scene), Simulation(scene)
        for _ in range(5):
            a.step()
            b.step()
        kin, wv = T.measured_step(a)
        b.step()
        assert np.array_equal(a.frame()[0], b.frame()[0])
        assert np.array_equal(a.frame()[1], b.frame()[1])
        assert kin.shape == wv.shape == (a.arrays.n, 2)
        assert np.all(np.isfinite(wv))


def test_laplace_sign_and_inverse_radius():
    """Two drops of one fluid inside another (2D, k_interface 0.3), R = 4 h and 8 h: the
    pressure is higher inside, and the jump halves when R doubles. Tolerance: the ratio
    Delta p(4) / Delta p(8) must be within 35 % of R_eq(8) / R_eq(4) (about 1.97). A settled
    drop is an amorphous solid whose frozen structure scatters Delta p by about 10 % from seed
    to seed (docs/surface_tension.md), so one seed per radius scatters the ratio by about
    15 %; 35 % is over two of those, and still rules out 1 / R^2 (a ratio of 4) and no radius
    dependence (a ratio of 1)."""
    fluid = T.Fluid(interface_strength=0.3)
    runs = {
        R: T.measure_drop(fluid, R, "interface", 0.2, 0, t_damp=20.0, t_skip=5.0, t_avg=15.0)
        for R in (4.0, 8.0)
    }
    for r in runs.values():
        assert r.failed is None
        assert r.dp > 0.0, r
        assert r.p_in > r.p_out
    ratio = runs[4.0].dp / runs[8.0].dp
    expect = runs[8.0].r_eq / runs[4.0].r_eq
    assert abs(ratio / expect - 1.0) < 0.35, (ratio, expect)


def test_fit_sigma_recovers_a_law():
    """fit_sigma on exact Laplace data returns its sigma, in 2D and 3D, and a chi^2 of 0."""
    R = np.array([3.0, 4.0, 6.0, 8.0])
    for d in (2, 3):
        dp = (d - 1) * 0.25 / R
        sigma, unc, chi2 = T.fit_sigma(R, dp, 0.01 * dp, d)
        assert sigma == pytest.approx(0.25, rel=1e-12)
        assert chi2 == pytest.approx(0.0, abs=1e-18)
        assert unc > 0.0


def test_mode2_frequencies():
    """mode2_omega: Rayleigh's cylinder, omega^2 = 6 sigma / ((rho_i + rho_o) R^3), and
    Lamb's sphere, omega^2 = 24 sigma / ((3 rho_i + 2 rho_o) R^3) (8 sigma / (rho R^3) in empty
    space)."""
    assert T.mode2_omega(2.0, 3.0, 5.0, 0.0, 2) == pytest.approx(math.sqrt(12.0 / (5.0 * 27.0)))
    assert T.mode2_omega(2.0, 3.0, 5.0, 4.0, 2) == pytest.approx(math.sqrt(12.0 / (9.0 * 27.0)))
    assert T.mode2_omega(2.0, 3.0, 5.0, 0.0, 3) == pytest.approx(math.sqrt(16.0 / (5.0 * 27.0)))
    assert T.mode2_omega(2.0, 3.0, 5.0, 4.0, 3) == pytest.approx(math.sqrt(48.0 / (23.0 * 27.0)))


def test_mode2_displacement_keeps_volume_and_contact():
    """The n = 2 deformation: inside, radius(theta) = R (1 + eps cos 2 theta) at the surface
    to first order, with no change of area (2D) or volume (3D); outside, the radial
    displacement matches the inner one at r = R, and the field is divergence-free."""
    rng = np.random.default_rng(1)
    R, eps = 4.0, 0.01
    for d in (2, 3):
        u = rng.normal(size=(200, d))
        u /= np.linalg.norm(u, axis=1)[:, None]
        at = R * u
        cos = u[:, 0] if d == 2 else u[:, -1]
        shape = np.cos(2 * np.arccos(cos)) if d == 2 else 0.5 * (3 * cos**2 - 1)
        for inside in (True, False):
            disp = T.mode2_displacement(at, np.full(200, inside), R, eps)
            radial = np.einsum("ij,ij->i", disp, u)
            assert np.allclose(radial, eps * R * shape, atol=2 * eps**2 * R)
        # outside: divergence by central differences at points beyond R
        p = (R + 1.0 + rng.random((50, 1))) * u[:50]
        div = np.zeros(50)
        for a in range(d):
            e = np.zeros(d)
            e[a] = 1e-4
            out = np.zeros(50, dtype=bool)
            div += (
                T.mode2_displacement(p + e, out, R, eps)[:, a]
                - T.mode2_displacement(p - e, out, R, eps)[:, a]
            ) / 2e-4
        assert np.max(np.abs(div)) < 1e-6
        # inside: the linear map's determinant is 1
        m = T.mode2_displacement(np.eye(d), np.ones(d, dtype=bool), R, eps) + np.eye(d)
        assert np.linalg.det(m) == pytest.approx(1.0, abs=1e-12)


def test_damped_cosine_fit():
    """fit_damped_cosine recovers omega and gamma of a noisy damped oscillation about a drift."""
    rng = np.random.default_rng(0)
    t = np.linspace(0.0, 300.0, 301)
    q = 1.0 + 0.002 * t + 3.0 * np.exp(-0.004 * t) * np.cos(0.07 * t + 0.3)
    f = T.fit_damped_cosine(t, q + 0.01 * rng.normal(size=t.shape), 0.05)
    assert f["omega"] == pytest.approx(0.07, rel=1e-3)
    assert f["gamma"] == pytest.approx(0.004, abs=2e-4)


def test_similarity_lookup():
    """effective_sigma finds a table row through the similarity of similarity_key: the same
    scene in lengths twice as large (h = 2, k, k_near, k_interface and the spacing doubled)
    has sigma scaled by h^(3 - d); parameters not in the table raise LookupError."""
    row = {
        "dims": 2,
        "surface": "interface",
        "tension": 1.0,
        "interface_strength": 0.3,
        "k": 1.0,
        "k_near": 2.5,
        "spacing": 0.4259,
        "h": 1.0,
        "dt": 0.2,
        "rest_density": 3.0,
        "sigma": 0.25,
        "uncertainty": 0.01,
    }
    saved = list(T.TABLE)
    try:
        T.TABLE[:] = [row]
        s, u = T.effective_sigma(1.0, 0.3, 1.0, 1.0, 2.5, 0.4259, 2, rest_density=3.0, run=False)
        assert (s, u) == (0.25, 0.01)
        s2, _ = T.effective_sigma(1.0, 0.6, 2.0, 2.0, 5.0, 0.8518, 2, rest_density=3.0, run=False)
        assert s2 == pytest.approx(0.25 * 2.0)
        with pytest.raises(LookupError):
            T.effective_sigma(1.0, 0.2, 1.0, 1.0, 2.5, 0.4259, 2, rest_density=3.0, run=False)
    finally:
        T.TABLE[:] = saved
