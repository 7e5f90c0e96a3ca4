"""The one-sweep build of sorted neighbour lists: upper halves by cell runs, then full rows.

Particles are cell-sorted (:func:`mfsim.solvers.neighbours.grid.cell_sort`);
:func:`sorted_upper_3d` / :func:`sorted_upper_2d` find each pair once, as (i, j > i), and
:func:`assemble_lists` adds the lower halves, in parallel by slab
(:func:`mfsim.solvers.neighbours.slabs.slab_edges`).
"""

from __future__ import annotations

import numba
import numpy as np

from mfsim.jit import kernel
from mfsim.solvers.simd import hits8

# Hot loops cast indices to unsigned before indexing: numba then drops the negative-index
# wraparound select from each access (same results, a faster sweep).
_U = numba.uint32
# Slots at the end of each chunk's region in the one-sweep build: the 3D sweep may store up to
# 8 at once (hits8), so a full region still never writes into the next one.
SINK = 8

# The sorted-list kernels walk, for particle i, the rows of stencil cells along the fastest
# axis: up to (2r+1) (2D) or (2r+1)^2 (3D) rows, each a run of consecutive cells, i.e. one
# contiguous range of cell-sorted particles. Cells are 1/r of the cutoff (``cells_per_cutoff``,
# by default r = 1 in 3D and 2 in 2D), and each run reaches only as far along the fastest
# axis as the cutoff sphere can touch from anywhere in the cell (:func:`run_reach`, worked
# out per cell, not per particle). Finer cells give fewer candidates but more, shorter runs,
# each with its own set-up and loop exit. A scalar sweep (2D) is fastest at r = 2 (about 1
# particle per cell); the 3D sweep tests 8 candidates at once (hits8), which favours fewer,
# longer runs: r = 1. Consecutive particles of one cell share its runs. Runs come in
# increasing cell index, so rows come out sorted by j.
#
# One sweep finds each pair once, as (i, j > i): particles are taken in chunks of ``chunk``
# consecutive indices, and chunk c writes the upper halves of its rows into its own region of
# ``chunk*cap + SINK`` slots starting at ``c*(chunk*cap + SINK)`` (cap = room per particle,
# from the previous build). In 3D a run's candidates are tested 8 at a time and the hits
# appended in one go (:func:`mfsim.solvers.simd.hits8`: the same tests, the same lists); in
# 2D every candidate is stored and the write position advances only on a hit (no
# unpredictable branch). The region's last SINK slots take the stores of a chunk
# that ran out of room, which keeps counting, and the caller redoes the sweep with a cap that
# fits (rare: cap keeps a margin). :func:`assemble_lists` then builds the full rows (lower
# half = the transpose of the upper halves) in parallel by slab. Half the candidates of a full
# sweep.


