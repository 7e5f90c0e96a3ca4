"""The lookup tables and the fast meshing kernels against an independent brute-force oracle.

The oracle re-implements docs/method.md (M16)-(M17) directly: it walks every cube and every
Kuhn tetrahedron, keys points by the grid vertices of the simplex they lie on (a dict, no
bitmask tables), builds the patches from the groups of equal labels, and orients each polygon
geometrically (normal towards the higher-ranked label's vertex). The fast path must produce
exactly the same oriented triangles with bit-identical coordinates.
"""

from __future__ import annotations

from itertools import permutations

import numpy as np
import pytest

from mfsim.extract import tetra
from mfsim.extract.density import Grid
from mfsim.extract.labels import label_vertices
from mfsim.extract.mesh import Interfaces, check_interfaces, extract_interfaces


def rank(label):
    return 256 if label == 0 else label


def oracle_3d(labels: np.ndarray, grid: Grid):
    """Set of (pair, triangle as 3 coordinate tuples, rotated to start at the smallest)."""
    nx, ny, nz = labels.shape
    o, s = grid.origin, grid.spacing

    def x(v):
        return np.array([o[c] + s[c] * v[c] for c in range(3)])

    def edge_pt(u, v):  # u the lower end; midpoint placement, same arithmetic as the kernel
        xu, xv = x(u), x(v)
        return tuple(float(xu[c] + 0.5 * (xv[c] - xu[c])) for c in range(3))

    out = set()
    for i in range(nx - 1):
        for j in range(ny - 1):
            for k in range(nz - 1):
                base = np.array([i, j, k])
                for perm in permutations(range(3)):
                    cs = [base.copy()]
                    for ax in perm:
                        nxt = cs[-1].copy()
                        nxt[ax] += 1
                        cs.append(nxt)
                    verts = [tuple(c) for c in cs]
                    lab = [int(labels[v]) for v in verts]
                    if len(set(lab)) == 1:
                        continue
                    pts = {}
                    for a in range(4):
                        for b in range(a + 1, 4):
                            if lab[a] != lab[b]:
                                pts[("e", a, b)] = edge_pt(verts[a], verts[b])
                    for kk in range(4):
                        fa, fb, fc = [u for u in range(4) if u != kk]
                        if len({lab[fa], lab[fb], lab[fc]}) == 3:
                            acc = np.array(pts[("e", fa, fb)]) + np.array(pts[("e", fb, fc)])
                            acc = acc + np.array(pts[("e", fa, fc)])
                            pts[("f", kk)] = tuple(float(acc[c] / 3.0) for c in range(3))
                    if len(set(lab)) == 4:
                        acc = np.zeros(3)
                        for a in range(4):
                            for b in range(a + 1, 4):
                                acc = acc + np.array(pts[("e", a, b)])
                        pts["c"] = tuple(float(acc[c] / 6.0) for c in range(3))
                    groups = {}
                    for a in range(4):
                        groups.setdefault(lab[a], []).append(a)
                    G = list(groups.values())

                    def E(a, b):
                        return pts[("e", min(a, b), max(a, b))]

                    def F(opp):
                        return pts[("f", opp)]

                    polys = []
                    if len(G) == 2:
                        A, B = sorted(G, key=len)
                        if len(A) == 1:
                            polys.append(([E(A[0], b) for b in B], A[0], B[0]))
                        else:
                            (a1, a2), (b1, b2) = A, B
                            polys.append(([E(a1, b1), E(a1, b2), E(a2, b2), E(a2, b1)], a1, b1))
                    elif len(G) == 3:
                        ((a1, a2),) = [g for g in G if len(g) == 2]
                        (b,), (c,) = [g for g in G if len(g) == 1]
                        polys.append(([E(b, c), F(a2), F(a1)], b, c))
                        polys.append(([E(a1, b), E(a2, b), F(a1), F(a2)], a1, b))
                        polys.append(([E(a1, c), E(a2, c), F(a1), F(a2)], a1, c))
                    else:
                        for a in range(4):
                            for b in range(a + 1, 4):
                                z, w = [u for u in range(4) if u not in (a, b)]
                                polys.append(([E(a, b), F(w), pts["c"], F(z)], a, b))
                    for poly, v, w in polys:
                        P = np.array(poly)
                        if len(poly) == 3:
                            tris = [poly]
                        else:
                            d02 = sum((P[0, c] - P[2, c]) ** 2 for c in range(3))
                            d13 = sum((P[1, c] - P[3, c]) ** 2 for c in range(3))
                            if d02 <= d13:
                                tris = [[poly[0], poly[1], poly[2]], [poly[0], poly[2], poly[3]]]
                            else:
                                tris = [[poly[0], poly[1], poly[3]], [poly[1], poly[2], poly[3]]]
                        n = np.zeros(3)
                        for a in range(len(poly)):
                            n += np.cross(P[a], P[(a + 1) % len(poly)])
                        lv, lw = lab[v], lab[w]
                        towards_w = n @ (x(verts[w]) - x(verts[v])) > 0
                        if towards_w != (rank(lv) < rank(lw)):
                            tris = [t[::-1] for t in tris]
                        pair = (lv, lw) if rank(lv) < rank(lw) else (lw, lv)
                        for t in tris:
                            r = min(range(3), key=lambda q: t[q])
                            out.add((pair, tuple(t[r:] + t[:r])))
    return out


