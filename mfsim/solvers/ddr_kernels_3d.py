"""The pair passes of :mod:`mfsim.solvers.ddr_kernels`, written out for three dimensions.

Same signatures, same visiting order and the same arithmetic in the same order as the
dimension-generic kernels (which stay the reference, and what 2D scenes run), so results are
identical: ``tests/test_kernels_3d.py`` checks them bit for bit on random 3D scenes. What
differs is only how the work reaches the machine:

* x_i (and v_i in the impulse passes) lives in registers for the whole row: the generic
  kernels re-read it from memory after every write to x_j or v_j, because the compiler cannot
  rule out j == i;
* indices are cast to unsigned before use (no wraparound check per access);
* relaxation takes each row in branch-free sweeps: r and the weight max(1 - r/h, 0) of each
  entry, 8 entries at a time (:func:`mfsim.solvers.simd.dist8`); the density sums over them,
  scalar and in order (with the per-fluid rest-density sum of eq. (3)); each entry's
  |D| / r, in a loop LLVM runs on vector lanes; then the displacements, in order. A candidate
  beyond h gets weight 0 and moves nothing, where the generic kernel skips it with a branch
  that mispredicts for about half of the candidates.
"""

from __future__ import annotations

import math

import numba
import numpy as np

from mfsim.jit import kernel
from mfsim.solvers.ddr_kernels import _COINCIDENT
from mfsim.solvers.simd import dist8

# Indices cast to unsigned before indexing: numba then drops the negative-index wraparound
# select from every x[j], v[j] (same values, faster passes).
_U = numba.uint32

# In the interface pass and relaxation q = r / h is computed as r * inv_h, inv_h = 1 / h
# worked out once: a division less a pair. The same value when
# h is a power of two (every shipped scene has h = 1), else within an ulp of r / h; the
# generic kernels (mfsim.solvers.ddr_kernels) do the same, so both give the same results.
# Viscosity keeps r / h: there it is off the chain that bounds the pass.


# ----------------------------------------------------------------- pair impulses
@kernel
def interface_impulses(x, v, labels, kint, h, dt, offsets, indices, upper, i0, i1):
    """Sakamoto eqs. (5)-(6), 3D; see :func:`mfsim.solvers.ddr_kernels.interface_impulses`."""
    h2 = h * h
    inv_h = 1.0 / h
    rmin = _COINCIDENT * h
    for i in range(i0, i1):
        li = labels[i]
        xi0, xi1, xi2 = x[i, 0], x[i, 1], x[i, 2]
        vi0, vi1, vi2 = v[i, 0], v[i, 1], v[i, 2]
        for p in range(upper[i], offsets[i + 1]):
            j = _U(indices[p])
            t0 = x[j, 0] - xi0
            t1 = x[j, 1] - xi1
            t2 = x[j, 2] - xi2
            r2 = t0 * t0 + t1 * t1 + t2 * t2
            if r2 >= h2:
                continue
            r = math.sqrt(r2)
            if r < rmin:
                continue
            lj = labels[j]
            s = 1.0 if li == lj else -1.0
            mag = 0.5 * kint[li, lj] * s * (1.0 - r * inv_h) * dt / r
            vi0 += mag * t0
            vi1 += mag * t1
            vi2 += mag * t2
            v[j, 0] -= mag * t0
            v[j, 1] -= mag * t1
            v[j, 2] -= mag * t2
        v[i, 0], v[i, 1], v[i, 2] = vi0, vi1, vi2


@kernel
def cohesion_impulses(x, v, k, h, dt, offsets, indices, upper, i0, i1):
    """Sakamoto eq. (5) with one fluid, 3D."""
    h2 = h * h
    inv_h = 1.0 / h
    rmin = _COINCIDENT * h
    for i in range(i0, i1):
        xi0, xi1, xi2 = x[i, 0], x[i, 1], x[i, 2]
        vi0, vi1, vi2 = v[i, 0], v[i, 1], v[i, 2]
        for p in range(upper[i], offsets[i + 1]):
            j = _U(indices[p])
            t0 = x[j, 0] - xi0
            t1 = x[j, 1] - xi1
            t2 = x[j, 2] - xi2
            r2 = t0 * t0 + t1 * t1 + t2 * t2
            if r2 >= h2:
                continue
            r = math.sqrt(r2)
            if r < rmin:
                continue
            mag = 0.5 * k * (1.0 - r * inv_h) * dt / r
            vi0 += mag * t0
            vi1 += mag * t1
            vi2 += mag * t2
            v[j, 0] -= mag * t0
            v[j, 1] -= mag * t1
            v[j, 2] -= mag * t2
        v[i, 0], v[i, 1], v[i, 2] = vi0, vi1, vi2


