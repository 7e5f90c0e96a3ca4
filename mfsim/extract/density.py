"""Per-fluid density on a regular grid from particles: Sakamoto eq. (9) (Clavet's colour function).

    D_L(x) = ( sum over particles j of fluid L with r = |x - x_j| < h of (1 - r/h)^2 )^(1/2)

The kernel is a gather over x-slabs of the vertex grid: particles are counting-sorted by the
slab they fall in, then each slab (one ``prange`` iteration, so both cores share the work and
no two threads write the same vertex) visits only the particles within h of it and adds their
footprint to its own (ny, nz) plane. Work = particles x kernel footprint (in vertices), memory
= the density array; no Python loop over particles.
"""

from __future__ import annotations

from dataclasses import dataclass

import numba
import numpy as np

from mfsim.jit import kernel


@dataclass(frozen=True)
class Grid:
    """A regular vertex grid: vertex (i, j[, k]) sits at origin + spacing * (i, j[, k]).

    origin (d,) and spacing (d,) in scene length units; shape (d,) vertex counts (cells + 1).
    """

    origin: np.ndarray
    spacing: np.ndarray
    shape: tuple[int, ...]

    @property
    def dimensions(self) -> int:
        return len(self.shape)

    @property
    def n_vertices(self) -> int:
        return int(np.prod(self.shape, dtype=np.int64))

    @property
    def cells(self) -> tuple[int, ...]:
        return tuple(n - 1 for n in self.shape)


def make_grid(lo, hi, kernel_radius: float, spacing: float | None = None, resolution=None) -> Grid:
    """Grid over the box [lo, hi] padded by the kernel radius plus one cell on every side.

    The padding makes the outermost vertex layer empty (no particle within h of it), so every
    surface touching the box closes. Give either ``spacing`` (cell size, same on every axis)
    or ``resolution`` (cells per axis over the padded box); neither: 64 cells on the longest
    axis.
    """
    lo = np.asarray(lo, np.float64)
    hi = np.asarray(hi, np.float64)
    d = lo.shape[0]
    h = float(kernel_radius)
    if spacing is not None and resolution is not None:
        raise ValueError("give spacing or resolution, not both")
    if resolution is not None:
        res = np.asarray(resolution, np.int64)
        if res.shape != (d,) or np.any(res < 3):
            raise ValueError(f"resolution needs {d} values of at least 3")
        sp = (hi - lo + 2.0 * h) / (res - 2)
        shape = tuple(int(r) + 1 for r in res)
    else:
        if spacing is None:
            spacing = float(np.max(hi - lo + 2.0 * h)) / 62.0
        if not spacing > 0:
            raise ValueError("spacing must be positive")
        sp = np.full(d, float(spacing))
        cells = np.ceil((hi - lo + 2.0 * h) / sp - 1e-9).astype(np.int64) + 2
        shape = tuple(int(c) + 1 for c in cells)
    ext = sp * (np.asarray(shape) - 1)
    origin = 0.5 * (lo + hi) - 0.5 * ext
    return Grid(origin=origin, spacing=sp, shape=shape)


@kernel
def slab_sort(positions, origin0, spacing0, n_slabs):
    """Counting sort of particles by the vertex x-slab below them.

    positions (n, d). Returns order (n,) int64 and start (n_slabs + 2,) int64 such that the
    particles of bin b (b = floor((x - origin0) / spacing0) + 1, clamped to [0, n_slabs + 1])
    are order[start[b]:start[b + 1]].
    """
    n = positions.shape[0]
    nb = n_slabs + 2
    b = np.empty(n, np.int64)
    count = np.zeros(nb + 1, np.int64)
    for i in range(n):
        s = int(np.floor((positions[i, 0] - origin0) / spacing0)) + 1
        if s < 0:
            s = 0
        elif s > nb - 1:
            s = nb - 1
        b[i] = s
        count[s + 1] += 1
    for s in range(nb):
        count[s + 1] += count[s]
    start = count.copy()
    order = np.empty(n, np.int64)
    fill = count[:nb].copy()
    for i in range(n):
        order[fill[b[i]]] = i
        fill[b[i]] += 1
    return order, start


@kernel(parallel=True)
def footprints(positions, origin, spacing, h, shape, out):
    """Per particle, the vertex index ranges its kernel support can reach on axes 1..d-1.

    positions (n, d); shape (d,) vertex counts; out (n, 2 (d - 1)) int32 filled with the
    first and last index on each of those axes, clamped to the grid (empty if first > last).
    Computed once here instead of in every slab the particle reaches.
    """
    d = positions.shape[1]
    for p in numba.prange(positions.shape[0]):
        for a in range(1, d):
            x = positions[p, a]
            out[p, 2 * a - 2] = max(int(np.ceil((x - h - origin[a]) / spacing[a])), 0)
            out[p, 2 * a - 1] = min(int(np.floor((x + h - origin[a]) / spacing[a])), shape[a] - 1)


