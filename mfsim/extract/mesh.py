"""The shared interface mesh of one frame: assembly, splitting by pair, smoothing, quality, checks.

All interfaces of a frame live on one point set (``Interfaces.points``): a point on a grid
edge, face or tetrahedron exists once and every patch that touches it refers to it, so the
per-pair meshes split out of it share their junction vertices exactly, and any smoothing done
on the shared set keeps them attached (docs/method.md (M19)).

Orientation: a triangle of pair (a, b) has its normal (right-hand rule) pointing from label a
to label b, where a ranks before b in ``label_rank`` order: fluids by index, empty space (0)
last. So free surfaces face outward and the mesh ``water-oil`` faces from water into oil.
In 2D a segment of pair (a, b) has a on its left.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numba
import numpy as np

from mfsim.extract import tetra
from mfsim.extract.density import Grid
from mfsim.jit import kernel


@dataclass
class Interfaces:
    """Every interface of one frame on one shared point set.

    points (P, d) float64 world coordinates; point_labels (P, 4) uint8 sorted labels meeting at
    each point (255 padded); point_kind (P,) uint8: 2 on one interface, 3 on a junction curve
    (three labels; in 2D a triple point), 4 where four labels meet (3D). cells (T, 3) int64
    triangles in 3D or (S, 2) segments in 2D; cell_pair (T, 2) uint8 the labels (a, b) each
    separates, a before b in ``label_rank`` order; junctions (J, 2) int64 the segments of the
    junction curves (3D; empty in 2D).
    """

    dimensions: int
    points: np.ndarray
    point_labels: np.ndarray
    point_kind: np.ndarray
    cells: np.ndarray
    cell_pair: np.ndarray
    junctions: np.ndarray
    stats: dict = field(default_factory=dict)
    _split: dict | None = field(default=None, repr=False, compare=False)

    @property
    def n_cells(self) -> int:
        return int(self.cells.shape[0])

    def pair_keys(self) -> np.ndarray:
        """(T,) int64 key a * 256 + b of each cell's pair."""
        return self.cell_pair[:, 0].astype(np.int64) * 256 + self.cell_pair[:, 1]

    def pairs(self) -> list[tuple[int, int]]:
        """The label pairs present, sorted: fluid-fluid by index, then fluid-empty."""
        counts = np.bincount(self.pair_keys(), minlength=65536)
        keys = np.nonzero(counts)[0]
        pairs = [(int(k) // 256, int(k) % 256) for k in keys]
        return sorted(pairs, key=lambda p: (p[1] == tetra.EMPTY, p[0], p[1]))

    def pair_mesh(self, pair: tuple[int, int]):
        """Mesh of one interface: (points (m, d), cells (c, k) local ids, global point ids (m,)).

        Cells keep their order; local ids number the used points by increasing global id.
        The cells are grouped by pair once (on the first call) for all pairs.
        """
        g = self._grouping()
        key = int(pair[0]) * 256 + int(pair[1])
        if not (0 <= key < 65536):
            key = 65536  # no such pair: an empty group
        sel = g["order"][g["start"][key] : g["start"][key + 1]]
        g["stamp_id"] += 1
        if g["stamp_id"] >= 2**31 - 1:  # every id once: start the stamps again
            g["stamp"][:] = 0
            g["stamp_id"] = 1
        return _pair_submesh(
            self.cells,
            sel,
            self.points,
            g["stamp"],
            g["stamp_id"],
            g["local"],
            4 * numba.get_num_threads(),
        )

    def _grouping(self) -> dict:
        """The cells grouped by pair key and the per-point scratch of ``pair_mesh``, built for
        the current cells (rebuilt if cells or cell_pair are replaced)."""
        ident = (id(self.cells), id(self.cell_pair), self.cells.shape, self.points.shape[0])
        g = self._split
        if g is None or g["ident"] != ident:
            n_cells = self.cells.shape[0]
            n = self.points.shape[0]
            proto = np.zeros(0, np.int32 if max(n, n_cells) < 2**31 else np.int64)
            order, start = _group_by_pair(
                np.ascontiguousarray(self.cell_pair), 4 * numba.get_num_threads(), proto
            )
            g = dict(
                ident=ident,
                order=order,
                start=start,
                stamp=np.zeros(n, np.int32),
                stamp_id=0,
                local=np.empty(n, proto.dtype),
            )
            self._split = g
        return g


@kernel(parallel=True)
def _group_by_pair(cell_pair, nch, proto):
    """Cell ids grouped by pair key a * 256 + b, each group in cell order.

    cell_pair (T, 2) uint8. Returns (order (T,) of proto's integer type, start (65538,)
    int64): the cells of key q are order[start[q]:start[q + 1]] (start[65536:] = T, so key
    65536 is an empty group). A stable counting sort in nch >= 1 chunks counted and placed
    in parallel; the result does not depend on nch.
    """
    n = cell_pair.shape[0]
    step = (n + nch - 1) // nch
    cnt = np.zeros((nch, 65536), np.int64)
    for ch in numba.prange(nch):
        for t in range(ch * step, min((ch + 1) * step, n)):
            cnt[ch, np.int64(cell_pair[t, 0]) * 256 + cell_pair[t, 1]] += 1
    start = np.empty(65538, np.int64)
    s = 0
    for q in range(65536):
        start[q] = s
        for ch in range(nch):
            c = cnt[ch, q]
            cnt[ch, q] = s  # where chunk ch's cells of key q go
            s += c
    start[65536] = s
    start[65537] = s
    order = np.empty(n, proto.dtype)
    for ch in numba.prange(nch):
        for t in range(ch * step, min((ch + 1) * step, n)):
            q = np.int64(cell_pair[t, 0]) * 256 + cell_pair[t, 1]
            order[cnt[ch, q]] = t
            cnt[ch, q] += 1
    return order, start


@kernel(parallel=True)
def _pair_submesh(cells, sel, points, stamp, stamp_id, local, nch):
    """The cells sel (in order) on their own points: (points (m, d), cells (c, k), ids (m,)).

    A stamp on every point they use (stamp (P,) int32 set to stamp_id, an id not used
    before, so no clearing between pairs), a prefix sum over the stamps in nch >= 1 chunks
    (the ids of ``np.unique`` over the cells, in time linear in cells + points) and the
    local ids in local (P,) (scratch); the result does not depend on nch or on the number
    of threads.
    """
    k = cells.shape[1]
    n_points = points.shape[0]
    for i in numba.prange(sel.shape[0]):
        for j in range(k):
            stamp[cells[sel[i], j]] = stamp_id  # every writer stores the same value
    pstep = (n_points + nch - 1) // nch
    pcount = np.zeros(nch + 1, np.int64)
    for ch in numba.prange(nch):
        m = 0
        for v in range(ch * pstep, min((ch + 1) * pstep, n_points)):
            m += stamp[v] == stamp_id
        pcount[ch + 1] = m
    for ch in range(nch):
        pcount[ch + 1] += pcount[ch]
    used = np.empty(pcount[nch], np.int64)
    for ch in numba.prange(nch):
        m = pcount[ch]
        for v in range(ch * pstep, min((ch + 1) * pstep, n_points)):
            if stamp[v] == stamp_id:
                local[v] = m
                used[m] = v
                m += 1
    out = np.empty((sel.shape[0], k), np.int64)
    for i in numba.prange(sel.shape[0]):
        for j in range(k):
            out[i, j] = local[cells[sel[i], j]]
    d = points.shape[1]
    pts = np.empty((used.shape[0], d))
    for i in numba.prange(used.shape[0]):
        for c in range(d):
            pts[i, c] = points[used[i], c]
    return pts, out, used


def extract_interfaces(
    dens: np.ndarray, labels: np.ndarray, grid: Grid, threshold: float, midpoint: bool = False
) -> Interfaces:
    """Interfaces between all labels of a labelled grid (docs/method.md (M16)-(M18)).

    dens (*grid.shape, F) per-fluid densities (eq. (9)) used to place edge points; labels
    (*grid.shape) uint8 with an empty (0) outer layer (``labels.label_vertices`` does that);
    threshold the eq. (11) threshold; midpoint=True puts edge points at edge midpoints.
    """
    lab3 = np.ascontiguousarray(labels, dtype=np.uint8)
    if lab3.shape != tuple(grid.shape):
        raise ValueError(f"labels shape {lab3.shape} does not match grid {grid.shape}")
    for axis in range(lab3.ndim):
        if np.any(np.take(lab3, [0, -1], axis=axis)):
            raise ValueError("the outer layer of vertex labels must be empty (0)")
    nf = dens.shape[-1]
    if dens.shape[:-1] != tuple(grid.shape):
        raise ValueError(f"densities shape {dens.shape} does not match grid {grid.shape}")
    flat_dens = np.ascontiguousarray(dens.reshape(-1, nf))
    lab = lab3.reshape(-1)
    origin = np.asarray(grid.origin, np.float64)
    spacing = np.asarray(grid.spacing, np.float64)
    if grid.dimensions == 2:
        active = tetra.find_active_squares_2d(lab3)
        pts, plab, pkind, segs, spair = tetra.mesh_2d(
            lab,
            flat_dens,
            np.asarray(grid.shape, np.int64),
            active,
            origin,
            spacing,
            float(threshold),
            bool(midpoint),
            *tetra.TRI_TABLE,
        )
        return Interfaces(
            2,
            pts,
            plab,
            pkind,
            segs,
            spair,
            np.zeros((0, 2), np.int64),
            {"active_cells": int(active.shape[0])},
        )
    return _extract_3d(lab3, lab, flat_dens, grid, origin, spacing, threshold, midpoint)


#: Fewest active cubes per chunk of the parallel 3D meshing (the output does not depend on it).
CUBES_PER_CHUNK = 1024


def _extract_3d(lab3, lab, flat_dens, grid, origin, spacing, threshold, midpoint):
    nx, ny, nz = grid.shape
    active = tetra.find_active_cubes_3d(lab3)
    off = np.array(
        [(b & 1) * ny * nz + (b >> 1 & 1) * nz + (b >> 2 & 1) for b in range(8)], np.int64
    )
    corners, parity = tetra.KUHN_TABLES[:2]
    n_poly, poly, poly_vw, n_tri, n_junc, junc = tetra.TET_TABLE
    nch = max(1, min(16 * numba.get_num_threads(), active.shape[0] // CUBES_PER_CHUNK))
    emask, fmask, tmask, counts = tetra.cube_masks_3d(
        lab, active, off, tetra.FACE_D1, tetra.FACE_D2, corners, n_tri, n_junc, nch
    )
    na = active.shape[0]
    bases = np.zeros((na + 1, 5), np.int64)  # prefix sums of the per-cube counts
    np.cumsum(counts, axis=0, out=bases[1:])
    ne, nfc, ncl, ntr, njs = (int(x) for x in bases[-1])
    ebase = bases[:-1, 0].copy()
    fbase = bases[:-1, 1] + ne
    cbase = bases[:-1, 2] + ne + nfc
    npts = ne + nfc + ncl
    pts = np.empty((npts, 3))
    plab = np.empty((npts, 4), np.uint8)
    pkind = np.empty(npts, np.uint8)
    tris = np.empty((ntr, 3), np.int64)
    tpair = np.empty((ntr, 2), np.uint8)
    jsegs = np.empty((njs, 2), np.int64)
    # chunks of consecutive active cubes, each writing from the prefix sums of the counts
    chunk = np.arange(nch + 1, dtype=np.int64) * na // nch
    first = bases[:, 3:]
    done = np.zeros((nch, 2), np.int64)
    tetra.mesh_cubes_3d(
        lab,
        flat_dens,
        np.asarray(grid.shape, np.int64),
        active,
        off,
        emask,
        fmask,
        tmask,
        ebase,
        fbase,
        cbase,
        *tetra.CUBE_TABLES,
        corners,
        parity,
        n_poly,
        poly,
        poly_vw,
        n_junc,
        junc,
        origin,
        spacing,
        float(threshold),
        bool(midpoint),
        pts,
        plab,
        pkind,
        tris,
        tpair,
        jsegs,
        chunk,
        first[chunk[:-1], 0].copy(),
        first[chunk[:-1], 1].copy(),
        done,
    )
    assert np.array_equal(done, np.diff(first[chunk], axis=0)), (
        "cube counts and emitted patches disagree"
    )
    n_cubes = (nx - 1) * (ny - 1) * (nz - 1)
    return Interfaces(
        3,
        pts,
        plab,
        pkind,
        tris,
        tpair,
        jsegs,
        {"active_cells": int(active.shape[0]), "cells": n_cubes},
    )


# ---------------------------------------------------------------------------------------------
# Smoothing on the shared point set
# ---------------------------------------------------------------------------------------------


@kernel(parallel=True)
def _cell_rows(n, cells, ring, nch, proto):
    """Compressed rows over the entries (t, c) of cells (C, k), built in parallel.

    ring=1: entry i = c * C + t (column-major) keys point cells[t, c] and holds the next
    corner cells[t, (c + 1) % k] (the directed edges of the cells); ring=2: the same, and
    beside each neighbour its cell t; ring=0: entry i = k t + c (row-major) keys cells[t, c]
    and holds the cell t. Returns (start (n + 1,), val, aux): the row of point v is
    val[start[v]:start[v + 1]] (ring=2: and aux[start[v]:start[v + 1]] its cells; else aux
    is empty), its entries in increasing i, exactly as a serial counting sort in entry order
    gives them. The entries are cut into nch chunks counted and placed in parallel (an
    (nch, n) table of per-chunk counts), each walking its entries without a division;
    val and aux have proto's integer type.
    """
    n_cells = cells.shape[0]
    k = cells.shape[1]
    m = n_cells * k
    step = (m + nch - 1) // nch
    cnt = np.zeros((nch, n), np.int32)
    for ch in numba.prange(nch):
        i0 = min(ch * step, m)
        i1 = min((ch + 1) * step, m)
        if ring:
            c = i0 // n_cells
            t = i0 - c * n_cells
        else:
            t = i0 // k
            c = i0 - t * k
        for _ in range(i0, i1):
            cnt[ch, cells[t, c]] += 1
            if ring:
                t += 1
                if t == n_cells:
                    t = 0
                    c += 1
            else:
                c += 1
                if c == k:
                    c = 0
                    t += 1
    deg = np.empty(n, np.int64)
    vstep = (n + nch - 1) // nch
    part = np.zeros(nch + 1, np.int64)
    for ch in numba.prange(nch):
        total = 0
        for v in range(ch * vstep, min((ch + 1) * vstep, n)):
            s = 0
            for q in range(nch):
                c = cnt[q, v]
                cnt[q, v] = s  # offset of chunk q's entries inside the row
                s += c
            deg[v] = s
            total += s
        part[ch + 1] = total
    for ch in range(nch):
        part[ch + 1] += part[ch]
    start = np.empty(n + 1, np.int64)
    start[0] = 0
    for ch in numba.prange(nch):
        s = part[ch]
        for v in range(ch * vstep, min((ch + 1) * vstep, n)):
            s += deg[v]
            start[v + 1] = s
    val = np.empty(m, proto.dtype)
    aux = np.empty(m if ring == 2 else 0, proto.dtype)
    for ch in numba.prange(nch):
        i0 = min(ch * step, m)
        i1 = min((ch + 1) * step, m)
        if ring:
            c = i0 // n_cells
            t = i0 - c * n_cells
        else:
            t = i0 // k
            c = i0 - t * k
        for _ in range(i0, i1):
            v = cells[t, c]
            at = start[v] + cnt[ch, v]
            cnt[ch, v] += 1
            if ring:
                val[at] = cells[t, c + 1 if c + 1 < k else 0]
                if ring == 2:
                    aux[at] = t
                t += 1
                if t == n_cells:
                    t = 0
                    c += 1
            else:
                val[at] = t
                c += 1
                if c == k:
                    c = 0
                    t += 1
    return start, val, aux


def _rows(n: int, cells: np.ndarray, ring: int):
    """``_cell_rows`` of cells (C, k) over n points: (start, val), or for ring=2
    (start, val, aux)."""
    cells = np.ascontiguousarray(cells, dtype=np.int64)
    proto = np.zeros(0, np.int32 if max(n, cells.size) < 2**31 else np.int64)
    start, val, aux = _cell_rows(n, cells, ring, 4 * numba.get_num_threads(), proto)
    return (start, val, aux) if ring == 2 else (start, val)


@kernel(parallel=True)
def _sort_rows(start, val):
    """Sort each row val[start[v]:start[v + 1]] in place (insertion sort: rows are short),
    in parallel over the rows."""
    for v in numba.prange(start.shape[0] - 1):
        a = start[v]
        for i in range(a + 1, start[v + 1]):
            x = val[i]
            j = i
            while j > a and val[j - 1] > x:
                val[j] = val[j - 1]
                j -= 1
            val[j] = x


@kernel(parallel=True)
def _tri_normals(pts, tris, out):
    """Unnormalised normal (b - a) x (c - a) of every triangle (a, b, c) of tris (T, 3), into
    out (T, 3), in parallel: computed once per step, not once per corner."""
    for t in numba.prange(tris.shape[0]):
        a = tris[t, 0]
        b = tris[t, 1]
        c = tris[t, 2]
        ux = pts[b, 0] - pts[a, 0]
        uy = pts[b, 1] - pts[a, 1]
        uz = pts[b, 2] - pts[a, 2]
        wx = pts[c, 0] - pts[a, 0]
        wy = pts[c, 1] - pts[a, 1]
        wz = pts[c, 2] - pts[a, 2]
        out[t, 0] = uy * wz - uz * wy
        out[t, 1] = uz * wx - ux * wz
        out[t, 2] = ux * wy - uy * wx


@kernel(parallel=True)
def _smooth_step(
    pts, kind, tnorm, tstart, tri_of, nstart, nbr, jstart, jnbr, lam, tangential, out
):
    """One Jacobi step of constrained umbrella smoothing, into out (P, 3), parallel over points.

    kind 2 (one interface): move by lam x (ring mean - x); tangential=True drops the component
    along the vertex normal (quality relaxation, shape kept), the normal being the sum of the
    normals tnorm (T, 3) (``_tri_normals``) of the point's triangles in triangle order
    (tstart/tri_of rows).
    kind 3 (junction curve): only along the curve, i.e. the step towards the mean of its two
    curve neighbours projected on the chord between them. kind 4 (four labels) and anything
    irregular: fixed.
    """
    n = pts.shape[0]
    for v in numba.prange(n):
        out[v, 0] = pts[v, 0]
        out[v, 1] = pts[v, 1]
        out[v, 2] = pts[v, 2]
        k = kind[v]
        if k == 2:
            m = nstart[v + 1] - nstart[v]
            if m == 0:
                continue
            s0 = 0.0
            s1 = 0.0
            s2 = 0.0
            for i in range(nstart[v], nstart[v + 1]):
                s0 += pts[nbr[i], 0]
            for i in range(nstart[v], nstart[v + 1]):
                s1 += pts[nbr[i], 1]
            for i in range(nstart[v], nstart[v + 1]):
                s2 += pts[nbr[i], 2]
            d0 = s0 / m - pts[v, 0]
            d1 = s1 / m - pts[v, 1]
            d2 = s2 / m - pts[v, 2]
            if tangential:
                vn0 = 0.0
                vn1 = 0.0
                vn2 = 0.0
                for i in range(tstart[v], tstart[v + 1]):
                    t = tri_of[i]
                    vn0 += tnorm[t, 0]
                    vn1 += tnorm[t, 1]
                    vn2 += tnorm[t, 2]
                nn = vn0**2 + vn1**2 + vn2**2
                if nn > 0.0:
                    dn = (d0 * vn0 + d1 * vn1 + d2 * vn2) / nn
                    d0 -= dn * vn0
                    d1 -= dn * vn1
                    d2 -= dn * vn2
            out[v, 0] = pts[v, 0] + lam * d0
            out[v, 1] = pts[v, 1] + lam * d1
            out[v, 2] = pts[v, 2] + lam * d2
        elif k == 3:
            if jstart[v + 1] - jstart[v] != 2:
                continue
            a = jnbr[jstart[v]]
            b = jnbr[jstart[v] + 1]
            tt = 0.0
            dd = 0.0
            for c in range(3):
                ch = pts[b, c] - pts[a, c]
                dc = 0.5 * (pts[a, c] + pts[b, c]) - pts[v, c]
                tt += ch * ch
                dd += dc * ch
            if tt > 0.0:
                for c in range(3):
                    out[v, c] = pts[v, c] + lam * dd / tt * (pts[b, c] - pts[a, c])


@kernel(parallel=True)
def _smooth_step_2d(pts, kind, nstart, nbr, lam, along, out):
    """One Jacobi step on 2D curves, into out (P, 2): kind-2 points towards the mean of their
    two neighbours (along=True: only along the chord between them); triple points fixed."""
    for v in numba.prange(pts.shape[0]):
        out[v, 0] = pts[v, 0]
        out[v, 1] = pts[v, 1]
        if kind[v] != 2 or nstart[v + 1] - nstart[v] != 2:
            continue
        a = nbr[nstart[v]]
        b = nbr[nstart[v] + 1]
        dx = 0.5 * (pts[a, 0] + pts[b, 0]) - pts[v, 0]
        dy = 0.5 * (pts[a, 1] + pts[b, 1]) - pts[v, 1]
        if along:
            cx = pts[b, 0] - pts[a, 0]
            cy = pts[b, 1] - pts[a, 1]
            cc = cx * cx + cy * cy
            if cc == 0.0:
                continue
            f = (dx * cx + dy * cy) / cc
            dx = f * cx
            dy = f * cy
        out[v, 0] = pts[v, 0] + lam * dx
        out[v, 1] = pts[v, 1] + lam * dy


def smooth(ifaces: Interfaces, iterations: int, mode: str = "taubin") -> None:
    """Constrained smoothing of all interfaces at once, in place.

    mode "taubin": Taubin's lambda|mu umbrella smoothing (lambda 0.5, mu -0.53), which smooths
    without shrinking; mode "relax": tangential umbrella relaxation (lambda 0.5) that evens out
    triangles and leaves the shape (the quality fix). In both, vertices on junction curves move
    only along their curve and four-label points stay fixed; since all interfaces share the
    points, no crack can open along a junction. In 2D the same on curves: points of one
    interface move (along the curve for "relax"), triple points stay fixed.
    """
    if mode not in ("relax", "taubin"):
        raise ValueError(f"unknown smoothing mode {mode!r}")
    if iterations <= 0 or ifaces.n_cells == 0:
        return
    steps = [0.5] if mode == "relax" else [0.5, -0.53]
    n = ifaces.points.shape[0]
    if ifaces.dimensions == 2:
        nstart, nbr = _rows(n, ifaces.cells, ring=1)
        pts = np.ascontiguousarray(ifaces.points)
        out = np.empty_like(pts)
        for _ in range(int(iterations)):
            for lam in steps:
                _smooth_step_2d(pts, ifaces.point_kind, nstart, nbr, lam, mode == "relax", out)
                pts, out = out, pts
        ifaces.points = pts
        return
    tris = np.ascontiguousarray(ifaces.cells, dtype=np.int64)
    # edge points lie on one closed, oriented interface: each neighbour appears once as u -> v
    if mode == "relax":  # the ring rows and the triangles of each point, one sort for both
        nstart, nbr, tri_of = _rows(n, tris, ring=2)
        _sort_rows(nstart, tri_of)  # each row's triangles in triangle order
        tstart = nstart
    else:
        nstart, nbr = _rows(n, tris, ring=1)
        tstart, tri_of = np.zeros(n + 1, np.int64), np.zeros(0, nbr.dtype)
    jstart, jnbr = _rows(n, ifaces.junctions, ring=1)
    kind = ifaces.point_kind
    pts = np.ascontiguousarray(ifaces.points)
    out = np.empty_like(pts)
    tangential = mode == "relax"
    tnorm = np.empty((tris.shape[0] if tangential else 0, 3))
    for _ in range(int(iterations)):
        for lam in steps:
            if tangential:
                _tri_normals(pts, tris, tnorm)
            _smooth_step(
                pts,
                kind,
                tnorm,
                tstart,
                tri_of,
                nstart,
                nbr,
                jstart,
                jnbr,
                lam,
                tangential,
                out,
            )
            pts, out = out, pts
    ifaces.points = pts


# ---------------------------------------------------------------------------------------------
# Quality
# ---------------------------------------------------------------------------------------------


def min_angles(points: np.ndarray, tris: np.ndarray) -> np.ndarray:
    """Smallest interior angle of each triangle in degrees (0 for degenerate ones); (T,)."""
    p = points[tris]
    e0 = p[:, 2] - p[:, 1]
    e1 = p[:, 0] - p[:, 2]
    e2 = p[:, 1] - p[:, 0]
    l0 = np.einsum("ij,ij->i", e0, e0)
    l1 = np.einsum("ij,ij->i", e1, e1)
    l2 = np.einsum("ij,ij->i", e2, e2)
    area2 = np.linalg.norm(np.cross(e2, -e1), axis=1)
    # the smallest angle faces the shortest edge: sin(A) = 2 area / (|b| |c|)
    lmin = np.minimum(np.minimum(l0, l1), l2)
    lprod = np.sqrt(l0 * l1 * l2)
    with np.errstate(invalid="ignore", divide="ignore"):
        s = np.where(lprod > 0, area2 * np.sqrt(lmin) / lprod, 0.0)
    return np.degrees(np.arcsin(np.clip(s, 0.0, 1.0)))


QUALITY_BINS = (0.0, 1.0, 5.0, 10.0, 20.0, 30.0, 60.01)


def quality_histogram(points: np.ndarray, tris: np.ndarray) -> dict:
    """Fractions of triangles by smallest angle (degrees) over QUALITY_BINS, and the < 10 share."""
    ang = min_angles(points, tris)
    counts, _ = np.histogram(ang, bins=QUALITY_BINS)
    n = max(ang.shape[0], 1)
    hist = {
        f"{QUALITY_BINS[i]:g}-{min(QUALITY_BINS[i + 1], 60):g}": counts[i] / n
        for i in range(len(counts))
    }
    return {
        "under_10deg": float(np.mean(ang < 10.0)) if ang.size else 0.0,
        "min_deg": float(ang.min()) if ang.size else 0.0,
        "bins": hist,
    }


# ---------------------------------------------------------------------------------------------
# Consistency checks (the guarantees of the method; used by the tests and ``extract --check``)
# ---------------------------------------------------------------------------------------------


def _edge_keys(u, v, n):
    return u.astype(np.int64) * n + v.astype(np.int64)


def check_interfaces(ifaces: Interfaces) -> list[str]:
    """Problems found, [] if none. Checks, over the shared point set:

    * each label's union of interfaces is closed and consistently oriented (3D: every directed
      edge of its outward-oriented triangles appears once and its reverse once; 2D: every
      point of its curves has one segment in and one out),
    * 3D: an edge on more than two triangles is a junction segment, and then on exactly three,
    * two interfaces share exactly the points of their common junction: the points of kind >= 3
      whose label set holds both pairs' labels.
    """
    problems: list[str] = []
    cells = ifaces.cells
    pair = ifaces.cell_pair
    n = ifaces.points.shape[0]
    present = sorted(set(np.unique(pair).tolist()))
    for label in present:
        as_first = pair[:, 0] == label
        as_second = pair[:, 1] == label
        c = np.concatenate([cells[as_first], cells[as_second][:, ::-1]])
        if ifaces.dimensions == 3:
            d = np.concatenate(
                [
                    _edge_keys(c[:, 0], c[:, 1], n),
                    _edge_keys(c[:, 1], c[:, 2], n),
                    _edge_keys(c[:, 2], c[:, 0], n),
                ]
            )
            r = (d % n) * n + d // n
            ds = np.sort(d)
            if ds.size and np.any(ds[1:] == ds[:-1]):
                problems.append(
                    f"label {label}: a directed edge is used twice (orientation or non-manifold)"
                )
            rs = np.sort(r)
            if not np.array_equal(ds, rs):
                problems.append(f"label {label}: union of its interfaces is not closed")
        else:
            outdeg = np.bincount(c[:, 0], minlength=n)
            indeg = np.bincount(c[:, 1], minlength=n)
            used = (outdeg + indeg) > 0
            if np.any(outdeg[used] != 1) or np.any(indeg[used] != 1):
                problems.append(f"label {label}: union of its curves is not a set of closed loops")
    if ifaces.dimensions == 3 and cells.shape[0]:
        e = np.concatenate([cells[:, [0, 1]], cells[:, [1, 2]], cells[:, [2, 0]]])
        e.sort(axis=1)
        keys, counts = np.unique(_edge_keys(e[:, 0], e[:, 1], n), return_counts=True)
        j = np.sort(ifaces.junctions, axis=1)
        jkeys = np.unique(_edge_keys(j[:, 0], j[:, 1], n)) if j.size else np.zeros(0, np.int64)
        many = keys[counts > 2]
        if not np.all(np.isin(many, jkeys)):
            problems.append("an edge off the junction curves is shared by more than two faces")
        if np.any(counts > 3):
            problems.append("an edge is shared by more than three faces")
        jc = counts[np.isin(keys, jkeys)]
        if jc.size != jkeys.size or np.any(jc != 3):
            problems.append("a junction segment is not shared by exactly three faces")
    plist = ifaces.pairs()
    keys_all = ifaces.pair_keys()
    verts = {}
    for p in plist:
        verts[p] = np.unique(cells[keys_all == p[0] * 256 + p[1]])
    plab = ifaces.point_labels
    for i, p in enumerate(plist):
        for q in plist[i + 1 :]:
            shared = np.intersect1d(verts[p], verts[q], assume_unique=True)
            need = set(p) | set(q)
            cand = np.nonzero(ifaces.point_kind >= 3)[0]
            has = np.ones(cand.shape[0], bool)
            for lab in need:
                has &= np.any(plab[cand] == lab, axis=1)
            expected = cand[has]
            if not np.array_equal(shared, expected):
                problems.append(
                    f"interfaces {p} and {q} share {shared.size} points, expected "
                    f"{expected.size} junction points"
                )
    return problems
