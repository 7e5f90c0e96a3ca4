"""Signed distance fields of closed triangle meshes on a regular grid (mesh obstacles).

The grid has nx x ny x nz points ``origin + (i, j, k) spacing``, stored flat in C order
(index ``(i ny + j) nz + k``). :func:`signed_distance` fills it in three passes:

1. **band**: every triangle visits the grid points within ``band`` of its bounding box and
   keeps, per point, the exact squared distance to the nearest triangle seen
   (:func:`closest_point_on_triangle`) and that triangle's index. Every point whose distance to
   the mesh is at most ``band`` ends with its exact distance and nearest triangle.
2. **sweep**: points farther away take the nearest of their neighbours' triangles, in 8
   sweep directions, twice (closest-triangle propagation): their value is the exact distance to
   that triangle, an upper bound on the distance to the mesh, and equal to it almost always.
3. **sign**: a point in the band is inside where ``(p - q) . N < 0``, q its closest point and N
   the angle-weighted pseudo-normal of the feature (face, edge or vertex) q lies on (Baerentzen
   and Aanaes 2005: exact for a closed, consistently oriented mesh). The points beyond the band
   form connected regions (6-neighbours) that cannot cross the surface (``band`` is more than
   half a grid step), so each region takes the sign of a band point next to it.

Every kernel takes arrays and scalars only: verts (nv, 3) float64, tris (nt, 3) int64 (vertex
indices, counter-clockwise seen from outside), face_n (nt, 3) unit face normals, edge_n
(nt, 3, 3) the pseudo-normals of edges ab, bc, ca of each triangle, vert_n (nv, 3) the vertex
pseudo-normals; lengths in scene units.
"""

from __future__ import annotations

import math

import numpy as np

from mfsim.jit import kernel


@kernel(inline="always")
def closest_point_on_triangle(px, py, pz, ax, ay, az, bx, by, bz, cx, cy, cz):
    """The point of triangle abc nearest to p and the feature it lies on (Ericson 2005, sec.
    5.1.5): returns (qx, qy, qz, region), region 0 the face, 1/2/3 vertex a/b/c, 4/5/6 edge
    ab/bc/ca. The triangle must have a non-zero area."""
    abx, aby, abz = bx - ax, by - ay, bz - az
    acx, acy, acz = cx - ax, cy - ay, cz - az
    apx, apy, apz = px - ax, py - ay, pz - az
    d1 = abx * apx + aby * apy + abz * apz
    d2 = acx * apx + acy * apy + acz * apz
    if d1 <= 0.0 and d2 <= 0.0:
        return ax, ay, az, 1
    bpx, bpy, bpz = px - bx, py - by, pz - bz
    d3 = abx * bpx + aby * bpy + abz * bpz
    d4 = acx * bpx + acy * bpy + acz * bpz
    if d3 >= 0.0 and d4 <= d3:
        return bx, by, bz, 2
    vc = d1 * d4 - d3 * d2
    if vc <= 0.0 and d1 >= 0.0 and d3 <= 0.0:
        v = d1 / (d1 - d3)
        return ax + v * abx, ay + v * aby, az + v * abz, 4
    cpx, cpy, cpz = px - cx, py - cy, pz - cz
    d5 = abx * cpx + aby * cpy + abz * cpz
    d6 = acx * cpx + acy * cpy + acz * cpz
    if d6 >= 0.0 and d5 <= d6:
        return cx, cy, cz, 3
    vb = d5 * d2 - d1 * d6
    if vb <= 0.0 and d2 >= 0.0 and d6 <= 0.0:
        w = d2 / (d2 - d6)
        return ax + w * acx, ay + w * acy, az + w * acz, 6
    va = d3 * d6 - d5 * d4
    if va <= 0.0 and (d4 - d3) >= 0.0 and (d5 - d6) >= 0.0:
        w = (d4 - d3) / ((d4 - d3) + (d5 - d6))
        return bx + w * (cx - bx), by + w * (cy - by), bz + w * (cz - bz), 5
    denom = 1.0 / (va + vb + vc)
    v = vb * denom
    w = vc * denom
    return ax + abx * v + acx * w, ay + aby * v + acy * w, az + abz * v + acz * w, 0


@kernel(inline="always")
def _closest_on(verts, tris, t, px, py, pz):
    """:func:`closest_point_on_triangle` of triangle t of the mesh (verts, tris)."""
    a, b, c = tris[t, 0], tris[t, 1], tris[t, 2]
    return closest_point_on_triangle(
        px,
        py,
        pz,
        verts[a, 0],
        verts[a, 1],
        verts[a, 2],
        verts[b, 0],
        verts[b, 1],
        verts[b, 2],
        verts[c, 0],
        verts[c, 1],
        verts[c, 2],
    )


