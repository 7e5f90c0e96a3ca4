"""Density walls, ``[domain] walls = "density"``: the box's closed sides contribute to density
and pressure as a half-space of fluid at rest (docs/method.md (M22)).

Koschier and Bender 2017 ("Density maps for improved SPH boundary handling") replace boundary
particles by the boundary's contribution to a particle's kernel sums, a function of its distance
to the boundary alone. For a plane wall and the kernels of mfsim that function is a
one-dimensional integral over the half-space behind the wall, tabulated here once per
dimension (unit h, u = distance / h in [0, 1]) and interpolated linearly in the kernels:

    I_n(u) = int over {z > u, |y| < 1} of (1 - |y|)^n dV          (DDR, n = 2, 3: eqs. (1)-(4))
    G_n(u) = int over {z > u, |y| < 1} of (1 - |y|)^n z / |y| dV  (DDR, n = 1, 2: Clavet Alg. 2)
    S_p(u) = int over {z > u, |y| < 1} of (1 - |y|^2)^3 dV        (SPH, W_poly6, MSKG05 eq. (2))
    S_g(u) = int over {z > u, |y| < 1} of (1 - |y|)^2 z / |y| dV  (SPH, grad W_spiky, eq. (5))

with z the coordinate along the wall's normal, away from the particle. In polar form
(rho = |y|): 2D ``dV = 2 acos(u / rho) rho drho`` and ``z / |y| dV = 2 sqrt(rho^2 - u^2) drho``,
3D ``dV = 2 pi rho (rho - u) drho`` and ``z / |y| dV = pi (rho^2 - u^2) drho`` over
rho in (u, 1); the substitution rho = u + (1 - u) s^2 makes the integrands smooth in s, and
Gauss-Legendre quadrature gives each entry to round-off.

The kernels take arrays and scalars: ``lo``, ``hi`` (d,) the box, ``wlo``, ``whi`` (d,) float64
1.0 where that side is a density wall (closed) and 0.0 where it is open; ``table`` (M + 1, c)
over u = 0, 1/M, ..., 1.
"""

from __future__ import annotations

import functools
import math

import numba
import numpy as np

from mfsim.jit import kernel
from mfsim.solvers.ddr_kernels import _densities, _displace
from mfsim.solvers.obstacles import surface_distance

#: intervals of the tables over u = distance / h in [0, 1]
TABLE_INTERVALS = 1024
_NODES = 200


def _radial(d: int, u: float, w, normal: bool) -> float:
    """int_u^1 w(rho) A(rho, u) drho (module docstring), unit h."""
    if u >= 1.0:
        return 0.0
    s, wt = np.polynomial.legendre.leggauss(_NODES)
    s, wt = 0.5 * (s + 1.0), 0.5 * wt
    rho = u + (1.0 - u) * s * s
    jac = 2.0 * (1.0 - u) * s
    if d == 2:
        a = (
            2.0 * np.sqrt(np.maximum(rho * rho - u * u, 0.0))
            if normal
            else (2.0 * np.arccos(np.minimum(u / rho, 1.0)) * rho)
        )
    else:
        a = math.pi * (rho * rho - u * u) if normal else 2.0 * math.pi * rho * (rho - u)
    return float(np.sum(wt * jac * w(rho) * a))


def half_space(d: int, u: float, kind: str) -> float:
    """One of the integrals of the module docstring at u = distance / h (unit h): ``kind`` one of
    "I2", "I3", "G1", "G2", "Sp", "Sg"."""
    w, normal = {
        "I2": (lambda r: (1.0 - r) ** 2, False),
        "I3": (lambda r: (1.0 - r) ** 3, False),
        "G1": (lambda r: 1.0 - r, True),
        "G2": (lambda r: (1.0 - r) ** 2, True),
        "Sp": (lambda r: (1.0 - r * r) ** 3, False),
        "Sg": (lambda r: (1.0 - r) ** 2, True),
    }[kind]
    return _radial(d, max(float(u), 0.0), w, normal)


@functools.lru_cache(maxsize=None)
def _table(d: int, kinds: tuple[str, ...]) -> np.ndarray:
    u = np.linspace(0.0, 1.0, TABLE_INTERVALS + 1)
    out = np.array([[half_space(d, x, k) for k in kinds] for x in u], dtype=np.float64)
    out.setflags(write=False)
    return out


