"""Interface patches from vertex labels: Kuhn split of the grid and a lookup table per simplex.

docs/method.md (M16)-(M18) (Sakamoto sec. 5.1 and 5.3, after H. Mueller 1994).

Grid cubes are split into the 6 tetrahedra of the Kuhn (Freudenthal) triangulation, all along
the main diagonal (0,0,0)-(1,1,1) of the cube. Every edge, triangle and tetrahedron of that
triangulation is a chain ``p < p + d1 < p + d1 + d2 < ...`` of grid vertices with disjoint 0/1
offsets, so each one is *owned* by its lowest vertex ``p`` and named by ``p`` plus a small
type number:

* edge:         p + one of 7 directions d in {1..7} (bit 0 = +x, bit 1 = +y, bit 2 = +z),
* triangle:     p + one of 12 (d1, d2) types (``FACE_TYPES``),
* tetrahedron:  p + one of 6 axis permutations (``KUHN_PERMS``).

A simplex whose labels differ always lies in the cube based at its owner, so that cube holds
a differing label and is one of the "active" cubes; each shared point of the output is found
by (owner cube, type) through a per-active-cube bitmask and a prefix sum -- keyed by the
simplex it lies on, never by coordinates, never by a hash of floats.

3D meshing is three parallel passes: ``find_active_cubes_3d`` (one vectorised sweep over all
vertices, x-slabs dealt to the threads), ``cube_masks_3d`` (per active cube: which owned
simplices hold points, how many triangles) and ``mesh_cubes_3d`` (per active cube: its 19 edge
and 18 triangle points computed once into local slots, the owned ones written out, then the 6
tetrahedra emitted), the last two over chunks of consecutive active cubes whose output offsets
come from prefix sums of the per-cube counts, so the output is the serial one whatever the
number of threads, and the cost follows the number of active cubes, not of all cubes.

Points of the output (all shared by every patch and every interface that uses them):

* edge point (kind 2):    on a grid edge whose two labels differ; placed where the two labels'
                          densities cross (linear interpolation), or at the midpoint,
* face point (kind 3):    on a triangle with three different labels (cases 2-1-1, 1-1-1-1); the
                          mean of that triangle's three edge points -- computed from the
                          triangle's own data, so both tetrahedra sharing it agree,
* cell point (kind 4):    in a tetrahedron with four different labels (1-1-1-1); the mean of its
                          six edge points.

Lookup table (``build_tet_table``), over the 6-bit "which vertex pairs are equal" mask of a
tetrahedron's labels; of the 64 masks, 15 are consistent (the set partitions of 4 vertices):

* all-equal:  nothing,
* 3-1:        one triangle of 3 edge points,
* 2-2:        one quad of 4 edge points,
* 2-1-1:      a triangle between the two single labels and two quads, joined along the
              junction segment between the two face points,
* 1-1-1-1:    six quads (edge point, face point, cell point, face point), one per pair, and
              four junction segments from the cell point to the face points.

Each polygon carries the pair of tetrahedron vertices (v, w) it separates and is stored with
its normal pointing from v's side to w's side on a positively oriented reference tetrahedron.
Half of the Kuhn tetrahedra are negatively oriented (odd axis permutations), so the
orientation is fixed per tetrahedron: flipped when its parity is odd, and flipped again when
v's label ranks after w's (``label_rank``). Quads are split along their shorter diagonal; that
diagonal lies inside the tetrahedron, so the choice never has to agree with a neighbour.

2D is the same on the 2 triangles of each grid square (split along (0,0)-(1,1)): an edge point
per differing edge, a cell point per triangle with three labels, segments for 2-1 and
1-1-1 triangles.
"""

from __future__ import annotations

from itertools import permutations

import numba
import numpy as np

from mfsim.jit import kernel

#: Label of empty space in extraction (Sakamoto eq. (11)); fluid k of the file is label k + 1.
EMPTY = 0

# ---------------------------------------------------------------------------------------------
# Lookup table, built once at import in plain Python
# ---------------------------------------------------------------------------------------------

#: Tetrahedron edges as local vertex pairs; bit e of an equality mask refers to TET_EDGES[e].
TET_EDGES = ((0, 1), (0, 2), (0, 3), (1, 2), (1, 3), (2, 3))
_EDGE_ID = {e: i for i, e in enumerate(TET_EDGES)}
#: Local point ids: 0-5 edge points, 6 + k the face point of the face opposite vertex k, 10 cell.
FACE0 = 6
CELL = 10


def _edge(i: int, j: int) -> int:
    return _EDGE_ID[(min(i, j), max(i, j))]


def _partition(mask: int, n: int, edges) -> list[list[int]] | None:
    """Groups of equal-labelled vertices for an equality mask, or None if not transitive."""
    group = list(range(n))
    for e, (i, j) in enumerate(edges):
        if mask >> e & 1:
            gi, gj = group[i], group[j]
            group = [gi if g == gj else g for g in group]
    for e, (i, j) in enumerate(edges):
        if bool(mask >> e & 1) != (group[i] == group[j]):
            return None
    groups: dict[int, list[int]] = {}
    for v in range(n):
        groups.setdefault(group[v], []).append(v)
    return sorted(groups.values(), key=lambda g: g[0])


