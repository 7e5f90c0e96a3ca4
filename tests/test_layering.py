"""Layering: fluids of different weight end in their own height bands (docs/layering.md)."""

from __future__ import annotations

import tomllib
from pathlib import Path

import numpy as np
import pytest

from mfsim.validation import layering as L

ROOT = Path(__file__).resolve().parents[1]


def test_layered_fraction_tells_layers_from_columns():
    # 2 x 200 particles on a 20 x 20 grid: flat layers, then the same two fluids side by side
    g = np.stack(np.meshgrid(np.arange(20.0), np.arange(20.0), indexing="ij"), -1).reshape(-1, 2)
    layers = np.where(g[:, 1] < 10, L.HEAVY, L.LIGHT)
    columns = np.where(g[:, 0] < 10, L.HEAVY, L.LIGHT)
    assert L.layered_fraction(g[:, 1], layers, [L.HEAVY, L.LIGHT]).tolist() == [1.0, 1.0]
    # side by side, each column's lower half is in the band of the fluid that should be below
    side = L.layered_fraction(g[:, 1], columns, [L.HEAVY, L.LIGHT])
    assert np.allclose(side, 0.5)
    # upside down: nothing in its band
    upside = L.layered_fraction(g[:, 1], 1 - layers, [L.HEAVY, L.LIGHT])
    assert upside.tolist() == [0.0, 0.0]
    # the slack keeps a rough interface (one row swapped across it) in its band
    rough = layers.copy()
    rough[(g[:, 1] == 9) & (g[:, 0] < 10)] = L.LIGHT
    rough[(g[:, 1] == 10) & (g[:, 0] < 10)] = L.HEAVY
    assert L.layered_fraction(g[:, 1], rough, [L.HEAVY, L.LIGHT], slack=1.0).tolist() == [1, 1]
    assert L.layered_fraction(g[:, 1], rough, [L.HEAVY, L.LIGHT])[0] == pytest.approx(0.95)


@pytest.mark.slow
def test_three_fluids_ends_in_layers():
    """The shipped scene ends with every fluid in its own band away from the walls; at the
    400 steps it used to run the mid and light fluids stood side by side (0.85 and 0.83)."""
    data = tomllib.loads((ROOT / "configs" / "three_fluids.toml").read_text())
    data.pop("output", None)
    n = data["simulation"]["steps"]
    _, out = L.three_fluids_run(data, every=n // 4)
    assert out["failed"] is None
    # 0.9: an interface is rough by about a particle layer, and the mid layer is 3 h thick
    # (measured at the end: 1.00 / 0.99 / 0.97)
    assert min(out["interior"][-1]) >= L.LAYERED, out["interior"][-1]
    # what is left out of its band is mostly the wall films: particles pressed on a wall
    # (measured: 73 % of them lie on a wall); half of it leaves room for the film to shrink
    assert out["out_on_wall"] >= 0.5 * out["out_of_band"], out


@pytest.mark.parametrize("model", ["density", "unit"])
@pytest.mark.parametrize("ratio", [1.5, 2.0])
def test_overturn_completes(model, ratio):
    """Heavy seeded over light with a cosine interface turns over completely away from the
    walls, in both mass models (measured: layered by t = 80-100, 1.00 / 1.00 at the end)."""
    data = L.overturn_scene(ratio, model, width=12.0, depth=12.0, t_end=200.0)
    s = L.overturn_summary(L.run_overturn(data, amp=1.0, every_time=10.0))
    assert s["failed"] is None
    assert s["time_to_layer"] < 200.0, s["interior_end"]
    # 0.95: one particle in twenty may still sit on the rough interface's wrong side
    assert min(s["interior_end"]) >= 0.95, s["interior_end"]


@pytest.mark.slow
@pytest.mark.xfail(
    strict=True,
    reason="the sweep-direction bias of Gauss-Seidel relaxation tilts a flat interface "
    "(docs/layering.md): -1.9 h across 14 h in the parallel order",
)
def test_flat_interface_stays_flat():
    data = L.overturn_scene(1.25, "density", width=24.0, depth=12.0, t_end=150.0)
    s = L.overturn_summary(L.run_tilted(data, slope=0.0, every_time=20.0))
    assert s["failed"] is None
    # half a kernel radius over the 14.4 h between the measuring strips: two lattice rows,
    # the resolution of the interface heights
    assert abs(s["tilt_late"]) < 0.5, s["tilt"]
