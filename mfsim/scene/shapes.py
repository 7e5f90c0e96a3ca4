"""Closed triangle meshes of simple solids, and an OBJ writer: the shipped mesh
(``scripts/make_meshes.py``) and the mesh obstacles' tests use them.

Every function returns (verts (nv, 3) float64, tris (nt, 3) int64), triangles
counter-clockwise seen from outside, every edge shared by exactly two triangles.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np


def box_mesh(lo, hi) -> tuple[np.ndarray, np.ndarray]:
    """The box [lo, hi] (3,): 8 vertices, 12 triangles."""
    lo, hi = np.asarray(lo, dtype=np.float64), np.asarray(hi, dtype=np.float64)
    verts = np.array(
        [[(hi if (v >> a) & 1 else lo)[a] for a in range(3)] for v in range(8)], dtype=np.float64
    )
    # vertex v has x from bit 0, y from bit 1, z from bit 2; two triangles per face
    quads = [
        (0, 2, 3, 1),  # z = lo
        (4, 5, 7, 6),  # z = hi
        (0, 1, 5, 4),  # y = lo
        (2, 6, 7, 3),  # y = hi
        (0, 4, 6, 2),  # x = lo
        (1, 3, 7, 5),  # x = hi
    ]
    tris = []
    for a, b, c, d in quads:
        tris += [(a, b, c), (a, c, d)]
    return verts, np.array(tris, dtype=np.int64)


def icosphere(center, radius: float, subdivisions: int = 2) -> tuple[np.ndarray, np.ndarray]:
    """A sphere of ``radius`` about ``center`` (3,): an icosahedron split ``subdivisions``
    times (20 4^s triangles), vertices on the sphere."""
    t = (1.0 + 5.0**0.5) / 2.0
    verts = [
        (-1, t, 0), (1, t, 0), (-1, -t, 0), (1, -t, 0),
        (0, -1, t), (0, 1, t), (0, -1, -t), (0, 1, -t),
        (t, 0, -1), (t, 0, 1), (-t, 0, -1), (-t, 0, 1),
    ]  # fmt: skip
    tris = [
        (0, 11, 5), (0, 5, 1), (0, 1, 7), (0, 7, 10), (0, 10, 11),
        (1, 5, 9), (5, 11, 4), (11, 10, 2), (10, 7, 6), (7, 1, 8),
        (3, 9, 4), (3, 4, 2), (3, 2, 6), (3, 6, 8), (3, 8, 9),
        (4, 9, 5), (2, 4, 11), (6, 2, 10), (8, 6, 7), (9, 8, 1),
    ]  # fmt: skip
    pts = [np.array(v, dtype=np.float64) / np.linalg.norm(v) for v in verts]
    for _ in range(subdivisions):
        mid: dict[tuple[int, int], int] = {}

        def middle(a: int, b: int) -> int:
            key = (min(a, b), max(a, b))
            if key not in mid:
                p = pts[a] + pts[b]
                pts.append(p / np.linalg.norm(p))
                mid[key] = len(pts) - 1
            return mid[key]

        new = []
        for a, b, c in tris:
            ab, bc, ca = middle(a, b), middle(b, c), middle(c, a)
            new += [(a, ab, ca), (b, bc, ab), (c, ca, bc), (ab, bc, ca)]
        tris = new
    v = np.array(pts) * radius + np.asarray(center, dtype=np.float64)
    return v, np.array(tris, dtype=np.int64)


def torus_mesh(
    center, major: float, minor: float, n_major: int = 20, n_minor: int = 10
) -> tuple[np.ndarray, np.ndarray]:
    """A torus about ``center`` (3,) around the y axis (lying flat, y up): tube radius
    ``minor`` at distance ``major`` from the axis, ``n_major`` x ``n_minor`` quads split in
    two (2 n_major n_minor triangles)."""
    u = 2.0 * np.pi * np.arange(n_major) / n_major
    w = 2.0 * np.pi * np.arange(n_minor) / n_minor
    uu, ww = np.meshgrid(u, w, indexing="ij")
    r = major + minor * np.cos(ww)
    verts = np.stack([r * np.cos(uu), minor * np.sin(ww), r * np.sin(uu)], axis=-1).reshape(-1, 3)
    verts += np.asarray(center, dtype=np.float64)
    tris = []
    for i in range(n_major):
        for j in range(n_minor):
            a = i * n_minor + j
            b = ((i + 1) % n_major) * n_minor + j
            c = ((i + 1) % n_major) * n_minor + (j + 1) % n_minor
            d = i * n_minor + (j + 1) % n_minor
            tris += [(a, d, c), (a, c, b)]
    return verts, np.array(tris, dtype=np.int64)


def write_obj(path: str | Path, verts: np.ndarray, tris: np.ndarray, comment: str = "") -> None:
    """Write a mesh as a Wavefront OBJ file (1-based face indices)."""
    lines = [f"# {line}" for line in comment.splitlines()]
    lines += [f"v {x:.9g} {y:.9g} {z:.9g}" for x, y, z in verts]
    lines += [f"f {a + 1} {b + 1} {c + 1}" for a, b, c in tris]
    Path(path).write_text("\n".join(lines) + "\n", encoding="utf-8")
