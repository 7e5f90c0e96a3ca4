"""Kernel-sum densities of seeding lattices, to seed blocks near their rest density.

DDR's rest density (Sakamoto eq. (1)) is in kernel-sum units: sum_j (1 - r_ij/h)^2 over the
neighbours of a particle. A block seeded on a lattice whose sum differs much from its fluid's
``rest_density`` starts far from rest and expands or collapses in its first steps.

Even a lattice whose sum *equals* rest_density is not at rest: the near pressure
P_near = k_near rho_near is always positive, so the bulk pushes outwards. A block is at rest
when the virial of Clavet's displacements vanishes; for a particle of a perfect lattice each
neighbour at q = r/h is pushed by dt^2 (P (1 - q) + P_near (1 - q)^2), and the virial
sum_j q (P (1 - q) + P_near (1 - q)^2) = 0 gives

    k (rho0 - rho) S1 = k_near rho_near S2,   S1 = sum_j q (1 - q),  S2 = sum_j q (1 - q)^2
    rho0 = rho + (k_near / k) rho_near S2 / S1                    (:func:`rest_density_at_rest`)

(derived and checked against free blocks in ``mfsim.validation``; ``tests/test_validation.py``).
"""

from __future__ import annotations

import math

import numpy as np


def lattice_density(spacing: float, h: float, d: int) -> float:
    """sum_j (1 - r/h)^2 over the neighbours of a particle inside a cubic lattice."""
    k = int(math.floor(h / spacing)) + 1
    r = spacing * np.arange(-k, k + 1)
    pts = np.stack(np.meshgrid(*([r] * d), indexing="ij"), axis=-1).reshape(-1, d)
    q = np.sqrt(np.einsum("ij,ij->i", pts, pts)) / h
    q = q[(q > 0.0) & (q < 1.0)]
    return float(np.sum((1.0 - q) ** 2))


def spacing_for_density(rest_density: float, h: float, d: int) -> float:
    """The lattice spacing whose kernel sum is closest to ``rest_density`` (scan of 0.1 h .. h).

    Lattice sums jump as shells cross h, so the scan returns the nearest value, not an exact one.
    """
    grid = np.linspace(0.1 * h, h, 901)
    sums = np.array([lattice_density(s, h, d) for s in grid])
    return float(grid[int(np.argmin(np.abs(sums - rest_density)))])


def lattice_sums(spacing: float, h: float, d: int) -> dict[str, float]:
    """Kernel sums over the neighbours of a particle inside a cubic lattice:
    rho = sum (1-q)^2, near = sum (1-q)^3, s1 = sum q (1-q), s2 = sum q (1-q)^2."""
    k = int(math.floor(h / spacing)) + 1
    r = spacing * np.arange(-k, k + 1)
    pts = np.stack(np.meshgrid(*([r] * d), indexing="ij"), axis=-1).reshape(-1, d)
    q = np.sqrt(np.einsum("ij,ij->i", pts, pts)) / h
    q = q[(q > 0.0) & (q < 1.0)]
    w = 1.0 - q
    return {
        "rho": float(np.sum(w * w)),
        "near": float(np.sum(w**3)),
        "s1": float(np.sum(q * w)),
        "s2": float(np.sum(q * w * w)),
    }


def rest_density_at_rest(
    spacing: float, h: float, d: int, stiffness: float, near_stiffness: float
) -> float:
    """The rest_density at which a lattice of this spacing has zero bulk pressure (virial)."""
    s = lattice_sums(spacing, h, d)
    if s["s1"] == 0.0:
        raise ValueError(f"spacing {spacing} >= h {h}: no neighbours")
    return s["rho"] + (near_stiffness / stiffness) * s["near"] * s["s2"] / s["s1"]


def spacing_at_rest(
    rest_density: float, h: float, d: int, stiffness: float, near_stiffness: float
) -> float:
    """The lattice spacing that is at rest for ``rest_density`` (inverse of
    :func:`rest_density_at_rest`; scan of 0.15 h .. 0.95 h, then bisection)."""
    grid = np.linspace(0.15 * h, 0.95 * h, 161)
    vals = np.array([rest_density_at_rest(s, h, d, stiffness, near_stiffness) for s in grid])
    # rest density decreases with spacing; find the bracket
    idx = np.nonzero((vals[:-1] - rest_density) * (vals[1:] - rest_density) <= 0.0)[0]
    if len(idx) == 0:
        raise ValueError(
            f"rest_density {rest_density} is outside the range "
            f"{vals.min():.3g}..{vals.max():.3g} for spacings 0.15h..0.95h"
        )
    lo, hi = grid[idx[0]], grid[idx[0] + 1]
    for _ in range(50):
        mid = 0.5 * (lo + hi)
        f_lo = rest_density_at_rest(lo, h, d, stiffness, near_stiffness) - rest_density
        f_mid = rest_density_at_rest(mid, h, d, stiffness, near_stiffness) - rest_density
        if f_lo * f_mid <= 0.0:
            hi = mid
        else:
            lo = mid
    return 0.5 * (lo + hi)
