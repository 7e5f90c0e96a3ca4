"""Eq. (9) density sampling: the parallel slab kernel against direct summation."""

from __future__ import annotations

import numpy as np
import pytest

from mfsim.extract.density import Grid, density_bruteforce, make_grid, sample_density


@pytest.mark.parametrize("dims", [2, 3])
def test_density_matches_bruteforce(dims):
    rng = np.random.default_rng(dims)
    h = 0.37
    grid = Grid(np.full(dims, -0.2), np.array([0.11, 0.13, 0.09][:dims]), (14, 11, 16)[:dims])
    lo = grid.origin - 0.5
    hi = grid.origin + grid.spacing * (np.array(grid.shape) - 1) + 0.5
    pos = rng.uniform(lo, hi, (300, dims))  # some outside the grid, some within h of its edge
    lab = rng.integers(0, 3, 300)
    fast = sample_density(pos.astype(np.float32), lab, 3, h, grid)
    slow = density_bruteforce(pos.astype(np.float32), lab, 3, h, grid)
    assert fast.shape == grid.shape + (3,)
    assert np.max(np.abs(fast - slow)) < 1e-5
    assert slow.max() > 1.0  # the test exercised overlapping kernels


def test_single_particle_profile():
    grid = Grid(np.zeros(3), np.full(3, 0.25), (9, 9, 9))
    d = sample_density(np.array([[1.0, 1.0, 1.0]]), np.array([0]), 1, 1.0, grid)[..., 0]
    assert d[4, 4, 4] == pytest.approx(1.0)  # (1 - 0)^2, square root
    assert d[5, 4, 4] == pytest.approx(0.75)  # r = h/4: sqrt((3/4)^2)
    assert d[8, 4, 4] == 0.0 and d[0, 0, 0] == 0.0  # r >= h


def test_make_grid_pads_an_empty_layer():
    g = make_grid([0, 0, 0], [2, 1, 1], 0.3, spacing=0.1)
    top = g.origin + g.spacing * (np.array(g.shape) - 1)
    assert np.all(g.origin <= -0.3 - 0.1 + 1e-9) and np.all(
        top >= np.array([2, 1, 1]) + 0.4 - 1e-9
    )
    g = make_grid([0, 0], [2, 1], 0.3, resolution=[40, 20])
    assert g.cells == (40, 20)
