"""The uniform cell grid of the neighbour search: bounds, grid shape and the counting sort.

A grid is an origin ``lo`` (d,), a cell size and the cells per axis ``dims`` (d,)
(:func:`grid_for`); :func:`cell_sort` bins particles into its cells, stably, in linear cell
order with a chosen slowest axis.
"""

from __future__ import annotations

import numba
import numpy as np

from mfsim.jit import kernel

# Keep the grid's cell count within a small multiple of the particle count: a scattered scene in
# a huge box gets coarser cells (more candidates per cell, still exact) instead of a huge grid.
_MAX_CELLS_PER_PARTICLE = 8
_MIN_MAX_CELLS = 4096


@kernel(parallel=True)
def cell_sort(x, lo, cell, dims, axes, perm, key, counts, key_of):
    """Stable counting sort of particles by cell, with ``axes[0]`` the slowest-varying axis.

    x (n, d); lo (d,); dims (d,) cells per axis; axes (d,) a permutation of the axes. Fills
    ``perm`` (n,) (``x[perm]`` is sorted by cell), ``key`` (n,) (the linear cell index of each
    *sorted* particle) and ``counts`` (ncells+1,) (the particles of cell c are
    ``counts[c] .. counts[c+1]-1`` after sorting); ``key_of`` (n,) is scratch.
    """
    n, d = x.shape
    ncells = counts.shape[0] - 1
    for c in range(ncells + 1):
        counts[c] = 0
    for i in numba.prange(n):  # each particle's cell (the divisions), in parallel
        c = 0
        for b in range(d):
            a = axes[b]
            k = int((x[i, a] - lo[a]) / cell)
            if k < 0:
                k = 0
            elif k >= dims[a]:
                k = dims[a] - 1
            c = c * dims[a] + k
        key_of[i] = c
    for i in range(n):
        counts[key_of[i] + 1] += 1
    for c in range(ncells):
        counts[c + 1] += counts[c]
    for i in range(n):  # place, using key as the running fill pointer of each cell
        c = key_of[i]
        p = counts[c]
        counts[c] += 1
        perm[p] = i
        key[p] = c
    for c in range(ncells, 0, -1):  # undo the fill pointers: counts[c] = start of cell c
        counts[c] = counts[c - 1]
    counts[0] = 0


@kernel(parallel=True)
def bounds(x):
    """Per-axis min and max of x (n, d), n >= 1: two (d,) arrays (in parallel over 64 blocks
    of rows; min and max are exact, so the result does not depend on the split)."""
    n, d = x.shape
    nb = min(64, n)
    plo = np.empty((nb, d))
    phi = np.empty((nb, d))
    for b in numba.prange(nb):
        i0 = b * n // nb
        i1 = (b + 1) * n // nb
        for a in range(d):
            plo[b, a] = x[i0, a]
            phi[b, a] = x[i0, a]
        for i in range(i0 + 1, i1):
            for a in range(d):
                t = x[i, a]
                if t < plo[b, a]:
                    plo[b, a] = t
                elif t > phi[b, a]:
                    phi[b, a] = t
    lo = plo[0].copy()
    hi = phi[0].copy()
    for b in range(1, nb):
        for a in range(d):
            lo[a] = min(lo[a], plo[b, a])
            hi[a] = max(hi[a], phi[b, a])
    return lo, hi


def grid_for(
    x: np.ndarray, cutoff: float, box: tuple | None = None
) -> tuple[np.ndarray, float, np.ndarray]:
    """Grid origin (d,), cell size and cells per axis (d,) covering the points ``x`` (n, d).

    The cell is at least ``cutoff``; it grows when the bounding box would need more than
    ``max(8 n, 4096)`` cells. box: the (lo, hi) of exactly this x (what :func:`bounds` gives),
    when the caller has them; a box that does not cover x would put particles out of the grid.
    """
    n, d = x.shape
    if n == 0:
        return np.zeros(d), max(cutoff, 1.0), np.ones(d, dtype=np.int64)
    lo, hi = box if box is not None else bounds(np.ascontiguousarray(x, dtype=np.float64))
    extent = hi - lo
    cell = float(cutoff)
    limit = max(_MAX_CELLS_PER_PARTICLE * n, _MIN_MAX_CELLS)
    while True:
        dims = np.floor(extent / cell).astype(np.int64) + 1
        if float(np.prod(dims.astype(np.float64))) <= limit:
            # a copy: lo may be the caller's box, which the next displacement check overwrites
            return np.array(lo, dtype=np.float64, copy=True), cell, dims
        cell *= 1.5
