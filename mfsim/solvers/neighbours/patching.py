"""Displacements since the last build, and the pairs a kept list lacks (the patch)."""

from __future__ import annotations

import numba
import numpy as np

from mfsim.jit import kernel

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
    lo, hi (d,) get the per-axis min and max of x (what
    :func:`~mfsim.solvers.neighbours.grid.bounds` gives; untouched when n = 0): a build right
    after needs them, and this pass reads x anyway.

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
    cell starts, cells per sorted axis; see :func:`~mfsim.solvers.neighbours.grid.cell_sort`),
    cells of size ``cell``.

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