def fast_set(m: Interfaces):
    out = set()
    for t, pr in zip(m.cells, m.cell_pair):
        tri = [tuple(float(c) for c in m.points[q]) for q in t]
        r = min(range(3), key=lambda q: tri[q])
        out.add(((int(pr[0]), int(pr[1])), tuple(tri[r:] + tri[:r])))
    return out


def random_labels(rng, shape, n_labels):
    lab = rng.integers(0, n_labels, shape).astype(np.uint8)
    for axis in range(len(shape)):
        idx = [slice(None)] * len(shape)
        idx[axis] = 0
        lab[tuple(idx)] = 0
        idx[axis] = -1
        lab[tuple(idx)] = 0
    return lab


def test_table_covers_the_fifteen_patterns():
    n_poly, poly, poly_vw, n_tri, n_junc, junc = tetra.TET_TABLE
    consistent = [m for m in range(64) if tetra._partition(m, 4, tetra.TET_EDGES) is not None]
    assert len(consistent) == 15  # set partitions of 4 vertices (Bell number B4)
    by_groups = {}
    for m in consistent:
        g = len(tetra._partition(m, 4, tetra.TET_EDGES))
        by_groups.setdefault(g, set()).add((int(n_poly[m]), int(n_tri[m]), int(n_junc[m])))
    # all-equal; 3-1 (1 triangle) and 2-2 (1 quad); 2-1-1 (tri + 2 quads, one junction
    # segment); 1-1-1-1 (6 quads, 4 junction segments to the cell point)
    assert by_groups == {
        1: {(0, 0, 0)},
        2: {(1, 1, 0), (1, 2, 0)},
        3: {(3, 5, 1)},
        4: {(6, 12, 4)},
    }


def test_kuhn_tetrahedra_tile_the_cube_with_alternating_orientation():
    corners, parity, *_ = tetra.KUHN_TABLES
    bits = np.array([[(b >> c) & 1 for c in range(3)] for b in range(8)], float)
    vol = []
    for s in range(6):
        v = bits[corners[s]]
        vol.append(np.linalg.det(v[1:] - v[0]) / 6.0)
    assert np.allclose(np.abs(vol), 1 / 6) and abs(sum(np.abs(vol)) - 1.0) < 1e-12
    assert np.array_equal(np.sign(vol), parity) and sorted(parity) == [-1, -1, -1, 1, 1, 1]


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_fast_path_equals_bruteforce_oracle(seed):
    rng = np.random.default_rng(seed)
    shape = (6, 5, 6)
    lab = random_labels(rng, shape, 4 + seed)
    grid = Grid(np.array([0.5, -1.0, 2.0]), np.array([0.3, 0.25, 0.4]), shape)
    dens = np.zeros(shape + (5,), np.float32)
    m = extract_interfaces(dens, lab, grid, 1.0, midpoint=True)
    fast = fast_set(m)
    assert len(fast) == m.n_cells  # no duplicated triangle
    assert fast == oracle_3d(lab, grid)