@kernel(parallel=True)
def sorted_upper_3d(x, cutoff, key, start, dims, r, reach, chunk, cap, buf, counts, rstart, need):
    """The upper halves (j > i) of the Verlet lists of cell-sorted 3D particles, one sweep.

    dims (3,): cells per sorted axis (axis 2 fastest); reach (2r+1, 2r+1): how many cells
    along the fastest axis the run at offset (a0, a1) spans each way (-1: none; see
    :func:`run_reach`). Fills counts (n,) row lengths, rstart (n,) where each row starts in
    buf, need (nchunks,) each chunk's total; rows of chunk c start at c*(chunk*cap + SINK) in buf.
    Returns the number of chunks that did not fit. Consecutive particles of one cell share its
    runs (worked out once per cell; empty runs dropped); a run is clipped to j > i.
    """
    n = x.shape[0]
    c2 = cutoff * cutoff
    d0, d1, d2 = dims[0], dims[1], dims[2]
    nch = (n + chunk - 1) // chunk
    w = 2 * r + 1
    for c in numba.prange(nch):
        run_lo = np.empty(w * w, dtype=np.int64)
        run_hi = np.empty(w * w, dtype=np.int64)
        nrun = 0
        last = -1
        first = 0
        base = c * (chunk * cap + SINK)
        limit = base + chunk * cap  # the region's last SINK slots take rejected writes
        p = base
        for i in range(c * chunk, min(n, (c + 1) * chunk)):
            cc = key[i]
            if cc != last:  # a new cell: its (2r+1)^2 runs along the fastest axis
                last = cc
                first = start[cc]  # the cell's first particle: every i of the cell is >= it
                k2 = cc % d2
                t = cc // d2
                k1 = t % d1
                k0 = t // d1
                nrun = 0
                # columns (a0, a1) before (k0, k1) hold only cells before this one: no j > i
                for a0 in range(k0, min(k0 + r + 1, d0)):
                    for a1 in range(k1 if a0 == k0 else max(k1 - r, 0), min(k1 + r + 1, d1)):
                        rz = reach[a0 - k0 + r, a1 - k1 + r]
                        if rz < 0:
                            continue
                        z0 = max(k2 - rz, 0)
                        z1 = min(k2 + rz, d2 - 1)
                        rb = (a0 * d1 + a1) * d2
                        lo_ = max(start[rb + z0], first)  # runs wholly before the cell: no j > i
                        if start[rb + z1 + 1] > lo_:
                            run_lo[nrun] = lo_
                            run_hi[nrun] = start[rb + z1 + 1]
                            nrun += 1
            xi0, xi1, xi2 = x[i, 0], x[i, 1], x[i, 2]
            row0 = p
            for q in range(nrun):
                jj = max(run_lo[q], i + 1)
                hi = run_hi[q]
                while jj + 8 <= n and jj < hi:  # 8 candidates at a time (mfsim.solvers.simd)
                    p += hits8(x, jj, min(hi - jj, 8), xi0, xi1, xi2, c2, buf, min(p, limit))
                    jj += 8
                for j2 in range(jj, hi):  # the last rows of the array, one at a time
                    j = _U(j2)
                    t0 = x[j, 0] - xi0
                    t1 = x[j, 1] - xi1
                    t2 = x[j, 2] - xi2
                    buf[_U(min(p, limit))] = j  # branch-free: kept only if p advances
                    p += t0 * t0 + t1 * t1 + t2 * t2 < c2
            counts[i] = p - row0
            rstart[i] = row0
        need[c] = p - base
    bad = 0
    for c in range(nch):
        if need[c] > chunk * cap:
            bad += 1
    return bad


@kernel(parallel=True)
def sorted_upper_2d(x, cutoff, key, start, dims, r, reach, chunk, cap, buf, counts, rstart, need):
    """The 2D form of :func:`sorted_upper_3d` (sorted axis 1 fastest; reach (2r+1,))."""
    n = x.shape[0]
    c2 = cutoff * cutoff
    d0, d1 = dims[0], dims[1]
    nch = (n + chunk - 1) // chunk
    w = 2 * r + 1
    for c in numba.prange(nch):
        run_lo = np.empty(w, dtype=np.int64)
        run_hi = np.empty(w, dtype=np.int64)
        nrun = 0
        last = -1
        first = 0
        base = c * (chunk * cap + SINK)
        limit = base + chunk * cap
        p = base
        for i in range(c * chunk, min(n, (c + 1) * chunk)):
            cc = key[i]
            if cc != last:
                last = cc
                first = start[cc]
                k1 = cc % d1
                k0 = cc // d1
                nrun = 0
                for a0 in range(k0, min(k0 + r + 1, d0)):  # columns before k0: no j > i
                    rz = reach[a0 - k0 + r]
                    if rz < 0:
                        continue
                    z0 = max(k1 - rz, 0)
                    z1 = min(k1 + rz, d1 - 1)
                    rb = a0 * d1
                    lo_ = max(start[rb + z0], first)  # runs wholly before the cell: no j > i
                    if start[rb + z1 + 1] > lo_:
                        run_lo[nrun] = lo_
                        run_hi[nrun] = start[rb + z1 + 1]
                        nrun += 1
            xi0, xi1 = x[i, 0], x[i, 1]
            row0 = p
            for q in range(nrun):
                for jj in range(max(run_lo[q], i + 1), run_hi[q]):
                    j = _U(jj)
                    t0 = x[j, 0] - xi0
                    t1 = x[j, 1] - xi1
                    buf[_U(min(p, limit))] = j  # branch-free: kept only if p advances
                    p += t0 * t0 + t1 * t1 < c2
            counts[i] = p - row0
            rstart[i] = row0
        need[c] = p - base
    bad = 0
    for c in range(nch):
        if need[c] > chunk * cap:
            bad += 1
    return bad


