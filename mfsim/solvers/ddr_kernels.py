"""Numba kernels of the multi-fluid double density relaxation step (docs/method.md sections 1-4).

Every kernel takes arrays and scalars only. Shapes: x, v, x_prev (n, d) float64; labels (n,)
int32 (fluid index); per-fluid arrays (f,); neighbour lists in CSR form from
:mod:`mfsim.solvers.neighbours` (``offsets`` (n+1,), ``indices``, ``upper`` (n,)), rows sorted
by ascending j. The impulse kernels read only ``upper[i]`` (row start) and ``offsets[i+1]``
(row end), so they also take the rows cut to h, ``(near_ends, near_indices, upper)``
(:meth:`~mfsim.solvers.neighbours.NeighbourList.cut_near`); relaxation needs true offsets.

Order: pair kernels visit particles i in ``[i0, i1)`` ascending and each pair once as (i, j)
with j > i ascending, each pair seeing the velocities already changed by earlier pairs
(Clavet 2005 Algorithm 5); relaxation visits i in ``[i0, i1)`` ascending and, for each i, its
neighbours j ascending, moving x_j at once and x_i after the loop (Clavet 2005 Algorithm 2).
Every pass tests ``r < h`` on the positions as they are when the pair is visited.

The sequential reference runs each kernel once over ``[0, n)``. The ``*_slabs`` drivers run
the same kernels over slabs of particles (contiguous index ranges of cell-sorted particles,
at least two neighbour cutoffs thick): first every even slab, in parallel, then every odd one.
Slabs of one parity share no particle and no neighbour, so the result is race-free and does not
depend on the number of threads.

Kernels come in a single-fluid form (Clavet's equations, no labels read) and a multi-fluid form
(Sakamoto's); the solver's plan picks one, so one-fluid scenes do no label bookkeeping.
"""

from __future__ import annotations

import math

import numba
import numpy as np

from mfsim.jit import kernel
from mfsim.solvers.obstacles import obstacle_collisions  # noqa: F401  (pass 5, with the walls)

# Pairs closer than this fraction of h have no usable direction n_ij.
_COINCIDENT = 1e-9


# ----------------------------------------------------------------- element-wise passes
# In parallel over particles, in both orders: each particle's update reads and writes only its
# own rows, so the result is the same bit for bit for any thread count. Measured on 2 threads
# (predict, idle host): 4k particles 12 against 15 us serial, 89k 0.19 against 0.38 ms, 1M 2.2
# against 7.6 ms.
@kernel(parallel=True)
def apply_gravity(v, labels, grav, dt):
    """v_i += dt * g_{L(i)}; grav (f, d) already holds Sakamoto's rest-density scaling."""
    n, d = v.shape
    for i in numba.prange(n):
        li = labels[i]
        for a in range(d):
            v[i, a] += dt * grav[li, a]


@kernel(parallel=True)
def apply_gravity_uniform(v, g, dt):
    """v_i += dt * g for every particle; g (d,). The one-fluid form."""
    n, d = v.shape
    for i in numba.prange(n):
        for a in range(d):
            v[i, a] += dt * g[a]


@kernel(parallel=True)
def predict(x, x_prev, v, dt):
    """x_prev = x; x += dt * v (Clavet 2005 Algorithm 1)."""
    n, d = x.shape
    for i in numba.prange(n):
        for a in range(d):
            x_prev[i, a] = x[i, a]
            x[i, a] += dt * v[i, a]


@kernel(parallel=True)
def box_walls(x, lo, hi):
    """Project positions into the closed box [lo, hi] (lo, hi (d,)).

    Run before the velocity update, so the velocity into a wall is absorbed and the tangential
    velocity kept (inelastic, free-slip walls).
    """
    n, d = x.shape
    for i in numba.prange(n):
        for a in range(d):
            if x[i, a] < lo[a]:
                x[i, a] = lo[a]
            elif x[i, a] > hi[a]:
                x[i, a] = hi[a]


