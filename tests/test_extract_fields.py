"""Interfaces of density fields with known answers (no particles): docs/method.md section 9.

Sphere (area and volume), flat layers (planar at the right height), three fluids meeting on a
line, four fluids meeting at a point (the 1-1-1-1 case), 2D circle and triple point; the
quality fix (relaxation) and the smoothing keep every guarantee.
"""

from __future__ import annotations

import numpy as np
import pytest

from mfsim.extract.density import Grid
from mfsim.extract.labels import label_vertices
from mfsim.extract.mesh import (
    check_interfaces,
    extract_interfaces,
    min_angles,
    quality_histogram,
    smooth,
)
from mfsim.extract.pipeline import polylines


def cube_grid(n, half=1.0, dims=3):
    return Grid(np.full(dims, -half), np.full(dims, 2 * half / (n - 1)), (n,) * dims)


def coords(grid):
    axes = [grid.origin[a] + grid.spacing[a] * np.arange(n) for a, n in enumerate(grid.shape)]
    return np.meshgrid(*axes, indexing="ij")


def mesh_of(fields, grid, threshold, midpoint=False):
    dens = np.stack(fields, axis=-1).astype(np.float32)
    lab = label_vertices(dens, threshold)
    return extract_interfaces(dens, lab, grid, threshold, midpoint=midpoint)


def area_volume(points, tris):
    p = points[tris]
    area = 0.5 * np.linalg.norm(np.cross(p[:, 1] - p[:, 0], p[:, 2] - p[:, 0]), axis=1).sum()
    vol = np.einsum("ij,ij->i", p[:, 0], np.cross(p[:, 1], p[:, 2])).sum() / 6.0
    return area, vol


def box_weight(parts, half, soft):
    """1 inside the box |x_i| < half_i, 0.5 on its faces, falling to 0 over ``soft``."""
    w = 1.0
    for x, hh in zip(parts, half):
        w = w * np.clip(0.5 + (hh - np.abs(x)) / soft, 0.0, 1.0)
    return w


R = 0.7


def sphere_mesh(n=33, midpoint=False):
    grid = cube_grid(n)
    x, y, z = coords(grid)
    r = np.sqrt(x * x + y * y + z * z)
    return mesh_of([2.0 - r / R], grid, 1.0, midpoint)  # sum D = threshold exactly at r = R


def test_sphere_area_and_volume():
    m = sphere_mesh()
    assert m.pairs() == [(1, 0)]
    area, vol = area_volume(m.points, m.cells)
    assert area == pytest.approx(4 * np.pi * R**2, rel=0.02)
    assert vol == pytest.approx(4 / 3 * np.pi * R**3, rel=0.02)  # > 0: normals face outward
    r = np.linalg.norm(m.points, axis=1)
    assert np.max(np.abs(r - R)) < 0.25 * (2.0 / 32)
    assert check_interfaces(m) == []


def test_sphere_midpoint_placement_is_cruder_but_closed():
    m = sphere_mesh(midpoint=True)
    area, vol = area_volume(m.points, m.cells)
    assert vol == pytest.approx(4 / 3 * np.pi * R**3, rel=0.08)
    r = np.linalg.norm(m.points, axis=1)
    assert np.max(np.abs(r - R)) > 0.2 * (2.0 / 32)  # vertices sit on the grid's half-points
    assert check_interfaces(m) == []


def test_quality_fix_brings_slivers_under_one_percent_without_gaps():
    m = sphere_mesh()
    before = quality_histogram(m.points, m.cells)["under_10deg"]
    assert before > 0.05  # interpolated edge points make many slivers
    area0, vol0 = area_volume(m.points, m.cells)
    n0 = m.points.shape[0]
    smooth(m, 3, mode="relax")
    after = quality_histogram(m.points, m.cells)["under_10deg"]
    assert after < 0.01
    area, vol = area_volume(m.points, m.cells)
    assert area == pytest.approx(area0, rel=0.005) and vol == pytest.approx(vol0, rel=0.005)
    assert m.points.shape[0] == n0 and check_interfaces(m) == []
    assert min_angles(m.points, m.cells).min() > 1.0