def ddr_table(d: int) -> np.ndarray:
    """(M + 1, 4) float64: I2, I3, G1, G2 of the module docstring (unit h) over u = i / M."""
    return _table(d, ("I2", "I3", "G1", "G2"))


def sph_table(d: int) -> np.ndarray:
    """(M + 1, 2) float64: S_p, S_g of the module docstring (unit h) over u = i / M."""
    return _table(d, ("Sp", "Sg"))


@kernel(inline="always")
def _lookup(table, u, c):
    """table[:, c] at u in [0, 1], linearly interpolated."""
    m = table.shape[0] - 1
    t = u * m
    k = int(t)
    if k >= m:
        return table[m, c]
    f = t - k
    return table[k, c] + f * (table[k + 1, c] - table[k, c])


# ----------------------------------------------------------------- DDR
@kernel
def relax_walls(
    x,
    labels,
    rho0,
    ktension,
    n0h,
    k,
    k_near,
    h,
    dt,
    offsets,
    indices,
    i0,
    i1,
    lo,
    hi,
    wlo,
    whi,
    table,
    single,
    okind,
    oa,
    ob,
    orad,
    osdf,
    ostart,
    odims,
):
    """Multi-fluid double density relaxation (Sakamoto eqs. (1)-(4), Clavet Alg. 2, the order of
    :func:`mfsim.solvers.ddr_kernels.relax_multi`) with density walls, docs/method.md (M22).

    n0h (f,): n0_L h^d, fluid L's number density at rest times h^d. For each closed side within
    h of particle i (distance delta, u = delta / h; a particle beyond it counts as on it), the
    wall adds ``n0h[L(i)] I2(u)`` to rho_i (and, as fluid L(i), to the mixture sum of eq. (3)),
    ``n0h[L(i)] I3(u)`` to rho_near_i, and moves i away from it by
    ``dt^2 n0h[L(i)] (P_i G1(u) + P_near_i G2(u))``: Clavet's displacement summed over the
    half-space, i's half and the wall's half with i's pressures mirrored (the wall stays put).
    ``single``: one fluid, P_i = k_tension k (rho_i - rho0) as in
    :func:`~mfsim.solvers.ddr_kernels.relax_single`, so that a particle farther than h from
    every closed side moves exactly as there (bit for bit).

    okind, oa, ob, orad, osdf, ostart, odims: the ``[[obstacles]]`` (m of them, m may be 0;
    :mod:`mfsim.solvers.obstacles`): each one whose surface is within h of i counts as a
    half-space behind the tangent plane at the nearest surface point, at distance phi (its
    signed distance, :func:`~mfsim.solvers.obstacles.surface_distance`), and moves i along the
    outward normal there, as a side of the box does.
    """
    d = x.shape[1]
    dx = np.empty(d)
    wall = np.empty(d)  # the walls' displacement of i, per axis
    rbuf = np.empty(64)
    inv_h = 1.0 / h
    dt2 = dt * dt
    for i in range(i0, i1):
        o, row = offsets[i], offsets[i + 1] - offsets[i]
        if row > rbuf.shape[0]:
            rbuf = np.empty(2 * row)
        rho, rho_near = _densities(x, i, h, offsets, indices, rbuf)
        mix = 0.0
        for p in range(row):
            if rbuf[p] >= 0.0:
                w = 1.0 - rbuf[p] * inv_h
                mix += w * w * rho0[labels[indices[o + p]]]
        li = labels[i]
        nh = n0h[li]
        near = False  # some closed side within h
        rw = 0.0
        rnw = 0.0
        for a in range(d):
            for side in range(2):
                if side == 0:
                    if wlo[a] == 0.0:
                        continue
                    dist = x[i, a] - lo[a]
                else:
                    if whi[a] == 0.0:
                        continue
                    dist = hi[a] - x[i, a]
                if dist >= h:
                    continue
                u = dist * inv_h if dist > 0.0 else 0.0
                rw += nh * _lookup(table, u, 0)
                rnw += nh * _lookup(table, u, 1)
                near = True
        for o in range(okind.shape[0]):
            phi, n0, n1, n2 = surface_distance(x, i, o, okind, oa, ob, orad, osdf, ostart, odims)
            if phi >= h or (n0 == 0.0 and n1 == 0.0 and n2 == 0.0):
                continue
            u = phi * inv_h if phi > 0.0 else 0.0
            rw += nh * _lookup(table, u, 0)
            rnw += nh * _lookup(table, u, 1)
            near = True
        if not near:
            if rho == 0.0:
                continue
            kt = ktension[li]
            _displace(
                x,
                i,
                kt * k * (rho - rho0[li]) if single else kt * k * (rho - mix / rho),
                kt * k_near * rho_near,
                h,
                dt,
                offsets,
                indices,
                rbuf,
                dx,
            )
            continue
        rho += rw
        rho_near += rnw
        mix += rw * rho0[li]
        kt = ktension[li]
        pres = kt * k * (rho - rho0[li]) if single else kt * k * (rho - mix / rho)
        pres_near = kt * k_near * rho_near
        # the walls' displacement, from the positions before i's own pair displacements
        for a in range(d):
            s = 0.0
            for side in range(2):
                if side == 0:
                    if wlo[a] == 0.0:
                        continue
                    dist = x[i, a] - lo[a]
                    sgn = 1.0
                else:
                    if whi[a] == 0.0:
                        continue
                    dist = hi[a] - x[i, a]
                    sgn = -1.0
                if dist >= h:
                    continue
                u = dist * inv_h if dist > 0.0 else 0.0
                s += sgn * (pres * _lookup(table, u, 2) + pres_near * _lookup(table, u, 3))
            wall[a] = dt2 * nh * s
        for o in range(okind.shape[0]):
            phi, n0, n1, n2 = surface_distance(x, i, o, okind, oa, ob, orad, osdf, ostart, odims)
            if phi >= h or (n0 == 0.0 and n1 == 0.0 and n2 == 0.0):
                continue
            u = phi * inv_h if phi > 0.0 else 0.0
            s = dt2 * nh * (pres * _lookup(table, u, 2) + pres_near * _lookup(table, u, 3))
            wall[0] += s * n0
            wall[1] += s * n1
            if d == 3:
                wall[2] += s * n2
        _displace(x, i, pres, pres_near, h, dt, offsets, indices, rbuf, dx)
        for a in range(d):
            x[i, a] += wall[a]