@kernel(parallel=True)
def update_velocity(x, x_prev, v, dt):
    """v = (x - x_prev) / dt (Clavet 2005 Algorithm 1)."""
    n, d = x.shape
    inv = 1.0 / dt
    for i in numba.prange(n):
        for a in range(d):
            v[i, a] = (x[i, a] - x_prev[i, a]) * inv


# ----------------------------------------------------------------- pair impulses
@kernel
def interface_impulses(x, v, labels, kint, h, dt, offsets, indices, upper, i0, i1):
    """Interface velocity impulses, Sakamoto eqs. (5)-(6), one pair at a time.

    I = k_interface[L(i), L(j)] * s * (1 - q) * n_ij * dt, s = +1 for equal labels (attraction),
    -1 otherwise (repulsion); v_i += I / 2, v_j -= I / 2. kint (f, f).
    """
    d = x.shape[1]
    h2 = h * h
    inv_h = 1.0 / h  # q = r * inv_h, as in ddr_kernels_3d
    rmin = _COINCIDENT * h
    for i in range(i0, i1):
        li = labels[i]
        for p in range(upper[i], offsets[i + 1]):
            j = indices[p]
            r2 = 0.0
            for a in range(d):
                t = x[j, a] - x[i, a]
                r2 += t * t
            if r2 >= h2:
                continue
            r = math.sqrt(r2)
            if r < rmin:
                continue
            lj = labels[j]
            s = 1.0 if li == lj else -1.0
            mag = 0.5 * kint[li, lj] * s * (1.0 - r * inv_h) * dt / r
            for a in range(d):
                imp = mag * (x[j, a] - x[i, a])
                v[i, a] += imp
                v[j, a] -= imp


@kernel
def cohesion_impulses(x, v, k, h, dt, offsets, indices, upper, i0, i1):
    """Sakamoto eq. (5) with one fluid: every pair attracts with strength k."""
    d = x.shape[1]
    h2 = h * h
    inv_h = 1.0 / h  # q = r * inv_h, as in ddr_kernels_3d
    rmin = _COINCIDENT * h
    for i in range(i0, i1):
        for p in range(upper[i], offsets[i + 1]):
            j = indices[p]
            r2 = 0.0
            for a in range(d):
                t = x[j, a] - x[i, a]
                r2 += t * t
            if r2 >= h2:
                continue
            r = math.sqrt(r2)
            if r < rmin:
                continue
            mag = 0.5 * k * (1.0 - r * inv_h) * dt / r
            for a in range(d):
                imp = mag * (x[j, a] - x[i, a])
                v[i, a] += imp
                v[j, a] -= imp


@kernel
def viscosity_impulses(x, v, labels, alpha, beta, h, dt, offsets, indices, upper, i0, i1):
    """Per-fluid viscosity impulses, Sakamoto eqs. (7)-(8) (Clavet 2005 Algorithm 5).

    u = (v_i - v_j) . n_ij; only where u > 0 (approaching):
    I = ((alpha_i + alpha_j)/2 u + (beta_i + beta_j)/2 u^2) (1 - q) n_ij dt;
    v_i -= I / 2, v_j += I / 2. alpha, beta (f,).
    """
    d = x.shape[1]
    h2 = h * h
    rmin = _COINCIDENT * h
    for i in range(i0, i1):
        li = labels[i]
        for p in range(upper[i], offsets[i + 1]):
            j = indices[p]
            r2 = 0.0
            for a in range(d):
                t = x[j, a] - x[i, a]
                r2 += t * t
            if r2 >= h2:
                continue
            r = math.sqrt(r2)
            if r < rmin:
                continue
            u = 0.0
            for a in range(d):
                u += (v[i, a] - v[j, a]) * (x[j, a] - x[i, a])
            lj = labels[j]
            sa = 0.5 * (alpha[li] + alpha[lj])
            sb = 0.5 * (beta[li] + beta[lj])
            # I/2 = dt/2 (1 - q) (sa u + sb u^2) n_ij, written as a factor of (x_j - x_i);
            # receding pairs (u <= 0) get u = 0, an impulse of 0 (as the 3D kernels do, which
            # keeps even the sign of a zero velocity the same)
            ir = 1.0 / r
            u = max(u * ir, 0.0)
            mag = 0.5 * dt * (1.0 - r / h) * ir * (sa + sb * u) * u
            for a in range(d):
                imp = mag * (x[j, a] - x[i, a])
                v[i, a] -= imp
                v[j, a] += imp


