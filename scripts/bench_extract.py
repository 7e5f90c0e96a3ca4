"""Seconds per frame of ``mfsim extract``, stage by stage, beside splashsurf and VTK SurfaceNets3D.

    python scripts/bench_extract.py --frames-dir DIR [--sizes 100k,723k,1M] [--threads 1,2]
        [--rounds 3] [--mesh-cells 256] [--no-peers] [--json PATH]

Frames: synthetic settled layers (``three_fluid_frame``: a unit box, three stacked fluids with
wavy interfaces and a wavy free surface, ~300 drops and bubbles of every fluid inside the
others and in the air, particles on a jittered lattice of spacing s, kernel radius h = 2 s),
with s chosen for each requested particle count (s = 0.01 gives 723,087 particles). They are
generated once into ``--frames-dir`` (``frame_<size>.npz``) and the meshes are written there
too (``out_<size>/``, overwritten every round).

Per frame and thread count, the stages of one ``mfsim extract`` frame at grid spacing h/4
(``extract_frame`` with the command's defaults: automatic threshold, 3 relaxation iterations),
then the OBJ and VTU file of every interface through the command's own writer: density
(eq. (9)), labels (threshold and eqs. (10)-(11)), mesh, relax, write (the split of the shared
point set into one mesh per interface and the files), frame (their sum), the process CPU time
of the frame (cpu/wall near the thread count means the cores were ours) and the peak resident
memory of the stages. As in the command, the process keeps the memory it frees
(``keep_freed_memory``), so its resident memory only grows: the peak shown is the first
round's (frames in the order given, smallest first by default). With ``pysplashsurf`` installed (``pip install mfsim[compare]``),
splashsurf's ``reconstruct_surface`` once per fluid on the same particles (same kernel support
h, cube size h/4, iso-surface threshold 0.6; no post-processing), and the ratio of its time to
mfsim's whole frame and to mfsim's density + labels + mesh. pysplashsurf 0.14 takes
``smoothing_length`` and ``cube_size`` in multiples of the particle radius (s / 2), despite its
docstring: 2 and 1 here.

Then the meshing alone at ``--mesh-cells`` cells per axis on the labels of the 723k-type frame:
mfsim's ``extract_interfaces`` against VTK's ``vtkSurfaceNets3D`` (triangles, its smoothing off),
both with the open edges of every fluid's surface (0 = watertight). VTK's wheels run
sequentially unless ``VTK_SMP_BACKEND_IN_USE=STDThread`` is set before the process starts, so
the peers run in worker processes started with it (and ``RAYON_NUM_THREADS`` for splashsurf).

Rounds are interleaved (every frame, thread count and method once per round) and the tables
show medians over the rounds (with the range of the totals), so a load change on a shared
machine hits all methods alike. On a machine shared with other jobs the wall time of two
threads says little (the second core may not be free); the CPU seconds of each method's
busiest thread, also shown, are what its wall time would be with a core per thread.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

N_AT_001 = 723087  # particles of three_fluid_frame(0.01)
SPLASH_SMOOTHING_LENGTH = 2.0  # x particle radius s/2: compact support 2 x 2 x s/2 = h
SPLASH_CUBE_SIZE = 1.0  # x particle radius: s/2 = h/4
SPLASH_ISO = 0.6


def three_fluid_frame(s: float, seed: int = 0):
    """Positions (n, 3) and 0-based labels (n,) of the synthetic frame."""
    rng = np.random.default_rng(seed)
    ax = np.arange(s / 2, 1.0, s)
    x = np.stack(np.meshgrid(ax, ax, ax, indexing="ij"), axis=-1).reshape(-1, 3)
    x = x + rng.uniform(-0.1 * s, 0.1 * s, x.shape)

    def wave(p, a, k):
        return a * np.sin(k * 2 * np.pi * p[:, 0]) * np.cos(k * 2 * np.pi * p[:, 1])

    surface = 0.7 + wave(x, 0.04, 2)
    keep = x[:, 2] < surface
    lab = np.where(
        x[:, 2] < 0.25 + wave(x, 0.03, 3), 0, np.where(x[:, 2] < 0.5 + wave(x, 0.03, 1), 1, 2)
    )
    for _ in range(300):
        c = rng.uniform(0.05, 0.95, 3)
        r = rng.uniform(0.02, 0.07)
        f = rng.integers(0, 3)
        inside = np.linalg.norm(x - c, axis=1) < r
        lab[inside] = f
        keep |= inside & (c[2] > 0.75)  # drops in the air
    return x[keep], lab[keep]


def parse_size(text: str) -> int:
    t = text.strip().lower()
    mult = 1_000_000 if t.endswith("m") else 1000 if t.endswith("k") else 1
    n = float(t.rstrip("mk")) * mult
    return N_AT_001 if t == "723k" else int(n)


def frame_file(folder: Path, size: str) -> Path:
    """The frame of ``size`` particles in folder, generated on first use."""
    path = folder / f"frame_{size}.npz"
    if not path.exists():
        s = 0.01 * (N_AT_001 / parse_size(size)) ** (1 / 3)
        pos, lab = three_fluid_frame(s)
        np.savez(
            path, positions=pos.astype(np.float32), labels=lab.astype(np.uint8), h=2 * s, spacing=s
        )
    return path


def load(path: Path):
    d = np.load(path)
    return d["positions"], d["labels"], float(d["h"]), float(d["spacing"])


# ---------------------------------------------------------------------------------------------
# mfsim
# ---------------------------------------------------------------------------------------------


def thread_cpu() -> dict:
    """CPU seconds of each thread of this process, by thread id: from ``schedstat`` (time on
    the CPU, nanoseconds), else from ``stat`` (user + system, clock ticks); {} where /proc is
    missing."""
    out = {}
    tick = os.sysconf("SC_CLK_TCK")
    try:
        tids = os.listdir("/proc/self/task")
    except OSError:
        return out
    for tid in tids:
        try:
            with open(f"/proc/self/task/{tid}/schedstat") as f:
                out[tid] = int(f.read().split()[0]) * 1e-9
            continue
        except (OSError, ValueError, IndexError):
            pass
        try:
            with open(f"/proc/self/task/{tid}/stat") as f:
                fields = f.read().rsplit(")", 1)[1].split()
        except OSError:
            continue
        out[tid] = (int(fields[11]) + int(fields[12])) / tick
    return out


def busiest(before: dict, after: dict) -> float:
    """CPU seconds of the busiest thread between two ``thread_cpu`` readings."""
    return max((after[k] - before.get(k, 0.0) for k in after), default=0.0)


def resident_memory() -> int:
    """Resident bytes of this process now (VmRSS), 0 where /proc is missing."""
    try:
        with open("/proc/self/status") as f:
            for line in f:
                if line.startswith("VmRSS:"):
                    return int(line.split()[1]) * 1024
    except OSError:
        pass
    return 0


def run_mfsim(pos, lab, h, out: Path, threads: int) -> dict:
    """One frame as ``mfsim extract --format obj,vtu`` does it; seconds and peak bytes."""
    import numba

    from mfsim.extract.batch import write_pair
    from mfsim.extract.density import make_grid
    from mfsim.extract.pipeline import (
        extract_frame,
        material_name,
        pair_name,
        peak_memory,
        reset_peak_memory,
    )
    from mfsim.jit import start_threads

    start_threads("passive")  # as `mfsim extract` starts numba's threads
    numba.set_num_threads(threads)
    names = ["heavy", "mid", "light"]
    grid = make_grid(np.zeros(3), np.ones(3), h, spacing=h / 4)
    out.mkdir(parents=True, exist_ok=True)
    c0, th0 = time.process_time(), thread_cpu()
    res = extract_frame(pos, lab, 3, h, grid)
    t0 = time.perf_counter()
    reset_peak_memory()
    for pair in res.interfaces.pairs():
        nm = pair_name(pair, names, "air")
        write_pair(
            out,
            f"0000_{nm}",
            ["obj", "vtu"],
            res.interfaces,
            pair,
            nm,
            material_name(pair[0], names, "air"),
        )
    write = time.perf_counter() - t0
    cpu = time.process_time() - c0
    th = busiest(th0, thread_cpu())
    tm = res.timings
    row = dict(
        density=tm["density"],
        labels=tm["labels"],
        mesh=tm["mesh"],
        relax=tm["smooth"],
        write=write,
    )
    row["frame"] = sum(row.values())
    row["cpu"] = cpu
    row["busiest"] = th
    row["peak_mb"] = max(max(res.memory.values()), peak_memory()) / 2**20
    row["triangles"] = res.interfaces.n_cells
    row["cells"] = "x".join(str(c) for c in grid.cells)
    return row


def mfsim_mesh(dens, labels, grid, thr, threads: int) -> dict:
    import numba

    from mfsim.extract.mesh import extract_interfaces
    from mfsim.jit import start_threads

    start_threads("passive")  # as `mfsim extract` starts numba's threads
    numba.set_num_threads(threads)
    c0, t0, th0 = time.process_time(), time.perf_counter(), thread_cpu()
    m = extract_interfaces(dens, labels, grid, thr)
    wall, cpu = time.perf_counter() - t0, time.process_time() - c0
    return dict(wall=wall, cpu=cpu, busiest=busiest(th0, thread_cpu()), triangles=m.n_cells, m=m)


def open_edges(faces: np.ndarray) -> int:
    """Edges on exactly one face of a triangle set (0 for a closed surface)."""
    if faces.shape[0] == 0:
        return 0
    e = np.concatenate([faces[:, [0, 1]], faces[:, [1, 2]], faces[:, [2, 0]]]).astype(np.int64)
    e.sort(axis=1)
    _, counts = np.unique(e[:, 0] * (int(e.max()) + 1) + e[:, 1], return_counts=True)
    return int(np.sum(counts == 1))


def mfsim_open_edges(m, nf: int) -> int:
    total = 0
    for f in range(1, nf + 1):
        first = m.cell_pair[:, 0] == f
        second = m.cell_pair[:, 1] == f
        total += open_edges(np.concatenate([m.cells[first], m.cells[second][:, ::-1]]))
    return total


# ---------------------------------------------------------------------------------------------
# Peers, each in a worker process (environment set before it starts)
# ---------------------------------------------------------------------------------------------


def worker_splashsurf(path: Path, threads: int) -> dict:
    import pysplashsurf

    pos, lab, h, s = load(path)
    t0, c0, th0 = time.perf_counter(), time.process_time(), thread_cpu()
    tris = 0
    for f in np.unique(lab):
        x = np.ascontiguousarray(pos[lab == f], np.float64)
        rec = pysplashsurf.reconstruct_surface(
            x,
            particle_radius=s / 2,
            smoothing_length=SPLASH_SMOOTHING_LENGTH,
            cube_size=SPLASH_CUBE_SIZE,
            iso_surface_threshold=SPLASH_ISO,
            multi_threading=threads > 1,
        )
        tris += rec.mesh.triangles.shape[0]
    import resource

    return dict(
        wall=time.perf_counter() - t0,
        cpu=time.process_time() - c0,
        busiest=busiest(th0, thread_cpu()),
        triangles=tris,
        peak_mb=resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024,
    )


def worker_surfacenets(path: Path, threads: int) -> dict:
    import vtk
    from vtk.util.numpy_support import numpy_to_vtk, vtk_to_numpy

    vtk.vtkSMPTools.Initialize(threads)
    d = np.load(path)
    labels, origin, spacing = d["labels"], d["origin"], d["spacing"]
    nf = int(labels.max())
    img = vtk.vtkImageData()
    img.SetDimensions(*labels.shape)
    img.SetSpacing(*spacing)
    img.SetOrigin(*origin)
    arr = numpy_to_vtk(np.ascontiguousarray(labels.ravel(order="F")), deep=1)
    arr.SetName("labels")
    img.GetPointData().SetScalars(arr)
    sn = vtk.vtkSurfaceNets3D()
    sn.SetInputData(img)
    sn.SetOutputMeshTypeToTriangles()
    sn.GenerateLabels(nf, 1, nf)
    sn.SetSmoothing(False)
    t0, c0, th0 = time.perf_counter(), time.process_time(), thread_cpu()
    sn.Update()
    wall, cpu = time.perf_counter() - t0, time.process_time() - c0
    th = busiest(th0, thread_cpu())
    out = sn.GetOutput()
    faces = vtk_to_numpy(out.GetPolys().GetConnectivityArray()).reshape(-1, 3).astype(np.int64)
    bl = vtk_to_numpy(out.GetCellData().GetArray("BoundaryLabels"))
    opened = sum(open_edges(faces[np.any(bl == f, axis=1)]) for f in range(1, nf + 1))
    return dict(
        wall=wall,
        cpu=cpu,
        busiest=th,
        triangles=int(faces.shape[0]),
        open_edges=opened,
        backend=vtk.vtkSMPTools.GetBackend(),
        threads=vtk.vtkSMPTools.GetEstimatedNumberOfThreads(),
    )


def run_worker(kind: str, path: Path, threads: int) -> dict | None:
    env = dict(os.environ, VTK_SMP_BACKEND_IN_USE="STDThread", RAYON_NUM_THREADS=str(threads))
    r = subprocess.run(
        [
            sys.executable,
            __file__,
            "--worker",
            kind,
            "--worker-file",
            str(path),
            "--threads",
            str(threads),
        ],
        env=env,
        capture_output=True,
        text=True,
    )
    if r.returncode != 0:
        print(f"{kind} worker failed: {r.stderr.strip().splitlines()[-1:]}", file=sys.stderr)
        return None
    return json.loads(r.stdout.strip().splitlines()[-1])


# ---------------------------------------------------------------------------------------------
# Main
# ---------------------------------------------------------------------------------------------


def med(rows: list[dict], key: str) -> float:
    return statistics.median(r[key] for r in rows)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--frames-dir", type=Path, help="folder for the frames and the meshes")
    ap.add_argument("--sizes", default="100k,723k,1M", help="particle counts of the frames")
    ap.add_argument("--threads", default="1,2", help="thread counts to run")
    ap.add_argument("--rounds", type=int, default=3, help="interleaved rounds (medians shown)")
    ap.add_argument(
        "--mesh-cells",
        type=int,
        default=256,
        help="cells per axis of the meshing comparison (0: skip it)",
    )
    ap.add_argument("--no-peers", action="store_true", help="mfsim only")
    ap.add_argument("--json", type=Path, default=None)
    ap.add_argument("--worker", choices=["splashsurf", "surfacenets"], help=argparse.SUPPRESS)
    ap.add_argument("--worker-file", type=Path, help=argparse.SUPPRESS)
    args = ap.parse_args()
    threads = [int(t) for t in args.threads.split(",")]
    if args.worker:
        fn = worker_splashsurf if args.worker == "splashsurf" else worker_surfacenets
        print(json.dumps(fn(args.worker_file, threads[0])))
        return
    if args.frames_dir is None:
        ap.error("--frames-dir is required")
    args.frames_dir.mkdir(parents=True, exist_ok=True)
    import numba

    from mfsim.memory import keep_freed_memory

    keep_freed_memory()  # as mfsim extract does

    from mfsim.extract.density import make_grid, sample_density
    from mfsim.extract.labels import auto_threshold, label_vertices

    sizes = [s.strip() for s in args.sizes.split(",") if s.strip()]
    paths = {s: frame_file(args.frames_dir, s) for s in sizes}
    frames = {s: load(p) for s, p in paths.items()}
    peers = {}
    if not args.no_peers:
        for name, mod in (("splashsurf", "pysplashsurf"), ("surfacenets", "vtk")):
            try:
                __import__(mod)
                peers[name] = True
            except ImportError:
                print(f"{mod} not installed: {name} skipped (pip install mfsim[compare])")
    # warm-up: compile every kernel once
    p, l, h, _ = frames[sizes[0]]
    for t in sorted(set(threads)):
        run_mfsim(p[:20000], l[:20000], h, args.frames_dir / "warmup", t)
    baseline_mb = resident_memory() / 2**20
    rows: dict = {}
    for rnd in range(args.rounds):
        for size in sizes:
            pos, lab, h, _ = frames[size]
            for t in threads:
                r = run_mfsim(pos, lab, h, args.frames_dir / f"out_{size}", t)
                rows.setdefault((size, t, "mfsim"), []).append(r)
                if "splashsurf" in peers:
                    w = run_worker("splashsurf", paths[size], t)
                    if w:
                        rows.setdefault((size, t, "splashsurf"), []).append(w)
        print(f"frames: round {rnd + 1}/{args.rounds} done", file=sys.stderr)
    mesh_rows: dict = {}
    # meshing comparison input: labels of the 723k-type frame at --mesh-cells
    mesh_in = None
    if args.mesh_cells:
        pos, lab, h, _ = load(frame_file(args.frames_dir, "723k"))
        grid = make_grid(np.zeros(3), np.ones(3), h, resolution=[args.mesh_cells] * 3)
        dens = sample_density(pos, lab, 3, h, grid)
        thr = auto_threshold(dens)
        labels = label_vertices(dens, thr)
        mesh_in = (dens, labels, grid, thr)
        labels_file = args.frames_dir / f"labels_{args.mesh_cells}.npz"
        np.savez(labels_file, labels=labels, origin=grid.origin, spacing=grid.spacing)
    for rnd in range(args.rounds if mesh_in is not None else 0):
        for t in threads:
            r = mfsim_mesh(*mesh_in, t)
            if rnd == 0:
                r["open_edges"] = mfsim_open_edges(r["m"], 3)
            del r["m"]
            mesh_rows.setdefault((t, "mfsim"), []).append(r)
            if "surfacenets" in peers:
                w = run_worker("surfacenets", labels_file, t)
                if w:
                    mesh_rows.setdefault((t, "surfacenets"), []).append(w)
        print(f"meshing: round {rnd + 1}/{args.rounds} done", file=sys.stderr)
    numba.set_num_threads(max(threads))

    print(
        f"\nmfsim extract, one frame, grid spacing h/4, OBJ + VTU of every interface; "
        f"medians of {args.rounds} interleaved rounds (frame: and their range), seconds "
        f"(wall); busiest thread: CPU seconds of the thread that worked most (the wall time "
        f"if each thread had a core to itself); peak MB: resident memory of the process "
        f"during the frame, first round ({baseline_mb:.0f} MB before the first frame)\n"
    )
    head = [
        "particles",
        "cells",
        "threads",
        "density",
        "labels",
        "mesh",
        "relax",
        "write",
        "frame",
        "cpu/wall",
        "busiest thread",
        "peak MB",
        "triangles",
    ]
    if "splashsurf" in peers:
        head += ["splashsurf", "its busiest thread", "splash / frame", "splash / (dens+lab+mesh)"]
    print("| " + " | ".join(head) + " |")
    print("|" + "|".join("---" for _ in head) + "|")
    table = []
    for size in sizes:
        n = frames[size][0].shape[0]
        for t in threads:
            rs = rows[(size, t, "mfsim")]
            r = {
                k: med(rs, k)
                for k in ("density", "labels", "mesh", "relax", "write", "frame", "cpu", "busiest")
            }
            r["frame_range"] = [min(q["frame"] for q in rs), max(q["frame"] for q in rs)]
            r["peak_mb"] = rs[0]["peak_mb"]  # the first round's: resident memory only grows
            r.update(particles=n, threads=t, cells=rs[0]["cells"], triangles=rs[0]["triangles"])
            cells = [f"{n:,}", r["cells"], str(t)] + [
                f"{r[k]:.3f}" for k in ("density", "labels", "mesh", "relax", "write")
            ]
            cells += [
                f"{r['frame']:.3f} ({r['frame_range'][0]:.2f}-{r['frame_range'][1]:.2f})",
                f"{med([dict(x=q['cpu'] / q['frame']) for q in rs], 'x'):.2f}",
                f"{r['busiest']:.2f}",
                f"{r['peak_mb']:.0f}",
                f"{r['triangles']:,}",
            ]
            ss = rows.get((size, t, "splashsurf"))
            if ss:
                sw = med(ss, "wall")
                r["splashsurf"] = sw
                r["splashsurf_range"] = [min(q["wall"] for q in ss), max(q["wall"] for q in ss)]
                r["splashsurf_busiest"] = med(ss, "busiest")
                r["splashsurf_triangles"] = ss[0]["triangles"]
                core = r["density"] + r["labels"] + r["mesh"]
                cells += [
                    f"{sw:.3f} ({r['splashsurf_range'][0]:.2f}-{r['splashsurf_range'][1]:.2f})",
                    f"{r['splashsurf_busiest']:.2f}",
                    f"{sw / r['frame']:.2f}",
                    f"{sw / core:.2f}",
                ]
            elif "splashsurf" in peers:
                cells += ["-", "-", "-", "-"]
            print("| " + " | ".join(cells) + " |")
            table.append(r)
    mesh_table = []
    if mesh_rows:
        c = args.mesh_cells
        print(
            f"\nmeshing alone, {c}^3 cells (labels of the {N_AT_001:,}-particle frame), "
            f"medians of {args.rounds} rounds (and their range), seconds (wall)\n"
        )
        print("| method | threads | mesh s | cpu/wall | busiest thread | triangles | open edges |")
        print("|---|---|---|---|---|---|---|")
        for t in threads:
            for method in ("mfsim", "surfacenets"):
                rs = mesh_rows.get((t, method))
                if not rs:
                    continue
                w = med(rs, "wall")
                lo, hi = min(q["wall"] for q in rs), max(q["wall"] for q in rs)
                name = (
                    "mfsim extract_interfaces"
                    if method == "mfsim"
                    else "VTK SurfaceNets3D (smoothing off)"
                )
                opened = rs[0].get("open_edges", "-")
                print(
                    f"| {name} | {t} | {w:.3f} ({lo:.2f}-{hi:.2f}) | {med(rs, 'cpu') / w:.2f} | "
                    f"{med(rs, 'busiest'):.3f} | {rs[0]['triangles']:,} | {opened:,} |"
                )
                mesh_table.append(
                    dict(
                        method=method,
                        threads=t,
                        wall=w,
                        wall_range=[lo, hi],
                        cpu=med(rs, "cpu"),
                        busiest=med(rs, "busiest"),
                        triangles=rs[0]["triangles"],
                        open_edges=opened,
                    )
                )
    if args.json:
        args.json.write_text(json.dumps(dict(frames=table, mesh=mesh_table), indent=2))


if __name__ == "__main__":
    main()