@pytest.mark.parametrize("dims,n_labels", [(3, 3), (3, 5), (2, 4), (2, 6)])
def test_random_label_fields_are_closed_and_shared(dims, n_labels):
    rng = np.random.default_rng(10 + n_labels)
    shape = (9,) * dims
    lab = random_labels(rng, shape, n_labels)
    grid = Grid(np.zeros(dims), np.ones(dims), shape)
    dens = rng.random(shape + (n_labels,)).astype(np.float32)
    m = extract_interfaces(dens, lab, grid, 0.5)
    assert m.n_cells > 0
    assert check_interfaces(m) == []
    kinds = set(np.unique(m.point_kind).tolist())
    assert kinds == ({2, 3, 4} if dims == 3 and n_labels >= 4 else {2, 3})


def _small_mesh():
    rng = np.random.default_rng(5)
    shape = (7, 7, 7)
    lab = random_labels(rng, shape, 4)
    grid = Grid(np.zeros(3), np.ones(3), shape)
    return extract_interfaces(np.zeros(shape + (4,), np.float32), lab, grid, 1.0, midpoint=True)


def test_checks_catch_a_flipped_a_missing_and_an_unwelded_triangle():
    m = _small_mesh()
    assert check_interfaces(m) == []
    flipped = _small_mesh()
    flipped.cells[7] = flipped.cells[7, ::-1]
    assert any("label" in p for p in check_interfaces(flipped))
    missing = _small_mesh()
    missing.cells = missing.cells[1:]
    missing.cell_pair = missing.cell_pair[1:]
    assert check_interfaces(missing)
    # duplicate one point of a junction face so two interfaces no longer share it
    cracked = _small_mesh()
    j = int(np.nonzero(cracked.point_kind == 3)[0][0])
    t = int(np.nonzero((cracked.cells == j).any(axis=1))[0][0])
    cracked.points = np.vstack([cracked.points, cracked.points[j]])
    cracked.point_labels = np.vstack([cracked.point_labels, cracked.point_labels[j]])
    cracked.point_kind = np.append(cracked.point_kind, 3)
    cracked.cells[t][cracked.cells[t] == j] = cracked.points.shape[0] - 1
    assert check_interfaces(cracked)


def test_two_d_table_and_orientation():
    n_seg, seg, seg_vw = tetra.TRI_TABLE
    assert [int(n_seg[m]) for m in range(8) if tetra._partition(m, 3, tetra.TRI_EDGES)] == [
        3,
        1,
        1,
        1,
        0,
    ]
    # a square of fluid 1 in empty space: one counter-clockwise loop (fluid on the left)
    lab = np.zeros((6, 6), np.uint8)
    lab[2:4, 2:4] = 1
    grid = Grid(np.zeros(2), np.ones(2), (6, 6))
    m = extract_interfaces(np.zeros((6, 6, 1), np.float32), lab, grid, 1.0, midpoint=True)
    p = m.points
    area = 0.5 * np.sum(
        p[m.cells[:, 0], 0] * p[m.cells[:, 1], 1] - p[m.cells[:, 1], 0] * p[m.cells[:, 0], 1]
    )
    assert area > 0 and check_interfaces(m) == []


def test_label_vertices_eq10_eq11_and_empty_border():
    dens = np.zeros((4, 4, 4, 3), np.float32)
    dens[1, 1, 1] = [0.2, 0.9, 0.3]  # argmax fluid 1 -> label 2
    dens[1, 2, 1] = [0.3, 0.1, 0.1]  # sum 0.5 < 0.6 -> empty
    dens[2, 2, 2] = [0.5, 0.5, 0.0]  # tie -> lower fluid -> label 1
    dens[0, 1, 1] = [5.0, 0.0, 0.0]  # border -> forced empty
    lab = label_vertices(dens, 0.6)
    assert lab[1, 1, 1] == 2 and lab[1, 2, 1] == 0 and lab[2, 2, 2] == 1 and lab[0, 1, 1] == 0