def _tet_polygons(groups):
    """Polygons (local point ids, (v, w)) and junction segments of one tetrahedron pattern."""
    polys, junctions = [], []
    if len(groups) == 2:
        a, b = sorted(groups, key=len)
        if len(a) == 1:  # 3-1
            polys.append(([_edge(a[0], x) for x in b], (a[0], b[0])))
        else:  # 2-2
            (a1, a2), (b1, b2) = a, b
            polys.append(([_edge(a1, b1), _edge(a1, b2), _edge(a2, b2), _edge(a2, b1)], (a1, b1)))
    elif len(groups) == 3:  # 2-1-1
        pair = next(g for g in groups if len(g) == 2)
        (b,), (c,) = [g for g in groups if len(g) == 1]
        a1, a2 = pair
        f1, f2 = FACE0 + a2, FACE0 + a1  # f1 on face (a1, b, c), f2 on face (a2, b, c)
        polys.append(([_edge(b, c), f1, f2], (b, c)))
        polys.append(([_edge(a1, b), _edge(a2, b), f2, f1], (a1, b)))
        polys.append(([_edge(a1, c), _edge(a2, c), f2, f1], (a1, c)))
        junctions.append((f1, f2))
    elif len(groups) == 4:  # 1-1-1-1
        for x, y in TET_EDGES:
            z, w = [u for u in range(4) if u not in (x, y)]
            polys.append(([_edge(x, y), FACE0 + w, CELL, FACE0 + z], (x, y)))
        junctions.extend((FACE0 + k, CELL) for k in range(4))
    return polys, junctions


def _reference_points() -> np.ndarray:
    """Positions of the 11 local points on a positively oriented regular tetrahedron."""
    v = np.array([[1, 1, 1], [1, -1, -1], [-1, 1, -1], [-1, -1, 1]], dtype=float)
    if np.linalg.det(v[1:] - v[0]) < 0:
        v[[2, 3]] = v[[3, 2]]
    pts = np.empty((11, 3))
    for e, (i, j) in enumerate(TET_EDGES):
        pts[e] = 0.5 * (v[i] + v[j])
    for k in range(4):
        pts[FACE0 + k] = np.delete(v, k, axis=0).mean(axis=0)
    pts[CELL] = v.mean(axis=0)
    return v, pts


def build_tet_table():
    """The tetrahedron lookup table, indexed by equality mask (bit e: TET_EDGES[e] equal).

    Returns ``(n_poly, poly, poly_vw, n_tri, n_junc, junc)``:
    n_poly (64,) int8; poly (64, 6, 4) int8 local point ids, 4th = -1 for a triangle, stored
    with the normal from vertex poly_vw[m, i, 0]'s side to poly_vw[m, i, 1]'s side on a
    positively oriented tetrahedron; n_tri (64,) int8 triangles after splitting quads;
    n_junc (64,) int8 and junc (64, 4, 2) int8 junction segments (local point ids).
    Inconsistent masks have no entries (they cannot occur).
    """
    verts, ref = _reference_points()
    n_poly = np.zeros(64, np.int8)
    poly = np.full((64, 6, 4), -1, np.int8)
    poly_vw = np.zeros((64, 6, 2), np.int8)
    n_tri = np.zeros(64, np.int8)
    n_junc = np.zeros(64, np.int8)
    junc = np.zeros((64, 4, 2), np.int8)
    for mask in range(64):
        groups = _partition(mask, 4, TET_EDGES)
        if groups is None:
            continue
        polys, junctions = _tet_polygons(groups)
        for i, (ids, (v, w)) in enumerate(polys):
            p = ref[ids]
            normal = np.zeros(3)  # Newell's method
            for a in range(len(ids)):
                normal += np.cross(p[a], p[(a + 1) % len(ids)])
            side = float(normal @ (verts[w] - verts[v]))
            assert abs(side) > 1e-9, "degenerate reference polygon"
            if side < 0:
                ids = ids[::-1]
            poly[mask, i, : len(ids)] = ids
            poly_vw[mask, i] = (v, w)
            n_tri[mask] += len(ids) - 2
        n_poly[mask] = len(polys)
        n_junc[mask] = len(junctions)
        for i, seg in enumerate(junctions):
            junc[mask, i] = seg
    return n_poly, poly, poly_vw, n_tri, n_junc, junc


#: The 6 axis orders of the Kuhn tetrahedra; parity +1 for even permutations.
KUHN_PERMS = tuple(permutations(range(3)))
#: (d1, d2) offset bitmasks of the 12 triangle types owned by a grid vertex.
FACE_TYPES = tuple((d1, d2) for d1 in range(1, 8) for d2 in range(1, 8) if d1 & d2 == 0)


def build_kuhn_tables():
    """Per Kuhn tetrahedron s: corner offsets, parity and the owners of its edges and faces.

    Returns ``(corners, parity, edge_owner, edge_dir, face_owner, face_type)``:
    corners (6, 4) int64 offset bitmasks of local vertices 0..3 (a chain 0 < c1 < c2 < 7);
    parity (6,) int64 (+1 positively oriented); edge_owner/edge_dir (6, 6) bitmasks of the
    owning corner and the edge direction for each local edge; face_owner/face_type (6, 4) the
    owning corner and the type (index into FACE_TYPES) of the face opposite local vertex k.
    """
    ftype = {ft: i for i, ft in enumerate(FACE_TYPES)}
    corners = np.zeros((6, 4), np.int64)
    parity = np.zeros(6, np.int64)
    edge_owner = np.zeros((6, 6), np.int64)
    edge_dir = np.zeros((6, 6), np.int64)
    face_owner = np.zeros((6, 4), np.int64)
    face_type = np.zeros((6, 4), np.int64)
    for s, perm in enumerate(KUHN_PERMS):
        c = [0, 1 << perm[0], (1 << perm[0]) | (1 << perm[1]), 7]
        corners[s] = c
        m = np.eye(3)[list(perm)]
        parity[s] = int(round(np.linalg.det(m)))
        for e, (i, j) in enumerate(TET_EDGES):
            edge_owner[s, e] = c[i]
            edge_dir[s, e] = c[i] ^ c[j]
        for k in range(4):
            i, j, l = [u for u in range(4) if u != k]
            face_owner[s, k] = c[i]
            face_type[s, k] = ftype[(c[i] ^ c[j], c[j] ^ c[l])]
    return corners, parity, edge_owner, edge_dir, face_owner, face_type