def test_taubin_smoothing_keeps_the_sphere():
    m = sphere_mesh(midpoint=True)
    spread = np.std(np.linalg.norm(m.points, axis=1))
    smooth(m, 10, mode="taubin")
    area, vol = area_volume(m.points, m.cells)
    assert vol == pytest.approx(4 / 3 * np.pi * R**3, rel=0.05)  # Taubin does not shrink
    assert np.std(np.linalg.norm(m.points, axis=1)) < 0.8 * spread
    assert check_interfaces(m) == []


def layers():
    grid = cube_grid(25)
    x, y, z = coords(grid)
    w = box_weight((x, y, z), (0.7, 0.7, 0.7), 0.2)
    z0 = 0.13
    return grid, mesh_of([w * (1 + (z0 - z)), w * (1 - (z0 - z))], grid, 1.0), z0


def test_flat_layers_give_a_plane_at_the_right_height():
    grid, m, z0 = layers()
    assert m.pairs() == [(1, 2), (1, 0), (2, 0)]
    pts, tris, gids = m.pair_mesh((1, 2))
    inner = (np.abs(pts[:, 0]) < 0.55) & (np.abs(pts[:, 1]) < 0.55)
    assert inner.sum() > 100
    assert np.allclose(pts[inner, 2], z0, atol=1e-9)
    normals = np.cross(pts[tris[:, 1]] - pts[tris[:, 0]], pts[tris[:, 2]] - pts[tris[:, 0]])
    centre = pts[tris].mean(axis=1)
    flat = (np.abs(centre[:, 0]) < 0.55) & (np.abs(centre[:, 1]) < 0.55)
    assert np.all(normals[flat, 2] > 0)  # from fluid 1 (below) to fluid 2 (above)
    area, _ = area_volume(pts, tris)
    assert area == pytest.approx(1.4 * 1.4, rel=0.04)
    assert check_interfaces(m) == []
    smooth(m, 3, mode="relax")  # tangential relaxation keeps the plane
    pts = m.points[gids]
    assert np.allclose(pts[inner, 2], z0, atol=1e-3 * grid.spacing[2])
    assert check_interfaces(m) == []


def three_sectors(n=25):
    grid = cube_grid(n)
    x, y, z = coords(grid)
    r = np.sqrt(x * x + y * y)
    w = np.clip(0.5 + (0.7 - r) / 0.2, 0, 1) * np.clip(0.5 + (0.6 - np.abs(z)) / 0.2, 0, 1)
    th = np.arctan2(y, x)
    fields = [w * (1 + np.cos(th - a)) for a in (0.3, 0.3 + 2 * np.pi / 3, 0.3 + 4 * np.pi / 3)]
    return grid, mesh_of(fields, grid, 1.5)  # sum D = 3 w: surface where w = 1/2


def test_three_fluid_junction_line():
    grid, m = three_sectors()
    dx = grid.spacing[0]
    assert m.pairs() == [(1, 2), (1, 3), (2, 3), (1, 0), (2, 0), (3, 0)]
    assert check_interfaces(m) == []
    triple = np.all(m.point_labels[:, :3] == [1, 2, 3], axis=1) & (m.point_kind == 3)
    assert triple.sum() > 10
    p = m.points[triple]
    assert np.max(np.hypot(p[:, 0], p[:, 1])) < dx  # the junction is the z axis
    assert np.ptp(p[:, 2]) > 1.0
    # each fluid-fluid interface is a half-plane at the mid angle between two sectors
    for (a, b), mid in (
        ((1, 2), 0.3 + np.pi / 3),
        ((2, 3), 0.3 + np.pi),
        ((1, 3), 0.3 - np.pi / 3),
    ):
        pts, tris, _ = m.pair_mesh((a, b))
        rr = np.hypot(pts[:, 0], pts[:, 1])
        far = (rr > 3 * dx) & (rr < 0.55) & (np.abs(pts[:, 2]) < 0.45)  # where w = 1
        assert far.sum() > 50
        ang = np.arctan2(pts[far, 1], pts[far, 0])
        dev = np.angle(np.exp(1j * (ang - mid)))
        assert np.max(np.abs(dev)) < np.radians(3)
        # it spans the disc's radius and height, up to the free surface
        assert np.max(rr) > 0.64 and np.ptp(pts[:, 2]) > 1.1
    # the three fluid-fluid interfaces meet along the same vertices
    v12 = set(m.pair_mesh((1, 2))[2])
    v13 = set(m.pair_mesh((1, 3))[2])
    v23 = set(m.pair_mesh((2, 3))[2])
    assert v12 & v13 == v12 & v23 == v13 & v23 >= set(np.nonzero(triple)[0])


