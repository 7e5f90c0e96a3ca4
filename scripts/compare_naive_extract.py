"""mfsim's interfaces against the naive way (marching cubes once per fluid) and VTK SurfaceNets3D.

    python scripts/compare_naive_extract.py [--cells 128] [--particles-spacing 0.01]
        [--frame-file out.h5 [--frame K] [--spacing DX]] [--json PATH]

On one three-fluid frame (the synthetic frame of ``bench_extract.py``, and optionally frame K of
a ``mfsim run`` file) the same densities (eq. (9)) and vertex labels (eqs. (10)-(11)) feed:

* mfsim: ``extract_interfaces`` (tetrahedral split, one shared point set) and
  ``check_interfaces`` (closed per fluid, junctions shared exactly);
* naive, density: scikit-image ``marching_cubes`` once per fluid on that fluid's own density
  D_f at the free-surface threshold -- what running a single-fluid surfacer per fluid does;
* naive, labels: ``marching_cubes`` once per fluid on its indicator (label == f) at 0.5, i.e.
  on exactly mfsim's labels;
* VTK ``vtkSurfaceNets3D`` on mfsim's label grid (triangles; with and without its smoothing).

Every method yields one closed-or-not surface per fluid (for mfsim and SurfaceNets: the union of
the fluid's interfaces). Measured per method, summed over fluids:

* open / non-manifold edges: edges on one face / on more than two faces of a fluid's surface;
* gap and overlap: sample points (one per grid cell, at an irrational offset) inside the liquid
  and at least 2 cells from empty space, i.e. where some fluid must be; each point is tested
  against every fluid's surface (ray parity along z): "gap" = inside no fluid, "overlap" = inside
  two or more, as a share of those points and in cell volumes;
* unmatched vertices: vertices of a fluid's surface inside that liquid core with no vertex of
  another fluid's surface at distance < 1e-9 cells (for surfaces that are shared, every one is
  matched), and the largest such distance in cells.

scikit-image, scipy and VTK are optional (``pip install mfsim[compare]``): a method whose
package is missing is skipped with a message. Times are one thread, best of ``--repeat``, as
wall and process CPU seconds (the CPU time is what other processes on a shared machine inflate
least); marching cubes is the sum over the fluids.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numba
import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from bench_extract import three_fluid_frame  # noqa: E402

from mfsim.extract.density import Grid, make_grid, sample_density  # noqa: E402
from mfsim.extract.labels import auto_threshold, label_vertices  # noqa: E402
from mfsim.extract.mesh import check_interfaces, extract_interfaces  # noqa: E402

#: Sample offset inside a cell, in cells; irrational-ish so no ray meets a vertex or an edge.
SAMPLE_OFFSET = np.array([0.3719, 0.6137, 0.5281])


# ---------------------------------------------------------------------------------------------
# Point-in-surface by ray parity along +z
# ---------------------------------------------------------------------------------------------


@numba.njit(cache=True)
def column_crossings(verts, faces, x0, y0, dx, dy, ncx, ncy, out_col, out_z, fill):
    """Crossings of the vertical lines x = x0 + i dx, y = y0 + j dy with the triangles.

    First call with fill=False returns the count; then with arrays of that size and fill=True.
    out_col: i * ncy + j; out_z: height of the crossing.
    """
    n = 0
    for t in range(faces.shape[0]):
        a = faces[t, 0]
        b = faces[t, 1]
        c = faces[t, 2]
        ax, ay, az = verts[a, 0], verts[a, 1], verts[a, 2]
        bx, by, bz = verts[b, 0], verts[b, 1], verts[b, 2]
        cx, cy, cz = verts[c, 0], verts[c, 1], verts[c, 2]
        det = (bx - ax) * (cy - ay) - (cx - ax) * (by - ay)
        if det == 0.0:
            continue
        i0 = max(0, int(np.ceil((min(ax, bx, cx) - x0) / dx)))
        i1 = min(ncx - 1, int(np.floor((max(ax, bx, cx) - x0) / dx)))
        j0 = max(0, int(np.ceil((min(ay, by, cy) - y0) / dy)))
        j1 = min(ncy - 1, int(np.floor((max(ay, by, cy) - y0) / dy)))
        for i in range(i0, i1 + 1):
            px = x0 + i * dx
            for j in range(j0, j1 + 1):
                py = y0 + j * dy
                u = ((px - ax) * (cy - ay) - (cx - ax) * (py - ay)) / det
                v = ((bx - ax) * (py - ay) - (px - ax) * (by - ay)) / det
                if u < 0.0 or v < 0.0 or u + v > 1.0:
                    continue
                if fill:
                    out_col[n] = i * ncy + j
                    out_z[n] = az + u * (bz - az) + v * (cz - az)
                n += 1
    return n


def inside(verts, faces, grid: Grid, cells_mask):
    """(M,) bool: which sample points (of the cells in cells_mask) lie inside the surface."""
    o = grid.origin + SAMPLE_OFFSET * grid.spacing
    ncx, ncy, ncz = (n - 1 for n in grid.shape)
    v = np.ascontiguousarray(verts, np.float64)
    f = np.ascontiguousarray(faces, np.int64)
    args = (v, f, o[0], o[1], grid.spacing[0], grid.spacing[1], ncx, ncy)
    n = column_crossings(*args, np.zeros(0, np.int64), np.zeros(0), False)
    col = np.empty(n, np.int64)
    z = np.empty(n)
    column_crossings(*args, col, z, True)
    span = grid.spacing[2] * grid.shape[2] + 1.0
    keys = np.sort(col * span + (z - grid.origin[2]))
    ii, jj, kk = np.nonzero(cells_mask)
    qcol = ii * ncy + jj
    qz = o[2] + kk * grid.spacing[2] - grid.origin[2]
    below = np.searchsorted(keys, qcol * span + qz) - np.searchsorted(keys, qcol * span)
    return (below & 1).astype(bool)


# ---------------------------------------------------------------------------------------------
# Metrics
# ---------------------------------------------------------------------------------------------


def edge_defects(faces):
    """(open edges, non-manifold edges) of a triangle set: edges on 1 face / on > 2 faces."""
    if faces.shape[0] == 0:
        return 0, 0
    e = np.concatenate([faces[:, [0, 1]], faces[:, [1, 2]], faces[:, [2, 0]]]).astype(np.int64)
    e.sort(axis=1)
    _, counts = np.unique(e[:, 0] * (int(e.max()) + 1) + e[:, 1], return_counts=True)
    return int(np.sum(counts == 1)), int(np.sum(counts > 2))


def liquid_core(labels, radius=2):
    """(cells) bool: cells whose vertices within ``radius`` cells are all liquid (label > 0)."""
    from scipy.ndimage import binary_erosion

    liquid = labels > 0
    core = binary_erosion(liquid, structure=np.ones((2 * radius + 1,) * 3, bool))
    return core[:-1, :-1, :-1]


def measure(surfaces, grid: Grid, labels, core_cells):
    """Metrics of per-fluid surfaces [(verts (m, 3), faces (t, 3)), ...] (see module doc)."""
    from scipy.spatial import cKDTree

    n_core = int(core_cells.sum())
    claims = np.zeros(n_core, np.int64)
    opened = nonman = 0
    per_fluid = []
    for verts, faces in surfaces:
        o, nm = edge_defects(faces)
        opened += o
        nonman += nm
        claims += inside(verts, faces, grid, core_cells)
        per_fluid.append(dict(triangles=int(faces.shape[0]), open_edges=o, nonmanifold_edges=nm))
    cell = float(np.min(grid.spacing))
    # vertices of each surface (only those used by its faces) inside the liquid core
    unmatched = 0
    tested = 0
    worst = 0.0
    used = [verts[np.unique(faces)] if faces.size else verts[:0] for verts, faces in surfaces]
    for f, pts in enumerate(used):
        idx = np.floor((pts - grid.origin) / grid.spacing).astype(np.int64)
        idx = np.clip(idx, 0, np.array(core_cells.shape) - 1)
        sel = pts[core_cells[idx[:, 0], idx[:, 1], idx[:, 2]]]
        others = [u for g, u in enumerate(used) if g != f and u.shape[0]]
        if sel.shape[0] == 0 or not others:
            continue
        d, _ = cKDTree(np.concatenate(others)).query(sel)
        d = d / cell
        tested += sel.shape[0]
        unmatched += int(np.sum(d > 1e-9))
        worst = max(worst, float(d.max()))
    vol = float(np.prod(grid.spacing))
    gap = int(np.sum(claims == 0))
    over = int(np.sum(claims >= 2))
    return dict(
        triangles=sum(p["triangles"] for p in per_fluid),
        open_edges=opened,
        nonmanifold_edges=nonman,
        core_samples=n_core,
        gap_share=gap / max(n_core, 1),
        overlap_share=over / max(n_core, 1),
        gap_volume=gap * vol,
        overlap_volume=over * vol,
        core_vertices=tested,
        unmatched_vertices=unmatched,
        max_vertex_gap_cells=worst,
        per_fluid=per_fluid,
    )


def best_time(fn, repeat):
    """(result, (best wall seconds, best process CPU seconds)) of ``repeat`` calls."""
    out = None
    wall = cpu = float("inf")
    for _ in range(repeat):
        out = None
        t0, c0 = time.perf_counter(), time.process_time()
        out = fn()
        wall = min(wall, time.perf_counter() - t0)
        cpu = min(cpu, time.process_time() - c0)
    return out, np.array([wall, cpu])


# ---------------------------------------------------------------------------------------------
# The methods
# ---------------------------------------------------------------------------------------------


def run_mfsim(dens, labels, grid, thr, nf, repeat):
    extract_interfaces(dens, labels, grid, thr)  # compile
    m, secs = best_time(lambda: extract_interfaces(dens, labels, grid, thr), repeat)
    surfaces = []
    for f in range(1, nf + 1):
        first = m.cell_pair[:, 0] == f
        second = m.cell_pair[:, 1] == f
        faces = np.concatenate([m.cells[first], m.cells[second][:, ::-1]])
        surfaces.append((m.points, faces))
    return (
        surfaces,
        secs,
        dict(check_interfaces=check_interfaces(m) or "no problems", total_triangles=m.n_cells),
    )


def run_marching_cubes(fields, level, grid, repeat):
    from skimage.measure import marching_cubes

    surfaces = []
    secs = np.zeros(2)
    for field in fields:
        (v, f, _, _), s = best_time(
            lambda: marching_cubes(field, level=level, spacing=tuple(grid.spacing)), repeat
        )
        secs += s
        surfaces.append((v.astype(np.float64) + grid.origin, f.astype(np.int64)))
    return surfaces, secs


def run_surface_nets(labels, grid, nf, smoothing, repeat):
    import vtk
    from vtk.util.numpy_support import numpy_to_vtk, vtk_to_numpy

    img = vtk.vtkImageData()
    img.SetDimensions(*labels.shape)
    img.SetSpacing(*grid.spacing)
    img.SetOrigin(*grid.origin)
    arr = numpy_to_vtk(np.ascontiguousarray(labels.ravel(order="F")), deep=1)
    arr.SetName("labels")
    img.GetPointData().SetScalars(arr)

    def go():
        sn = vtk.vtkSurfaceNets3D()
        sn.SetInputData(img)
        sn.SetOutputMeshTypeToTriangles()
        sn.GenerateLabels(nf, 1, nf)
        sn.SetSmoothing(smoothing)
        sn.Update()
        return sn.GetOutput()

    out, secs = best_time(go, repeat)
    pts = vtk_to_numpy(out.GetPoints().GetData()).astype(np.float64)
    faces = vtk_to_numpy(out.GetPolys().GetConnectivityArray()).reshape(-1, 3).astype(np.int64)
    bl = vtk_to_numpy(out.GetCellData().GetArray("BoundaryLabels"))
    surfaces = [(pts, faces[np.any(bl == f, axis=1)]) for f in range(1, nf + 1)]
    return surfaces, secs, int(faces.shape[0])


def compare(name, dens, labels, grid, thr, repeat):
    nf = dens.shape[-1]
    core = liquid_core(labels)
    rows = []
    surfaces, secs, extra = run_mfsim(dens, labels, grid, thr, nf, repeat)
    rows.append(
        dict(
            method="mfsim (Kuhn tetrahedra, shared points)",
            mesh_s=secs,
            **measure(surfaces, grid, labels, core),
            **extra,
        )
    )
    try:
        import skimage  # noqa: F401
    except ImportError:
        print(
            "scikit-image not installed: naive marching cubes skipped (pip install scikit-image)"
        )
    else:
        s, secs = run_marching_cubes([dens[..., f] for f in range(nf)], thr, grid, repeat)
        rows.append(
            dict(
                method="naive: marching cubes per fluid on D_f",
                mesh_s=secs,
                **measure(s, grid, labels, core),
            )
        )
        ind = [(labels == f + 1).astype(np.float32) for f in range(nf)]
        s, secs = run_marching_cubes(ind, 0.5, grid, repeat)
        rows.append(
            dict(
                method="naive: marching cubes per fluid on label == f",
                mesh_s=secs,
                **measure(s, grid, labels, core),
            )
        )
    try:
        import vtk  # noqa: F401
    except ImportError:
        print("vtk not installed: vtkSurfaceNets3D skipped (pip install vtk)")
    else:
        for smoothing in (True, False):
            s, secs, ntri = run_surface_nets(labels, grid, nf, smoothing, repeat)
            rows.append(
                dict(
                    method=f"VTK SurfaceNets3D (smoothing {'on' if smoothing else 'off'})",
                    mesh_s=secs,
                    total_triangles=ntri,
                    **measure(s, grid, labels, core),
                )
            )
    for r in rows:
        r.setdefault("total_triangles", r["triangles"])
        r["mesh_s"] = [float(x) for x in r["mesh_s"]]  # wall, CPU
    return dict(frame=name, cells=[n - 1 for n in grid.shape], threshold=thr, methods=rows)


def print_table(result):
    c = result["cells"]
    print(
        f"\n### {result['frame']} ({c[0]}x{c[1]}x{c[2]} cells, "
        f"{result['methods'][0]['core_samples']} liquid-core samples)\n"
    )
    head = (
        "method",
        "triangles",
        "mesh s (wall / CPU)",
        "open edges",
        "non-manifold edges",
        "gap",
        "overlap",
        "unmatched core vertices",
        "max vertex gap (cells)",
    )
    print("| " + " | ".join(head) + " |")
    print("|" + "|".join("---" for _ in head) + "|")
    for r in result["methods"]:
        cells = [
            r["method"],
            f"{r['total_triangles']:,}",
            f"{r['mesh_s'][0]:.3f} / {r['mesh_s'][1]:.3f}",
            f"{r['open_edges']:,}",
            f"{r['nonmanifold_edges']:,}",
            f"{r['gap_share']:.3%}",
            f"{r['overlap_share']:.3%}",
            f"{r['unmatched_vertices']:,} / {r['core_vertices']:,}",
            f"{r['max_vertex_gap_cells']:.3f}",
        ]
        print("| " + " | ".join(cells) + " |")
    chk = result["methods"][0]["check_interfaces"]
    print(f"\nmfsim check_interfaces: {chk if isinstance(chk, str) else '; '.join(chk)}")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--cells", type=int, default=128, help="cells on each axis (synthetic)")
    ap.add_argument("--particles-spacing", type=float, default=0.01)
    ap.add_argument("--frame-file", default=None, help="also compare on a mfsim run file")
    ap.add_argument("--frame", type=int, default=-1, help="frame of --frame-file (default last)")
    ap.add_argument(
        "--spacing",
        type=float,
        default=None,
        help="grid spacing for --frame-file (default kernel radius / 4)",
    )
    ap.add_argument("--repeat", type=int, default=3, help="timing: best of this many")
    ap.add_argument("--json", default=None)
    args = ap.parse_args()
    numba.set_num_threads(1)  # the meshing runs in parallel: time every method on one thread
    try:
        import scipy  # noqa: F401
    except ImportError:
        sys.exit("scipy is needed for the gap measurements (pip install scipy)")

    results = []
    s = args.particles_spacing
    h = 2 * s
    pos, lab = three_fluid_frame(s)
    grid = make_grid(np.zeros(3), np.ones(3), h, resolution=[args.cells] * 3)
    dens = sample_density(pos.astype(np.float32), lab, 3, h, grid)
    thr = auto_threshold(dens)
    results.append(
        compare(
            f"synthetic three-fluid frame ({pos.shape[0]:,} particles)",
            dens,
            label_vertices(dens, thr),
            grid,
            thr,
            args.repeat,
        )
    )
    del dens
    if args.frame_file:
        from mfsim.io.hdf5 import open_run

        with open_run(args.frame_file) as run:
            if run.dimensions != 3:
                sys.exit(f"{args.frame_file}: a 3D run is needed")
            k = args.frame if args.frame >= 0 else run.n_frames - 1
            fr = run.frame(k)
            hh = run.kernel_radius
            grid = make_grid(run.domain_min, run.domain_max, hh, spacing=args.spacing or hh / 4)
            nf = len(run.fluid_names)
            dens = sample_density(fr.positions, fr.labels, nf, hh, grid)
            thr = auto_threshold(dens)
            results.append(
                compare(
                    f"{Path(args.frame_file).name} frame {k} "
                    f"({fr.positions.shape[0]:,} particles)",
                    dens,
                    label_vertices(dens, thr),
                    grid,
                    thr,
                    args.repeat,
                )
            )
    for r in results:
        print_table(r)
    if args.json:
        Path(args.json).write_text(json.dumps(results, indent=2, default=str))


if __name__ == "__main__":
    main()