# Viscosity's chain: each pair's u reads v_i as the last pair left it, and v_i's update needs
# u, so a row is one chain of dependent arithmetic (about 40 cycles a pair), and one row after
# another. Two slabs of one parity share no particle and no neighbour, so a task that runs
# two of them runs them as two interleaved streams, one pair of each per turn, each stream
# walking its own rows in order: two independent chains, the same operations on each
# particle in the same order (bit-identical to running one slab and then the other). The
# streams run free of each other's row ends, which beat pairing the k-th rows of the two slabs.
# The interface pass and relaxation have no such chain (their sums do not feed back into a
# pair) and gain nothing from pairing rows.
@kernel(inline="always")
def _viscosity_pair(
    x, v, labels, alpha, beta, h, h2, rmin, dt, j, li, xi0, xi1, xi2, vi0, vi1, vi2
):
    """One pair (i, j) of eqs. (7)-(8) (i < j): v_j changes in memory, v_i's new components
    are returned. j unsigned; a pair beyond h or coincident changes nothing."""
    t0 = x[j, 0] - xi0
    t1 = x[j, 1] - xi1
    t2 = x[j, 2] - xi2
    r2 = t0 * t0 + t1 * t1 + t2 * t2
    if r2 >= h2:
        return vi0, vi1, vi2
    r = math.sqrt(r2)
    if r < rmin:
        return vi0, vi1, vi2
    vj0, vj1, vj2 = v[j, 0], v[j, 1], v[j, 2]
    ir = 1.0 / r
    c = 0.5 * dt * (1.0 - r / h) * ir  # off the chain through v_i
    # receding pairs (u <= 0) get u = 0, so mag = 0: no branch on u
    u = max(((vi0 - vj0) * t0 + (vi1 - vj1) * t1 + (vi2 - vj2) * t2) * ir, 0.0)
    lj = labels[j]
    sa = 0.5 * (alpha[li] + alpha[lj])
    sb = 0.5 * (beta[li] + beta[lj])
    mag = c * (sa + sb * u) * u
    v[j, 0] = vj0 + mag * t0
    v[j, 1] = vj1 + mag * t1
    v[j, 2] = vj2 + mag * t2
    return vi0 - mag * t0, vi1 - mag * t1, vi2 - mag * t2


@kernel(inline="always")
def _viscosity_pair_single(x, v, alpha, beta, h, h2, rmin, dt, j, xi0, xi1, xi2, vi0, vi1, vi2):
    """:func:`_viscosity_pair` with one fluid's alpha and beta (Clavet 2005 Algorithm 5)."""
    t0 = x[j, 0] - xi0
    t1 = x[j, 1] - xi1
    t2 = x[j, 2] - xi2
    r2 = t0 * t0 + t1 * t1 + t2 * t2
    if r2 >= h2:
        return vi0, vi1, vi2
    r = math.sqrt(r2)
    if r < rmin:
        return vi0, vi1, vi2
    vj0, vj1, vj2 = v[j, 0], v[j, 1], v[j, 2]
    ir = 1.0 / r
    c = 0.5 * dt * (1.0 - r / h) * ir
    u = max(((vi0 - vj0) * t0 + (vi1 - vj1) * t1 + (vi2 - vj2) * t2) * ir, 0.0)
    mag = c * (alpha + beta * u) * u
    v[j, 0] = vj0 + mag * t0
    v[j, 1] = vj1 + mag * t1
    v[j, 2] = vj2 + mag * t2
    return vi0 - mag * t0, vi1 - mag * t1, vi2 - mag * t2


@kernel
def viscosity_impulses(x, v, labels, alpha, beta, h, dt, offsets, indices, upper, i0, i1):
    """Per-fluid viscosity, Sakamoto eqs. (7)-(8), 3D."""
    h2 = h * h
    rmin = _COINCIDENT * h
    for i in range(i0, i1):
        li = labels[i]
        xi0, xi1, xi2 = x[i, 0], x[i, 1], x[i, 2]
        vi0, vi1, vi2 = v[i, 0], v[i, 1], v[i, 2]
        for p in range(upper[i], offsets[i + 1]):
            vi0, vi1, vi2 = _viscosity_pair(
                x,
                v,
                labels,
                alpha,
                beta,
                h,
                h2,
                rmin,
                dt,
                _U(indices[p]),
                li,
                xi0,
                xi1,
                xi2,
                vi0,
                vi1,
                vi2,
            )
        v[i, 0], v[i, 1], v[i, 2] = vi0, vi1, vi2