def test_four_fluids_meeting_at_a_point():
    grid = cube_grid(29)
    x, y, z = coords(grid)
    c = np.array([0.05, -0.03, 0.02])
    dirs = np.array([[1, 1, 1], [1, -1, -1], [-1, 1, -1], [-1, -1, 1]]) / np.sqrt(3)
    r = np.sqrt(x * x + y * y + z * z)
    w = np.clip(0.5 + (0.75 - r) / 0.2, 0, 1)
    fields = [w * (1 + (d[0] * (x - c[0]) + d[1] * (y - c[1]) + d[2] * (z - c[2]))) for d in dirs]
    m = mesh_of(fields, grid, 2.0)
    assert len(m.pairs()) == 10
    assert check_interfaces(m) == []
    quad = np.all(m.point_labels == [1, 2, 3, 4], axis=1)
    assert quad.sum() >= 1 and np.all(m.point_kind[quad] == 4)
    assert np.max(np.linalg.norm(m.points[quad] - c, axis=1)) < 1.5 * grid.spacing[0]
    # four junction curves (one per triple of fluids) leave the four-label points
    jn = m.junctions[np.isin(m.junctions, np.nonzero(quad)[0]).any(axis=1)]
    other = np.where(np.isin(jn[:, 0], np.nonzero(quad)[0]), jn[:, 1], jn[:, 0])
    triples = {tuple(m.point_labels[o, :3]) for o in other if m.point_kind[o] == 3}
    assert triples == {(1, 2, 3), (1, 2, 4), (1, 3, 4), (2, 3, 4)}
    # smoothing keeps four-label points fixed and all interfaces attached
    before = m.points[quad].copy()
    smooth(m, 5, mode="taubin")
    assert np.array_equal(m.points[quad], before)
    assert check_interfaces(m) == []


def test_two_d_circle_and_triple_point():
    grid = cube_grid(41, dims=2)
    x, y = coords(grid)
    r = np.hypot(x, y)
    m = mesh_of([2.0 - r / R], grid, 1.0)
    assert check_interfaces(m) == []
    lines = polylines(m.points.shape[0], m.cells)
    assert len(lines) == 1 and lines[0][0] == lines[0][-1]  # one closed curve
    p = m.points[lines[0]]
    length = np.sum(np.linalg.norm(np.diff(p, axis=0), axis=1))
    area = 0.5 * np.sum(p[:-1, 0] * p[1:, 1] - p[1:, 0] * p[:-1, 1])
    assert length == pytest.approx(2 * np.pi * R, rel=0.01)
    assert area == pytest.approx(np.pi * R**2, rel=0.01)  # > 0: fluid on the left
    # three sectors in a disc: triple points shared by exactly three curves
    th = np.arctan2(y, x)
    w = np.clip(0.5 + (0.7 - r) / 0.2, 0, 1)
    fields = [w * (1 + np.cos(th - a)) for a in (0.2, 0.2 + 2 * np.pi / 3, 0.2 + 4 * np.pi / 3)]
    m = mesh_of(fields, grid, 1.5)
    assert check_interfaces(m) == []
    centre = np.all(m.point_labels[:, :3] == [1, 2, 3], axis=1)
    assert centre.sum() >= 1
    assert np.max(np.linalg.norm(m.points[centre], axis=1)) < grid.spacing[0]
    for pair in m.pairs():
        segs = m.cells[m.pair_keys() == pair[0] * 256 + pair[1]]
        for line in polylines(m.points.shape[0], segs):
            closed = line[0] == line[-1]
            ends = m.point_kind[[line[0], line[-1]]]
            assert closed or np.all(ends == 3)  # open curves end on triple points
    smooth(m, 5, mode="taubin")
    assert np.linalg.norm(m.points[centre], axis=1).max() < grid.spacing[0]
    assert check_interfaces(m) == []
