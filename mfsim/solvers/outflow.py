"""Open sides of the box (``[domain] open``): walls with holes, and outflow.

A particle that crosses an open side leaves the simulation for good. The solvers keep their
full-size arrays and an active count ``n_active``: the active particles are the prefix
``[0, n_active)`` of the solver's current order, and every pass of the plan runs over prefix
views ``x[:n_active]`` (prefixes of C-contiguous arrays are contiguous, so the kernels are the
same). At the end of a step the outflow pass finds the active particles beyond an open side
(:func:`outflow_order`, one O(n) pass that writes nothing when nobody left), moves them to the
tail, behind the other active ones, keeping the relative order of both groups (a stable
partition, serial: deterministic and independent of the thread count), shrinks ``n_active``
and has the plan re-made over the shorter prefix. Particles behind ``n_active`` are frozen:
no pass touches them again.

Closed sides project exactly as :func:`mfsim.solvers.ddr_kernels.box_walls` (and the SPH
walls) do; a scene without open sides has neither these kernels nor an outflow pass in its plan.
"""

from __future__ import annotations

import numpy as np

from mfsim.jit import kernel
from mfsim.solvers.neighbours import permute_ints, permute_rows


@kernel
def box_walls_open(x, lo, hi, open_lo, open_hi):
    """Project positions onto the closed sides of the box [lo, hi]; open sides let them pass.

    open_lo, open_hi (d,) bool: the side at lo[a] / hi[a] is open. Closed sides do what
    :func:`mfsim.solvers.ddr_kernels.box_walls` does (the same comparisons and assignments).
    """
    n, d = x.shape
    for i in range(n):
        for a in range(d):
            if x[i, a] < lo[a]:
                if not open_lo[a]:
                    x[i, a] = lo[a]
            elif x[i, a] > hi[a]:
                if not open_hi[a]:
                    x[i, a] = hi[a]


@kernel
def sph_box_walls_open(x, v, lo, hi, open_lo, open_hi, restitution):
    """The SPH walls (:func:`mfsim.solvers.sph_kernels.box_walls`) on the closed sides only."""
    n, d = x.shape
    for i in range(n):
        for a in range(d):
            if x[i, a] < lo[a]:
                if not open_lo[a]:
                    x[i, a] = lo[a]
                    if v[i, a] < 0.0:
                        v[i, a] = -restitution * v[i, a]
            elif x[i, a] > hi[a]:
                if not open_hi[a]:
                    x[i, a] = hi[a]
                    if v[i, a] > 0.0:
                        v[i, a] = -restitution * v[i, a]


@kernel
def _beyond_open_side(x, i, lo, hi, open_lo, open_hi):
    for a in range(x.shape[1]):
        if (open_lo[a] and x[i, a] < lo[a]) or (open_hi[a] and x[i, a] > hi[a]):
            return True
    return False


@kernel
def outflow_order(x, lo, hi, open_lo, open_hi, perm):
    """Find the particles of x (n, d) beyond an open side; return how many stay.

    When some left, ``perm`` (n,) is filled with the stable partition: the particles that stay,
    in their order, then those that left, in theirs (``x[perm]`` is the new order). When none
    left (the common case) nothing is written and n is returned. A non-finite position is never
    beyond a side (the guards catch it).
    """
    n = x.shape[0]
    gone = 0
    for i in range(n):
        if _beyond_open_side(x, i, lo, hi, open_lo, open_hi):
            gone += 1
    if gone == 0:
        return n
    keep = n - gone
    p = 0
    q = keep
    for i in range(n):
        if _beyond_open_side(x, i, lo, hi, open_lo, open_hi):
            perm[q] = i
            q += 1
        else:
            perm[p] = i
            p += 1
    return keep


def remove_outflow(
    n_active: int, lo, hi, open_lo, open_hi, perm: np.ndarray, rows: tuple, values: tuple
) -> int:
    """The outflow step of a solver: returns the new active count.

    ``rows``: ``(array (n, d), work (n, d))`` pairs, the first array being the positions;
    ``values``: ``(array (n,), work (n,))`` pairs (a work array has its array's type).
    ``perm`` (n,) int64 is scratch. Finds the particles of ``positions[:n_active]`` beyond an
    open side and, if any, reorders the active prefix of every array so that they come last
    (:func:`outflow_order`); nothing is written when nobody left.
    """
    p = perm[:n_active]
    keep = int(outflow_order(rows[0][0][:n_active], lo, hi, open_lo, open_hi, p))
    if keep == n_active:
        return n_active
    for arr, tmp in rows:
        permute_rows(arr[:n_active], p, tmp[:n_active])
    for arr, tmp in values:
        permute_ints(arr[:n_active], p, tmp[:n_active])
    return keep


def warm_up_kernels(d: int) -> None:
    """Compile (or load) the outflow kernels, on empty arrays, so no run compiles mid-way."""
    lo, flags = np.zeros(d), np.zeros(d, dtype=np.bool_)
    x = np.zeros((0, d))
    perm = np.zeros(0, dtype=np.int64)
    outflow_order(x, lo, lo, flags, flags, perm)
    permute_rows(x, perm, x.copy())
    for dtype in (np.int32, np.int64, np.float64):
        a = np.zeros(0, dtype=dtype)
        permute_ints(a, perm, a.copy())
