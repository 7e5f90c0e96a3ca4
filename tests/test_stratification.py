"""Unstable stratification (mfsim.validation.stratification, scripts/stratification.py).

* a small 2D case, mass-density ratio 10 in the mass model, heavy seeded on top of light: it
  turns over, the heavy fluid ends below, the interface near the height the volumes give and
  no heavy fluid left in the light layer;
* the measurements on a hand-made state (trapped particles counted as defined);
* the scene: equal seeded volumes, the weight ratio each model gives, the unit model's limit.
"""

from __future__ import annotations

import numpy as np
import pytest

from mfsim.scene.calibrate import spacing_at_rest
from mfsim.validation import stratification as S


def test_heavy_on_top_turns_over_in_the_mass_model():
    # 8 h x 8 h, 324 particles, 30 free-fall times; dt 0.1 is about half the largest stable
    # dt of this scene (0.18 by the study's bisection), so the run is not at the edge
    data = S.at_dt(S.scene(10.0, "density", d=2, width=8.0, depth=8.0), 0.1)
    run, out = S.run(data)
    assert run.failed is None
    assert out["heavy_on_top_at_start"]
    # the order in every sample of the last 20 % of the run, by mean heights
    assert out["heavy_below"], out
    assert out["heavy_mean_height"] < out["light_mean_height"] - 0.25 * out["depth"]
    # DDR at k = 1 is compressible: this run's whole column settles 15-20 % of its depth under
    # the seeded one (free surface), as the hydrostatic validation cases do; the heavy layer's
    # share of it puts the interface about 4 % of the depth low. 10 % is that with margin;
    # an interface that did not form (no turnover) is nan and fails.
    assert abs(out["interface_error"]) <= 0.10, out
    assert -0.25 <= out["free_surface_error"] <= 0.0, out
    # a heavy particle left in the light layer would sink: none should be there at the end
    # (1 %: a few in transit)
    assert out["trapped_heavy"] <= 0.01, out
    assert out["residual_speed"] < 0.05, out  # settled: well under sqrt(g H)


def test_measure_counts_trapped_particles():
    """Two lattice layers, heavy (label 0) below y = 4 and light above, with three light
    particles moved to the floor's middle and one heavy one to the top: four trapped, three of
    them on the floor (at a wall)."""
    data = S.scene(10.0, "density", d=2, width=8.0, depth=8.0)
    s = 0.4
    xs, ys = np.meshgrid(np.arange(0.2, 8.0, s), np.arange(0.2, 8.0, s), indexing="ij")
    x = np.stack([xs.ravel(), ys.ravel()], axis=1)
    labels = np.where(x[:, 1] < 4.0, S.HEAVY, S.LIGHT).astype(np.int32)
    light = np.flatnonzero(labels == S.LIGHT)
    x[light[:3]] = [[3.0, 0.1], [4.0, 0.1], [5.0, 0.1]]
    heavy = np.flatnonzero(labels == S.HEAVY)
    x[heavy[0]] = [4.1, 7.9]
    out = S.measure(x, labels, data)
    assert out["heavy_below"]
    assert out["interface"] == pytest.approx(4.0, abs=0.25)  # the profile's bin
    assert out["trapped"] == pytest.approx(4 / len(x))
    assert out["trapped_light"] == pytest.approx(3 / len(light))
    assert out["trapped_heavy"] == pytest.approx(1 / len(heavy))
    assert out["trapped_at_wall"] == pytest.approx(3 / len(x))


def test_scene_volumes_and_weight_ratios():
    from mfsim.config import scene_from_dict
    from mfsim.scene import build_arrays

    d = S.scene(100.0, "density", d=2, width=8.0, depth=8.0)
    arrays = build_arrays(scene_from_dict(d))
    y_ref, depth = S.reference(d, arrays.labels)
    assert y_ref == pytest.approx(0.5 * depth)  # one lattice, equal blocks: equal volumes
    assert S.effective_ratio(d) == pytest.approx(100.0)
    top = arrays.positions[arrays.labels == S.HEAVY, 1].min()
    assert top > arrays.positions[arrays.labels == S.LIGHT, 1].max()  # heavy seeded on top
    # the paper's model: rest densities 3 and 1.5, weight per volume n rho0 / rho0_ref
    u = S.scene(2.0, "unit", d=2, width=8.0, depth=8.0)
    s_h, s_l = (spacing_at_rest(r, 1.0, 2, S.K, S.K_NEAR) for r in (3.0, 1.5))
    assert S.effective_ratio(u) == pytest.approx(2.0 * (s_l / s_h) ** 2)
    with pytest.raises(S.Unrepresentable, match="light fluid"):
        S.scene(1000.0, "unit", d=2)