TET_TABLE = build_tet_table()
KUHN_TABLES = build_kuhn_tables()


def build_cube_tables():
    """Local numbering of the 19 edges and 18 triangles of the Kuhn split of one cube.

    Every simplex of the split is a chain of corner bitmasks b < b|d1 < b|d1|d2 with disjoint
    d's; the cube based at p meets 19 edges (7 owned by corner 0, 3 by each one-bit corner,
    1 by each two-bit corner) and 18 triangles (12 owned by corner 0, 2 by each one-bit one).
    Returns ``(edge_u, edge_d, face_c, face_type, face_edges, tet_point)``: edge_u/edge_d (19,)
    int64 lower corner and direction of each edge; face_c (18, 3) int64 the three corners of
    each triangle in chain order; face_type (18,) int64 its index in FACE_TYPES (relative to
    its owner face_c[f, 0]); face_edges (18, 3) int64 its edges (c0 c1, c1 c2, c0 c2);
    tet_point (6, 11) int64 the slot of each local point of Kuhn tetrahedron s (0-5 edge
    points, 6 + k face point opposite vertex k, 10 cell point): edges 0-18, faces 19-36, 37.
    """
    edges = [(b, d) for b in range(8) for d in range(1, 8) if b & d == 0]
    eidx = {e: i for i, e in enumerate(edges)}
    ftype = {ft: i for i, ft in enumerate(FACE_TYPES)}
    faces = [(b, d1, d2) for b in range(8) for d1, d2 in FACE_TYPES if (d1 | d2) & b == 0]
    fidx = {(b, b | d1, b | d1 | d2): i for i, (b, d1, d2) in enumerate(faces)}
    assert len(edges) == 19 and len(faces) == 18
    edge_u = np.array([b for b, _ in edges], np.int64)
    edge_d = np.array([d for _, d in edges], np.int64)
    face_c = np.array([(b, b | d1, b | d1 | d2) for b, d1, d2 in faces], np.int64)
    face_type = np.array([ftype[(d1, d2)] for _, d1, d2 in faces], np.int64)
    face_edges = np.array(
        [(eidx[(b, d1)], eidx[(b | d1, d2)], eidx[(b, d1 | d2)]) for b, d1, d2 in faces], np.int64
    )
    corners = KUHN_TABLES[0]
    tet_point = np.zeros((6, 11), np.int64)
    for s in range(6):
        c = [int(x) for x in corners[s]]
        for e, (i, j) in enumerate(TET_EDGES):
            tet_point[s, e] = eidx[(c[i], c[i] ^ c[j])]
        for k in range(4):
            tri = tuple(c[u] for u in range(4) if u != k)
            tet_point[s, FACE0 + k] = 19 + fidx[tri]
        tet_point[s, CELL] = 37
    return edge_u, edge_d, face_c, face_type, face_edges, tet_point


CUBE_TABLES = build_cube_tables()
FACE_D1 = np.array([d1 for d1, _ in FACE_TYPES], np.int64)
FACE_D2 = np.array([d2 for _, d2 in FACE_TYPES], np.int64)

# 2D: triangle (0,0),(1,0),(1,1) [positive] and (0,0),(0,1),(1,1) [negative]; edge directions
# bit 0 = +x, bit 1 = +y, 3 = diagonal. Triangle edges: (0,1), (0,2), (1,2).
TRI_EDGES = ((0, 1), (0, 2), (1, 2))


def build_tri_table():
    """2D lookup table over the 3-bit equality mask of a triangle's labels (bit e: TRI_EDGES[e]).

    Returns ``(n_seg, seg, seg_vw)``: n_seg (8,) int8; seg (8, 3, 2) int8 local point ids
    (0-2 edge points, 3 the cell point), each segment directed so that vertex seg_vw[m, i, 0]'s
    side lies on its left on a counter-clockwise triangle (the normal, the direction turned
    clockwise, points from v to w).
    """
    ref = np.array([[0.0, 0.0], [1.0, 0.0], [0.0, 1.0]])
    pts = np.array([0.5 * (ref[i] + ref[j]) for i, j in TRI_EDGES] + [ref.mean(axis=0)])
    n_seg = np.zeros(8, np.int8)
    seg = np.zeros((8, 3, 2), np.int8)
    seg_vw = np.zeros((8, 3, 2), np.int8)
    for mask in range(8):
        groups = _partition(mask, 3, TRI_EDGES)
        if groups is None or len(groups) == 1:
            continue
        items = []
        if len(groups) == 2:
            a, b = sorted(groups, key=len)
            (u,) = a
            x, y = b
            items.append(
                (
                    [
                        TRI_EDGES.index(tuple(sorted((u, x)))),
                        TRI_EDGES.index(tuple(sorted((u, y)))),
                    ],
                    (u, x),
                )
            )
        else:
            for e, (i, j) in enumerate(TRI_EDGES):
                items.append(([e, 3], (i, j)))
        for i, (ids, (v, w)) in enumerate(items):
            d = pts[ids[1]] - pts[ids[0]]
            normal = np.array([d[1], -d[0]])
            if normal @ (ref[w] - ref[v]) < 0:
                ids = ids[::-1]
            seg[mask, i] = ids
            seg_vw[mask, i] = (v, w)
        n_seg[mask] = len(items)
    return n_seg, seg, seg_vw