@kernel
def viscosity_impulses_two(
    x, v, labels, alpha, beta, h, dt, offsets, indices, upper, a0, a1, b0, b1
):
    """:func:`viscosity_impulses` over rows [a0, a1) and [b0, b1), which must share no
    particle and no neighbour (two slabs of one parity), interleaved: two streams, each
    walking its own rows in order, one pair of each per turn (a stream at the end of a row
    stores v_i and takes its next row in that turn), until one range ends; the other's rest
    alone. Bit-identical to the two ranges one after the other."""
    h2 = h * h
    rmin = _COINCIDENT * h
    ia, ib = a0, b0
    if ia >= a1 or ib >= b1:
        viscosity_impulses(x, v, labels, alpha, beta, h, dt, offsets, indices, upper, a0, a1)
        viscosity_impulses(x, v, labels, alpha, beta, h, dt, offsets, indices, upper, b0, b1)
        return
    la, lb = labels[ia], labels[ib]
    xa0, xa1, xa2 = x[ia, 0], x[ia, 1], x[ia, 2]
    xb0, xb1, xb2 = x[ib, 0], x[ib, 1], x[ib, 2]
    va0, va1, va2 = v[ia, 0], v[ia, 1], v[ia, 2]
    vb0, vb1, vb2 = v[ib, 0], v[ib, 1], v[ib, 2]
    pa, ea = upper[ia], offsets[ia + 1]
    pb, eb = upper[ib], offsets[ib + 1]
    while True:
        if pa < ea:
            va0, va1, va2 = _viscosity_pair(
                x,
                v,
                labels,
                alpha,
                beta,
                h,
                h2,
                rmin,
                dt,
                _U(indices[pa]),
                la,
                xa0,
                xa1,
                xa2,
                va0,
                va1,
                va2,
            )
            pa += 1
        else:  # row ia done: its v_i, then the next row (v_i read after the row's writes)
            v[ia, 0], v[ia, 1], v[ia, 2] = va0, va1, va2
            ia += 1
            if ia == a1:
                break
            la = labels[ia]
            xa0, xa1, xa2 = x[ia, 0], x[ia, 1], x[ia, 2]
            va0, va1, va2 = v[ia, 0], v[ia, 1], v[ia, 2]
            pa, ea = upper[ia], offsets[ia + 1]
        if pb < eb:
            vb0, vb1, vb2 = _viscosity_pair(
                x,
                v,
                labels,
                alpha,
                beta,
                h,
                h2,
                rmin,
                dt,
                _U(indices[pb]),
                lb,
                xb0,
                xb1,
                xb2,
                vb0,
                vb1,
                vb2,
            )
            pb += 1
        else:
            v[ib, 0], v[ib, 1], v[ib, 2] = vb0, vb1, vb2
            ib += 1
            if ib == b1:
                break
            lb = labels[ib]
            xb0, xb1, xb2 = x[ib, 0], x[ib, 1], x[ib, 2]
            vb0, vb1, vb2 = v[ib, 0], v[ib, 1], v[ib, 2]
            pb, eb = upper[ib], offsets[ib + 1]
    if ia < a1:  # range b ended: the rest of row ia, then a's other rows
        for p in range(pa, ea):
            va0, va1, va2 = _viscosity_pair(
                x,
                v,
                labels,
                alpha,
                beta,
                h,
                h2,
                rmin,
                dt,
                _U(indices[p]),
                la,
                xa0,
                xa1,
                xa2,
                va0,
                va1,
                va2,
            )
        v[ia, 0], v[ia, 1], v[ia, 2] = va0, va1, va2
        viscosity_impulses(x, v, labels, alpha, beta, h, dt, offsets, indices, upper, ia + 1, a1)
    else:  # range a ended (b may have a row in progress)
        for p in range(pb, eb):
            vb0, vb1, vb2 = _viscosity_pair(
                x,
                v,
                labels,
                alpha,
                beta,
                h,
                h2,
                rmin,
                dt,
                _U(indices[p]),
                lb,
                xb0,
                xb1,
                xb2,
                vb0,
                vb1,
                vb2,
            )
        v[ib, 0], v[ib, 1], v[ib, 2] = vb0, vb1, vb2
        viscosity_impulses(x, v, labels, alpha, beta, h, dt, offsets, indices, upper, ib + 1, b1)


@kernel
def viscosity_impulses_single(x, v, alpha, beta, h, dt, offsets, indices, upper, i0, i1):
    """Clavet 2005 Algorithm 5 (applyViscosity), 3D."""
    h2 = h * h
    rmin = _COINCIDENT * h
    for i in range(i0, i1):
        xi0, xi1, xi2 = x[i, 0], x[i, 1], x[i, 2]
        vi0, vi1, vi2 = v[i, 0], v[i, 1], v[i, 2]
        for p in range(upper[i], offsets[i + 1]):
            vi0, vi1, vi2 = _viscosity_pair_single(
                x, v, alpha, beta, h, h2, rmin, dt, _U(indices[p]), xi0, xi1, xi2, vi0, vi1, vi2
            )
        v[i, 0], v[i, 1], v[i, 2] = vi0, vi1, vi2