@kernel(inline="always")
def _dist2_to(verts, tris, t, px, py, pz):
    qx, qy, qz, _ = _closest_on(verts, tris, t, px, py, pz)
    return (px - qx) ** 2 + (py - qy) ** 2 + (pz - qz) ** 2


@kernel
def sdf_band(verts, tris, origin, spacing, nx, ny, nz, band, d2, near):
    """Pass 1: d2 (nx ny nz,) squared distance to the nearest triangle within ``band`` of each
    point (inf where none), near (same) int32 that triangle's index (-1: none). Triangles in
    index order, a point keeps the first of equally near ones."""
    for t in range(tris.shape[0]):
        lo = np.empty(3, dtype=np.int64)
        hi = np.empty(3, dtype=np.int64)
        dims = (nx, ny, nz)
        for a in range(3):
            vmin = min(verts[tris[t, 0], a], verts[tris[t, 1], a], verts[tris[t, 2], a])
            vmax = max(verts[tris[t, 0], a], verts[tris[t, 1], a], verts[tris[t, 2], a])
            lo[a] = max(0, int(math.ceil((vmin - band - origin[a]) / spacing)))
            hi[a] = min(dims[a] - 1, int(math.floor((vmax + band - origin[a]) / spacing)))
        for i in range(lo[0], hi[0] + 1):
            px = origin[0] + i * spacing
            for j in range(lo[1], hi[1] + 1):
                py = origin[1] + j * spacing
                for k in range(lo[2], hi[2] + 1):
                    pz = origin[2] + k * spacing
                    dd = _dist2_to(verts, tris, t, px, py, pz)
                    p = (i * ny + j) * nz + k
                    if dd < d2[p]:
                        d2[p] = dd
                        near[p] = t


@kernel
def sdf_sweep(verts, tris, origin, spacing, nx, ny, nz, d2, near):
    """Pass 2: closest-triangle propagation. In each of 8 sweep directions, twice, a point
    takes a triangle of its 7 upwind neighbours if that triangle is nearer than its own."""
    for _ in range(2):
        for sweep in range(8):
            di = 1 if sweep & 1 else -1
            dj = 1 if sweep & 2 else -1
            dk = 1 if sweep & 4 else -1
            for ii in range(nx):
                i = ii if di > 0 else nx - 1 - ii
                px = origin[0] + i * spacing
                for jj in range(ny):
                    j = jj if dj > 0 else ny - 1 - jj
                    py = origin[1] + j * spacing
                    for kk in range(nz):
                        k = kk if dk > 0 else nz - 1 - kk
                        pz = origin[2] + k * spacing
                        p = (i * ny + j) * nz + k
                        for nb in range(1, 8):
                            a = i - di * (nb & 1)
                            b = j - dj * ((nb >> 1) & 1)
                            c = k - dk * ((nb >> 2) & 1)
                            if a < 0 or a >= nx or b < 0 or b >= ny or c < 0 or c >= nz:
                                continue
                            t = near[(a * ny + b) * nz + c]
                            if t < 0 or t == near[p]:
                                continue
                            dd = _dist2_to(verts, tris, t, px, py, pz)
                            if dd < d2[p]:
                                d2[p] = dd
                                near[p] = t