@kernel(parallel=True)
def relax_walls_slabs(
    x,
    labels,
    rho0,
    ktension,
    n0h,
    k,
    k_near,
    h,
    dt,
    offsets,
    indices,
    slabs,
    tasks,
    lo,
    hi,
    wlo,
    whi,
    table,
    single,
    okind,
    oa,
    ob,
    orad,
    osdf,
    ostart,
    odims,
):
    """:func:`relax_walls` over the even slabs in parallel, then the odd ones (the walls move
    only the particle visited, so slabs of one parity stay independent)."""
    for parity in range(2):
        for g in numba.prange(tasks.shape[1]):
            for q in range(tasks.shape[2]):
                s = tasks[parity, g, q]
                if s < 0:
                    break
                relax_walls(
                    x,
                    labels,
                    rho0,
                    ktension,
                    n0h,
                    k,
                    k_near,
                    h,
                    dt,
                    offsets,
                    indices,
                    slabs[s],
                    slabs[s + 1],
                    lo,
                    hi,
                    wlo,
                    whi,
                    table,
                    single,
                    okind,
                    oa,
                    ob,
                    orad,
                    osdf,
                    ostart,
                    odims,
                )


# ----------------------------------------------------------------- SPH
@kernel
def sph_wall_density(
    x,
    m,
    rest,
    k,
    h,
    c_poly,
    lo,
    hi,
    wlo,
    whi,
    table,
    rho,
    p,
    vol,
    okind,
    oa,
    ob,
    orad,
    osdf,
    ostart,
    odims,
):
    """Adds the walls to the density pass (MSKG05 eq. (2)), docs/method.md (M22): each closed
    side within h adds ``rest_i c_poly h^(6+d) S_p(u)`` to rho_i (the half-space filled with
    i's fluid at its rest density), then p_i = k (rho_i - rest_i) and vol_i = m_i / rho_i again.
    m, rest, rho, p, vol (n,). Each obstacle within h adds the same, a half-space behind the
    tangent plane of its nearest surface point (okind ... odims as in :func:`relax_walls`)."""
    n, d = x.shape
    inv_h = 1.0 / h
    scale = c_poly * h**6 * h**d
    for i in range(n):
        add = 0.0
        for a in range(d):
            for side in range(2):
                if side == 0:
                    if wlo[a] == 0.0:
                        continue
                    dist = x[i, a] - lo[a]
                else:
                    if whi[a] == 0.0:
                        continue
                    dist = hi[a] - x[i, a]
                if dist >= h:
                    continue
                u = dist * inv_h if dist > 0.0 else 0.0
                add += _lookup(table, u, 0)
        for o in range(okind.shape[0]):
            phi, n0, n1, n2 = surface_distance(x, i, o, okind, oa, ob, orad, osdf, ostart, odims)
            if phi >= h or (n0 == 0.0 and n1 == 0.0 and n2 == 0.0):
                continue
            add += _lookup(table, phi * inv_h if phi > 0.0 else 0.0, 0)
        if add == 0.0:
            continue
        s = rho[i] + rest[i] * scale * add
        rho[i] = s
        p[i] = k * (s - rest[i])
        vol[i] = m[i] / s