@kernel
def viscosity_impulses_single(x, v, alpha, beta, h, dt, offsets, indices, upper, i0, i1):
    """Clavet 2005 Algorithm 5 (applyViscosity) with scalar sigma = alpha, beta."""
    d = x.shape[1]
    h2 = h * h
    rmin = _COINCIDENT * h
    for i in range(i0, i1):
        for p in range(upper[i], offsets[i + 1]):
            j = indices[p]
            r2 = 0.0
            for a in range(d):
                t = x[j, a] - x[i, a]
                r2 += t * t
            if r2 >= h2:
                continue
            r = math.sqrt(r2)
            if r < rmin:
                continue
            u = 0.0
            for a in range(d):
                u += (v[i, a] - v[j, a]) * (x[j, a] - x[i, a])
            ir = 1.0 / r  # as in viscosity_impulses
            u = max(u * ir, 0.0)
            mag = 0.5 * dt * (1.0 - r / h) * ir * (alpha + beta * u) * u
            for a in range(d):
                imp = mag * (x[j, a] - x[i, a])
                v[i, a] -= imp
                v[j, a] += imp


# ----------------------------------------------------------------- relaxation
@kernel
def _densities(x, i, h, offsets, indices, rbuf):
    """rho_i = sum_j (1-q)^2 and rho_near_i = sum_j (1-q)^3 over the j within h (eqs. (1)-(2)).

    Stores r_ij in rbuf[p - offsets[i]] (-1 for j beyond h), so the displacement loop reuses
    them: x_i and x_j do not move between the two loops.
    """
    d = x.shape[1]
    h2 = h * h
    inv_h = 1.0 / h  # q = r * inv_h, as in ddr_kernels_3d
    rho = 0.0
    rho_near = 0.0
    o = offsets[i]
    for p in range(o, offsets[i + 1]):
        j = indices[p]
        r2 = 0.0
        for a in range(d):
            t = x[j, a] - x[i, a]
            r2 += t * t
        if r2 >= h2:
            rbuf[p - o] = -1.0
            continue
        r = math.sqrt(r2)
        rbuf[p - o] = r
        w = 1.0 - r * inv_h
        rho += w * w
        rho_near += w * w * w
    return rho, rho_near


@kernel
def _displace(x, i, pressure, pressure_near, h, dt, offsets, indices, rbuf, dx):
    """Clavet's displacements D = dt^2 (P (1-q) + P_near (1-q)^2) n_ij: x_j += D/2 at once,
    x_i -= D/2 summed and applied after the loop (Clavet 2005 Algorithm 2)."""
    d = x.shape[1]
    rmin = _COINCIDENT * h
    inv_h = 1.0 / h
    half_dt2 = 0.5 * dt * dt
    o = offsets[i]
    for a in range(d):
        dx[a] = 0.0
    for p in range(o, offsets[i + 1]):
        r = rbuf[p - o]
        if r < 0.0:
            continue
        j = indices[p]
        w = 1.0 - r * inv_h
        mag = half_dt2 * (pressure * w + pressure_near * w * w)
        if r < rmin:
            # coincident: no direction; separate along axis 0 by index order (deterministic)
            s = 1.0 if j > i else -1.0
            x[j, 0] += s * mag
            dx[0] -= s * mag
            continue
        m = mag / r
        for a in range(d):
            dd = m * (x[j, a] - x[i, a])
            x[j, a] += dd
            dx[a] -= dd
    for a in range(d):
        x[i, a] += dx[a]


