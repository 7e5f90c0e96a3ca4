"""Numba kernels of the Müller, Solenthaler, Keiser, Gross 2005 fluid-fluid SPH step (MSKG05).

docs/method.md section 8. Kernels take arrays and scalars only. Shapes: x, v, f (n, d) float64;
labels (n,) int32; per-particle arrays m, mu, rho, p, vol (n,) float64; per-fluid arrays (F,);
neighbour lists in CSR form from :mod:`mfsim.solvers.neighbours` (``offsets`` (n+1,),
``indices``), rows holding every j != i closer than h + skin; each kernel tests ``r < h``.

Smoothing kernels (Müller, Charypar, Gross 2003, "MCG03"), with the constants of
:func:`kernel_constants` (d = 2 or 3, checked by integration on a lattice in tests/test_sph.py):

    W_poly6(r)        = c_poly (h^2 - r^2)^3
    grad W_poly6(r)   = -c_poly_grad (h^2 - r^2)^2 r_vec
    lap W_poly6(r)    = -c_poly_lap (h^2 - r^2) (A h^2 - B r^2)     (A, B) = (3, 7) 3D, (1, 3) 2D
    grad W_spiky(r)   = -c_spiky_grad (h - r)^2 r_vec / r
    lap W_visc(r)     = c_visc_lap (h - r)

with r_vec = x_i - x_j. Force densities are accumulated in ``f`` (n, d) in units of
force per volume (mass length^-2 time^-2 per length^(d-3) in d dimensions); accelerations are
f_i / rho_i (MSKG05 eq. (8)).

Every sum is a gather over i's own row (no scatter), so each particle's result is a pure
function of the state, independent of the order particles are visited.
"""

from __future__ import annotations

import math

from mfsim.jit import kernel

# Pairs closer than this fraction of h have no usable direction.
_COINCIDENT = 1e-9


def kernel_constants(d: int, h: float) -> tuple[float, float, float, float, float, float, float]:
    """MCG03 kernel constants for dimension d and radius h.

    Returns ``(c_poly, c_poly_grad, c_poly_lap, lap_a, lap_b, c_spiky_grad, c_visc_lap)`` as in
    the module docstring. 3D: MCG03 eqs. (20)-(22); 2D: the same kernels renormalised over the
    disc (poly6 4/(pi h^8), spiky 10/(pi h^5) so its gradient is 30/(pi h^5), viscosity
    Laplacian 40/(pi h^5), each satisfying the same moment conditions as in 3D).
    """
    pi = math.pi
    if d == 3:
        c_poly = 315.0 / (64.0 * pi * h**9)
        # grad (h^2-r^2)^3 = -6 (h^2-r^2)^2 r_vec; lap in 3D = -6 (h^2-r^2)(3h^2 - 7r^2)
        return (
            c_poly,
            6.0 * c_poly,
            6.0 * c_poly,
            3.0,
            7.0,
            45.0 / (pi * h**6),
            45.0 / (pi * h**6),
        )
    if d == 2:
        c_poly = 4.0 / (pi * h**8)
        # lap in 2D of (h^2-r^2)^3 = -12 (h^2-r^2)(h^2 - 3r^2)
        return (
            c_poly,
            6.0 * c_poly,
            12.0 * c_poly,
            1.0,
            3.0,
            30.0 / (pi * h**5),
            40.0 / (pi * h**5),
        )
    raise ValueError(f"dimension must be 2 or 3, got {d}")


@kernel
def density_mass(x, m, rest, k, h, c_poly, offsets, indices, rho, p, vol):
    """Density, MSKG05 eq. (2), and pressure, eq. (7).

    rho_i = sum_j m_j W_poly6(r_ij), j = i included; p_i = k (rho_i - rho0_i), not clamped;
    vol_i = m_i / rho_i. m, rest (n,) per-particle mass and rest density; rho, p, vol (n,) out.
    """
    n, d = x.shape
    h2 = h * h
    w0 = c_poly * h2 * h2 * h2
    for i in range(n):
        s = m[i] * w0
        for q in range(offsets[i], offsets[i + 1]):
            j = indices[q]
            r2 = 0.0
            for a in range(d):
                t = x[j, a] - x[i, a]
                r2 += t * t
            if r2 >= h2:
                continue
            u = h2 - r2
            s += m[j] * c_poly * u * u * u
        rho[i] = s
        p[i] = k * (s - rest[i])
        vol[i] = m[i] / s