@kernel
def viscosity_impulses_single_two(
    x, v, alpha, beta, h, dt, offsets, indices, upper, a0, a1, b0, b1
):
    """:func:`viscosity_impulses_single` over two independent ranges, interleaved as in
    :func:`viscosity_impulses_two`: the same loop line for line with the one-fluid pair (keep
    the two in step; both are checked against the ranges run one after the other)."""
    h2 = h * h
    rmin = _COINCIDENT * h
    ia, ib = a0, b0
    if ia >= a1 or ib >= b1:
        viscosity_impulses_single(x, v, alpha, beta, h, dt, offsets, indices, upper, a0, a1)
        viscosity_impulses_single(x, v, alpha, beta, h, dt, offsets, indices, upper, b0, b1)
        return
    xa0, xa1, xa2 = x[ia, 0], x[ia, 1], x[ia, 2]
    xb0, xb1, xb2 = x[ib, 0], x[ib, 1], x[ib, 2]
    va0, va1, va2 = v[ia, 0], v[ia, 1], v[ia, 2]
    vb0, vb1, vb2 = v[ib, 0], v[ib, 1], v[ib, 2]
    pa, ea = upper[ia], offsets[ia + 1]
    pb, eb = upper[ib], offsets[ib + 1]
    while True:
        if pa < ea:
            va0, va1, va2 = _viscosity_pair_single(
                x, v, alpha, beta, h, h2, rmin, dt, _U(indices[pa]), xa0, xa1, xa2, va0, va1, va2
            )
            pa += 1
        else:
            v[ia, 0], v[ia, 1], v[ia, 2] = va0, va1, va2
            ia += 1
            if ia == a1:
                break
            xa0, xa1, xa2 = x[ia, 0], x[ia, 1], x[ia, 2]
            va0, va1, va2 = v[ia, 0], v[ia, 1], v[ia, 2]
            pa, ea = upper[ia], offsets[ia + 1]
        if pb < eb:
            vb0, vb1, vb2 = _viscosity_pair_single(
                x, v, alpha, beta, h, h2, rmin, dt, _U(indices[pb]), xb0, xb1, xb2, vb0, vb1, vb2
            )
            pb += 1
        else:
            v[ib, 0], v[ib, 1], v[ib, 2] = vb0, vb1, vb2
            ib += 1
            if ib == b1:
                break
            xb0, xb1, xb2 = x[ib, 0], x[ib, 1], x[ib, 2]
            vb0, vb1, vb2 = v[ib, 0], v[ib, 1], v[ib, 2]
            pb, eb = upper[ib], offsets[ib + 1]
    if ia < a1:
        for p in range(pa, ea):
            va0, va1, va2 = _viscosity_pair_single(
                x, v, alpha, beta, h, h2, rmin, dt, _U(indices[p]), xa0, xa1, xa2, va0, va1, va2
            )
        v[ia, 0], v[ia, 1], v[ia, 2] = va0, va1, va2
        viscosity_impulses_single(x, v, alpha, beta, h, dt, offsets, indices, upper, ia + 1, a1)
    else:
        for p in range(pb, eb):
            vb0, vb1, vb2 = _viscosity_pair_single(
                x, v, alpha, beta, h, h2, rmin, dt, _U(indices[p]), xb0, xb1, xb2, vb0, vb1, vb2
            )
        v[ib, 0], v[ib, 1], v[ib, 2] = vb0, vb1, vb2
        viscosity_impulses_single(x, v, alpha, beta, h, dt, offsets, indices, upper, ib + 1, b1)


# ----------------------------------------------------------------- relaxation
@kernel
def _displace_row(
    x, i, xi0, xi1, xi2, pressure, pressure_near, h, dt, o, e, indices, rbuf, wbuf, mbuf
):
    """Clavet's displacements over row [o, e) of i, branch-free (candidates beyond h have
    weight 0); x_j moves at once, x_i after the row (Clavet 2005 Algorithm 2). rbuf, wbuf:
    r and w = max(1 - r/h, 0) of each entry, from the density sweep; mbuf: scratch of as
    many slots."""
    rmin = _COINCIDENT * h
    half_dt2 = 0.5 * dt * dt
    # each entry's mag / r first, in a loop of its own that LLVM runs on vector lanes (no
    # chain: the same operations, so the same values); the division was the row loop's
    # slowest step on AMD Zen 4
    for q in range(e - o):
        w = wbuf[_U(q)]
        mbuf[_U(q)] = half_dt2 * (pressure * w + pressure_near * w * w) / rbuf[_U(q)]
    d0 = 0.0
    d1 = 0.0
    d2 = 0.0
    for p in range(o, e):
        r = rbuf[_U(p - o)]
        j = _U(indices[p])
        if r < rmin:
            # coincident: no direction; separate along axis 0 by index order (deterministic)
            w = wbuf[_U(p - o)]
            mag = half_dt2 * (pressure * w + pressure_near * w * w)
            s = 1.0 if j > i else -1.0
            x[j, 0] += s * mag
            d0 -= s * mag
            continue
        m = mbuf[_U(p - o)]
        dd0 = m * (x[j, 0] - xi0)
        dd1 = m * (x[j, 1] - xi1)
        dd2 = m * (x[j, 2] - xi2)
        x[j, 0] += dd0
        x[j, 1] += dd1
        x[j, 2] += dd2
        d0 -= dd0
        d1 -= dd1
        d2 -= dd2
    x[i, 0] = xi0 + d0
    x[i, 1] = xi1 + d1
    x[i, 2] = xi2 + d2