def run_reach(d: int, r: int, cell: float, cutoff: float) -> np.ndarray:
    """For each stencil offset of the slower axes, how far (in cells) its run along the fastest
    axis must reach: the largest m <= r with (m - 1) cell < sqrt(cutoff^2 - gap^2), gap the
    smallest distance between a cell and the offset cell column (-1 when gap >= cutoff).
    (2r+1,)*(d-1) int64. Trims the stencil to the cells the cutoff sphere can touch; the pad
    of 1e-9 covers the rounding of cell assignment.
    """
    c = cutoff * (1.0 + 1e-9)
    off = np.arange(-r, r + 1)
    gap = np.maximum(np.abs(off) - 1, 0) * cell
    g2 = gap[:, None] ** 2 + gap[None, :] ** 2 if d == 3 else gap**2
    rem = c * c - g2
    out = np.full(rem.shape, -1, dtype=np.int64)
    ok = rem > 0.0
    root = np.sqrt(np.where(ok, rem, 0.0))
    for m in range(r + 1):  # the run reaches m cells when a cell m away may hold a neighbour
        gap_m = max(m - 1, 0) * cell
        out[ok & (gap_m < root)] = m
    return out


@kernel(inline="always")
def _head_end(buf, b, e, j1):
    """Where the head of the sorted row ``buf[b:e]`` below j1 ends: e when the whole row is
    below j1 (one test: most rows lie within their slab), else the first p with buf[p] >= j1."""
    if e == b or buf[_U(e - 1)] < j1:
        return e
    p = b
    while buf[_U(p)] < j1:
        p += 1
    return p


@kernel(inline="always")
def _tail_start(buf, b, e, j0):
    """Where the tail of the sorted row ``buf[b:e]`` at or above j0 starts: e (no tail, one
    test: most rows of a slab reach no particle of the next) or the first p with buf[p] >= j0."""
    p = e
    while p > b and buf[_U(p - 1)] >= j0:
        p -= 1
    return p


@kernel(parallel=True)
def assemble_lists(buf, counts, rstart, slabs, offsets, upper, indices, fill):
    """Full CSR rows from the upper halves of :func:`sorted_upper_3d`, in parallel by slab.

    Row i is its lower half (every i' < i with i in upper(i'), ascending) then its upper half.
    A pair j > i lies in i's slab or the next one (slabs are at least a cutoff thick), so the
    lower halves of a slab's rows come from rows of that slab and the one before: each slab
    gathers its own, race-free. offsets (n+1,), upper (n,) (where the j > i part of each row
    starts) and indices are filled; fill (n,) is scratch. Two passes: count, then place.
    """
    n = counts.shape[0]
    m = slabs.shape[0] - 1
    # Rows are sorted, so the entries of row i that fall in slab k are a tail (i in the slab
    # before) or a head (i in slab k): found with one test for most rows (:func:`_head_end`,
    # :func:`_tail_start`), then walked without a test per entry (the same rows, no branch
    # per entry).
    for k in numba.prange(m):  # lower-half lengths, into fill
        j0, j1 = slabs[k], slabs[k + 1]
        for j in range(j0, j1):
            fill[j] = 0
        for i in range(slabs[k - 1] if k > 0 else 0, j0):
            e = rstart[i] + counts[i]
            for p in range(_tail_start(buf, rstart[i], e, j0), e):
                fill[_U(buf[_U(p)])] += 1
        for i in range(j0, j1):
            b = rstart[i]
            for p in range(b, _head_end(buf, b, b + counts[i], j1)):
                fill[_U(buf[_U(p)])] += 1
    offsets[0] = 0
    for i in range(n):
        offsets[i + 1] = offsets[i] + fill[i] + counts[i]
    for k in numba.prange(m):  # place: upper halves copied, lower halves gathered in order
        j0, j1 = slabs[k], slabs[k + 1]
        for j in range(j0, j1):
            u = offsets[j] + fill[j]
            upper[j] = u
            o = rstart[j]
            for q in range(counts[j]):
                indices[_U(u + q)] = buf[_U(o + q)]
            fill[j] = offsets[j]
        for i in range(slabs[k - 1] if k > 0 else 0, j0):  # the tails in slab k, in order
            e = rstart[i] + counts[i]
            for p in range(_tail_start(buf, rstart[i], e, j0), e):
                j = _U(buf[_U(p)])
                indices[_U(fill[j])] = i
                fill[j] += 1
        for i in range(j0, j1):
            b = rstart[i]
            for p in range(b, _head_end(buf, b, b + counts[i], j1)):
                j = _U(buf[_U(p)])
                indices[_U(fill[j])] = i
                fill[j] += 1