@kernel
def density_number(x, m, rest, k, h, c_poly, offsets, indices, rho, p, vol):
    """Number-density variant (Solenthaler and Pajarola 2008, not MSKG05).

    delta_i = sum_j W_poly6(r_ij), j = i included; rho_i = m_i delta_i; p_i = k (rho_i - rho0_i)
    as MSKG05 eq. (7); vol_i = 1 / delta_i. Same arguments as :func:`density_mass`.
    """
    n, d = x.shape
    h2 = h * h
    w0 = c_poly * h2 * h2 * h2
    for i in range(n):
        s = w0
        for q in range(offsets[i], offsets[i + 1]):
            j = indices[q]
            r2 = 0.0
            for a in range(d):
                t = x[j, a] - x[i, a]
                r2 += t * t
            if r2 >= h2:
                continue
            u = h2 - r2
            s += c_poly * u * u * u
        rho[i] = m[i] * s
        p[i] = k * (rho[i] - rest[i])
        vol[i] = 1.0 / s


@kernel
def pressure_forces(x, vol, p, h, c_spiky_grad, offsets, indices, f):
    """Pressure force density, MSKG05 eq. (5); overwrites f (n, d).

    f_i = -sum_j V_j (p_i + p_j) / 2 grad W_spiky(r_ij)
        = sum_j V_j (p_i + p_j) / 2 c_spiky_grad (h - r)^2 (x_i - x_j) / r.
    """
    n, d = x.shape
    h2 = h * h
    rmin = _COINCIDENT * h
    for i in range(n):
        for a in range(d):
            f[i, a] = 0.0
        for q in range(offsets[i], offsets[i + 1]):
            j = indices[q]
            r2 = 0.0
            for a in range(d):
                t = x[i, a] - x[j, a]
                r2 += t * t
            if r2 >= h2:
                continue
            r = math.sqrt(r2)
            if r < rmin:
                continue
            w = h - r
            mag = vol[j] * 0.5 * (p[i] + p[j]) * c_spiky_grad * w * w / r
            for a in range(d):
                f[i, a] += mag * (x[i, a] - x[j, a])


@kernel
def viscosity_forces(x, v, vol, mu, h, c_visc_lap, offsets, indices, f):
    """Viscosity force density, MSKG05 eq. (9); adds to f (n, d).

    f_i += sum_j V_j (mu_i + mu_j) / 2 (v_j - v_i) lap W_visc(r_ij); mu (n,) per particle.
    """
    n, d = x.shape
    h2 = h * h
    for i in range(n):
        for q in range(offsets[i], offsets[i + 1]):
            j = indices[q]
            r2 = 0.0
            for a in range(d):
                t = x[i, a] - x[j, a]
                r2 += t * t
            if r2 >= h2:
                continue
            r = math.sqrt(r2)
            mag = vol[j] * 0.5 * (mu[i] + mu[j]) * c_visc_lap * (h - r)
            for a in range(d):
                f[i, a] += mag * (v[j, a] - v[i, a])