@kernel(inline="always")
def _distances(x, indices, m, o, e, xi0, xi1, xi2, inv_h, rbuf, wbuf):
    """r and w = max(1 - r/h, 0) of row [o, e) of i into rbuf, wbuf[: e - o] (each with 8
    slots to spare): 8 entries at a time (:func:`mfsim.solvers.simd.dist8`, the same values),
    entries within 8 of the end of indices (m = len(indices)) one at a time. The sums over
    them stay scalar and in order, so the densities are the entry-by-entry loop's, bit for
    bit."""
    p0 = o
    while p0 < e and p0 + 8 <= m:
        dist8(x, indices, p0, min(e - p0, 8), xi0, xi1, xi2, inv_h, rbuf, wbuf, p0 - o)
        p0 += 8
    for p in range(p0, e):
        j = _U(indices[p])
        t0 = x[j, 0] - xi0
        t1 = x[j, 1] - xi1
        t2 = x[j, 2] - xi2
        r = math.sqrt(t0 * t0 + t1 * t1 + t2 * t2)
        rbuf[_U(p - o)] = r
        wbuf[_U(p - o)] = max(1.0 - r * inv_h, 0.0)


@kernel
def relax_multi(x, labels, rho0, ktension, k, k_near, h, dt, offsets, indices, i0, i1):
    """Multi-fluid double density relaxation, Sakamoto eqs. (1)-(4), 3D; see
    :func:`mfsim.solvers.ddr_kernels.relax_multi`."""
    rbuf = np.empty(64)
    wbuf = np.empty(64)
    mbuf = np.empty(64)
    inv_h = 1.0 / h
    m = indices.shape[0]
    for i in range(i0, i1):
        o, e = offsets[i], offsets[i + 1]
        if e - o + 8 > rbuf.shape[0]:  # dist8 writes 8 slots at a time
            rbuf = np.empty(2 * (e - o) + 8)
            wbuf = np.empty(2 * (e - o) + 8)
            mbuf = np.empty(2 * (e - o) + 8)
        xi0, xi1, xi2 = x[i, 0], x[i, 1], x[i, 2]
        _distances(x, indices, m, o, e, xi0, xi1, xi2, inv_h, rbuf, wbuf)
        rho = 0.0
        rho_near = 0.0
        mix = 0.0
        for p in range(o, e):  # eqs. (1)-(2) and the rest-density sum of eq. (3)
            w = wbuf[_U(p - o)]
            rho += w * w
            rho_near += w * w * w
            mix += w * w * rho0[labels[_U(indices[p])]]
        if rho == 0.0:
            continue
        kt = ktension[labels[i]]
        _displace_row(
            x,
            i,
            xi0,
            xi1,
            xi2,
            kt * k * (rho - mix / rho),
            kt * k_near * rho_near,
            h,
            dt,
            o,
            e,
            indices,
            rbuf,
            wbuf,
            mbuf,
        )


@kernel
def relax_single(x, rho0, k, k_near, h, dt, offsets, indices, i0, i1):
    """Clavet 2005 Algorithm 2 (doubleDensityRelaxation), one fluid, 3D."""
    rbuf = np.empty(64)
    wbuf = np.empty(64)
    mbuf = np.empty(64)
    inv_h = 1.0 / h
    m = indices.shape[0]
    for i in range(i0, i1):
        o, e = offsets[i], offsets[i + 1]
        if e - o + 8 > rbuf.shape[0]:  # dist8 writes 8 slots at a time
            rbuf = np.empty(2 * (e - o) + 8)
            wbuf = np.empty(2 * (e - o) + 8)
            mbuf = np.empty(2 * (e - o) + 8)
        xi0, xi1, xi2 = x[i, 0], x[i, 1], x[i, 2]
        _distances(x, indices, m, o, e, xi0, xi1, xi2, inv_h, rbuf, wbuf)
        rho = 0.0
        rho_near = 0.0
        for p in range(o, e):  # eqs. (1)-(2)
            w = wbuf[_U(p - o)]
            rho += w * w
            rho_near += w * w * w
        _displace_row(
            x,
            i,
            xi0,
            xi1,
            xi2,
            k * (rho - rho0),
            k_near * rho_near,
            h,
            dt,
            o,
            e,
            indices,
            rbuf,
            wbuf,
            mbuf,
        )


