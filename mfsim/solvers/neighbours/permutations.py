"""Particle arrays permuted into cell order at a re-sort, and back into seeding order."""

from __future__ import annotations

import numba
import numpy as np

from mfsim.jit import kernel

# Hot loops cast indices to unsigned before indexing: numba then drops the negative-index
# wraparound select from each access (same results, a faster sweep).
_U = numba.uint32


@kernel(parallel=True)
def permute_rows(a, perm, tmp):
    """a[:] = a[perm] for an (n, d) float array, through tmp (n, d); no allocation."""
    n, d = a.shape
    for i in numba.prange(n):
        for b in range(d):
            tmp[i, b] = a[_U(perm[i]), b]
    for i in numba.prange(n):
        for b in range(d):
            a[i, b] = tmp[i, b]


@kernel(parallel=True)
def permute_ints(a, perm, tmp):
    """a[:] = a[perm] for an (n,) array (integers, or any 1-D type), through tmp (n,)."""
    n = a.shape[0]
    for i in numba.prange(n):
        tmp[i] = a[_U(perm[i])]
    for i in numba.prange(n):
        a[i] = tmp[i]


@kernel(parallel=True)
def permute_rows_ref(a, perm, tmp, ref):
    """:func:`permute_rows`, and ref (n, d) = the permuted a (the lists' reference positions),
    in the same pass."""
    n, d = a.shape
    for i in numba.prange(n):
        for b in range(d):
            tmp[i, b] = a[_U(perm[i]), b]
    for i in numba.prange(n):
        for b in range(d):
            a[i, b] = tmp[i, b]
            ref[i, b] = tmp[i, b]


@kernel(parallel=True)
def permute_state(perm, v, x_prev, labels, ids, tmp_v, tmp_x, tmp_labels, tmp_ids, with_v):
    """v, x_prev (n, d) and labels, ids (n,) all permuted by perm at once (``a[:] = a[perm]``),
    through the tmp_* arrays of the same shapes: one pass over perm instead of four (the
    particles' other state at a re-sort; x is permuted by the list build itself). With
    ``with_v`` False v is left as it is (its contents are dead: before relaxation, whose
    step ends by overwriting v)."""
    n, d = x_prev.shape
    for i in numba.prange(n):
        k = _U(perm[i])
        for b in range(d):
            tmp_x[i, b] = x_prev[k, b]
        if with_v:
            for b in range(d):
                tmp_v[i, b] = v[k, b]
        tmp_labels[i] = labels[k]
        tmp_ids[i] = ids[k]
    for i in numba.prange(n):
        for b in range(d):
            x_prev[i, b] = tmp_x[i, b]
        if with_v:
            for b in range(d):
                v[i, b] = tmp_v[i, b]
        labels[i] = tmp_labels[i]
        ids[i] = tmp_ids[i]


@kernel(parallel=True)
def unpermute_state(ids, x, v, labels, out_x, out_v, out_labels):
    """The state back in seeding order: ``out[ids[i]] = a[i]`` for x, v (n, d) and labels
    (n,), in parallel (ids is a permutation: no two rows land on one). The out arrays may be
    of another float type (float32 frames): each value is rounded as numpy's astype rounds
    it, in the same pass."""
    n, d = x.shape
    for i in numba.prange(n):
        k = _U(ids[i])
        for b in range(d):
            out_x[k, b] = x[i, b]
            out_v[k, b] = v[i, b]
        out_labels[k] = labels[i]


def seeding_order(
    ids: np.ndarray, x: np.ndarray, v: np.ndarray, labels: np.ndarray, dtype=None
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(x, v, labels) (n, d), (n, d), (n,) in seeding order (row ``ids[i]`` = row i), new
    arrays, x and v of float type dtype (default float64); see :func:`unpermute_state`."""
    dt = np.dtype(np.float64 if dtype is None else dtype)
    out = (np.empty(x.shape, dt), np.empty(v.shape, dt), np.empty_like(labels))
    unpermute_state(ids, x, v, labels, *out)
    return out