TRI_TABLE = build_tri_table()


# ---------------------------------------------------------------------------------------------
# Shared small kernels
# ---------------------------------------------------------------------------------------------


@kernel(inline="always")
def label_rank(label):
    """Order of labels for orientation and pair naming: fluids by index, empty space last."""
    return 256 if label == 0 else label


@kernel(inline="always")
def _popcount(x):
    n = 0
    while x:
        x &= x - 1
        n += 1
    return n


@kernel(inline="always")
def _crossing_t(gu, gv):
    """Zero of the linear interpolation between gu > 0 (at t = 0) and gv <= 0 (at t = 1)."""
    den = gu - gv
    if not den > 0.0:
        return 0.5
    t = gu / den
    if t < 0.0:
        t = 0.0
    elif t > 1.0:
        t = 1.0
    return t


@kernel(inline="always")
def _edge_t_sums(dens, u, v, lu, lv, su, sv, threshold, midpoint):
    """``_edge_t`` with the summed densities su, sv of u and v already computed."""
    if midpoint:
        return 0.5
    if lu > 0 and lv > 0:
        # the difference in the densities' precision, the interpolation in float64
        gu = np.float64(dens[u, lu - 1] - dens[u, lv - 1])
        gv = np.float64(dens[v, lu - 1] - dens[v, lv - 1])
        return _crossing_t(gu, gv)
    if lv == 0:
        return _crossing_t(su - threshold, sv - threshold)
    return _crossing_t(threshold - su, threshold - sv)


@kernel(inline="always")
def _dens_sum(dens, u):
    s = 0.0
    for f in range(dens.shape[1]):
        s += dens[u, f]
    return s


@kernel
def _edge_t(dens, u, v, lu, lv, threshold, midpoint):
    """Parameter t in [0, 1] of the crossing on grid edge u -> v (flat vertex ids).

    Fluid-fluid (lu, lv > 0): where D_lu - D_lv = 0 (Sakamoto eq. (10));
    fluid-empty: where sum_L D_L = threshold (eq. (11)). Linear interpolation of that
    difference between the two vertices, whose signs the labelling guarantees.
    dens: (n_vertices, F) per-fluid density, eq. (9), vertex-major.
    """
    if midpoint:
        return 0.5
    su = 0.0
    sv = 0.0
    if lu == 0 or lv == 0:
        su = _dens_sum(dens, u)
        sv = _dens_sum(dens, v)
    return _edge_t_sums(dens, u, v, lu, lv, su, sv, threshold, midpoint)


# ---------------------------------------------------------------------------------------------
# 3D meshing kernels (parallel; cost ~ number of cubes holding an interface)
# ---------------------------------------------------------------------------------------------


@kernel(inline="always")
def _cube_row_flags(lab, base, sx, sy, nz, diff, out):
    """out[k] != 0 iff cube (base + k) of one grid row is not uniform, k < nz - 1.

    diff (nz,) scratch: diff[k] != 0 iff vertex base + k differs from its +y, +x or +xy
    neighbour; the cube is uniform iff diff[k] == diff[k + 1] == 0 and the vertex equals its
    +z neighbour. Loops over aligned slices so that they vectorise.
    """
    a = lab[base : base + nz]
    b = lab[base + sy : base + sy + nz]
    c = lab[base + sx : base + sx + nz]
    d = lab[base + sx + sy : base + sx + sy + nz]
    for k in range(nz):
        v = a[k]
        diff[k] = (b[k] ^ v) | (c[k] ^ v) | (d[k] ^ v)
    for k in range(nz - 1):
        out[k] = diff[k] | diff[k + 1] | (a[k] ^ a[k + 1])


@kernel(parallel=True)
def find_active_cubes_3d(labels):
    """Flat ids of the base vertex of every cube whose 8 labels are not all equal.

    labels: (nx, ny, nz) C-contiguous uint8 vertex labels. Returns (n_active,) int64, increasing.
    One sweep over all vertices per pass (count, then fill), x-slabs of cubes in parallel; the
    per-cube work only runs on active cubes.
    """
    nx, ny, nz = labels.shape
    lab = labels.ravel()
    sx = ny * nz
    sy = nz
    ns = nx - 1
    count = np.zeros(ns + 1, np.int64)
    for i in numba.prange(ns):
        diff = np.empty(nz, np.uint8)
        row = np.empty(nz, np.uint8)
        n = 0
        for j in range(ny - 1):
            _cube_row_flags(lab, i * sx + j * sy, sx, sy, nz, diff, row)
            for k in range(nz - 1):
                n += row[k] != 0
        count[i + 1] = n
    for i in range(ns):
        count[i + 1] += count[i]
    out = np.empty(count[ns], np.int64)
    for i in numba.prange(ns):
        if count[i + 1] == count[i]:
            continue
        diff = np.empty(nz, np.uint8)
        row = np.empty(nz, np.uint8)
        n = count[i]
        for j in range(ny - 1):
            base = i * sx + j * sy
            _cube_row_flags(lab, base, sx, sy, nz, diff, row)
            acc = 0
            for k in range(nz - 1):
                acc |= row[k]
            if acc == 0:
                continue
            for k in range(nz - 1):
                if row[k]:
                    out[n] = base + k
                    n += 1
    return out