# ----------------------------------------------------------------- slab drivers (parallel)
# As in ddr_kernels: even slabs in parallel, then odd ones, by the tasks of tasks.
@kernel(parallel=True)
def interface_impulses_slabs(x, v, labels, kint, h, dt, offsets, indices, upper, slabs, tasks):
    for parity in range(2):
        for g in numba.prange(tasks.shape[1]):
            for q in range(tasks.shape[2]):
                s = tasks[parity, g, q]
                if s < 0:
                    break
                interface_impulses(
                    x, v, labels, kint, h, dt, offsets, indices, upper, slabs[s], slabs[s + 1]
                )


@kernel(parallel=True)
def cohesion_impulses_slabs(x, v, k, h, dt, offsets, indices, upper, slabs, tasks):
    for parity in range(2):
        for g in numba.prange(tasks.shape[1]):
            for q in range(tasks.shape[2]):
                s = tasks[parity, g, q]
                if s < 0:
                    break
                cohesion_impulses(x, v, k, h, dt, offsets, indices, upper, slabs[s], slabs[s + 1])


# Viscosity: a task's slabs two at a time, interleaved (see viscosity_impulses_two); an odd
# one alone.
@kernel(parallel=True)
def viscosity_impulses_slabs(
    x, v, labels, alpha, beta, h, dt, offsets, indices, upper, slabs, tasks
):
    width = tasks.shape[2]
    for parity in range(2):
        for g in numba.prange(tasks.shape[1]):
            for q in range(0, width, 2):
                s = tasks[parity, g, q]
                if s < 0:
                    break
                s2 = tasks[parity, g, q + 1] if q + 1 < width else -1
                if s2 < 0:
                    viscosity_impulses(
                        x,
                        v,
                        labels,
                        alpha,
                        beta,
                        h,
                        dt,
                        offsets,
                        indices,
                        upper,
                        slabs[s],
                        slabs[s + 1],
                    )
                else:
                    viscosity_impulses_two(
                        x,
                        v,
                        labels,
                        alpha,
                        beta,
                        h,
                        dt,
                        offsets,
                        indices,
                        upper,
                        slabs[s],
                        slabs[s + 1],
                        slabs[s2],
                        slabs[s2 + 1],
                    )


@kernel(parallel=True)
def viscosity_impulses_single_slabs(
    x, v, alpha, beta, h, dt, offsets, indices, upper, slabs, tasks
):
    width = tasks.shape[2]
    for parity in range(2):
        for g in numba.prange(tasks.shape[1]):
            for q in range(0, width, 2):
                s = tasks[parity, g, q]
                if s < 0:
                    break
                s2 = tasks[parity, g, q + 1] if q + 1 < width else -1
                if s2 < 0:
                    viscosity_impulses_single(
                        x, v, alpha, beta, h, dt, offsets, indices, upper, slabs[s], slabs[s + 1]
                    )
                else:
                    viscosity_impulses_single_two(
                        x,
                        v,
                        alpha,
                        beta,
                        h,
                        dt,
                        offsets,
                        indices,
                        upper,
                        slabs[s],
                        slabs[s + 1],
                        slabs[s2],
                        slabs[s2 + 1],
                    )


@kernel(parallel=True)
def relax_multi_slabs(x, labels, rho0, ktension, k, k_near, h, dt, offsets, indices, slabs, tasks):
    for parity in range(2):
        for g in numba.prange(tasks.shape[1]):
            for q in range(tasks.shape[2]):
                s = tasks[parity, g, q]
                if s < 0:
                    break
                relax_multi(
                    x,
                    labels,
                    rho0,
                    ktension,
                    k,
                    k_near,
                    h,
                    dt,
                    offsets,
                    indices,
                    slabs[s],
                    slabs[s + 1],
                )


@kernel(parallel=True)
def relax_single_slabs(x, rho0, k, k_near, h, dt, offsets, indices, slabs, tasks):
    for parity in range(2):
        for g in numba.prange(tasks.shape[1]):
            for q in range(tasks.shape[2]):
                s = tasks[parity, g, q]
                if s < 0:
                    break
                relax_single(x, rho0, k, k_near, h, dt, offsets, indices, slabs[s], slabs[s + 1])


