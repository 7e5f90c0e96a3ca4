"""Measurements on particle snapshots (positions in seeding order, labels, scene units).

Every function takes plain arrays; none knows about scenes or solvers.
"""

from __future__ import annotations

import math

import numpy as np


def column_profile(
    x: np.ndarray,
    mask: np.ndarray,
    lo: float,
    hi: float,
    axis: int,
    width_axis: int,
    width_lo: float,
    width_hi: float,
    bin_size: float,
):
    """Counts per height bin (along ``axis``) of the particles in ``mask`` whose coordinate along
    ``width_axis`` lies in [width_lo, width_hi]. Returns (bin centres, counts)."""
    sel = mask & (x[:, width_axis] >= width_lo) & (x[:, width_axis] <= width_hi)
    edges = np.arange(lo, hi + bin_size, bin_size)
    counts, _ = np.histogram(x[sel, axis], bins=edges)
    return 0.5 * (edges[:-1] + edges[1:]), counts.astype(np.float64)


def interface_heights(
    x: np.ndarray,
    labels: np.ndarray,
    order: list[int],
    floor: float,
    top: float,
    axis: int = 1,
    strip: tuple[float, float] | None = None,
    width_axis: int = 0,
    bin_size: float = 0.25,
) -> list[float]:
    """Heights of the interfaces of a stack of fluids ``order`` (bottom first) and of its free
    surface: for each k, the height where the fraction of particles of fluids order[:k+1]
    among all particles falls through 1/2 (interfaces), then where the particle count falls
    to half the bulk's (free surface). ``strip``: the horizontal range used (default: the
    middle half of the particles' extent along ``width_axis``), away from wall meniscus."""
    if strip is None:
        a, b = np.percentile(x[:, width_axis], [0, 100])
        strip = (a + 0.25 * (b - a), b - 0.25 * (b - a))
    allm = np.ones(len(labels), dtype=bool)
    zc, tot = column_profile(x, allm, floor, top, axis, width_axis, strip[0], strip[1], bin_size)
    out: list[float] = []
    for k in range(len(order) - 1):
        below = np.isin(labels, order[: k + 1])
        _, cb = column_profile(
            x, below, floor, top, axis, width_axis, strip[0], strip[1], bin_size
        )
        frac = np.where(tot > 0, cb / np.maximum(tot, 1.0), np.nan)
        out.append(_crossing(zc, frac, 0.5))
    bulk = np.median(tot[tot > 0.5 * tot.max()]) if tot.max() > 0 else 0.0
    out.append(_crossing(zc, tot / bulk if bulk > 0 else tot, 0.5))
    return out


def _crossing(z: np.ndarray, f: np.ndarray, level: float) -> float:
    """Highest z where f falls through ``level`` going up (linear interpolation); nan if none."""
    ok = np.isfinite(f)
    z, f = z[ok], f[ok]
    above = f >= level
    idx = np.nonzero(above[:-1] & ~above[1:])[0]
    if len(idx) == 0:
        return float("nan")
    i = idx[-1]
    t = (f[i] - level) / (f[i] - f[i + 1])
    return float(z[i] + t * (z[i + 1] - z[i]))


def rms_speed(v: np.ndarray) -> float:
    return float(np.sqrt(np.mean(np.einsum("ij,ij->i", v, v)))) if len(v) else 0.0


def equivalent_radius(x: np.ndarray) -> float:
    """Radius of the uniform disc (d = 2) or ball (d = 3) with the same second moment about the
    centroid: <r^2> = R^2 / 2 (disc), 3 R^2 / 5 (ball)."""
    c = x.mean(axis=0)
    r2 = float(np.mean(np.einsum("ij,ij->i", x - c, x - c)))
    return math.sqrt(2.0 * r2) if x.shape[1] == 2 else math.sqrt(5.0 / 3.0 * r2)


def _directions(d: int, n: int) -> np.ndarray:
    if d == 2:
        a = 2.0 * np.pi * (np.arange(n) + 0.5) / n
        return np.stack([np.cos(a), np.sin(a)], axis=1)
    # Fibonacci sphere
    i = np.arange(n) + 0.5
    z = 1.0 - 2.0 * i / n
    phi = np.pi * (1.0 + 5.0**0.5) * i
    r = np.sqrt(1.0 - z * z)
    return np.stack([r * np.cos(phi), r * np.sin(phi), z], axis=1)


def boundary_radii(x: np.ndarray, n_dirs: int | None = None) -> np.ndarray:
    """Outer radius of a blob along ``n_dirs`` directions (2D: 32 evenly spaced; 3D: 64 on a
    Fibonacci sphere): each particle is binned to its nearest direction, and a bin's radius is
    the largest distance from the centroid among its particles (nan for an empty bin)."""
    d = x.shape[1]
    n_dirs = n_dirs or (32 if d == 2 else 64)
    u = _directions(d, n_dirs)
    r = x - x.mean(axis=0)
    dist = np.linalg.norm(r, axis=1)
    nearest = np.argmax(r @ u.T, axis=1)
    out = np.full(n_dirs, np.nan)
    for k in range(n_dirs):
        sel = nearest == k
        if np.any(sel):
            out[k] = float(np.max(dist[sel]))
    return out