@kernel
def sdf_sign(verts, tris, face_n, edge_n, vert_n, origin, spacing, nx, ny, nz, band, d2, near):
    """Pass 3: the sign of every point, (nx ny nz,) int8, -1 inside, +1 outside. Band points
    (d2 <= band^2) by the pseudo-normal of their closest feature; every other connected region
    of points by a band point next to it (+1 if it touches none)."""
    n = nx * ny * nz
    sign = np.zeros(n, dtype=np.int8)
    b2 = band * band
    for i in range(nx):
        px = origin[0] + i * spacing
        for j in range(ny):
            py = origin[1] + j * spacing
            for k in range(nz):
                pz = origin[2] + k * spacing
                p = (i * ny + j) * nz + k
                t = near[p]
                if t < 0 or d2[p] > b2:
                    continue
                qx, qy, qz, region = _closest_on(verts, tris, t, px, py, pz)
                if region == 0:
                    nx_, ny_, nz_ = face_n[t, 0], face_n[t, 1], face_n[t, 2]
                elif region <= 3:
                    v = tris[t, region - 1]
                    nx_, ny_, nz_ = vert_n[v, 0], vert_n[v, 1], vert_n[v, 2]
                else:
                    e = region - 4
                    nx_, ny_, nz_ = edge_n[t, e, 0], edge_n[t, e, 1], edge_n[t, e, 2]
                s = (px - qx) * nx_ + (py - qy) * ny_ + (pz - qz) * nz_
                sign[p] = -1 if s < 0.0 else 1
    # the regions beyond the band, one breadth-first fill each
    queue = np.empty(n, dtype=np.int32)
    for start in range(n):
        if sign[start] != 0:
            continue
        head, tail = 0, 1
        queue[0] = start
        sign[start] = 2  # queued
        found = 0
        while head < tail:
            p = queue[head]
            head += 1
            k = p % nz
            j = (p // nz) % ny
            i = p // (ny * nz)
            for nb in range(6):
                a, b, c = i, j, k
                if nb == 0:
                    a -= 1
                elif nb == 1:
                    a += 1
                elif nb == 2:
                    b -= 1
                elif nb == 3:
                    b += 1
                elif nb == 4:
                    c -= 1
                else:
                    c += 1
                if a < 0 or a >= nx or b < 0 or b >= ny or c < 0 or c >= nz:
                    continue
                q = (a * ny + b) * nz + c
                s = sign[q]
                if s == 0:
                    sign[q] = 2
                    queue[tail] = q
                    tail += 1
                elif (s == 1 or s == -1) and found == 0:
                    found = s
        fill = -1 if found == -1 else 1
        for h in range(tail):
            sign[queue[h]] = fill
    return sign


def pseudo_normals(verts: np.ndarray, tris: np.ndarray):
    """(face_n (nt, 3), edge_n (nt, 3, 3), vert_n (nv, 3)): unit face normals, edge
    pseudo-normals (sum of the two faces' normals, edges ab, bc, ca) and angle-weighted vertex
    pseudo-normals of a closed, consistently oriented mesh (every directed edge has exactly one
    reverse: :func:`mfsim.scene.meshes.check_closed`)."""
    a, b, c = verts[tris[:, 0]], verts[tris[:, 1]], verts[tris[:, 2]]
    fn = np.cross(b - a, c - a)
    fn /= np.linalg.norm(fn, axis=1)[:, None]
    nt, nv = tris.shape[0], verts.shape[0]
    # edge e of triangle t runs tris[t, e] -> tris[t, (e + 1) % 3]; its twin runs back
    src = tris.reshape(-1)
    dst = tris[:, [1, 2, 0]].reshape(-1)
    key = src * nv + dst
    order = np.argsort(key)
    twin_key = dst * nv + src
    pos = np.searchsorted(key[order], twin_key)
    twin = order[pos] // 3
    en = (fn[:, None, :] + fn[twin].reshape(nt, 3, 3)) / 2.0
    vn = np.zeros((nv, 3))
    corners = (a, b, c)
    for v in range(3):
        e1 = corners[(v + 1) % 3] - corners[v]
        e2 = corners[(v + 2) % 3] - corners[v]
        cosang = np.einsum("ij,ij->i", e1, e2) / (
            np.linalg.norm(e1, axis=1) * np.linalg.norm(e2, axis=1)
        )
        ang = np.arccos(np.clip(cosang, -1.0, 1.0))
        np.add.at(vn, tris[:, v], ang[:, None] * fn)
    return fn, np.ascontiguousarray(en), vn


def signed_distance(
    verts: np.ndarray,
    tris: np.ndarray,
    origin: np.ndarray,
    spacing: float,
    dims: tuple[int, int, int],
    band: float,
) -> np.ndarray:
    """The signed distance (negative inside) at every grid point, (nx, ny, nz) float64, of the
    closed, outward-oriented mesh (verts (nv, 3) float64, tris (nt, 3) int64); exact within
    ``band`` of the surface (``band`` > spacing / 2), see the module's docstring."""
    nx, ny, nz = (int(v) for v in dims)
    verts = np.ascontiguousarray(verts, dtype=np.float64)
    tris = np.ascontiguousarray(tris, dtype=np.int64)
    origin = np.ascontiguousarray(origin, dtype=np.float64)
    fn, en, vn = pseudo_normals(verts, tris)
    n = nx * ny * nz
    d2 = np.full(n, np.inf)
    near = np.full(n, -1, dtype=np.int32)
    sdf_band(verts, tris, origin, float(spacing), nx, ny, nz, float(band), d2, near)
    sdf_sweep(verts, tris, origin, float(spacing), nx, ny, nz, d2, near)
    sign = sdf_sign(
        verts, tris, fn, en, vn, origin, float(spacing), nx, ny, nz, float(band), d2, near
    )
    return (np.sqrt(d2) * sign).reshape(nx, ny, nz)