# ----------------------------------------------------------------- mass-weighted variants
# [ddr] particle_mass = "density": the pair passes of ddr_kernels' mass-weighted section
# (same arithmetic in the same order, so the same results), written out for three
# components. mass (n,) float64 in the current particle order.
@kernel
def interface_impulses_mass(x, v, labels, mass, kint, h, dt, offsets, indices, upper, i0, i1):
    """Sakamoto eqs. (5)-(6) split by mass, 3D; see
    :func:`mfsim.solvers.ddr_kernels.interface_impulses_mass`."""
    h2 = h * h
    inv_h = 1.0 / h
    rmin = _COINCIDENT * h
    for i in range(i0, i1):
        li = labels[i]
        mi = mass[i]
        xi0, xi1, xi2 = x[i, 0], x[i, 1], x[i, 2]
        vi0, vi1, vi2 = v[i, 0], v[i, 1], v[i, 2]
        for p in range(upper[i], offsets[i + 1]):
            j = _U(indices[p])
            t0 = x[j, 0] - xi0
            t1 = x[j, 1] - xi1
            t2 = x[j, 2] - xi2
            r2 = t0 * t0 + t1 * t1 + t2 * t2
            if r2 >= h2:
                continue
            r = math.sqrt(r2)
            if r < rmin:
                continue
            lj = labels[j]
            s = 1.0 if li == lj else -1.0
            mag = kint[li, lj] * s * (1.0 - r * inv_h) * dt / r
            mj = mass[j]
            ci = mag * (mj / (mi + mj))
            cj = mag * (mi / (mi + mj))
            vi0 += ci * t0
            vi1 += ci * t1
            vi2 += ci * t2
            v[j, 0] -= cj * t0
            v[j, 1] -= cj * t1
            v[j, 2] -= cj * t2
        v[i, 0], v[i, 1], v[i, 2] = vi0, vi1, vi2


@kernel(inline="always")
def _viscosity_pair_mass(
    x, v, labels, mass, alpha, beta, h, h2, rmin, dt, j, li, mi, xi0, xi1, xi2, vi0, vi1, vi2
):
    """:func:`_viscosity_pair` split by mass: v_j changes in memory by I m_i / (m_i + m_j),
    v_i's new components (less I m_j / (m_i + m_j)) are returned."""
    t0 = x[j, 0] - xi0
    t1 = x[j, 1] - xi1
    t2 = x[j, 2] - xi2
    r2 = t0 * t0 + t1 * t1 + t2 * t2
    if r2 >= h2:
        return vi0, vi1, vi2
    r = math.sqrt(r2)
    if r < rmin:
        return vi0, vi1, vi2
    vj0, vj1, vj2 = v[j, 0], v[j, 1], v[j, 2]
    ir = 1.0 / r
    c = dt * (1.0 - r / h) * ir
    u = max(((vi0 - vj0) * t0 + (vi1 - vj1) * t1 + (vi2 - vj2) * t2) * ir, 0.0)
    lj = labels[j]
    sa = 0.5 * (alpha[li] + alpha[lj])
    sb = 0.5 * (beta[li] + beta[lj])
    mag = c * (sa + sb * u) * u
    mj = mass[j]
    ci = mag * (mj / (mi + mj))
    cj = mag * (mi / (mi + mj))
    v[j, 0] = vj0 + cj * t0
    v[j, 1] = vj1 + cj * t1
    v[j, 2] = vj2 + cj * t2
    return vi0 - ci * t0, vi1 - ci * t1, vi2 - ci * t2


@kernel
def viscosity_impulses_mass(
    x, v, labels, mass, alpha, beta, h, dt, offsets, indices, upper, i0, i1
):
    """Sakamoto eqs. (7)-(8) split by mass, 3D; see
    :func:`mfsim.solvers.ddr_kernels.viscosity_impulses_mass`."""
    h2 = h * h
    rmin = _COINCIDENT * h
    for i in range(i0, i1):
        li = labels[i]
        mi = mass[i]
        xi0, xi1, xi2 = x[i, 0], x[i, 1], x[i, 2]
        vi0, vi1, vi2 = v[i, 0], v[i, 1], v[i, 2]
        for p in range(upper[i], offsets[i + 1]):
            vi0, vi1, vi2 = _viscosity_pair_mass(
                x,
                v,
                labels,
                mass,
                alpha,
                beta,
                h,
                h2,
                rmin,
                dt,
                _U(indices[p]),
                li,
                mi,
                xi0,
                xi1,
                xi2,
                vi0,
                vi1,
                vi2,
            )
        v[i, 0], v[i, 1], v[i, 2] = vi0, vi1, vi2