def roundness(x: np.ndarray) -> float:
    """min / max of the outer radius over directions (:func:`boundary_radii`): 1 for a circle
    (sphere); a square lattice gives about 0.75, a cube about 0.65. Lattice granularity keeps a
    settled drop below 1 (about 1 - spacing / R)."""
    r = boundary_radii(x)
    r = r[np.isfinite(r)]
    return float(r.min() / r.max()) if len(r) else float("nan")


def front_position(
    x: np.ndarray,
    axis: int = 0,
    floor_axis: int = 1,
    floor: float = 0.0,
    band: float = 2.0,
    k: int = 3,
) -> float:
    """Surge front: the k-th largest coordinate along ``axis`` among particles within ``band``
    of the floor (the k-th, not the first, so one splashed particle does not lead)."""
    sel = x[:, floor_axis] <= floor + band
    xs = np.sort(x[sel, axis])
    if len(xs) == 0:
        return float("nan")
    return float(xs[-min(k, len(xs))])


def mode_amplitude(
    x: np.ndarray,
    mask: np.ndarray,
    wavelength: float,
    x0: float,
    width: float,
    axis: int = 0,
    up: int = 1,
    n_bins: int = 24,
) -> float:
    """Amplitude of the cos(2 pi (x - x0) / wavelength) mode of an interface seen from above:
    the box [x0, x0 + width] is cut into ``n_bins`` columns, the interface height of a column
    is the mean height of its three lowest particles of ``mask`` (the upper, heavy fluid), and
    the mode is a least-squares fit of a + b cos(...) to those heights. Returns -b (positive:
    the heavy fluid dips where the cosine is 1)."""
    xs = x[mask]
    edges = x0 + width * np.arange(n_bins + 1) / n_bins
    centres, heights = [], []
    for b in range(n_bins):
        sel = (xs[:, axis] >= edges[b]) & (xs[:, axis] < edges[b + 1])
        if np.count_nonzero(sel) == 0:
            continue
        ys = np.sort(xs[sel, up])
        heights.append(float(np.mean(ys[:3])))
        centres.append(0.5 * (edges[b] + edges[b + 1]))
    c = np.cos(2.0 * np.pi * (np.asarray(centres) - x0) / wavelength)
    A = np.stack([np.ones_like(c), c], axis=1)
    coef, *_ = np.linalg.lstsq(A, np.asarray(heights), rcond=None)
    return float(-coef[1])


def growth_rate(t: np.ndarray, amp: np.ndarray, lo: float, hi: float) -> tuple[float, int]:
    """Exponential growth rate of |amp|: slope of log|amp| against t from the first sample at or
    above ``lo`` to the first sample past ``hi`` (else to the largest |amp|). Returns
    (rate, number of samples used); nan when fewer than 3 samples qualify."""
    t = np.asarray(t, dtype=float)
    a = np.abs(np.asarray(amp, dtype=float))
    start = np.nonzero(a >= lo)[0]
    if len(start) == 0:
        return float("nan"), 0
    i0 = start[0]
    stop = np.nonzero(a[i0:] > hi)[0]
    # up to the first sample past hi, or else up to the largest amplitude
    i1 = i0 + (stop[0] + 1 if len(stop) else int(np.argmax(a[i0:])) + 1)
    tt, aa = t[i0:i1], a[i0:i1]
    if len(tt) < 3 or np.any(aa <= 0):
        return float("nan"), int(len(tt))
    slope = np.polyfit(tt, np.log(aa), 1)[0]
    return float(slope), int(len(tt))


def bulk_density_deviation(
    x: np.ndarray,
    labels: np.ndarray,
    rest_density: np.ndarray,
    h: float,
    lo: np.ndarray,
    hi: np.ndarray,
    up: int = 1,
) -> float:
    """Mean |rho_i / rho0_i - 1| over bulk particles, rho_i the kernel sum of Sakamoto eq. (1)
    over the other particles within h: sum (1 - r / h)^2 (density units of ``rest_density``).

    x (n, d) positions, labels (n,) fluid index, rest_density (F,), lo / hi (d,) the domain.
    Bulk: every neighbour of the particle's own fluid (so eq. (1)'s same-fluid sum is the whole
    sum), more than h from every wall and more than 1.5 h below the highest particle along
    axis ``up``. nan when no particle qualifies.
    """
    from mfsim.solvers.neighbours import build_verlet_lists, grid_for

    x = np.ascontiguousarray(x, dtype=np.float64)
    n = x.shape[0]
    if n == 0:
        return float("nan")
    glo, cell, dims = grid_for(x, float(h))
    offsets, indices, _ = build_verlet_lists(x, float(h), glo, cell, dims)
    rows = np.repeat(np.arange(n), np.diff(offsets))
    cols = indices.astype(np.int64)
    r = np.linalg.norm(x[cols] - x[rows], axis=1)
    keep = r < h
    rows, cols, r = rows[keep], cols[keep], r[keep]
    mixed = np.zeros(n, dtype=bool)
    np.logical_or.at(mixed, rows, labels[rows] != labels[cols])
    wall = np.min(np.minimum(x - np.asarray(lo), np.asarray(hi) - x), axis=1)
    bulk = (~mixed) & (wall > h) & (x[:, up] < x[:, up].max() - 1.5 * h)
    if not bulk.any():
        return float("nan")
    rho = np.zeros(n)
    np.add.at(rho, rows, (1.0 - r / h) ** 2)
    rho0 = np.asarray(rest_density, dtype=np.float64)[labels]
    return float(np.mean(np.abs(rho[bulk] / rho0[bulk] - 1.0)))
