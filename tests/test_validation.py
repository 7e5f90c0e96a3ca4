"""Small versions of the validation cases and checks of the measurement helpers.

Each solver test runs a reduced scene (a few hundred to about a thousand 2D particles) and
checks a measured quantity against its analytic or experimental reference with a tolerance a
broken solver would not meet; none compares against stored results.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from mfsim.scene.calibrate import (
    lattice_density,
    lattice_sums,
    rest_density_at_rest,
    spacing_at_rest,
)
from mfsim.validation import cases as C
from mfsim.validation import measure as M
from mfsim.validation.sim import simulate
from mfsim.validation.units import UnitMap

NAMES = [
    "hydrostatic_two",
    "hydrostatic_three",
    "droplet_2d",
    "droplet_3d",
    "dam_break_2d",
    "rayleigh_taylor_2d",
    "bubble_rise_2d",
]


# ----------------------------------------------------------------- helpers (no solver)
def test_lattice_sums_match_calibrate():
    for d, s in ((2, 0.37), (3, 0.5)):
        assert lattice_sums(s, 1.0, d)["rho"] == pytest.approx(lattice_density(s, 1.0, d))


def test_rest_density_at_rest_inverts():
    for d in (2, 3):
        for rho in (1.2, 2.0, 3.0):
            s = spacing_at_rest(rho, 1.0, d, 1.0, 2.5)
            assert rest_density_at_rest(s, 1.0, d, 1.0, 2.5) == pytest.approx(rho, rel=1e-6)
    # the near term always raises the at-rest density above the plain lattice sum
    assert rest_density_at_rest(0.37, 1.0, 2, 1.0, 2.5) > lattice_density(0.37, 1.0, 2) + 1.0
    # no near pressure: the lattice sum is the rest density
    assert rest_density_at_rest(0.4, 1.0, 2, 1.0, 0.0) == pytest.approx(lattice_density(0.4, 1, 2))


def test_unit_map():
    u = UnitMap(length=0.01, g_scene=0.05, g_phys=9.81, density=1000.0, spacing=0.5, d=3)
    assert u.time == pytest.approx(math.sqrt(0.05 * 0.01 / 9.81))
    assert u.particle_mass == pytest.approx(1000.0 * 0.005**3)
    assert u.fluid_density(1.0) == pytest.approx(125.0)


def test_shipped_validation_scenes_use_at_rest_spacings():
    for name in NAMES:
        assert C.check_spacings(C.load(name)) == [], name


def test_measures_on_shapes():
    g = np.linspace(-1, 1, 41)
    sq = np.stack(np.meshgrid(g, g), -1).reshape(-1, 2)
    disc = sq[np.einsum("ij,ij->i", sq, sq) <= 1.0]
    assert M.roundness(disc) > 0.93
    assert M.roundness(sq) < 0.8
    assert M.equivalent_radius(disc) == pytest.approx(1.0, rel=0.03)
    # interface heights of a synthetic two-layer stack with a free surface at 3
    xs = np.stack(np.meshgrid(np.arange(0.05, 4, 0.1), np.arange(0.05, 3, 0.1)), -1).reshape(-1, 2)
    lab = (xs[:, 1] > 1.0).astype(int)
    h = M.interface_heights(xs, lab, [0, 1], 0.0, 5.0, bin_size=0.1)
    assert h[0] == pytest.approx(1.0, abs=0.1) and h[1] == pytest.approx(3.0, abs=0.1)
    t = np.linspace(0, 10, 21)
    rate, n = M.growth_rate(t, 0.1 * np.exp(0.3 * t), 0.2, 5.0)
    assert rate == pytest.approx(0.3, rel=1e-6) and n >= 3
    # a cos mode of a heavy layer's lower edge
    W = 10.0
    pts = np.stack(np.meshgrid(np.arange(0.05, W, 0.1), np.arange(0, 4, 0.1)), -1).reshape(-1, 2)
    heavy = pts[:, 1] >= 2.0 - 0.5 * np.cos(np.pi * pts[:, 0] / W)
    assert M.mode_amplitude(pts, heavy, 2 * W, 0.0, W) == pytest.approx(0.5, abs=0.1)


# ----------------------------------------------------------------- calibration, with the solver
def _free_block(rho0: float, spacing: float, steps: int = 150) -> float:
    """Radius ratio (second moment, final / initial) of a free 2D square block, zero gravity."""
    data = {
        "simulation": {"dimensions": 2, "dt": 0.2, "steps": steps, "gravity": [0.0, 0.0]},
        "ddr": {"stiffness": 1.0, "near_stiffness": 2.5},
        "domain": {"min": [0.0, 0.0], "max": [30.0, 30.0]},
        "fluids": [
            {"name": "w", "rest_density": rho0, "viscosity": 0.3, "quadratic_viscosity": 0.1}
        ],
        "blocks": [{"fluid": "w", "min": [12.0, 12.0], "max": [18.0, 18.0], "spacing": spacing}],
    }
    run = simulate(data, every=steps)
    return M.equivalent_radius(run.snapshots[-1].x) / M.equivalent_radius(run.snapshots[0].x)


def test_at_rest_calibration_keeps_a_block_at_rest():
    s = 0.4
    # a square that keeps its area rounds: second-moment radius ratio sqrt(6 / (2 pi)) = 0.977
    kept = _free_block(rest_density_at_rest(s, 1.0, 2, 1.0, 2.5), s)
    assert kept == pytest.approx(0.977, abs=0.02)
    # seeded at rest_density = lattice sum, the same block expands
    assert _free_block(lattice_density(s, 1.0, 2), s) > 1.1


# ----------------------------------------------------------------- small cases
def test_hydrostatic_two_small():
    r = C.hydrostatic("hydrostatic_two")  # 340 particles, 600 steps
    assert r.extra["ordered"]
    for row in r.rows:
        assert row.passed, row


def test_droplet_2d_small():
    r = C.droplet("droplet_2d", size=0.75)
    rows = {row.quantity.split(" (")[0]: row for row in r.rows}
    assert rows["radius"].passed, rows["radius"]
    # a 4.5 h square: rounds from about 0.7 to well above a square's 0.75
    assert rows["roundness"].measured > 0.8


def test_dam_break_small():
    r = C.dam_break(size=0.6)  # a = 6 h, 300-odd particles
    rows = {row.quantity[:3]: row for row in r.rows}
    assert rows["RMS"].measured < 0.35, rows["RMS"]
    Z = np.array(r.extra["Z"])
    assert Z[0] == pytest.approx(1.0, abs=0.05) and Z[-1] > 3.0
    assert np.all(np.diff(Z) > -0.05)  # the front only advances


def test_wrong_time_convention_is_worse():
    r = C.dam_break(size=0.6)
    rms = next(row.measured for row in r.rows if row.quantity.startswith("RMS"))
    assert r.extra["rms_alt_convention"] > 2 * rms


# ----------------------------------------------------------------- variants and their spread
def _case(measured, tol=0.1, note=""):
    row = C.Row("c", "q", measured, 1.0, measured - 1.0, "abs", tol, note=note)
    return C.CaseResult("c", [row], 10, 5, 1.0)


def test_combine_gives_mean_range_and_fails_if_any_run_fails():
    vs = C.VARIANTS[:3]
    ok = C.combine([_case(1.02), _case(0.96), _case(1.05)], vs)
    (row,) = ok.rows
    assert row.runs == 3 and row.passed
    assert row.measured == pytest.approx((1.02 + 0.96 + 1.05) / 3)
    assert row.error == pytest.approx(row.measured - 1.0)
    assert row.spread == (0.96, 1.05)
    assert row.worst == vs[2].label  # the largest |error|, 0.05
    # the mean (1.03) is inside the tolerance, but one run is not: the row fails
    bad = C.combine([_case(1.02), _case(0.96), _case(1.11)], vs)
    assert bad.rows[0].error == pytest.approx(0.03) and not bad.rows[0].passed
    assert bad.rows[0].worst == vs[2].label


def test_combine_fails_a_row_a_blown_up_run_lacks():
    blown = C.CaseResult(
        "c", [C.Row("c", "run", float("nan"), None, float("nan"), "abs", 0.0)], 10, 1, 1.0
    )
    blown.rows[0].note = "blew up: step 3"
    r = C.combine([_case(1.0), blown], C.VARIANTS[:2])
    assert r.rows[0].passed is False
    assert C.VARIANTS[1].label in r.rows[0].worst and "blew up" in r.rows[0].note


def test_every_tolerance_has_a_basis():
    tols = [t for v in C.TOL.values() for t in (v.values() if isinstance(v, dict) else [v])]
    kinds = {"experiment", "convergence", "limit", "regression"}
    assert tols and all(t.kind in kinds and len(t.reason) > 20 for t in tols)
    row = C.Row("c", "q", 1.0, 1.0, 0.0, "abs", C.TOL["dam_rms"])
    assert row.tolerance == 0.3 and row.basis.startswith("convergence: ") and row.passed


def test_variant_sets_order_and_offsets():
    from mfsim.validation.sim import Variant, jitter_positions, variant

    data = C.load("hydrostatic_two")
    with variant(Variant(order="sequential", seed=1)):
        run = simulate(data, every=1, steps=1)
    plain = simulate(data, every=1, steps=1)
    x0, x1 = run.snapshots[0].x, plain.snapshots[0].x
    s = min(b["spacing"] for b in data["blocks"])
    d = np.abs(x0 - x1)
    # every particle moved off its site, by at most the offset of the widest spacing
    assert np.all(d.max(axis=1) > 0) and d.max() <= C.SEED_JITTER * 0.6 + 1e-12
    assert d.max() > 0.5 * C.SEED_JITTER * s
    # the same seed gives the same offsets; another seed others
    a = C.scaled(data, 1.0)
    from mfsim.config import scene_from_dict
    from mfsim.scene.build import build_arrays

    arrs = [build_arrays(scene_from_dict(a)) for _ in range(3)]
    for arr, seed in zip(arrs, (1, 1, 2)):
        jitter_positions(arr, a, seed, C.SEED_JITTER)
    assert np.array_equal(arrs[0].positions, arrs[1].positions)
    assert not np.array_equal(arrs[0].positions, arrs[2].positions)
    lo, hi = arrs[2].domain_min, arrs[2].domain_max
    assert np.all(arrs[2].positions > lo) and np.all(arrs[2].positions < hi)