@kernel
def _displace_row_mass(
    x, i, mass, xi0, xi1, xi2, pressure, pressure_near, h, dt, o, e, indices, rbuf, wbuf, mbuf
):
    """:func:`_displace_row` split by mass: x_j += D m_i / (m_i + m_j) at once,
    x_i -= D m_j / (m_i + m_j) after the row."""
    rmin = _COINCIDENT * h
    dt2 = dt * dt
    mi = mass[i]
    for q in range(e - o):  # |D| / r of each entry, on vector lanes (as _displace_row)
        w = wbuf[_U(q)]
        mbuf[_U(q)] = dt2 * (pressure * w + pressure_near * w * w) / rbuf[_U(q)]
    d0 = 0.0
    d1 = 0.0
    d2 = 0.0
    for p in range(o, e):
        r = rbuf[_U(p - o)]
        j = _U(indices[p])
        mj = mass[j]
        si = mj / (mi + mj)
        sj = mi / (mi + mj)
        if r < rmin:
            # coincident: no direction; separate along axis 0 by index order (deterministic)
            w = wbuf[_U(p - o)]
            mag = dt2 * (pressure * w + pressure_near * w * w)
            s = 1.0 if j > i else -1.0
            x[j, 0] += s * (mag * sj)
            d0 -= s * (mag * si)
            continue
        m = mbuf[_U(p - o)]
        cj = m * sj
        ci = m * si
        t0 = x[j, 0] - xi0
        t1 = x[j, 1] - xi1
        t2 = x[j, 2] - xi2
        x[j, 0] += cj * t0
        x[j, 1] += cj * t1
        x[j, 2] += cj * t2
        d0 -= ci * t0
        d1 -= ci * t1
        d2 -= ci * t2
    x[i, 0] = xi0 + d0
    x[i, 1] = xi1 + d1
    x[i, 2] = xi2 + d2


@kernel
def relax_multi_mass(x, labels, mass, rho0, ktension, k, k_near, h, dt, offsets, indices, i0, i1):
    """Multi-fluid double density relaxation split by mass, 3D; see
    :func:`mfsim.solvers.ddr_kernels.relax_multi_mass` (number densities, as
    :func:`relax_multi`)."""
    rbuf = np.empty(64)
    wbuf = np.empty(64)
    mbuf = np.empty(64)
    inv_h = 1.0 / h
    m = indices.shape[0]
    for i in range(i0, i1):
        o, e = offsets[i], offsets[i + 1]
        if e - o + 8 > rbuf.shape[0]:  # the distance sweep writes 8 slots at a time
            rbuf = np.empty(2 * (e - o) + 8)
            wbuf = np.empty(2 * (e - o) + 8)
            mbuf = np.empty(2 * (e - o) + 8)
        xi0, xi1, xi2 = x[i, 0], x[i, 1], x[i, 2]
        _distances(x, indices, m, o, e, xi0, xi1, xi2, inv_h, rbuf, wbuf)
        rho = 0.0
        rho_near = 0.0
        mix = 0.0
        for p in range(o, e):  # eqs. (1)-(2) and the rest-density sum of eq. (3)
            w = wbuf[_U(p - o)]
            rho += w * w
            rho_near += w * w * w
            mix += w * w * rho0[labels[_U(indices[p])]]
        if rho == 0.0:
            continue
        kt = ktension[labels[i]]
        _displace_row_mass(
            x,
            i,
            mass,
            xi0,
            xi1,
            xi2,
            kt * k * (rho - mix / rho),
            kt * k_near * rho_near,
            h,
            dt,
            o,
            e,
            indices,
            rbuf,
            wbuf,
            mbuf,
        )


@kernel(parallel=True)
def interface_impulses_mass_slabs(
    x, v, labels, mass, kint, h, dt, offsets, indices, upper, slabs, tasks
):
    for parity in range(2):
        for g in numba.prange(tasks.shape[1]):
            for q in range(tasks.shape[2]):
                s = tasks[parity, g, q]
                if s < 0:
                    break
                interface_impulses_mass(
                    x,
                    v,
                    labels,
                    mass,
                    kint,
                    h,
                    dt,
                    offsets,
                    indices,
                    upper,
                    slabs[s],
                    slabs[s + 1],
                )


@kernel(parallel=True)
def viscosity_impulses_mass_slabs(
    x, v, labels, mass, alpha, beta, h, dt, offsets, indices, upper, slabs, tasks
):
    for parity in range(2):
        for g in numba.prange(tasks.shape[1]):
            for q in range(tasks.shape[2]):
                s = tasks[parity, g, q]
                if s < 0:
                    break
                viscosity_impulses_mass(
                    x,
                    v,
                    labels,
                    mass,
                    alpha,
                    beta,
                    h,
                    dt,
                    offsets,
                    indices,
                    upper,
                    slabs[s],
                    slabs[s + 1],
                )


@kernel(parallel=True)
def relax_multi_mass_slabs(
    x, labels, mass, rho0, ktension, k, k_near, h, dt, offsets, indices, slabs, tasks
):
    for parity in range(2):
        for g in numba.prange(tasks.shape[1]):
            for q in range(tasks.shape[2]):
                s = tasks[parity, g, q]
                if s < 0:
                    break
                relax_multi_mass(
                    x,
                    labels,
                    mass,
                    rho0,
                    ktension,
                    k,
                    k_near,
                    h,
                    dt,
                    offsets,
                    indices,
                    slabs[s],
                    slabs[s + 1],
                )