#: z vertices summed per vector step of ``density_3d`` (the results do not depend on it)
LANES = 16


@kernel(parallel=True)
def density_3d(positions, labels, order, start, foot, origin, spacing, h, n_threads, out):
    """Sakamoto eq. (9) on a 3D grid, parallel over x-slabs.

    positions (n, 3) float; labels (n,) int 0-based fluid index; order/start from slab_sort;
    foot (n, 4) from ``footprints``; origin, spacing (3,); h kernel radius; n_threads the
    number of threads slabs are dealt to; out (nx, ny, nz, n_fluids) float32 (vertex-major,
    so the meshing reads all fluids of a vertex from one cache line), overwritten with D_L.

    Each slab sums into a scratch plane (n_fluids, ny, nz) of its thread, so the innermost
    loop runs over LANES consecutive z vertices with no branch and vectorizes; the plane is
    then copied into out. Every vertex adds the same terms in the same order, in float32,
    as a direct sum into out (plus exact zeros).
    """
    nx, ny, nz, nf = out.shape
    reach = int(np.ceil(h / spacing[0]))
    h2 = h * h
    o1 = origin[1]
    o2 = origin[2]
    s1 = spacing[1]
    s2 = spacing[2]
    # slabs dealt round-robin to the threads (prange chunks are contiguous), so a fluid filling
    # one side of the domain still keeps every core busy
    nt = max(n_threads, 1)
    chunk = (nx + nt - 1) // nt
    for t in numba.prange(nt):
        acc = np.empty(nf * ny * nz + LANES, np.float32)  # a window may run past the end
        for it in range(t * chunk, (t + 1) * chunk):
            i = (it % chunk) * nt + it // chunk
            if i >= nx:
                continue
            acc[:] = 0.0
            xi = origin[0] + spacing[0] * i
            # particles in bins i - reach .. i + reach (bin = slab index + 1)
            b0 = max(i + 1 - reach - 1, 0)
            b1 = min(i + 1 + reach + 1, start.shape[0] - 1)
            for idx in range(start[b0], start[b1]):
                pj = order[idx]
                dx = xi - positions[pj, 0]
                rx2 = dx * dx
                if rx2 >= h2:
                    continue
                f = labels[pj]
                if f < 0 or f >= nf:
                    continue
                py = positions[pj, 1]
                pz = positions[pj, 2]
                k0 = foot[pj, 2]
                k1 = foot[pj, 3]
                for j in range(foot[pj, 0], foot[pj, 1] + 1):
                    dy = o1 + s1 * j - py
                    rxy2 = rx2 + dy * dy
                    if rxy2 >= h2:
                        continue
                    # a fixed window of LANES consecutive z vertices (vector code): lanes past
                    # k1 or outside the kernel add +0.0, which leaves a float32 sum as it is
                    row = (f * ny + j) * nz
                    for kb in range(k0, k1 + 1, LANES):
                        seg = acc[row + kb : row + kb + LANES]
                        last = k1 - kb
                        for q in range(LANES):
                            dz = o2 + s2 * (kb + q) - pz
                            r2 = rxy2 + dz * dz
                            w = 1.0 - np.sqrt(r2) / h
                            keep = (r2 < h2) & (q <= last)
                            seg[q] += w * w if keep else 0.0
            plane = out[i]
            for j in range(ny):
                for k in range(nz):
                    for f in range(nf):
                        plane[j, k, f] = np.sqrt(acc[(f * ny + j) * nz + k])


@kernel
def density_3d_plain(positions, labels, order, start, foot, origin, spacing, h, out):
    """``density_3d`` the plain way, serial, summing into out directly with a test per
    vertex: the reference the tests compare it with bit for bit (same arguments, no
    n_threads)."""
    nx, ny, nz, nf = out.shape
    reach = int(np.ceil(h / spacing[0]))
    h2 = h * h
    for i in range(nx):
        plane = out[i]
        plane[:] = 0.0
        xi = origin[0] + spacing[0] * i
        b0 = max(i + 1 - reach - 1, 0)
        b1 = min(i + 1 + reach + 1, start.shape[0] - 1)
        for idx in range(start[b0], start[b1]):
            pj = order[idx]
            dx = xi - positions[pj, 0]
            rx2 = dx * dx
            if rx2 >= h2:
                continue
            f = labels[pj]
            if f < 0 or f >= nf:
                continue
            py = positions[pj, 1]
            pz = positions[pj, 2]
            for j in range(foot[pj, 0], foot[pj, 1] + 1):
                dy = origin[1] + spacing[1] * j - py
                rxy2 = rx2 + dy * dy
                if rxy2 >= h2:
                    continue
                for k in range(foot[pj, 2], foot[pj, 3] + 1):
                    dz = origin[2] + spacing[2] * k - pz
                    r2 = rxy2 + dz * dz
                    if r2 < h2:
                        w = 1.0 - np.sqrt(r2) / h
                        plane[j, k, f] += w * w
        for j in range(ny):
            for k in range(nz):
                for f in range(nf):
                    plane[j, k, f] = np.sqrt(plane[j, k, f])


