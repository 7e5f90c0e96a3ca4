"""The cut of listed upper halves to the pairs within h, for the impulse passes."""

from __future__ import annotations

import numba

from mfsim.jit import kernel
from mfsim.solvers.simd import near8

# Hot loops cast indices to unsigned before indexing: numba then drops the negative-index
# wraparound select from each access (same results, a faster sweep).
_U = numba.uint32

# The impulse passes change velocities only, so the pairs they act on are fixed by the
# positions at the start of the step. Before them each listed upper half is cut, once, to its
# entries closer than h (:func:`near_upper`), and they run over the cut rows: they then skip
# no entry. About a quarter of the listed entries lie beyond h (the skin), and the branch that
# skipped them mispredicted often: the cut costs less than it saves the two passes (same
# pairs, same order, same results). Relaxation keeps the full
# rows: it moves particles as it goes, so a pair beyond h at its start can come within h
# during the pass.


@kernel(parallel=True)
def near_upper(x, h, offsets, indices, upper, out, ends):
    """The upper halves (j > i) of the lists cut to the pairs closer than h at x.

    x (n, d); offsets (n+1,), indices, upper (n,) a list (rows sorted, j > i from upper[i]).
    Row i keeps, in order, the j of ``indices[upper[i]:offsets[i+1]]`` with
    ``sum_a (x_ja - x_ia)^2 < h^2``, the same sum in the same order as the pair kernels'
    test (so they take exactly the pairs they took from the full rows), written to
    ``out[upper[i]:ends[i+1]]``: out is like indices, ends (n+1,) with ends[0] = 0, so that
    (ends, out, upper) is a list the impulse kernels take in place of (offsets, indices,
    upper). In parallel by row; in 3D 8 entries at a time (:func:`mfsim.solvers.simd.near8`),
    else branch-free (every entry stored, the end advanced on a hit).
    """
    n, d = x.shape
    h2 = h * h
    m = indices.shape[0]
    ends[0] = 0
    for i in numba.prange(n):
        q = upper[i]
        if d == 3:
            xi0, xi1, xi2 = x[i, 0], x[i, 1], x[i, 2]
            p0 = upper[i]
            e = offsets[i + 1]
            while p0 < e and p0 + 8 <= m:  # 8 entries at a time (mfsim.solvers.simd)
                q += near8(x, indices, p0, min(e - p0, 8), xi0, xi1, xi2, h2, out, q)
                p0 += 8
            for p in range(p0, e):  # the array's last entries, one at a time
                j = indices[p]
                ju = _U(j)
                t0 = x[ju, 0] - xi0
                t1 = x[ju, 1] - xi1
                t2 = x[ju, 2] - xi2
                out[q] = j
                q += not (t0 * t0 + t1 * t1 + t2 * t2 >= h2)  # the kernels' skip, negated
        else:
            for p in range(upper[i], offsets[i + 1]):
                j = indices[p]
                r2 = 0.0
                for a in range(d):
                    t = x[_U(j), a] - x[i, a]
                    r2 += t * t
                out[q] = j
                q += not (r2 >= h2)
        ends[i + 1] = q