@kernel
def relax_multi(x, labels, rho0, ktension, k, k_near, h, dt, offsets, indices, i0, i1):
    """Multi-fluid double density relaxation, Sakamoto eqs. (1)-(4), Gauss-Seidel order.

    P_i = k_tension[L(i)] k (rho_i - sum_L rho_i^L rho0[L] / rho_i)      eq. (3)
    P_near_i = k_tension[L(i)] k_near rho_near_i                         eq. (4)
    sum_L rho_i^L rho0[L] is accumulated as sum_j (1-q)^2 rho0[L(j)] (the same sum, grouped by
    particle instead of label), so no per-label scratch is needed.
    """
    dx = np.empty(x.shape[1])
    rbuf = np.empty(64)
    inv_h = 1.0 / h
    for i in range(i0, i1):
        o, row = offsets[i], offsets[i + 1] - offsets[i]
        if row > rbuf.shape[0]:
            rbuf = np.empty(2 * row)
        rho, rho_near = _densities(x, i, h, offsets, indices, rbuf)
        if rho == 0.0:
            continue
        mix = 0.0
        for p in range(row):
            if rbuf[p] >= 0.0:
                w = 1.0 - rbuf[p] * inv_h
                mix += w * w * rho0[labels[indices[o + p]]]
        kt = ktension[labels[i]]
        _displace(
            x,
            i,
            kt * k * (rho - mix / rho),
            kt * k_near * rho_near,
            h,
            dt,
            offsets,
            indices,
            rbuf,
            dx,
        )


@kernel
def relax_single(x, rho0, k, k_near, h, dt, offsets, indices, i0, i1):
    """Clavet 2005 Algorithm 2 (doubleDensityRelaxation), one fluid: P = k (rho - rho0)."""
    dx = np.empty(x.shape[1])
    rbuf = np.empty(64)
    for i in range(i0, i1):
        row = offsets[i + 1] - offsets[i]
        if row > rbuf.shape[0]:
            rbuf = np.empty(2 * row)
        rho, rho_near = _densities(x, i, h, offsets, indices, rbuf)
        _displace(x, i, k * (rho - rho0), k_near * rho_near, h, dt, offsets, indices, rbuf, dx)


# ----------------------------------------------------------------- slab drivers (parallel)
# Each runs one kernel above over the even slabs in parallel, then over the odd slabs.
# slabs (m+1,) int64: slab s holds particles slabs[s] .. slabs[s+1]-1. tasks (2, T, L) int64:
# the slabs of parity p that task g runs are tasks[p, g, :] up to the first -1 (the T tasks of
# one parity run in parallel, balanced by work: :func:`mfsim.solvers.neighbours.slab_schedule`).
# Slabs of one parity share no particle and no neighbour, so the result does not depend on
# which task runs which slab, nor on the thread count.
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


@kernel(parallel=True)
def viscosity_impulses_slabs(
    x, v, labels, alpha, beta, h, dt, offsets, indices, upper, slabs, tasks
):
    for parity in range(2):
        for g in numba.prange(tasks.shape[1]):
            for q in range(tasks.shape[2]):
                s = tasks[parity, g, q]
                if s < 0:
                    break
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