@kernel(inline="always")
def _cube_masks_one(
    lab, active, off, face_d1, face_d2, corners, n_tri, n_junc, a, lc, emask, fmask, tmask, counts
):
    """``cube_masks_3d`` for active cube a (lc: (8,) scratch)."""
    p = active[a]
    for b in range(8):
        lc[b] = lab[p + off[b]]
    em = 0
    for d in range(1, 8):
        if lc[d] != lc[0]:
            em |= 1 << (d - 1)
    fm = 0
    for f in range(12):
        x = lc[0]
        y = lc[face_d1[f]]
        z = lc[face_d1[f] | face_d2[f]]
        if x != y and y != z and x != z:
            fm |= 1 << f
    tm = 0
    nt = 0
    nj = 0
    for s in range(6):
        l0 = lc[corners[s, 0]]
        l1 = lc[corners[s, 1]]
        l2 = lc[corners[s, 2]]
        l3 = lc[corners[s, 3]]
        m = (
            (l0 == l1)
            | ((l0 == l2) << 1)
            | ((l0 == l3) << 2)
            | ((l1 == l2) << 3)
            | ((l1 == l3) << 4)
            | ((l2 == l3) << 5)
        )
        nt += n_tri[m]
        nj += n_junc[m]
        if m == 0:
            tm |= 1 << s
    emask[a] = em
    fmask[a] = fm
    tmask[a] = tm
    counts[a, 0] = _popcount(em)
    counts[a, 1] = _popcount(fm)
    counts[a, 2] = _popcount(tm)
    counts[a, 3] = nt
    counts[a, 4] = nj


@kernel(parallel=True)
def cube_masks_3d(lab, active, off, face_d1, face_d2, corners, n_tri, n_junc, nch):
    """Per active cube: owned crossing edges, three-label faces, four-label tetrahedra.

    lab: (n_vertices,) uint8 flat labels; active: (A,) base vertex ids; off: (8,) flat offset of
    each corner bitmask; nch >= 1 chunks of cubes dealt to the threads. Returns emask (A,)
    uint8 (bit d-1: edge in direction d crosses), fmask (A,) uint16 (bit f: face type f has 3
    labels), tmask (A,) uint8 (bit s: Kuhn tetrahedron s has 4 labels), and per-cube counts
    (A, 5) int64 of edge points, face points, cell points, triangles, junction segments.
    """
    na = active.shape[0]
    emask = np.empty(na, np.uint8)
    fmask = np.empty(na, np.uint16)
    tmask = np.empty(na, np.uint8)
    counts = np.empty((na, 5), np.int64)
    step = (na + nch - 1) // nch
    for ch in numba.prange(nch):
        lc = np.empty(8, np.int64)
        for a in range(ch * step, min((ch + 1) * step, na)):
            _cube_masks_one(
                lab,
                active,
                off,
                face_d1,
                face_d2,
                corners,
                n_tri,
                n_junc,
                a,
                lc,
                emask,
                fmask,
                tmask,
                counts,
            )
    return emask, fmask, tmask, counts


@kernel
def _sort_small(vals, n):
    for i in range(1, n):
        x = vals[i]
        j = i - 1
        while j >= 0 and vals[j] > x:
            vals[j + 1] = vals[j]
            j -= 1
        vals[j + 1] = x


@kernel(inline="always")
def _find_forward(active, walk, b, target):
    """Index of target in the increasing array active, searching forward from walk[b].

    The cubes based at corner b of the cubes visited in increasing order are themselves
    increasing, so each cursor only moves forward: one pass over ``active`` per corner in all,
    and sequential memory access instead of a lookup in a map over every grid vertex.
    """
    j = walk[b]
    while active[j] < target:
        j += 1
    walk[b] = j
    return j


@kernel(parallel=True)
def mesh_cubes_3d(
    lab,
    dens,
    shape,
    active,
    off,
    emask,
    fmask,
    tmask,
    ebase,
    fbase,
    cbase,
    edge_u,
    edge_d,
    face_c,
    face_type,
    face_edges,
    tet_point,
    corners,
    parity,
    n_poly,
    poly,
    poly_vw,
    n_junc,
    junc,
    origin,
    spacing,
    threshold,
    midpoint,
    pts,
    plab,
    pkind,
    tris,
    tpair,
    jsegs,
    chunk,
    tfirst,
    jfirst,
    done,
):
    """Every shared point and every triangle, in parallel over chunks of the active cubes.

    Chunk c covers active cubes chunk[c]:chunk[c + 1] and writes its triangles from
    tfirst[c] and its junction segments from jfirst[c] on (prefix sums of the per-cube counts
    of ``cube_masks_3d``); done (C, 2) gets the numbers each chunk wrote. Points are written
    by the cube that owns them and only by it, so no two chunks write the same element and
    the arrays are those of one serial pass, whatever the chunks. See ``_mesh_cube_range``.
    """
    for c in numba.prange(chunk.shape[0] - 1):
        nt, nj = _mesh_cube_range(
            lab,
            dens,
            shape,
            active,
            off,
            emask,
            fmask,
            tmask,
            ebase,
            fbase,
            cbase,
            edge_u,
            edge_d,
            face_c,
            face_type,
            face_edges,
            tet_point,
            corners,
            parity,
            n_poly,
            poly,
            poly_vw,
            n_junc,
            junc,
            origin,
            spacing,
            threshold,
            midpoint,
            pts,
            plab,
            pkind,
            tris,
            tpair,
            jsegs,
            chunk[c],
            chunk[c + 1],
            tfirst[c],
            jfirst[c],
        )
        done[c, 0] = nt - tfirst[c]
        done[c, 1] = nj - jfirst[c]