@kernel
def sph_wall_pressure(
    x, p, h, c_spiky_grad, lo, hi, wlo, whi, table, f, okind, oa, ob, orad, osdf, ostart, odims
):
    """Adds the walls' pressure force (MSKG05 eq. (5) over the half-space, the wall's pressure
    mirrored from i's), docs/method.md (M22): ``p_i c_spiky_grad h^(2+d) S_g(u)`` along each
    closed side's inward normal, for the sides within h, and along each obstacle's outward
    normal for the obstacles within h. f (n, d) force densities."""
    n, d = x.shape
    inv_h = 1.0 / h
    scale = c_spiky_grad * h * h * h**d
    for i in range(n):
        for a in range(d):
            for side in range(2):
                if side == 0:
                    if wlo[a] == 0.0:
                        continue
                    dist = x[i, a] - lo[a]
                    sgn = 1.0
                else:
                    if whi[a] == 0.0:
                        continue
                    dist = hi[a] - x[i, a]
                    sgn = -1.0
                if dist >= h:
                    continue
                u = dist * inv_h if dist > 0.0 else 0.0
                f[i, a] += sgn * p[i] * scale * _lookup(table, u, 1)
        for o in range(okind.shape[0]):
            phi, n0, n1, n2 = surface_distance(x, i, o, okind, oa, ob, orad, osdf, ostart, odims)
            if phi >= h or (n0 == 0.0 and n1 == 0.0 and n2 == 0.0):
                continue
            g = p[i] * scale * _lookup(table, phi * inv_h if phi > 0.0 else 0.0, 1)
            f[i, 0] += g * n0
            f[i, 1] += g * n1
            if d == 3:
                f[i, 2] += g * n2


def obstacle_arrays(arrays) -> tuple:
    """The obstacle arrays the density-wall kernels take (okind, oa, ob, orad, osdf, ostart,
    odims), from a :class:`~mfsim.scene.build.SceneArrays`: every ``[[obstacles]]`` entry,
    analytic or mesh (none: arrays of length 0)."""
    kind, oa, ob, rad, _, _, sdf, start, dims = arrays.obstacle_args()
    return kind, oa, ob, rad, sdf, start, dims


def closed_flags(open_lo, open_hi, d: int) -> tuple[np.ndarray, np.ndarray]:
    """(wlo, whi) (d,) float64: 1.0 on the closed sides (density walls), 0.0 on open ones."""
    wlo = np.ones(d) if open_lo is None else np.where(open_lo, 0.0, 1.0)
    whi = np.ones(d) if open_hi is None else np.where(open_hi, 0.0, 1.0)
    return np.ascontiguousarray(wlo, dtype=np.float64), np.ascontiguousarray(whi, dtype=np.float64)