@kernel
def tension_forces(
    x,
    labels,
    vol,
    sigma_s,
    sigma_i,
    threshold,
    h,
    c_poly_grad,
    c_poly_lap,
    lap_a,
    lap_b,
    offsets,
    indices,
    grad_l,
    lap_l,
    f,
):
    """Colour-field surface tension, MSKG05 eq. (12), and interface tension, eq. (11); adds to f.

    Per label L, gathered over i's neighbours j with L(j) = L (and i itself for the Laplacian):
        G_i^L = sum_j V_j grad W_poly6(r_ij),   Lap_i^L = sum_j V_j lap W_poly6(r_ij).
    Surface (c^s = 1 on every liquid): n^s = sum_L G^L, L^s = sum_L Lap^L,
        f_i += -sigma_s[L(i)] L^s n^s / |n^s|   where |n^s| > threshold.
    Interface, one colour field per fluid pair (a, b) = (L(i), b), b != a: c = -1/2 on fluid
    a, +1/2 on fluid b, 0 on any other fluid (for two fluids this is exactly MSKG05's c^i), so
        n^ab = (G^b - G^a) / 2,  L^ab = (Lap^b - Lap^a) / 2,
        f_i += -sigma_i[a, b] L^ab n^ab / |n^ab|   where |n^ab| > threshold.
    (L n / |n| is unchanged when the field's sign is flipped, so which fluid of a pair is
    "polar" does not matter.) sigma_s (F,), sigma_i (F, F) symmetric; grad_l (F, d) and
    lap_l (F,) are scratch.
    """
    n, d = x.shape
    nf = sigma_s.shape[0]
    h2 = h * h
    lap0 = -c_poly_lap * h2 * (lap_a * h2)
    for i in range(n):
        for L in range(nf):
            lap_l[L] = 0.0
            for a in range(d):
                grad_l[L, a] = 0.0
        li = labels[i]
        lap_l[li] += vol[i] * lap0
        for q in range(offsets[i], offsets[i + 1]):
            j = indices[q]
            r2 = 0.0
            for a in range(d):
                t = x[i, a] - x[j, a]
                r2 += t * t
            if r2 >= h2:
                continue
            u = h2 - r2
            lj = labels[j]
            g = -vol[j] * c_poly_grad * u * u
            for a in range(d):
                grad_l[lj, a] += g * (x[i, a] - x[j, a])
            lap_l[lj] += -vol[j] * c_poly_lap * u * (lap_a * h2 - lap_b * r2)
        ss = sigma_s[li]
        if ss > 0.0:
            nn = 0.0
            lap = 0.0
            for a in range(d):
                t = 0.0
                for L in range(nf):
                    t += grad_l[L, a]
                nn += t * t
            for L in range(nf):
                lap += lap_l[L]
            nn = math.sqrt(nn)
            if nn > threshold:
                mag = -ss * lap / nn
                for a in range(d):
                    t = 0.0
                    for L in range(nf):
                        t += grad_l[L, a]
                    f[i, a] += mag * t
        for b in range(nf):
            si = sigma_i[li, b]
            if b == li or si <= 0.0:
                continue
            nn = 0.0
            for a in range(d):
                t = 0.5 * (grad_l[b, a] - grad_l[li, a])
                nn += t * t
            nn = math.sqrt(nn)
            if nn > threshold:
                mag = -si * 0.5 * (lap_l[b] - lap_l[li]) / nn
                for a in range(d):
                    f[i, a] += mag * 0.5 * (grad_l[b, a] - grad_l[li, a])


@kernel
def integrate(x, v, f, rho, dt):
    """Symplectic Euler with a_i = f_i / rho_i (MSKG05 eq. (8)): v += dt a; x += dt v (new v)."""
    n, d = x.shape
    for i in range(n):
        inv = dt / rho[i]
        for a in range(d):
            v[i, a] += inv * f[i, a]
            x[i, a] += dt * v[i, a]


@kernel
def box_walls(x, v, lo, hi, restitution):
    """Closed box [lo, hi] (MCG03 sec. 3.4): project the particle back onto the wall it crossed
    and replace its outward normal velocity u by -restitution * u (0: inelastic; free slip)."""
    n, d = x.shape
    for i in range(n):
        for a in range(d):
            if x[i, a] < lo[a]:
                x[i, a] = lo[a]
                if v[i, a] < 0.0:
                    v[i, a] = -restitution * v[i, a]
            elif x[i, a] > hi[a]:
                x[i, a] = hi[a]
                if v[i, a] > 0.0:
                    v[i, a] = -restitution * v[i, a]


@kernel
def lattice_poly6_sum(spacing, h, d, c_poly):
    """sum_j W_poly6(|x_j|) over an infinite cubic lattice of the given spacing, origin included.

    The number density a seeded bulk lattice has; used to calibrate particle masses.
    """
    k = int(math.floor(h / spacing)) + 1
    h2 = h * h
    s = 0.0
    if d == 2:
        for a in range(-k, k + 1):
            for b in range(-k, k + 1):
                r2 = (a * a + b * b) * spacing * spacing
                if r2 < h2:
                    u = h2 - r2
                    s += c_poly * u * u * u
    else:
        for a in range(-k, k + 1):
            for b in range(-k, k + 1):
                for c in range(-k, k + 1):
                    r2 = (a * a + b * b + c * c) * spacing * spacing
                    if r2 < h2:
                        u = h2 - r2
                        s += c_poly * u * u * u
    return s