@kernel
def _mesh_cube_range(
    lab,
    dens,
    shape,
    active,
    off,
    emask,
    fmask,
    tmask,
    ebase,
    fbase,
    cbase,
    edge_u,
    edge_d,
    face_c,
    face_type,
    face_edges,
    tet_point,
    corners,
    parity,
    n_poly,
    poly,
    poly_vw,
    n_junc,
    junc,
    origin,
    spacing,
    threshold,
    midpoint,
    pts,
    plab,
    pkind,
    tris,
    tpair,
    jsegs,
    a0,
    a1,
    t,
    js,
):
    """Every shared point and every triangle of the active cubes a0:a1, in one pass.

    Per active cube: the crossing points of its 19 edges and the face points of its 18
    triangles with three labels (``build_cube_tables``) are computed once into local slots,
    together with their global ids (the owner cube's base id from ``ebase``/``fbase`` plus the
    rank of the simplex in its bitmask); the points the cube owns are written to pts/plab/pkind
    (see ``mesh.Interfaces``). Then the 6 tetrahedra are emitted from the lookup table with the
    local slots (quads split along the shorter diagonal). A point computed by a cube that does
    not own it uses the same arithmetic on the same inputs as its owner, so it is bit-identical.

    lab (n_vertices,) uint8; dens (n_vertices, F) float32; tris (T, 3) int64 point ids, normal
    (right-hand rule) from label tpair[t, 0] to tpair[t, 1], tpair (T, 2) uint8 ordered by
    ``label_rank``; jsegs (J, 2) int64 junction segments. Triangles and segments are written in
    active-cube order from t and js on. Returns (next t, next js).
    """
    ny = shape[1]
    nz = shape[2]
    loc = np.empty((38, 3))  # slots: 0-18 edge points, 19-36 face points, 37 cell point
    gid = np.empty(38, np.int64)
    owner = np.empty(8, np.int64)  # active index of the cube based at each corner (lazy)
    walk = np.empty(8, np.int64)  # per corner: a cursor into active, only moving forward
    cu = np.empty(3, np.int64)
    xs = np.empty((3, 2))
    lc = np.empty(8, np.int64)
    csum = np.zeros(8)
    ls = np.empty(4, np.int64)
    lt = np.empty(4, np.int64)
    if a1 > a0:
        for b in range(8):  # the first active cube at or after each corner of cube a0
            walk[b] = np.searchsorted(active, active[a0] + off[b])
    row = -nz  # flat id of the first vertex of the grid row (i, j) of the current cube
    for a in range(a0, a1):
        p = active[a]
        if p - row >= nz:  # a new row: the only integer divisions
            cu[0] = p // (ny * nz)
            cu[1] = (p // nz) % ny
            row = p - p % nz
        cu[2] = p - row
        for c in range(3):  # world coordinates of the cube's two planes on each axis
            xs[c, 0] = origin[c] + spacing[c] * cu[c]
            xs[c, 1] = origin[c] + spacing[c] * (cu[c] + 1)
        empty = False
        for b in range(8):
            lc[b] = lab[p + off[b]]
            owner[b] = -1
            empty |= lc[b] == 0
        owner[0] = a
        if empty and not midpoint:  # summed densities of the corners (eq. (11))
            for b in range(8):
                csum[b] = _dens_sum(dens, p + off[b])
        # edge points (kind 2)
        for i in range(19):
            bu = edge_u[i]
            bv = bu | edge_d[i]
            lu = lc[bu]
            lv = lc[bv]
            if lu == lv:
                continue
            tt = _edge_t_sums(
                dens, p + off[bu], p + off[bv], lu, lv, csum[bu], csum[bv], threshold, midpoint
            )
            for c in range(3):
                xu = xs[c, bu >> c & 1]
                xv = xs[c, bv >> c & 1]
                loc[i, c] = xu + tt * (xv - xu)
            qa = owner[bu]
            if qa < 0:
                qa = _find_forward(active, walk, bu, p + off[bu])
                owner[bu] = qa
            d = edge_d[i]
            g = ebase[qa] + _popcount(emask[qa] & ((1 << (d - 1)) - 1))
            gid[i] = g
            if bu == 0:
                for c in range(3):
                    pts[g, c] = loc[i, c]
                plab[g, 0] = min(lu, lv)
                plab[g, 1] = max(lu, lv)
                plab[g, 2] = 255
                plab[g, 3] = 255
                pkind[g] = 2
        # face points (kind 3): the mean of the triangle's own three edge points; only
        # possible when the cube holds three labels or more
        l0 = lc[0]
        l1 = l0
        many = False
        for b in range(1, 8):
            x = lc[b]
            if x != l0:
                if l1 == l0:
                    l1 = x
                elif x != l1:
                    many = True
        for f in range(18 if many else 0):
            l0 = lc[face_c[f, 0]]
            l1 = lc[face_c[f, 1]]
            l2 = lc[face_c[f, 2]]
            if l0 == l1 or l1 == l2 or l0 == l2:
                continue
            k = 19 + f
            e0 = face_edges[f, 0]
            e1 = face_edges[f, 1]
            e2 = face_edges[f, 2]
            for c in range(3):
                acc = 0.0
                acc += loc[e0, c]
                acc += loc[e1, c]
                loc[k, c] = (acc + loc[e2, c]) / 3.0
            bo = face_c[f, 0]
            qa = owner[bo]
            if qa < 0:
                qa = _find_forward(active, walk, bo, p + off[bo])
                owner[bo] = qa
            ft = face_type[f]
            g = fbase[qa] + _popcount(fmask[qa] & ((1 << ft) - 1))
            gid[k] = g
            if bo == 0:
                for c in range(3):
                    pts[g, c] = loc[k, c]
                ls[0] = l0
                ls[1] = l1
                ls[2] = l2
                _sort_small(ls, 3)
                for c in range(3):
                    plab[g, c] = ls[c]
                plab[g, 3] = 255
                pkind[g] = 3
        # the six tetrahedra
        for s in range(6):
            for i in range(4):
                lt[i] = lc[corners[s, i]]
            m = (
                (lt[0] == lt[1])
                | ((lt[0] == lt[2]) << 1)
                | ((lt[0] == lt[3]) << 2)
                | ((lt[1] == lt[2]) << 3)
                | ((lt[1] == lt[3]) << 4)
                | ((lt[2] == lt[3]) << 5)
            )
            if m == 63:
                continue
            if m == 0:  # cell point (kind 4): the mean of the six edge points
                for c in range(3):
                    acc = 0.0
                    for e in range(6):
                        acc += loc[tet_point[s, e], c]
                    loc[37, c] = acc / 6.0
                g = cbase[a] + _popcount(tmask[a] & ((1 << s) - 1))
                gid[37] = g
                for c in range(3):
                    pts[g, c] = loc[37, c]
                for i in range(4):
                    ls[i] = lt[i]
                _sort_small(ls, 4)
                for c in range(4):
                    plab[g, c] = ls[c]
                pkind[g] = 4
            for ip in range(n_poly[m]):
                lv = lt[poly_vw[m, ip, 0]]
                lw = lt[poly_vw[m, ip, 1]]
                flip = (parity[s] < 0) != (label_rank(lv) > label_rank(lw))
                if label_rank(lv) < label_rank(lw):
                    first = lv
                    second = lw
                else:
                    first = lw
                    second = lv
                k0 = tet_point[s, poly[m, ip, 0]]
                k1 = tet_point[s, poly[m, ip, 1]]
                k2 = tet_point[s, poly[m, ip, 2]]
                q0 = gid[k0]
                q1 = gid[k1]
                q2 = gid[k2]
                if poly[m, ip, 3] < 0:
                    nt = 1
                    tris[t, 0] = q0
                    tris[t, 1] = q1
                    tris[t, 2] = q2
                else:
                    nt = 2
                    k3 = tet_point[s, poly[m, ip, 3]]
                    q3 = gid[k3]
                    d02 = 0.0
                    d13 = 0.0
                    for c in range(3):
                        x = loc[k0, c] - loc[k2, c]
                        d02 += x * x
                    for c in range(3):
                        x = loc[k1, c] - loc[k3, c]
                        d13 += x * x
                    if d02 <= d13:
                        tris[t, 0] = q0
                        tris[t, 1] = q1
                        tris[t, 2] = q2
                        tris[t + 1, 0] = q0
                        tris[t + 1, 1] = q2
                        tris[t + 1, 2] = q3
                    else:
                        tris[t, 0] = q0
                        tris[t, 1] = q1
                        tris[t, 2] = q3
                        tris[t + 1, 0] = q1
                        tris[t + 1, 1] = q2
                        tris[t + 1, 2] = q3
                for r in range(t, t + nt):
                    if flip:
                        x = tris[r, 1]
                        tris[r, 1] = tris[r, 2]
                        tris[r, 2] = x
                    tpair[r, 0] = first
                    tpair[r, 1] = second
                t += nt
            for ij in range(n_junc[m]):
                jsegs[js, 0] = gid[tet_point[s, junc[m, ij, 0]]]
                jsegs[js, 1] = gid[tet_point[s, junc[m, ij, 1]]]
                js += 1
    return t, js


# ---------------------------------------------------------------------------------------------
# 2D meshing kernels (triangles, curves)
# ---------------------------------------------------------------------------------------------


@kernel
def find_active_squares_2d(labels):
    """Flat ids of the base vertex of every grid square whose 4 labels are not all equal."""
    nx, ny = labels.shape
    n = 0
    for i in range(nx - 1):
        for j in range(ny - 1):
            v = labels[i, j]
            n += labels[i + 1, j] != v or labels[i, j + 1] != v or labels[i + 1, j + 1] != v
    out = np.empty(n, np.int64)
    n = 0
    for i in range(nx - 1):
        for j in range(ny - 1):
            v = labels[i, j]
            if labels[i + 1, j] != v or labels[i, j + 1] != v or labels[i + 1, j + 1] != v:
                out[n] = i * ny + j
                n += 1
    return out


@kernel
def mesh_2d(lab, dens, shape, active, origin, spacing, threshold, midpoint, n_seg, seg, seg_vw):
    """All 2D interface segments (docs/method.md (M16)-(M17) on triangles).

    lab (n_vertices,) uint8 flat labels of a (nx, ny) grid; dens (n_vertices, F).
    Returns pts (P, 2), plab (P, 4) uint8, pkind (P,) uint8 (2 edge point, 3 triple point),
    segs (S, 2) int64 directed so the first label of spair lies on the left, spair (S, 2) uint8.
    """
    ny = shape[1]
    na = active.shape[0]
    off = np.array([0, ny, 1, ny + 1], np.int64)  # corner bitmask -> flat offset
    corners = np.array([[0, 1, 3], [0, 2, 3]], np.int64)
    parity = np.array([1, -1], np.int64)
    tri_edges = np.array([[0, 1], [0, 2], [1, 2]], np.int64)
    emask = np.zeros(na, np.uint8)
    tmask = np.zeros(na, np.uint8)
    ebase = np.zeros(na + 1, np.int64)
    cbase = np.zeros(na + 1, np.int64)
    sbase = np.zeros(na + 1, np.int64)
    amap = np.empty(lab.shape[0], np.int64)
    lt = np.empty(3, np.int64)
    for a in range(na):
        p = active[a]
        amap[p] = a
        em = 0
        for d in range(1, 4):
            if lab[p + off[d]] != lab[p]:
                em |= 1 << (d - 1)
        tm = 0
        ns = 0
        for s in range(2):
            for i in range(3):
                lt[i] = lab[p + off[corners[s, i]]]
            m = (lt[0] == lt[1]) | ((lt[0] == lt[2]) << 1) | ((lt[1] == lt[2]) << 2)
            ns += n_seg[m]
            if m == 0:
                tm |= 1 << s
        emask[a] = em
        tmask[a] = tm
        ebase[a + 1] = ebase[a] + _popcount(em)
        cbase[a + 1] = cbase[a] + _popcount(tm)
        sbase[a + 1] = sbase[a] + ns
    ne = ebase[na]
    npts = ne + cbase[na]
    pts = np.empty((npts, 2))
    plab = np.full((npts, 4), 255, np.uint8)
    pkind = np.empty(npts, np.uint8)
    segs = np.empty((sbase[na], 2), np.int64)
    spair = np.empty((sbase[na], 2), np.uint8)
    xu = np.empty(2)
    gid = np.empty(4, np.int64)

    for a in range(na):
        p = active[a]
        e = ebase[a]
        for d in range(1, 4):
            if emask[a] >> (d - 1) & 1:
                v = p + off[d]
                t = _edge_t(dens, p, v, lab[p], lab[v], threshold, midpoint)
                iu = p // ny
                ju = p % ny
                iv = v // ny
                jv = v % ny
                xu[0] = origin[0] + spacing[0] * iu
                xu[1] = origin[1] + spacing[1] * ju
                pts[e, 0] = xu[0] + t * (origin[0] + spacing[0] * iv - xu[0])
                pts[e, 1] = xu[1] + t * (origin[1] + spacing[1] * jv - xu[1])
                plab[e, 0] = min(lab[p], lab[v])
                plab[e, 1] = max(lab[p], lab[v])
                pkind[e] = 2
                e += 1
    for a in range(na):  # second pass: every edge point is placed before cell points use it
        p = active[a]
        c = ne + cbase[a]
        sp = sbase[a]
        for s in range(2):
            for i in range(3):
                lt[i] = lab[p + off[corners[s, i]]]
            m = (lt[0] == lt[1]) | ((lt[0] == lt[2]) << 1) | ((lt[1] == lt[2]) << 2)
            if m == 7:
                continue
            for e3 in range(3):
                if not (m >> e3 & 1):
                    cu = corners[s, tri_edges[e3, 0]]
                    cv = corners[s, tri_edges[e3, 1]]
                    q = p + off[cu]
                    qa = amap[q]
                    d = cu ^ cv
                    gid[e3] = ebase[qa] + _popcount(emask[qa] & ((1 << (d - 1)) - 1))
            if m == 0:
                gid[3] = c
                pts[c, 0] = (pts[gid[0], 0] + pts[gid[1], 0] + pts[gid[2], 0]) / 3.0
                pts[c, 1] = (pts[gid[0], 1] + pts[gid[1], 1] + pts[gid[2], 1]) / 3.0
                _sort_small(lt, 3)
                for i in range(3):
                    plab[c, i] = lt[i]
                pkind[c] = 3
                c += 1
                for i in range(3):
                    lt[i] = lab[p + off[corners[s, i]]]
            for k in range(n_seg[m]):
                lv = lt[seg_vw[m, k, 0]]
                lw = lt[seg_vw[m, k, 1]]
                flip = (parity[s] < 0) != (label_rank(lv) > label_rank(lw))
                g0 = gid[seg[m, k, 0]]
                g1 = gid[seg[m, k, 1]]
                if flip:
                    segs[sp, 0] = g1
                    segs[sp, 1] = g0
                else:
                    segs[sp, 0] = g0
                    segs[sp, 1] = g1
                if label_rank(lv) < label_rank(lw):
                    spair[sp, 0] = lv
                    spair[sp, 1] = lw
                else:
                    spair[sp, 0] = lw
                    spair[sp, 1] = lv
                sp += 1
    return pts, plab, pkind, segs, spair
