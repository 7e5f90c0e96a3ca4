"""Neighbour search: a uniform cell grid by counting sort, and Verlet lists with a skin.

The list stores, for each particle i, every j != i with ``|x_j - x_i| < cutoff`` at build time,
``cutoff = h + skin``, in CSR form (``offsets`` (n+1,), ``indices``), each row sorted by
ascending j. Passes test ``r < h`` themselves on the current positions, so a list stays exact
until some particle has moved more than ``skin / 2`` since the build
(:func:`displacements_sq`); the solver rebuilds it then, or, before the impulse passes of the
parallel order, patches it (:meth:`SortedNeighbourList.refresh` with ``patch``).

Rows sorted by j make the sequential pass order a property of particle indices alone
("pairs (i, j) with i ascending, then j ascending"), which is what the brute-force oracle
:func:`brute_force_pairs` and the tests' Clavet oracle iterate over.
"""

from __future__ import annotations

import numba
import numpy as np

from mfsim.jit import kernel
from mfsim.solvers.simd import hits8, near8

# Keep the grid's cell count within a small multiple of the particle count: a scattered scene in
# a huge box gets coarser cells (more candidates per cell, still exact) instead of a huge grid.
_MAX_CELLS_PER_PARTICLE = 8
_MIN_MAX_CELLS = 4096
# Hot loops cast indices to unsigned before indexing: numba then drops the negative-index
# wraparound select from each access (same results, a faster sweep).
_U = numba.uint32
# Slots at the end of each chunk's region in the one-sweep build: the 3D sweep may store up to
# 8 at once (hits8), so a full region still never writes into the next one.
_SINK = 8


@kernel
def _stencil(d: int) -> np.ndarray:
    """All offsets in {-1, 0, 1}^d, lexicographic order: (3**d, d) int64."""
    m = 3**d
    out = np.empty((m, d), dtype=np.int64)
    for s in range(m):
        t = s
        for a in range(d - 1, -1, -1):
            out[s, a] = t % 3 - 1
            t //= 3
    return out


@kernel
def build_verlet_lists(x, cutoff, lo, cell, dims):
    """CSR neighbour lists of all pairs closer than ``cutoff``.

    x (n, d); lo (d,), cell (>= cutoff), dims (d,) describe the grid. Returns
    ``(offsets (n+1,) int64, indices (m,) int32, upper (n,) int64)``: neighbours of i are
    ``indices[offsets[i]:offsets[i+1]]`` sorted ascending; those with j > i start at ``upper[i]``.

    Rows come out sorted without a sort: the fill sweeps j in ascending order and appends j to
    the row of every i near it (the relation is symmetric), so each row grows in order of j.
    """
    n, d = x.shape
    ncells = 1
    for a in range(d):
        ncells *= dims[a]
    order = np.empty(n, dtype=np.int64)  # particles sorted by cell, stable
    key = np.empty(n, dtype=np.int64)
    start = np.empty(ncells + 1, dtype=np.int64)
    cell_of = np.empty(n, dtype=np.int64)
    cell_sort(x, lo, cell, dims, np.arange(d), order, key, start, cell_of)
    sten = _stencil(d)
    ns = sten.shape[0]
    c2 = cutoff * cutoff
    coord = np.empty(d, dtype=np.int64)
    counts = np.zeros(n + 1, dtype=np.int64)
    indices = np.empty(0, dtype=np.int32)
    fill = np.empty(0, dtype=np.int64)
    # sweep 0 counts, sweep 1 fills (no per-row reallocation)
    for sweep in range(2):
        if sweep == 1:
            for i in range(n):
                counts[i + 1] += counts[i]
            indices = np.empty(counts[n], dtype=np.int32)
            fill = counts[:n].copy()
        for j in range(n):
            c = cell_of[j]
            for a in range(d - 1, -1, -1):
                coord[a] = c % dims[a]
                c //= dims[a]
            for s in range(ns):
                nc = 0
                ok = True
                for a in range(d):
                    k = coord[a] + sten[s, a]
                    if k < 0 or k >= dims[a]:
                        ok = False
                        break
                    nc = nc * dims[a] + k
                if not ok:
                    continue
                for p in range(start[nc], start[nc + 1]):
                    i = order[p]
                    if i == j:
                        continue
                    r2 = 0.0
                    for a in range(d):
                        dx = x[j, a] - x[i, a]
                        r2 += dx * dx
                    if r2 < c2:
                        if sweep == 0:
                            counts[i + 1] += 1
                        else:
                            indices[fill[i]] = j
                            fill[i] += 1
    upper = np.empty(n, dtype=np.int64)
    for i in range(n):
        u = counts[i]
        while u < counts[i + 1] and indices[u] < i:
            u += 1
        upper[i] = u
    return counts, indices, upper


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
# ``chunk*cap + _SINK`` slots starting at ``c*(chunk*cap + _SINK)`` (cap = room per particle,
# from the previous build). In 3D a run's candidates are tested 8 at a time and the hits
# appended in one go (:func:`mfsim.solvers.simd.hits8`: the same tests, the same lists); in
# 2D every candidate is stored and the write position advances only on a hit (no
# unpredictable branch). The region's last _SINK slots take the stores of a chunk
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
    buf, need (nchunks,) each chunk's total; rows of chunk c start at c*(chunk*cap + _SINK) in buf.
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
        base = c * (chunk * cap + _SINK)
        limit = base + chunk * cap  # the region's last _SINK slots take rejected writes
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
        base = c * (chunk * cap + _SINK)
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


