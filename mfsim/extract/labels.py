"""Vertex labels from per-fluid densities: Sakamoto eqs. (10) and (11).

    label(x) = argmax_L D_L(x) + 1      (eq. (10); fluid L of the file is label L + 1)
    label(x) = 0                        if sum_L D_L(x) < threshold   (eq. (11), empty space)

The outermost vertex layer is always set to 0 (empty): the meshing relies on it so that every
surface closes and no simplex owner lies outside the grid.
"""

from __future__ import annotations

import numba
import numpy as np

from mfsim.jit import kernel


@kernel(parallel=True)
def _label_kernel(dens, threshold, out):
    """dens (n, F) float32, out (n,) uint8 labels (0 empty, f + 1 fluid f); ties -> lower f."""
    n, nf = dens.shape
    for v in numba.prange(n):
        best = 0
        dmax = dens[v, 0]
        total = dmax
        for f in range(1, nf):
            d = dens[v, f]
            total += d
            if d > dmax:
                dmax = d
                best = f
        out[v] = 0 if total < threshold else best + 1


def label_vertices(dens: np.ndarray, threshold: float) -> np.ndarray:
    """Labels (*grid_shape) uint8 from densities (*grid_shape, F), eqs. (10)-(11).

    The boundary layer of vertices is forced to 0 (empty space) so surfaces close.
    """
    nf = dens.shape[-1]
    if nf > 254:
        raise ValueError("at most 254 fluids can be labelled")
    shape = dens.shape[:-1]
    flat = np.ascontiguousarray(dens.reshape(-1, nf))
    out = np.empty(flat.shape[0], np.uint8)
    _label_kernel(flat, float(threshold), out)
    out = out.reshape(shape)
    for axis in range(out.ndim):
        idx = [slice(None)] * out.ndim
        idx[axis] = 0
        out[tuple(idx)] = 0
        idx[axis] = -1
        out[tuple(idx)] = 0
    return out


@kernel(parallel=True)
def _sampled_totals(dens, step):
    """sum_L D_L in float64 of every step-th row of dens (n, F) float32, in parallel: the
    values of ``dens[::step].sum(axis=-1, dtype=np.float64)`` (the F terms added in order)."""
    n, nf = dens.shape
    m = (n + step - 1) // step
    out = np.empty(m)
    for i in numba.prange(m):
        s = np.float64(dens[i * step, 0])
        for f in range(1, nf):
            s += np.float64(dens[i * step, f])
        out[i] = s
    return out


def auto_threshold(dens: np.ndarray, fraction: float = 0.5) -> float:
    """Default free-surface threshold: ``fraction`` x the bulk summed density.

    The bulk value is the 90th percentile of sum_L D_L over vertices where it is positive (the
    inside of the fluid); half of it puts the surface about half a particle spacing outside
    the outermost particles for a lattice of spacing ~h/2.
    """
    flat = dens.reshape(-1, dens.shape[-1])
    step = max(1, flat.shape[0] // 2_000_000)  # a regular subsample is plenty for a percentile
    # numpy adds up to 8 terms in order (pairwise summation starts above 8), as the kernel does
    if flat.dtype == np.float32 and flat.flags.c_contiguous and flat.shape[1] <= 8:
        total = _sampled_totals(flat, step)
    else:
        total = flat[::step].sum(axis=-1, dtype=np.float64)
    pos = total[total > 0]
    if pos.size == 0:
        return 1.0
    return float(fraction * np.percentile(pos, 90.0))
