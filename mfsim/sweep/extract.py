"""``mfsim extract RUN --workers N | --scheduler ADDRESS``: frames extracted across Dask workers.

The meshes equal a serial extraction's file for file: each task runs the serial path's own
functions (:func:`mfsim.extract.pipeline.extract_frame`, the command's writer) on one frame,
with the threshold fixed once for the run in the client (:func:`run_threshold`), and the
client writes ``interfaces.pvd`` once at the end, in frame order. Workers read the run file
and write into the output folder by their absolute paths: both must be on storage every
worker sees.
"""

from __future__ import annotations

from pathlib import Path
from typing import Callable

from mfsim.errors import MfsimError


def run_threshold(run, index: int, n_fluids: int, grid) -> float:
    """The automatic free-surface threshold of a run, computed once for all its frames: the
    serial extraction's rule (:func:`mfsim.extract.labels.auto_threshold` of the density of
    the first frame extracted, ``index``)."""
    from mfsim.extract.density import sample_density
    from mfsim.extract.labels import auto_threshold

    fr = run.frame(index)
    pos, lab = (
        (fr.positions, fr.labels)
        if fr.n_active == fr.labels.shape[0]
        else (fr.positions[fr.active], fr.labels[fr.active])
    )
    dens = sample_density(pos, lab, n_fluids, run.kernel_radius, grid)
    return float(auto_threshold(dens))


def extract_one(
    run_file: str,
    k: int,
    out_dir: str,
    grid,
    threshold: float,
    width: int,
    fmts: list[str],
    midpoint: bool,
    relax: int,
    smooth: int,
    check: bool,
    quality: bool,
) -> dict:
    """One frame's files, written into ``out_dir``; returns what the client prints and the
    frame's ``.pvd`` entries (time, part, name, file) in the serial order."""
    import time

    from mfsim.extract.batch import write_pair
    from mfsim.extract.mesh import check_interfaces, quality_histogram
    from mfsim.extract.pipeline import (
        all_pairs,
        empty_name,
        extract_frame,
        material_name,
        pair_name,
    )
    from mfsim.io.hdf5 import open_run
    from mfsim.memory import keep_freed_memory

    keep_freed_memory()  # a worker's frames reuse each other's pages
    out = Path(out_dir)
    with open_run(run_file) as run:
        fr = run.frame(k)
        names = list(run.fluid_names)
        h = run.kernel_radius
    nf = len(names)
    empty = empty_name(names)
    part_of = {p: i for i, p in enumerate(all_pairs(nf))}
    t0 = time.perf_counter()
    pos, lab = (
        (fr.positions, fr.labels)
        if fr.n_active == fr.labels.shape[0]
        else (fr.positions[fr.active], fr.labels[fr.active])
    )
    res = extract_frame(
        pos,
        lab,
        nf,
        h,
        grid,
        threshold=threshold,
        midpoint=midpoint,
        relax=relax,
        smooth_iterations=smooth,
    )
    ifaces = res.interfaces
    if check:
        problems = check_interfaces(ifaces)
        if problems:
            raise MfsimError(f"frame {k}: consistency check failed: {problems[0]}")
    t1 = time.perf_counter()
    pvd = []
    pairs = ifaces.pairs()
    for pair in pairs:
        nm = pair_name(pair, names, empty)
        for f in write_pair(
            out,
            f"{k:0{width}d}_{nm}",
            fmts,
            ifaces,
            pair,
            nm,
            material_name(pair[0], names, empty),
        ):
            if f.endswith(".vtu"):
                pvd.append((fr.time, part_of[pair], nm, f))
    t2 = time.perf_counter()
    q = (
        quality_histogram(ifaces.points, ifaces.cells)
        if quality and ifaces.dimensions == 3
        else None
    )
    return {
        "frame": k,
        "step": fr.step,
        "time": fr.time,
        "cells": int(ifaces.n_cells),
        "pairs": len(pairs),
        "dimensions": ifaces.dimensions,
        "seconds": t2 - t0,
        "write": t2 - t1,
        "timings": res.timings,
        "quality": q,
        "pvd": pvd,
    }


def extract_parallel(
    run_file: str,
    out: Path,
    indices: list[int],
    grid,
    threshold,
    *,
    fmts: list[str],
    midpoint: bool,
    relax: int,
    smooth: int,
    check: bool,
    quality: bool,
    scheduler: str | None,
    workers: int | None,
    threads_per_worker: int | None = None,
    echo: Callable[[str], None] | None = None,
) -> float:
    """Extract ``indices`` of ``run_file`` into ``out`` on a :class:`DaskPool`; returns the
    threshold used. ``threshold`` None: :func:`run_threshold`, once, here."""
    from distributed import as_completed

    from mfsim.extract import writers
    from mfsim.io.hdf5 import open_run
    from mfsim.sweep.cluster import DaskPool

    say = echo or (lambda msg: None)
    run_abs, out_abs = str(Path(run_file).resolve()), str(Path(out).resolve())
    with open_run(run_file) as run:
        nf = len(run.fluid_names)
        width = max(4, len(str(run.n_frames - 1)))
        if threshold is None:
            threshold = run_threshold(run, indices[0], nf, grid)
    results: dict[int, dict] = {}
    total = 0
    with DaskPool(
        scheduler=scheduler,
        workers=workers,
        threads_per_worker=threads_per_worker,
        tasks=len(indices),
        log=say,
    ) as pool:
        futures = [
            pool.submit(
                extract_one,
                run_abs,
                k,
                out_abs,
                grid,
                threshold,
                width,
                fmts,
                midpoint,
                relax,
                smooth,
                check,
                quality,
                key=f"frame{k}",
            )
            for k in indices
        ]
        try:
            for fut in as_completed(futures):
                r = fut.result()  # a failed frame (--check) stops the extraction
                results[r["frame"]] = r
                total += r["cells"]
                say(_line(r, width))
        except BaseException:
            pool.client.cancel(futures)
            raise
    if "vtu" in fmts:  # once, in frame order: the serial run's final index
        writers.write_pvd(
            Path(out) / "interfaces.pvd", [e for k in indices for e in results[k]["pvd"]]
        )
    say(f"done: {len(indices)} frame(s), {total} cells, threshold {threshold:.4g}")
    return threshold


def _line(r: dict, width: int) -> str:
    tm = r["timings"]
    what = "triangles" if r["dimensions"] == 3 else "segments"
    line = (
        f"frame {r['frame']:>{width}d}  step {r['step']}  t={r['time']:.4g}: {r['cells']} "
        f"{what}, {r['pairs']} interfaces, {r['seconds']:.2f} s (density "
        f"{tm['density']:.2f}, labels {tm['labels']:.2f}, mesh {tm['mesh']:.2f}, "
        f"smooth {tm['smooth']:.2f}, write {r['write']:.2f})"
    )
    q = r["quality"]
    if q is not None:
        bins = ", ".join(f"{b}: {v:.1%}" for b, v in q["bins"].items())
        line += f"\n  smallest angle (deg) {bins}; under 10 deg {q['under_10deg']:.2%}"
    return line