# Repairing a list for the impulse passes instead of rebuilding it. Relaxation and the walls
# move some particles more than half the skin (a few per cent of them in a calm step, more in
# a splash), which would force a second full build in every step.
# A pair now closer than h that the list lacks has |x_ref_i - x_ref_j| >= cutoff, so
# d_i + d_j > skin with d = |x - x_ref|: at least one of the two is a *mover*
# (d > skin / 2). :func:`patch_pairs` scans, in the grid of the last build (which holds every
# x_ref), the cells within h + d_i of each mover's current position and returns exactly those
# missing pairs; the impulse passes take them after the listed pairs.


@kernel(parallel=True)
def displacements_sq(x, x_ref, out, move2, movers, lo, hi):
    """out[i] = |x_i - x_ref_i|^2 for (n, d) arrays; returns the largest (0 when n = 0) and
    how many exceed move2 (the movers), whose indices (ascending) go to movers[:count] (n,).
    lo, hi (d,) get the per-axis min and max of x (what :func:`bounds` gives; untouched when
    n = 0): a build right after needs them, and this pass reads x anyway.

    All in parallel over 64 fixed blocks of rows (the max, the count and the bounds are
    exact, and each block writes its movers at its own offset, so nothing depends on the
    thread count)."""
    n, d = x.shape
    nb = 64
    bmax = np.zeros(nb)
    bcount = np.zeros(nb + 1, dtype=np.int64)
    plo = np.empty((nb, d))
    phi = np.empty((nb, d))
    for b in numba.prange(nb):
        m = 0.0
        k = 0
        i0 = b * n // nb
        i1 = (b + 1) * n // nb
        if i1 > i0:
            for a in range(d):
                plo[b, a] = x[i0, a]
                phi[b, a] = x[i0, a]
        for i in range(i0, i1):
            s = 0.0
            for a in range(d):
                c = x[i, a]
                t = c - x_ref[i, a]
                s += t * t
                if c < plo[b, a]:  # as in bounds
                    plo[b, a] = c
                elif c > phi[b, a]:
                    phi[b, a] = c
            out[i] = s
            m = max(m, s)
            k += s > move2
        bmax[b] = m
        bcount[b + 1] = k
    m = 0.0
    first = True
    for b in range(nb):
        m = max(m, bmax[b])
        bcount[b + 1] += bcount[b]
        if (b + 1) * n // nb > b * n // nb:  # a block with rows
            for a in range(d):
                if first:
                    lo[a] = plo[b, a]
                    hi[a] = phi[b, a]
                else:
                    lo[a] = min(lo[a], plo[b, a])
                    hi[a] = max(hi[a], phi[b, a])
            first = False
    if bcount[nb] > 0:
        for b in numba.prange(nb):
            k = bcount[b]
            for i in range(b * n // nb, (b + 1) * n // nb):
                if out[i] > move2:
                    movers[k] = i
                    k += 1
    return m, bcount[nb]


@kernel
def fill_offsets(rows, out):
    """CSR offsets into out (n+1,) of entries whose row indices, ascending, are rows (m,)."""
    n = out.shape[0] - 1
    p = 0
    for i in range(n + 1):
        while p < rows.shape[0] and rows[p] < i:
            p += 1
        out[i] = p


@kernel(parallel=True)
def patch_pairs(
    x, x_ref, disp2, move2, movers, h, cutoff, cell, lo, axes, start, dims, out, found
):
    """The pairs closer than h at x that lists built from x_ref (cutoff) lack.

    x, x_ref (n, d) in the sorted order of the last build; disp2 (n,) squared displacements
    since it; movers (m,) the particles with disp2 > move2. lo (d,), axes (d,), start
    (ncells+1,), dims (d,): the build's grid (origin, sorted axes with the last fastest,
    cell starts, cells per sorted axis; see :func:`cell_sort`), cells of size ``cell``.

    A pair now within h has x_ref_j within h + d_j of x_i (d = |x - x_ref|). It is reported
    by the end that moved further (ties: the smaller index), so mover i looks for the
    x_ref_j within h + d_i of its *current* position (a non-mover's d is at most half the
    skin, below any mover's): the cells that sphere touches, a trimmed run along the
    fastest axis per column. Mover q writes its pairs (i < j) to out[q] (m, cap, 2) and
    their number to found[q] (all counted, the first cap written); in parallel over movers.
    Returns the largest found.
    """
    n, d = x.shape
    h2 = h * h
    c2 = cutoff * cutoff
    cap = out.shape[1]
    for q in numba.prange(movers.shape[0]):
        i = movers[q]
        di2 = disp2[i]
        rad = (h + np.sqrt(di2)) * (1.0 + 1e-9) + 1e-12 * cell
        # x_i in grid units along the sorted axes (u0 slowest; 2D: u1, u2 only)
        u0 = (x[i, axes[0]] - lo[axes[0]]) / cell if d == 3 else 0.0
        uy = (x[i, axes[d - 2]] - lo[axes[d - 2]]) / cell
        uz = (x[i, axes[d - 1]] - lo[axes[d - 1]]) / cell
        ru = rad / cell
        r2u = ru * ru
        m = 0
        a0_lo = max(int(np.floor(u0 - ru)), 0) if d == 3 else 0
        a0_hi = min(int(np.floor(u0 + ru)), dims[0] - 1) if d == 3 else 0
        for ax in range(a0_lo, a0_hi + 1):
            g0 = max(ax - u0, u0 - ax - 1.0, 0.0) if d == 3 else 0.0
            a1_lo = max(int(np.floor(uy - ru)), 0)
            a1_hi = min(int(np.floor(uy + ru)), dims[d - 2] - 1)
            for ay in range(a1_lo, a1_hi + 1):
                g1 = max(ay - uy, uy - ay - 1.0, 0.0)
                rem = r2u - g0 * g0 - g1 * g1
                if rem < 0.0:
                    continue
                half = np.sqrt(rem)
                z0 = max(int(np.floor(uz - half)), 0)
                z1 = min(int(np.floor(uz + half)), dims[d - 1] - 1)
                if z1 < z0:
                    continue
                rb = ((ax * dims[1] + ay) if d == 3 else ay) * dims[d - 1]
                for j in range(start[rb + z0], start[rb + z1 + 1]):
                    if j == i:
                        continue
                    dj2 = disp2[j]
                    if dj2 > move2 and (dj2 > di2 or (dj2 == di2 and j < i)):
                        continue  # a mover pair that j reports
                    r2 = 0.0
                    q2 = 0.0
                    for a in range(d):
                        t0 = x[j, a] - x[i, a]
                        t1 = x_ref[j, a] - x_ref[i, a]
                        r2 += t0 * t0
                        q2 += t1 * t1
                    if r2 < h2 and q2 >= c2:
                        if m < cap:
                            out[q, m, 0] = min(i, j)
                            out[q, m, 1] = max(i, j)
                        m += 1
        found[q] = m
    most = 0
    for q in range(movers.shape[0]):
        most = max(most, found[q])
    return most


@kernel
def gather_pairs(out, found, dest):
    """The pairs of :func:`patch_pairs` (out[q, :found[q]] for each mover q) into dest
    (total, 2), mover by mover; returns the total."""
    m = 0
    for q in range(found.shape[0]):
        for k in range(found[q]):
            dest[m, 0] = out[q, k, 0]
            dest[m, 1] = out[q, k, 1]
            m += 1
    return m


def slab_edges(work: np.ndarray, thick: int) -> np.ndarray:
    """Where to cut L layers of the slowest axis into slabs: (P+1,) layer indices from 0 to L.

    work (L,) is each layer's share of a pass (row entries plus particles); every slab is at
    least ``thick`` layers (two cutoffs), and the cuts make the slabs' work as equal as that
    allows. P depends on the layers alone, never on the thread count (the slabs fix the
    visiting order, hence the results): with P_max = L // thick slabs possible, P is P_max
    below 4, 4 up to 7, and from 8 on the largest multiple of 8 up to 3/4 of P_max (at
    least 8). So each parity has 4 or more slabs of nearly equal work when there is room
    (balanced on 2 and 4 threads, all busy up to 4 or more) and each cut has room to move.
    """
    n_layers = int(work.shape[0])
    p_max = max(n_layers // thick, 1)
    if p_max < 8:
        p = p_max if p_max < 4 else 4
    else:
        p = max(8, 8 * ((3 * p_max) // 32))
    return _slab_cuts(np.ascontiguousarray(work, dtype=np.float64), p, int(thick))


@kernel
def _slab_cuts(work, p, thick):
    """The cuts of :func:`slab_edges` for p slabs (compiled: it runs at every build)."""
    n_layers = work.shape[0]
    cum = np.zeros(n_layers + 1)
    for i in range(n_layers):
        cum[i + 1] = cum[i] + work[i]
    edges = np.zeros(p + 1, dtype=np.int64)
    edges[p] = n_layers
    for k in range(1, p):  # nearest cut to the ideal share, kept room for the slabs left
        lo, hi = edges[k - 1] + thick, n_layers - (p - k) * thick
        target = cum[n_layers] * k / p
        c = min(max(np.searchsorted(cum, target), lo), hi)
        if c > lo and abs(cum[c - 1] - target) <= abs(cum[c] - target):
            c -= 1
        edges[k] = c
    return edges


def slab_schedule(work: np.ndarray, tasks: int) -> np.ndarray:
    """Which slabs each of ``tasks`` parallel tasks runs, per parity: (2, tasks, L) int64,
    rows padded with -1. work (m,): each slab's cost (its list entries). Longest slab first
    to the least loaded task (LPT), so a parity's slabs are spread by work, not by count
    (slabs differ by 25 % where a lattice of particles aliases with the cells). Ties go to
    the lower task and slab: the schedule depends on the inputs only.
    """
    m = work.shape[0]
    tasks = max(1, int(tasks))
    lanes: list[list[list[int]]] = [[[] for _ in range(tasks)] for _ in range(2)]
    for parity in range(2):
        load = [0] * tasks
        slabs = sorted(range(parity, m, 2), key=lambda s: (-int(work[s]), s))
        for s in slabs:
            g = min(range(tasks), key=lambda t: (load[t], t))
            lanes[parity][g].append(s)
            load[g] += int(work[s])
    width = max(1, max(len(lane) for par in lanes for lane in par))
    out = np.full((2, tasks, width), -1, dtype=np.int64)
    for parity in range(2):
        for g, lane in enumerate(lanes[parity]):
            out[parity, g, : len(lane)] = sorted(lane)
    return out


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


class NeighbourList:
    """Verlet neighbour lists with a skin, rebuilt on demand.

    ``refresh(x)`` rebuilds when any particle moved more than ``skin / 2`` since the last build
    (or always when ``skin == 0``), and returns whether it did.
    """

    def __init__(self, h: float, skin: float):
        self.h = float(h)
        self.skin = float(skin)
        self.cutoff = self.h + self.skin
        self.offsets = np.zeros(1, dtype=np.int64)
        self.indices = np.zeros(0, dtype=np.int32)
        self.upper = np.zeros(0, dtype=np.int64)
        self._x_ref: np.ndarray | None = None
        self._disp2 = np.empty(0)  # squared displacements since the build (scratch)
        self._movers = np.empty(0, dtype=np.int64)  # who moved past half the skin (scratch)
        self._box = (np.empty(0), np.empty(0))  # x's bounds, from the last _displacements
        self.builds = 0
        # the upper halves cut to the pairs within h for the impulse passes (see cut_near)
        self.near_ends = np.zeros(1, dtype=np.int64)
        self.near_indices = np.zeros(0, dtype=np.int32)

    def invalidate(self) -> None:
        """Forget the current lists: the next :meth:`refresh` rebuilds (and, sorted, re-sorts)."""
        self._x_ref = None

    def build(self, x: np.ndarray) -> None:
        lo, cell, dims = grid_for(x, self.cutoff)
        self.offsets, self.indices, self.upper = build_verlet_lists(x, self.cutoff, lo, cell, dims)
        if self._x_ref is None or self._x_ref.shape != x.shape:
            self._x_ref = np.empty_like(x)
        self._x_ref[...] = x
        self.builds += 1

    def refresh(self, x: np.ndarray) -> bool:
        if self._x_ref is None or self.skin == 0.0 or self._x_ref.shape != x.shape:
            self.build(x)
            return True
        if self._displacements(x, (0.5 * self.skin) ** 2)[0] > (0.5 * self.skin) ** 2:
            self.build(x)
            return True
        return False

    def cut_near(self, x: np.ndarray) -> None:
        """Cut the current lists' upper halves to the pairs within h at x (n, d)
        (:func:`near_upper`): ``(near_ends, near_indices, upper)`` is then a list over the
        same rows, for passes that do not move particles (the impulse passes)."""
        n = x.shape[0]
        if self.near_ends.shape[0] != n + 1:
            self.near_ends = np.zeros(n + 1, dtype=np.int64)
        if self.near_indices.shape[0] < self.indices.shape[0]:
            self.near_indices = np.empty(self.indices.shape[0], dtype=np.int32)
        near_upper(
            x, self.h, self.offsets, self.indices, self.upper, self.near_indices, self.near_ends
        )

    def _displacements(self, x: np.ndarray, move2: float) -> tuple[float, int]:
        """Squared displacements since the build into ``self._disp2`` (n,) and the indices of
        the movers (beyond move2) into ``self._movers[:count]``, reused scratch; returns the
        largest and the count."""
        n, d = x.shape
        if self._disp2.shape[0] != n:
            self._disp2 = np.empty(n)
            self._movers = np.empty(n, dtype=np.int64)
        if self._box[0].shape[0] != d:
            self._box = (np.empty(d), np.empty(d))
        return displacements_sq(x, self._x_ref, self._disp2, move2, self._movers, *self._box)


def brute_force_pairs(x: np.ndarray, cutoff: float) -> list[list[int]]:
    """Oracle: for each i, the sorted j != i with ``|x_j - x_i| < cutoff``. O(n^2) numpy."""
    diff = x[None, :, :] - x[:, None, :]
    r2 = np.einsum("ijk,ijk->ij", diff, diff)
    np.fill_diagonal(r2, np.inf)
    return [list(np.nonzero(row < cutoff * cutoff)[0]) for row in r2]


class SortedNeighbourList(NeighbourList):
    """Verlet lists over particles that are re-sorted by grid cell at every build.

    ``refresh(x)`` returns the permutation applied to the particles at a rebuild (``x[perm]``
    is the new order; the caller must permute its other per-particle arrays the same way with
    :func:`permute_state`), or None when the lists were kept: still
    valid, or, with ``patch=True``, completed by the pairs in ``extra_offsets`` /
    ``extra_indices`` (``n_extra`` of them, rows ``extra_rows``), which a pass must take too. The
    longest grid axis varies slowest, so ``slabs`` (m+1,) cuts the sorted particles into
    contiguous slabs at least two cutoffs thick along it, cut where their work is equal
    (:func:`slab_edges`): the unit of the parallel passes.
    """

    def __init__(self, h: float, skin: float):
        super().__init__(h, skin)
        self.slabs = np.zeros(2, dtype=np.int64)
        self.tasks = np.full((2, 1, 1), -1, dtype=np.int64)  # see slab_schedule
        self._tmp: np.ndarray | None = None
        self._buffers: dict[str, np.ndarray] = {}
        self.cell = self.cutoff
        # r: grid cells are cutoff / r; None: 1 in 3D, 2 in 2D (see the note above the sweep)
        self.cells_per_cutoff: int | None = None
        self.chunk = 256  # particles per chunk of the one-sweep build (the unit of threads)
        self._cap = 16  # room per particle in a chunk's region; adapts after each build
        self.overflows = 0  # sweeps redone because a chunk did not fit (diagnostics)
        # pairs the lists lack, found by refresh(x, patch=True) (see patch_pairs): CSR over all
        # n rows, every entry j > i; empty (n_extra == 0) after a build or a plain refresh
        self.extra_offsets = np.zeros(1, dtype=np.int64)
        self.extra_indices = np.zeros(0, dtype=np.int32)
        self.n_extra = 0
        self.extra_rows = (0, 0)  # the rows [i0, i1) that hold the extra pairs
        self.patches = 0  # refreshes answered by a patch instead of a build (diagnostics)
        self.patched_pairs = 0  # missing pairs those patches found, in all (diagnostics)
        self._grid: tuple | None = None  # (start, sorted dims, lo, axes) of the last build
        self._patch_cap = 4  # room per mover for its missing pairs; grows when short

    def cells_per(self, d: int) -> int:
        """r, the grid cells per cutoff of a d-dimensional build (``cells_per_cutoff``, or the
        default of d: 1 in 3D, 2 in 2D); a scattered scene's grid may coarsen below it."""
        return self.cells_per_cutoff or (1 if d == 3 else 2)

    def _buffer(self, name: str, size: int, dtype) -> np.ndarray:
        """A reusable work array of at least ``size`` entries (grown by a quarter when short)."""
        buf = self._buffers.get(name)
        if buf is None or buf.shape[0] < size:
            buf = np.empty(size + size // 4 + 16, dtype=dtype)
            self._buffers[name] = buf
        return buf

    def build_sorted(self, x: np.ndarray, box: tuple | None = None) -> np.ndarray:
        """Sort x (n, d) by cell in place, build lists and slabs; return the permutation.
        box: x's (lo, hi) bounds when known (from the displacement check)."""
        n, d = x.shape
        lo, cell, dims = grid_for(x, self.cutoff / self.cells_per(d), box)
        r = int(np.ceil(self.cutoff / cell - 1e-12))  # stencil half-width in cells (or less)
        reach = run_reach(d, r, cell, self.cutoff)
        axes = np.argsort(-dims, kind="stable").astype(np.int64)
        ncells = int(np.prod(dims))
        perm = self._buffer("perm", n, np.int64)[:n]
        key = self._buffer("key", n, np.int64)[:n]
        start = self._buffer("start", ncells + 1, np.int64)[: ncells + 1]
        cell_sort(x, lo, cell, dims, axes, perm, key, start, self._buffer("scratch", n, np.int64))
        if self._tmp is None or self._tmp.shape != x.shape:
            self._tmp = np.empty_like(x)
        if self._x_ref is None or self._x_ref.shape != x.shape:
            self._x_ref = np.empty_like(x)
        permute_rows_ref(x, perm, self._tmp, self._x_ref)  # x_ref: the sorted x
        if self.offsets.shape[0] != n + 1:
            self.offsets = np.zeros(n + 1, dtype=np.int64)
        if self.upper.shape[0] != n:
            self.upper = np.empty(n, dtype=np.int64)
        if d == 3:
            kernel = sorted_upper_3d
        elif d == 2:
            kernel = sorted_upper_2d
        else:
            raise ValueError(f"sorted neighbour lists support 2 or 3 dimensions, not {d}")
        chunk = self.chunk
        nch = max((n + chunk - 1) // chunk, 1)
        counts = self._buffer("counts", n, np.int64)[:n]
        rstart = self._buffer("rstart", n, np.int64)[:n]
        need = self._buffer("need", nch, np.int64)[:nch]
        sdims = np.ascontiguousarray(dims[axes])
        while True:  # one sweep, unless the room per particle (cap) was too small
            cap = self._cap
            if nch * (chunk * cap + _SINK) >= 2**32:  # the kernels index with uint32
                raise ValueError(
                    f"{n} particles need more than 2^32 list slots; use fewer "
                    "particles per run or a smaller neighbour_skin"
                )
            buf = self._buffer("upper_halves", nch * (chunk * cap + _SINK), np.int32)
            bad = kernel(
                x, self.cutoff, key, start, sdims, r, reach, chunk, cap, buf, counts, rstart, need
            )
            # next time: room for the fullest chunk, with a margin
            self._cap = int(np.ceil(1.1 * int(need.max(initial=0)) / chunk)) + 2
            if bad == 0:
                break
            self.overflows += 1
        # slabs at least 2r cells of the slowest axis thick (two cutoffs): a slab's particles
        # reach r cells into each neighbour slab, so slabs of one parity never share one;
        # cut where they carry equal work (see slab_edges)
        plane = int(np.prod(sdims[1:]))
        layer_start = start[::plane]  # (layers+1,): particles of each layer of the slowest axis
        sizes = np.diff(layer_start)
        work = sizes.copy()
        if n:  # plus each layer's upper-half entries (reduceat: a value, not 0, when empty;
            # indices clamped to n - 1 for empty trailing layers, which drops nothing: the last
            # particle has no j > i)
            work += np.where(
                sizes > 0, np.add.reduceat(counts, np.minimum(layer_start[:-1], n - 1)), 0
            )
        edges = slab_edges(work, 2 * r)
        self.slabs = layer_start[edges].astype(np.int64)
        total = 2 * int(counts.sum())
        if self.indices.shape[0] < total:
            self.indices = np.empty(int(total * 1.25) + 16, dtype=np.int32)
        assemble_lists(
            buf,
            counts,
            rstart,
            self.slabs,
            self.offsets,
            self.upper,
            self.indices,
            self._buffer("fill", n, np.int64)[:n],
        )
        self.tasks = slab_schedule(np.diff(self.offsets[self.slabs]), numba.get_num_threads())
        self.cell = cell
        self._grid = (start, sdims, lo, axes)
        self.n_extra = 0
        self.builds += 1
        return perm

    def warm_up(self, d: int) -> None:
        """Compile (or load) the kernels of a patched refresh, which a run may first need many
        steps in: a throwaway list over two particles of dimension d, just beyond the cutoff,
        moved to within h of each other (one missing pair)."""
        if self.skin == 0.0:
            return  # every refresh builds: no patch
        x = np.zeros((2, d))
        x[1, 0] = self.cutoff + 0.01 * self.h  # not listed; both move to within h
        nb = SortedNeighbourList(self.h, self.skin)
        nb.patch_max_fraction, nb.patch_max_move = 1.0, np.inf
        nb.refresh(x)
        y = nb._x_ref.copy()
        step = 0.5 * self.skin + 0.01 * self.h
        y[np.argmin(y[:, 0]), 0] += step
        y[np.argmax(y[:, 0]), 0] -= step
        nb.refresh(y, patch=True)
        if nb.n_extra != 1:
            raise RuntimeError("neighbour-list warm-up: the patch found no pair")

    def build(self, x: np.ndarray) -> None:  # a plain build would break the sorted invariant
        raise TypeError("SortedNeighbourList rebuilds through refresh(), which re-sorts")

    # a patch is tried while movers are at most this fraction of the particles and have moved
    # at most this many h; beyond that a build is cheaper (or the scan too wide). A patch
    # costs about twice as much a mover as a build a particle, so it pays up to a quarter of
    # movers; tighter limits rebuilt far more often in a splash
    patch_max_fraction = 0.25
    patch_max_move = 2.0

    def refresh(self, x: np.ndarray, patch: bool = False):  # type: ignore[override]
        """Rebuild (and re-sort) when some particle moved more than half the skin; returns the
        permutation, or None when the lists were kept.

        With ``patch`` (for passes over upper halves that test r < h themselves: the impulse
        passes), a few movers are answered by :func:`patch_pairs` instead: the lists are kept
        and the pairs they lack are put in ``extra_offsets`` / ``extra_indices`` (j > i), which
        the pass must take as well. Deterministic: the choice and the pairs depend on x and the
        last build only.
        """
        self.n_extra = 0
        if self._x_ref is None or self.skin == 0.0 or self._x_ref.shape != x.shape:
            return self.build_sorted(x)
        n = x.shape[0]
        move2 = (0.5 * self.skin) ** 2
        m2, movers = self._displacements(x, move2)
        disp2 = self._disp2
        if m2 <= move2:
            return None
        if not patch or m2 > (self.patch_max_move * self.h) ** 2:
            return self.build_sorted(x, self._box)
        if movers > self.patch_max_fraction * n:
            return self.build_sorted(x, self._box)
        start, sdims, lo, axes = self._grid  # type: ignore[misc]
        mv = self._movers[:movers]
        found = self._buffer("found", movers, np.int64)[:movers]
        while True:  # room for a few pairs a mover (typically 0-2); regrown if short
            cap = self._patch_cap
            out = self._buffer("patch_out", 2 * cap * movers, np.int32)
            out = out[: 2 * cap * movers].reshape(movers, cap, 2)
            most = patch_pairs(
                x,
                self._x_ref,
                disp2,
                move2,
                mv,
                self.h,
                self.cutoff,
                self.cell,
                lo,
                axes,
                start,
                sdims,
                out,
                found,
            )
            if most <= cap:
                break
            self._patch_cap = 2 * most
        m = int(found.sum())
        pairs = self._buffer("extra_pairs", 2 * m + 2, np.int32)[: 2 * m].reshape(m, 2)
        gather_pairs(out, found, pairs)
        if m:  # pairs sorted by (i, j): temporaries of m (missing pairs), not of n
            pairs = pairs[np.lexsort((pairs[:m, 1], pairs[:m, 0]))]
            if self.extra_offsets.shape[0] != n + 1:
                self.extra_offsets = np.zeros(n + 1, dtype=np.int64)
            fill_offsets(np.ascontiguousarray(pairs[:, 0]), self.extra_offsets)
            self.extra_indices = np.ascontiguousarray(pairs[:, 1])
            self.extra_rows = (int(pairs[0, 0]), int(pairs[-1, 0]) + 1)
        self.n_extra = m
        self.patched_pairs += m
        self.patches += 1
        return None