@kernel(parallel=True)
def viscosity_impulses_single_slabs(
    x, v, alpha, beta, h, dt, offsets, indices, upper, slabs, tasks
):
    for parity in range(2):
        for g in numba.prange(tasks.shape[1]):
            for q in range(tasks.shape[2]):
                s = tasks[parity, g, q]
                if s < 0:
                    break
                viscosity_impulses_single(
                    x, v, alpha, beta, h, dt, offsets, indices, upper, slabs[s], slabs[s + 1]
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


# ----------------------------------------------------------------- guards
@kernel(parallel=True)
def state_check(x, v, lo, hi):
    """One pass over the state for the numerical guards.

    Returns ``(kinetic_energy, first_nonfinite, first_outside, max_speed_sq, fastest)``:
    kinetic energy sum 0.5 |v|^2 (unit particle mass); the first particle index with a
    non-finite position or velocity, and the first outside [lo, hi] (-1 for none); the largest
    |v|^2 and the (first) particle that has it. In parallel over 64 fixed blocks of particles,
    combined in block order, so the result does not depend on the thread count (the indices
    and the maximum are those of a serial loop; the energy is summed by block, which changes
    its last bits, not the guards' verdicts).
    """
    n, d = x.shape
    nb = 64
    bke = np.zeros(nb)
    bbad = np.full(nb, -1, dtype=np.int64)
    bout = np.full(nb, -1, dtype=np.int64)
    bvmax = np.zeros(nb)
    bfast = np.full(nb, -1, dtype=np.int64)
    for b in numba.prange(nb):
        ke = 0.0
        bad = -1
        out = -1
        vmax2 = 0.0
        fastest = -1
        for i in range(b * n // nb, (b + 1) * n // nb):
            s = 0.0
            for a in range(d):
                xa = x[i, a]
                va = v[i, a]
                if not (math.isfinite(xa) and math.isfinite(va)):
                    if bad < 0:
                        bad = i
                elif out < 0 and (xa < lo[a] or xa > hi[a]):
                    out = i
                s += va * va
            if math.isfinite(s):
                ke += 0.5 * s
                if s > vmax2:
                    vmax2 = s
                    fastest = i
        bke[b] = ke
        bbad[b] = bad
        bout[b] = out
        bvmax[b] = vmax2
        bfast[b] = fastest
    ke = 0.0
    bad = -1
    out = -1
    vmax2 = 0.0
    fastest = -1
    for b in range(nb):
        ke += bke[b]
        if bad < 0:
            bad = bbad[b]
        if out < 0:
            out = bout[b]
        if bvmax[b] > vmax2:
            vmax2 = bvmax[b]
            fastest = bfast[b]
    return ke, bad, out, vmax2, fastest


# ----------------------------------------------------------------- mass-weighted variants
# [ddr] particle_mass = "density" (docs/method.md (M20)). Every pair's relative change is the
# unit-mass kernel's (the impulse I of eqs. (5)-(8), the displacement D of Clavet's
# relaxation), but it is split by mass instead of in halves: i gets the share
# m_j / (m_i + m_j), j gets m_i / (m_i + m_j), so the lighter particle moves more and
# m_i dv_i + m_j dv_j = 0 (dx likewise) for every pair: momentum is conserved exactly, up to
# round-off. The unit kernels' 0.5 is taken out of their products and the share multiplied
# in where the unit kernel has its half: a power-of-two factor commutes with rounding, and
# m / (m + m) is exactly 0.5, so with all masses equal these kernels give the unit kernels'
# results bit for bit (tests/test_mass_model.py). mass (n,) float64: each particle's mass,
# in the current particle order (any positive scale: only ratios enter).
@kernel
def interface_impulses_mass(x, v, labels, mass, kint, h, dt, offsets, indices, upper, i0, i1):
    """Sakamoto eqs. (5)-(6) split by mass: I = k_interface[L(i), L(j)] s (1 - q) n_ij dt as
    in :func:`interface_impulses`; v_i += I m_j / (m_i + m_j), v_j -= I m_i / (m_i + m_j)."""
    d = x.shape[1]
    h2 = h * h
    inv_h = 1.0 / h
    rmin = _COINCIDENT * h
    for i in range(i0, i1):
        li = labels[i]
        mi = mass[i]
        for p in range(upper[i], offsets[i + 1]):
            j = indices[p]
            r2 = 0.0
            for a in range(d):
                t = x[j, a] - x[i, a]
                r2 += t * t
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
            for a in range(d):
                t = x[j, a] - x[i, a]
                v[i, a] += ci * t
                v[j, a] -= cj * t


@kernel
def viscosity_impulses_mass(
    x, v, labels, mass, alpha, beta, h, dt, offsets, indices, upper, i0, i1
):
    """Sakamoto eqs. (7)-(8) split by mass: I as in :func:`viscosity_impulses` (u > 0 only);
    v_i -= I m_j / (m_i + m_j), v_j += I m_i / (m_i + m_j)."""
    d = x.shape[1]
    h2 = h * h
    rmin = _COINCIDENT * h
    for i in range(i0, i1):
        li = labels[i]
        mi = mass[i]
        for p in range(upper[i], offsets[i + 1]):
            j = indices[p]
            r2 = 0.0
            for a in range(d):
                t = x[j, a] - x[i, a]
                r2 += t * t
            if r2 >= h2:
                continue
            r = math.sqrt(r2)
            if r < rmin:
                continue
            u = 0.0
            for a in range(d):
                u += (v[i, a] - v[j, a]) * (x[j, a] - x[i, a])
            lj = labels[j]
            sa = 0.5 * (alpha[li] + alpha[lj])
            sb = 0.5 * (beta[li] + beta[lj])
            ir = 1.0 / r
            u = max(u * ir, 0.0)
            mag = dt * (1.0 - r / h) * ir * (sa + sb * u) * u
            mj = mass[j]
            ci = mag * (mj / (mi + mj))
            cj = mag * (mi / (mi + mj))
            for a in range(d):
                t = x[j, a] - x[i, a]
                v[i, a] -= ci * t
                v[j, a] += cj * t


@kernel
def _displace_mass(x, i, mass, pressure, pressure_near, h, dt, offsets, indices, rbuf, dx):
    """:func:`_displace` split by mass: D = dt^2 (P (1-q) + P_near (1-q)^2) n_ij,
    x_j += D m_i / (m_i + m_j) at once, x_i -= D m_j / (m_i + m_j) summed over the row and
    applied after it."""
    d = x.shape[1]
    rmin = _COINCIDENT * h
    inv_h = 1.0 / h
    dt2 = dt * dt
    mi = mass[i]
    o = offsets[i]
    for a in range(d):
        dx[a] = 0.0
    for p in range(o, offsets[i + 1]):
        r = rbuf[p - o]
        if r < 0.0:
            continue
        j = indices[p]
        w = 1.0 - r * inv_h
        mag = dt2 * (pressure * w + pressure_near * w * w)
        mj = mass[j]
        si = mj / (mi + mj)
        sj = mi / (mi + mj)
        if r < rmin:
            # coincident: no direction; separate along axis 0 by index order (deterministic)
            s = 1.0 if j > i else -1.0
            x[j, 0] += s * (mag * sj)
            dx[0] -= s * (mag * si)
            continue
        m = mag / r
        cj = m * sj
        ci = m * si
        for a in range(d):
            t = x[j, a] - x[i, a]
            x[j, a] += cj * t
            dx[a] -= ci * t
    for a in range(d):
        x[i, a] += dx[a]


@kernel
def relax_multi_mass(x, labels, mass, rho0, ktension, k, k_near, h, dt, offsets, indices, i0, i1):
    """:func:`relax_multi` with the displacements split by mass (:func:`_displace_mass`).

    The densities stay number densities, kernel sums over the neighbours (eqs. (1)-(2)) with
    the per-fluid kernel-sum rest densities of eq. (3): they measure how crowded a particle
    is, which is what the relaxation corrects; mass enters only through how a correction is
    shared (docs/method.md (M20)).
    """
    dx = np.empty(x.shape[1])
    rbuf = np.empty(64)
    inv_h = 1.0 / h
    for i in range(i0, i1):
        o, row = offsets[i], offsets[i + 1] - offsets[i]
        if row > rbuf.shape[0]:
            rbuf = np.empty(2 * row)
        rho, rho_near = _densities(x, i, h, offsets, indices, rbuf)
        if rho == 0.0:
            continue
        mix = 0.0
        for p in range(row):
            if rbuf[p] >= 0.0:
                w = 1.0 - rbuf[p] * inv_h
                mix += w * w * rho0[labels[indices[o + p]]]
        kt = ktension[labels[i]]
        _displace_mass(
            x,
            i,
            mass,
            kt * k * (rho - mix / rho),
            kt * k_near * rho_near,
            h,
            dt,
            offsets,
            indices,
            rbuf,
            dx,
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
