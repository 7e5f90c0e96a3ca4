"""Seed the particles of ``[[blocks]]`` on lattices.

Lattices are cell-centred and centred in their shape: a box of extent E along an axis holds
``floor(E / spacing)`` layers, with equal margins at both ends, so a block touching a wall keeps
half a spacing from it. A sphere's lattice is anchored at its centre (a particle sits at the
centre), keeping the points within the radius. A later block removes earlier particles that lie
inside its shape, then adds its own. Jitter uses one ``numpy.random.PCG64`` stream seeded by
``simulation.seed``, drawn block by block, so a scene always seeds the same particles.
"""

from __future__ import annotations

import math

import numpy as np

from mfsim.config.schema import Block, Scene


def _axis(lo: float, hi: float, spacing: float) -> np.ndarray:
    n = max(1, int(math.floor((hi - lo) / spacing + 1e-9)))
    margin = 0.5 * ((hi - lo) - (n - 1) * spacing)
    return lo + margin + spacing * np.arange(n)


def _lattice_box(bmin: list[float], bmax: list[float], spacing: float) -> np.ndarray:
    axes = [_axis(lo, hi, spacing) for lo, hi in zip(bmin, bmax)]
    grid = np.meshgrid(*axes, indexing="ij")
    return np.stack([g.ravel() for g in grid], axis=1)


def _lattice_sphere(center: list[float], radius: float, spacing: float) -> np.ndarray:
    k = int(math.floor(radius / spacing + 1e-9))
    offs = spacing * np.arange(-k, k + 1)
    grid = np.meshgrid(*([offs] * len(center)), indexing="ij")
    pts = np.stack([g.ravel() for g in grid], axis=1)
    keep = np.einsum("ij,ij->i", pts, pts) <= radius * radius * (1 + 1e-12)
    return pts[keep] + np.asarray(center)


def _inside(blk: Block, x: np.ndarray) -> np.ndarray:
    if blk.shape == "box":
        return np.all((x >= np.asarray(blk.min)) & (x <= np.asarray(blk.max)), axis=1)
    r = x - np.asarray(blk.center)
    return np.einsum("ij,ij->i", r, r) <= blk.radius * blk.radius


def seed_blocks(scene: Scene) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Particles of all blocks.

    Returns ``(positions (n, d) float64, velocities (n, d) float64, labels (n,) int32)``, labels
    being indices into ``scene.fluids``. Positions are clipped into the domain after jitter.
    """
    return seed_blocks_with_spacing(scene)[:3]


def seed_blocks_with_spacing(scene: Scene
                             ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """:func:`seed_blocks` and, fourth, each particle's lattice spacing (n,) float64: the
    spacing of the block that seeded it (the particle masses of ``particle_mass = "density"``).
    """
    d = scene.simulation.dimensions
    h = scene.simulation.kernel_radius
    names = [f.name for f in scene.fluids]
    rng = np.random.Generator(np.random.PCG64(scene.simulation.seed))
    xs: list[np.ndarray] = []
    vs: list[np.ndarray] = []
    ls: list[np.ndarray] = []
    ss: list[np.ndarray] = []
    for blk in scene.blocks:
        spacing = blk.spacing if blk.spacing is not None else 0.5 * h
        if blk.shape == "box":
            x = _lattice_box(blk.min, blk.max, spacing)
        else:
            x = _lattice_sphere(blk.center, blk.radius, spacing)
        if blk.jitter > 0.0:
            x = x + rng.uniform(-blk.jitter * spacing, blk.jitter * spacing, size=x.shape)
        # a later block replaces earlier ones where they overlap
        for k in range(len(xs)):
            keep = ~_inside(blk, xs[k])
            xs[k], vs[k], ls[k], ss[k] = xs[k][keep], vs[k][keep], ls[k][keep], ss[k][keep]
        v = np.zeros_like(x)
        if blk.velocity is not None:
            v[:] = np.asarray(blk.velocity, dtype=np.float64)
        xs.append(x)
        vs.append(v)
        ls.append(np.full(len(x), names.index(blk.fluid), dtype=np.int32))
        ss.append(np.full(len(x), float(spacing)))
    pos = np.concatenate(xs).reshape(-1, d) if xs else np.zeros((0, d))
    vel = np.concatenate(vs).reshape(-1, d) if vs else np.zeros((0, d))
    lab = np.concatenate(ls) if ls else np.zeros(0, dtype=np.int32)
    spc = np.concatenate(ss) if ss else np.zeros(0)
    lo = np.asarray(scene.domain.min, dtype=np.float64)
    hi = np.asarray(scene.domain.max, dtype=np.float64)
    np.clip(pos, lo, hi, out=pos)
    return np.ascontiguousarray(pos, np.float64), np.ascontiguousarray(vel), lab, spc