@kernel(parallel=True)
def density_2d(positions, labels, order, start, foot, origin, spacing, h, n_threads, out):
    """Sakamoto eq. (9) on a 2D grid, parallel over x-columns; out (nx, ny, n_fluids) float32."""
    nx, ny, nf = out.shape
    reach = int(np.ceil(h / spacing[0]))
    h2 = h * h
    # slabs dealt round-robin to the threads (prange chunks are contiguous), so a fluid filling
    # one side of the domain still keeps every core busy
    nt = max(n_threads, 1)
    chunk = (nx + nt - 1) // nt
    for it in numba.prange(chunk * nt):
        i = (it % chunk) * nt + it // chunk
        if i >= nx:
            continue
        col = out[i]
        col[:] = 0.0
        xi = origin[0] + spacing[0] * i
        b0 = max(i - reach, 0)
        b1 = min(i + reach + 2, start.shape[0] - 1)
        for idx in range(start[b0], start[b1]):
            pj = order[idx]
            dx = xi - positions[pj, 0]
            rx2 = dx * dx
            if rx2 >= h2:
                continue
            f = labels[pj]
            if f < 0 or f >= nf:
                continue
            py = positions[pj, 1]
            j0 = foot[pj, 0]
            j1 = foot[pj, 1]
            for j in range(j0, j1 + 1):
                dy = origin[1] + spacing[1] * j - py
                r2 = rx2 + dy * dy
                if r2 < h2:
                    w = 1.0 - np.sqrt(r2) / h
                    col[j, f] += w * w
        for j in range(ny):
            for f in range(nf):
                col[j, f] = np.sqrt(col[j, f])


def sample_density(
    positions: np.ndarray,
    labels: np.ndarray,
    n_fluids: int,
    h: float,
    grid: Grid,
    plain: bool = False,
) -> np.ndarray:
    """Per-fluid density D_L (eq. (9)) at every grid vertex.

    positions (n, d) float, labels (n,) int 0-based fluid index, h the kernel radius.
    Returns (*grid.shape, n_fluids) float32. plain=True (3D): the serial reference kernel,
    the same values bit for bit.
    """
    pos = np.ascontiguousarray(positions, dtype=np.float64)
    lab = np.ascontiguousarray(labels, dtype=np.int64)
    origin = np.asarray(grid.origin, np.float64)
    spacing = np.asarray(grid.spacing, np.float64)
    out = np.empty((*grid.shape, n_fluids), np.float32)
    order, start = slab_sort(pos, origin[0], spacing[0], grid.shape[0])
    foot = np.empty((pos.shape[0], 2 * (grid.dimensions - 1)), np.int32)
    footprints(pos, origin, spacing, float(h), np.asarray(grid.shape, np.int64), foot)
    if plain and grid.dimensions == 3:
        density_3d_plain(pos, lab, order, start, foot, origin, spacing, float(h), out)
        return out
    kernel = density_3d if grid.dimensions == 3 else density_2d
    kernel(pos, lab, order, start, foot, origin, spacing, float(h), numba.get_num_threads(), out)
    return out


def density_bruteforce(positions, labels, n_fluids, h, grid) -> np.ndarray:
    """Oracle for tests: eq. (9) by direct summation over all particle-vertex pairs (numpy)."""
    axes = [grid.origin[a] + grid.spacing[a] * np.arange(n) for a, n in enumerate(grid.shape)]
    x = np.stack(np.meshgrid(*axes, indexing="ij"), axis=-1).reshape(-1, grid.dimensions)
    out = np.zeros((x.shape[0], n_fluids))
    for p, f in zip(np.asarray(positions, np.float64), labels):
        r = np.linalg.norm(x - p, axis=1)
        w = np.clip(1.0 - r / h, 0.0, None)
        out[:, f] += w * w
    return np.sqrt(out).reshape(*grid.shape, n_fluids)
