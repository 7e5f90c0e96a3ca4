"""Eq. (9) density sampling: the parallel slab kernel against direct summation."""

from __future__ import annotations

import numba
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


@pytest.mark.parametrize("cells_per_h", [1.3, 4.0, 9.5])
def test_vector_density_equals_plain_kernel(cells_per_h):
    """The windowed vector kernel gives the serial reference's float32 sums bit for bit, on
    one thread and on all, for windows shorter than a kernel row and for rows needing
    several windows (9.5 cells per h: 20 vertices across)."""
    rng = np.random.default_rng(int(cells_per_h * 10))
    h = 0.2
    grid = make_grid(np.zeros(3), np.array([1.0, 0.7, 0.9]), h, spacing=h / cells_per_h)
    lo = grid.origin
    hi = grid.origin + grid.spacing * (np.array(grid.shape) - 1)
    pos = rng.uniform(lo - 0.1, hi + 0.1, (4000, 3))  # some outside, some near the edges
    lab = rng.integers(0, 3, 4000)
    ref = sample_density(pos, lab, 3, h, grid, plain=True)
    assert ref.max() > 1.0
    threads = numba.get_num_threads()
    try:
        for n in sorted({1, threads}):
            numba.set_num_threads(n)
            fast = sample_density(pos, lab, 3, h, grid)
            assert np.array_equal(fast.view(np.uint32), ref.view(np.uint32)), n
    finally:
        numba.set_num_threads(threads)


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
