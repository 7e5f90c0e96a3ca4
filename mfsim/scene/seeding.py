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


def _bounds(blk: Block) -> tuple[np.ndarray, np.ndarray]:
    if blk.shape == "box":
        return np.asarray(blk.min, np.float64), np.asarray(blk.max, np.float64)
    c = np.asarray(blk.center, np.float64)
    return c - blk.radius, c + blk.radius


def _survivors(blocks: list[Block], pos: np.ndarray, owner: np.ndarray, bar=None) -> np.ndarray:
    """(n,) bool: False for the particles that a later block's shape covers.

    pos (n, d) positions, owner (n,) the block index of each. Particles are binned on a grid
    of cells (about four particles a cell), so each block tests only the particles in the
    cells its bounding box touches: the work grows with the particles and blocks, not with
    their product.
    """
    n, d = pos.shape
    keep = np.ones(n, dtype=np.bool_)
    if len(blocks) < 2 or n == 0:
        return keep
    bounds = [_bounds(b) for b in blocks]
    lo = np.minimum(pos.min(axis=0), np.min([b[0] for b in bounds], axis=0))
    hi = np.maximum(pos.max(axis=0), np.max([b[1] for b in bounds], axis=0))
    ext = np.maximum(hi - lo, 1e-300)
    target = min(max(n / 4.0, 1.0), float(1 << 22))
    cell = float(np.prod(ext)) ** (1.0 / d) / target ** (1.0 / d)
    cell = max(cell, float(ext.max()) / (1 << 20))
    nc = np.minimum(np.floor(ext / cell).astype(np.int64) + 1, 1 << 20)
    ci = np.clip(np.floor((pos - lo) / cell).astype(np.int64), 0, nc - 1)
    stride = np.ones(d, np.int64)
    for a in range(d - 2, -1, -1):
        stride[a] = stride[a + 1] * nc[a + 1]
    cid = ci @ stride
    order = np.argsort(cid, kind="stable")
    start = np.zeros(int(np.prod(nc)) + 1, np.int64)
    np.cumsum(np.bincount(cid, minlength=start.shape[0] - 1), out=start[1:])
    for b in range(1, len(blocks)):
        if bar is not None:
            bar.update(1)
        blo, bhi = bounds[b]
        c0 = np.clip(np.floor((blo - lo) / cell).astype(np.int64), 0, nc - 1)
        c1 = np.clip(np.floor((bhi - lo) / cell).astype(np.int64), 0, nc - 1)
        # rows of cells along the last axis are contiguous in the cell order
        rows = np.zeros(1, np.int64)
        for a in range(d - 1):
            rows = (rows[:, None] + stride[a] * np.arange(c0[a], c1[a] + 1)[None, :]).ravel()
        first = start[rows + c0[d - 1]]
        last = start[rows + c1[d - 1] + 1]
        lens = last - first
        total = int(lens.sum())
        if total == 0:
            continue
        idx = np.repeat(first - np.cumsum(lens) + lens, lens) + np.arange(total)
        cand = order[idx]
        cand = cand[owner[cand] < b]
        if cand.size:
            keep[cand[_inside(blocks[b], pos[cand])]] = False
    return keep


def seed_blocks(scene: Scene, progress: bool = False) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Particles of all blocks.

    Returns ``(positions (n, d) float64, velocities (n, d) float64, labels (n,) int32)``, labels
    being indices into ``scene.fluids``. Positions are clipped into the domain after jitter.
    ``progress``: show progress on stderr when seeding takes more than a second.
    """
    return seed_blocks_with_spacing(scene, progress=progress)[:3]


def seed_blocks_with_spacing(
    scene: Scene, progress: bool = False
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """:func:`seed_blocks` and, fourth, each particle's lattice spacing (n,) float64: the
    spacing of the block that seeded it (the particle masses of ``particle_mass = "density"``).
    """
    from mfsim.progress import progress_bar

    d = scene.simulation.dimensions
    h = scene.simulation.kernel_radius
    names = {f.name: k for k, f in enumerate(scene.fluids)}
    rng = np.random.Generator(np.random.PCG64(scene.simulation.seed))
    blocks = scene.blocks
    xs: list[np.ndarray] = []
    vs: list[np.ndarray] = []
    ls: list[np.ndarray] = []
    ss: list[np.ndarray] = []
    bar = progress_bar(
        2 * len(blocks) - 1, enabled=progress, unit="block", desc="seeding", delay=1.0
    )
    try:
        for blk in blocks:
            spacing = blk.spacing if blk.spacing is not None else 0.5 * h
            if blk.shape == "box":
                x = _lattice_box(blk.min, blk.max, spacing)
            else:
                x = _lattice_sphere(blk.center, blk.radius, spacing)
            if blk.jitter > 0.0:
                x = x + rng.uniform(-blk.jitter * spacing, blk.jitter * spacing, size=x.shape)
            v = np.zeros_like(x)
            if blk.velocity is not None:
                v[:] = np.asarray(blk.velocity, dtype=np.float64)
            xs.append(x)
            vs.append(v)
            ls.append(np.full(len(x), names[blk.fluid], dtype=np.int32))
            ss.append(np.full(len(x), float(spacing)))
            bar.update(1)
        sizes = [len(x) for x in xs]
        pos = np.concatenate(xs).reshape(-1, d) if xs else np.zeros((0, d))
        vel = np.concatenate(vs).reshape(-1, d) if vs else np.zeros((0, d))
        lab = np.concatenate(ls) if ls else np.zeros(0, dtype=np.int32)
        spc = np.concatenate(ss) if ss else np.zeros(0)
        del xs, vs, ls, ss
        # a later block replaces earlier ones where they overlap
        owner = np.repeat(np.arange(len(blocks), dtype=np.int64), sizes)
        keep = _survivors(blocks, pos, owner, bar)
    finally:
        bar.close()
    if not keep.all():
        pos, vel, lab, spc = pos[keep], vel[keep], lab[keep], spc[keep]
    lo = np.asarray(scene.domain.min, dtype=np.float64)
    hi = np.asarray(scene.domain.max, dtype=np.float64)
    np.clip(pos, lo, hi, out=pos)
    return np.ascontiguousarray(pos, np.float64), np.ascontiguousarray(vel), lab, spc
