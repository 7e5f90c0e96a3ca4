"""A run file's frames extracted into a folder of interface meshes: what ``mfsim extract``
does (:func:`extract_run`).

Everything is validated (file, frames, grid, formats, memory estimate) before the output folder
is created or any file is written; bad input raises :class:`mfsim.errors.InputError`, which the
``mfsim`` command line turns into a one-line message with exit code 2.
"""

from __future__ import annotations

import json
import math
import os
import time
from pathlib import Path
from typing import Callable

from mfsim.errors import InputError, MfsimError

# numpy, numba and meshio are imported inside the functions, so that ``mfsim --help`` and
# ``mfsim run`` do not pay for them

FORMATS = ("obj", "vtk", "vtu")


def _parse_formats(text: str) -> list[str]:
    fmts = [f.strip().lower() for f in text.split(",") if f.strip()]
    bad = [f for f in fmts if f not in FORMATS]
    if bad or not fmts:
        raise InputError(f'--format "{text}": choose from {",".join(FORMATS)}')
    return list(dict.fromkeys(fmts))


def _build_grid(run, spacing, resolution):
    import numpy as np

    from mfsim.extract.density import make_grid

    d = run.dimensions
    res = None
    if resolution is not None:
        try:
            res = [int(x) for x in resolution.split(",")]
        except ValueError:
            raise InputError(
                f'--resolution "{resolution}": give {d} integers, e.g. {",".join(["128"] * d)}'
            ) from None
        if len(res) != d or min(res) < 3:
            raise InputError(
                f'--resolution "{resolution}": give {d} cell counts of at least 3 '
                f"(the run is {d}D)"
            )
    if spacing is not None and not (math.isfinite(spacing) and spacing > 0):
        raise InputError(f"--spacing {spacing:g}: must be a positive, finite length")
    if spacing is not None:
        longest = float(np.max(run.domain_max - run.domain_min + 2 * run.kernel_radius))
        if spacing >= 0.5 * longest:
            raise InputError(
                f"--spacing {spacing:g}: the grid would have fewer than two cells "
                f"across the padded domain ({longest:g} long); give a spacing "
                f"well below {run.kernel_radius:g} (the kernel radius)"
            )
    if spacing is not None and res is not None:
        raise InputError("--spacing and --resolution: give one of them, not both")
    if spacing is not None:
        cells = np.ceil((run.domain_max - run.domain_min + 2 * run.kernel_radius) / spacing)
        if np.prod(cells + 3) > 2**40:
            raise InputError(
                f"--spacing {spacing}: the grid would have ~{np.prod(cells):.3g} "
                f"cells; use a larger spacing"
            )
    return make_grid(
        run.domain_min, run.domain_max, run.kernel_radius, spacing=spacing, resolution=res
    )


_WRITER = None


def _writer_thread():
    """The one helper thread that writes the binary mesh files (started on first use)."""
    global _WRITER
    if _WRITER is None:
        from concurrent.futures import ThreadPoolExecutor

        _WRITER = ThreadPoolExecutor(max_workers=1, thread_name_prefix="mfsim-write")
    return _WRITER


def write_pair(
    out_dir: Path, stem: str, fmts, ifaces, pair, names, material: str | None = None
) -> list[str]:
    """All requested files of one interface; returns the file names written.

    ``material``: the OBJ's ``usemtl`` (its first side's material in ``materials.mtl``).
    With OBJ and a binary format (VTK, VTU) requested, the binary files are written by a
    helper thread while this one formats the OBJ text (file writes leave the cores free);
    the files are the same.
    """
    import numpy as np

    from mfsim.extract import writers
    from mfsim.extract.pipeline import polylines

    pts, cells, gids = ifaces.pair_mesh(pair)
    pts32 = pts.astype(np.float32)
    kind = ifaces.point_kind[gids]
    comment = (
        f"mfsim-interface labels {pair[0]} {pair[1]} ({names}); normals from "
        f"{names.split('-')[0]} to {names.split('-')[1]}"
    )

    def one(fmt):
        """Write one format; None, or (path, the OSError)."""
        path = out_dir / f"{stem}.{fmt}"
        tmp = out_dir / f".{stem}.{fmt}.part"
        try:
            if fmt == "obj":
                writers.write_obj(
                    tmp,
                    pts32,
                    cells,
                    names,
                    comment,
                    mtllib=writers.MTL_NAME if material else None,
                    material=material,
                )
            elif fmt == "vtk" and ifaces.dimensions == 2:
                writers.write_vtk_polylines(
                    tmp, pts32, polylines(pts32.shape[0], cells), pair, kind
                )
            elif fmt == "vtk":
                writers.write_vtk(tmp, pts32, cells, pair, kind)
            else:
                writers.write_vtu(tmp, pts32, cells, pair, kind)
            os.replace(tmp, path)
        except OSError as exc:
            _unlink_quietly(tmp)
            return path, exc
        return None

    binary = [f for f in fmts if f != "obj"]
    errors = {}
    if "obj" in fmts and binary:
        job = _writer_thread().submit(lambda: [one(f) for f in binary])
        errors["obj"] = one("obj")
        errors.update(zip(binary, job.result()))
    else:
        for fmt in fmts:
            errors[fmt] = one(fmt)
            if errors[fmt] is not None:
                break
    for fmt in fmts:
        if errors.get(fmt) is not None:
            path, exc = errors[fmt]
            raise InputError(f"{path}: cannot write it ({exc.strerror or exc})") from None
    return [f"{stem}.{fmt}" for fmt in fmts]


def _unlink_quietly(path: Path) -> None:
    try:
        path.unlink(missing_ok=True)
    except OSError:
        pass


def _check_max_memory(max_memory: float | None) -> None:
    if max_memory is None:
        return
    if not (math.isfinite(max_memory) and max_memory > 0):
        raise InputError(f"--max-memory {max_memory:g}: give a positive number of GB")
    from mfsim.memory import total_memory

    total = total_memory()
    if max_memory * 2**30 > total:
        raise InputError(
            f"--max-memory {max_memory:g}: more than the {total / 2**30:.1f} GiB "
            "of memory this machine has"
        )


def _probe(folder: Path, key: str, out: Path) -> None:
    """Create and remove a file in ``folder`` (os.access is no use as root or on read-only
    mounts)."""
    import tempfile

    try:
        fd, probe = tempfile.mkstemp(prefix=".probe.", dir=folder)
        os.close(fd)
        os.unlink(probe)
    except OSError as exc:
        raise InputError(
            f"{key} {out}: cannot write in {folder} ({exc.strerror or exc})"
        ) from None


def _check_folder(out: Path, key: str, clean: bool, frames: list[int]) -> None:
    """Refuse, before anything is written, an output folder that cannot take this
    extraction's files or that holds mesh files of frames the new ``interfaces.pvd`` would not
    list (unless ``clean``)."""
    from mfsim.extract.pipeline import mesh_files

    if out.exists() and not out.is_dir():
        raise InputError(f"{key} {out}: exists and is not a folder")
    if out.is_dir():
        old = mesh_files(out)
        stale = sorted(k for k in old if k not in set(frames))
        if stale and not clean:
            shown = ", ".join(str(k) for k in stale[:5]) + (" ..." if len(stale) > 5 else "")
            n_files = sum(len(old[k]) for k in stale)
            raise InputError(
                f"{key} {out}: holds {n_files} mesh files of {len(stale)} other frame"
                f"{'s' if len(stale) > 1 else ''} ({shown}) that the new interfaces.pvd would "
                "not list; extract into another folder, or pass --clean to remove them"
            )
        _probe(out, key, out)
        return
    anc = out.parent
    while not anc.exists() and anc != anc.parent:
        anc = anc.parent
    if not anc.is_dir():
        raise InputError(f"{key} {out}: {anc} is not a folder")
    _probe(anc, key, out)


def _make_folder(out: Path, key: str, clean: bool, frames: list[int]) -> None:
    """Create the output folder; with ``clean``, remove mesh files of other frames."""
    from mfsim.extract.pipeline import mesh_files

    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise InputError(f"{key} {out}: cannot create it ({exc.strerror or exc})") from None
    if clean:
        for k, names in mesh_files(out).items():
            if k not in set(frames):
                for name in names:
                    _unlink_quietly(out / name)


def _finite_particles(fr, k: int, say) -> tuple:
    """Positions and labels of frame ``fr``'s particles in the simulation, without those
    whose position is not finite (named in a warning)."""
    import numpy as np

    pos, lab = (
        (fr.positions, fr.labels)
        if fr.n_active == fr.labels.shape[0]
        else (fr.positions[fr.active], fr.labels[fr.active])
    )
    ok = np.isfinite(pos).all(axis=1)
    if not ok.all():
        bad = int((~ok).sum())
        say(
            f"warning: frame {k}: {bad} of {len(ok)} particles have non-finite positions "
            "(NaN or inf); they are left out of its meshes"
        )
        pos, lab = pos[ok], lab[ok]
    return pos, lab


def extract_run(
    run_file: str,
    out_dir: str | None = None,
    *,
    frames: str | None = None,
    spacing: float | None = None,
    resolution: str | None = None,
    threshold: str = "auto",
    formats: str = "obj,vtu",
    vertices: str = "interpolate",
    relax: int = 3,
    smooth: int = 0,
    check: bool = False,
    quality: bool = False,
    max_memory: float | None = None,
    clean: bool = False,
    workers: int | None = None,
    scheduler: str | None = None,
    log: Callable[[str], None] | None = None,
    warn: Callable[[str], None] | None = None,
) -> None:
    """Extract the interface meshes between all fluids and empty space from ``run_file``.

    One mesh per interface pair and frame, e.g. 0040_water-oil.obj, 0040_water-air.vtu, all
    sharing their junction vertices exactly; normals point from the first-named side to the
    second (fluids in file order, empty space last). Particles that left the simulation
    through an open side (/frames/active) are left out. OBJ files use materials.mtl (one
    material per fluid in its colour, one for empty space) and their first side's material.

    The options are those of ``mfsim extract`` (text as given on the command line for
    ``frames``, ``resolution``, ``threshold`` and ``formats``), and so are the messages.
    ``out_dir`` defaults to the run file's name without ``.h5`` and with ``_meshes``. ``log``
    receives the per-frame summary lines (None: quiet); ``warn`` the warnings. From the first
    frame on, the process keeps the memory it frees for its later allocations
    (:func:`mfsim.memory.keep_freed_memory`).
    """

    from mfsim.extract import writers
    from mfsim.extract.mesh import check_interfaces, quality_histogram
    from mfsim.extract.pipeline import (
        RECORD_NAME,
        all_pairs,
        empty_name,
        estimate_memory,
        extract_frame,
        material_name,
        materials,
        mesh_files,
        pair_name,
        parse_frames,
        run_threshold,
    )
    from mfsim.io.hdf5 import open_run
    from mfsim.jit import start_threads
    from mfsim.memory import available_memory, keep_freed_memory

    start_threads("passive")  # no governor watches extraction (mfsim.jit.start_threads)
    say = log or (lambda msg: None)
    warn = warn or (lambda msg: None)
    fmts = _parse_formats(formats)
    parallel = workers is not None or scheduler is not None
    if parallel:  # Dask present, sizes sane: before anything is read or written
        from mfsim.sweep.cluster import local_shape, machine_cores, require_dask

        require_dask()
        if scheduler is not None and workers is not None:
            raise InputError("--scheduler and --workers: give one of them")
        if workers is not None:
            local_shape(machine_cores(), None, workers, None)
    if threshold.strip().lower() == "auto":
        thr = None
    else:
        try:
            thr = float(threshold)
        except ValueError:
            raise InputError(f'--threshold "{threshold}": give a number or auto') from None
        if not (math.isfinite(thr) and thr > 0):
            raise InputError(f"--threshold {threshold}: must be a positive, finite number")
    _check_max_memory(max_memory)
    with open_run(run_file) as run:
        indices = parse_frames(frames, run.n_frames, run_file)
        run.check_labels(indices)
        grid = _build_grid(run, spacing, resolution)
        names = list(run.fluid_names)
        nf = len(names)
        # the most particles a frame holds (emitters: the last frames hold the most)
        n_particles = max(run.count(indices[0]), run.count(indices[-1]), 1)
        need = estimate_memory(grid, nf, n_particles) * (workers or 1)  # a frame per worker
        limit = max_memory * 2**30 if max_memory is not None else 0.9 * available_memory()
        if need > limit:
            raise InputError(
                f"grid {'x'.join(str(c) for c in grid.cells)} cells would need about "
                f"{need / 2**30:.1f} GiB, more than the {limit / 2**30:.1f} GiB available; use "
                f"a larger --spacing or a smaller --resolution"
            )
        out = (
            Path(out_dir)
            if out_dir is not None
            else Path(run_file).with_suffix("").with_name(Path(run_file).stem + "_meshes")
        )
        key = "output folder" if out_dir is None else "-o"
        _check_folder(out, key, clean, indices)
        empty = empty_name(names)
        pair_list = all_pairs(nf)
        part_of = {p: i for i, p in enumerate(pair_list)}
        width = max(4, len(str(run.n_frames - 1)))
        pvd: list[tuple[float, int, str, str]] = []
        say(
            f"{run_file}: {len(indices)} frame(s), grid "
            f"{'x'.join(str(c) for c in grid.cells)} cells of "
            f"{'x'.join(f'{s:.4g}' for s in grid.spacing)}, -> {out}/"
        )
        say(
            "the first frame loads the extraction kernels (compiled on first use, which takes "
            "a while; cached afterwards)"
        )
        auto = thr is None
        if auto:  # one threshold for the whole run, from its frame 0
            pos0, lab0 = _finite_particles(run.frame(0), 0, lambda m: None)
            try:
                thr = run_threshold(pos0, lab0, nf, run.kernel_radius, grid)
            except MemoryError:
                raise InputError(
                    "out of memory sampling frame 0 for the threshold; use a "
                    "larger --spacing or a smaller --resolution"
                ) from None
            if not (math.isfinite(thr) and thr > 0):
                raise InputError(
                    f"{run_file}: frame 0 has no bulk fluid to set the automatic "
                    "threshold from; give --threshold"
                )
        _make_folder(out, key, clean, indices)
        record = {
            "run_file": str(Path(run_file).name),
            "threshold": thr,
            "threshold_from": "auto: half the bulk summed density of frame 0"
            if auto
            else "--threshold",
            "grid_cells": [int(c) for c in grid.cells],
            "grid_spacing": [float(x) for x in grid.spacing],
            "vertices": vertices,
            "relax": relax,
            "smooth": smooth,
            "formats": fmts,
            "frames": indices,
        }
        try:
            tmp = out / f".{RECORD_NAME}.part"
            tmp.write_text(json.dumps(record, indent=1) + "\n")
            os.replace(tmp, out / RECORD_NAME)
        except OSError as exc:
            raise InputError(
                f"{out / RECORD_NAME}: cannot write it ({exc.strerror or exc})"
            ) from None
        if "obj" in fmts:
            try:
                writers.write_mtl(
                    out / writers.MTL_NAME,
                    materials(names, run.fluid_colors, empty),
                    comment=f"fluids of {Path(run_file).name}; {empty} = empty space",
                )
            except OSError as exc:
                raise InputError(
                    f"{out / writers.MTL_NAME}: cannot write it ({exc.strerror or exc})"
                ) from None
        if "vtu" not in fmts:  # an earlier extraction's index names files removed below
            _unlink_quietly(out / "interfaces.pvd")
        old_files = mesh_files(out)
        if parallel:  # the same threshold, folder and record as the serial path
            from mfsim.sweep.extract import extract_parallel

            extract_parallel(
                run_file,
                out,
                indices,
                grid,
                thr,
                fmts=fmts,
                midpoint=(vertices == "midpoint"),
                relax=relax,
                smooth=smooth,
                check=check,
                quality=quality,
                scheduler=scheduler,
                workers=workers,
                echo=log,
            )
            return
        total_tris = 0
        empty_frames = []
        keep_freed_memory()  # each frame reuses the pages of the last
        for k in indices:
            fr = run.frame(k)
            t0 = time.perf_counter()
            # particles that left through an open side contribute nothing
            pos, lab = _finite_particles(fr, k, warn)
            try:
                res = extract_frame(
                    pos,
                    lab,
                    nf,
                    run.kernel_radius,
                    grid,
                    threshold=thr,
                    midpoint=(vertices == "midpoint"),
                    relax=relax,
                    smooth_iterations=smooth,
                )
            except MemoryError:
                raise InputError(
                    f"frame {k}: out of memory; use a larger --spacing or a smaller --resolution"
                ) from None
            ifaces = res.interfaces
            if check:
                problems = check_interfaces(ifaces)
                if problems:
                    raise MfsimError(f"frame {k}: consistency check failed: {problems[0]}")
            t1 = time.perf_counter()
            pairs = ifaces.pairs()
            written = set()
            for pair in pairs:
                nm = pair_name(pair, names, empty)
                files = write_pair(
                    out,
                    f"{k:0{width}d}_{nm}",
                    fmts,
                    ifaces,
                    pair,
                    nm,
                    material_name(pair[0], names, empty),
                )
                written.update(files)
                for f in files:
                    if f.endswith(".vtu"):
                        pvd.append((fr.time, part_of[pair], nm, f))
            for name in old_files.get(k, []):  # this frame's files of an earlier extraction
                if name not in written:
                    _unlink_quietly(out / name)
            if "vtu" in fmts:
                try:
                    writers.write_pvd(out / "interfaces.pvd", pvd)
                except OSError as exc:
                    raise InputError(
                        f"{out / 'interfaces.pvd'}: cannot write it ({exc.strerror or exc})"
                    ) from None
            t2 = time.perf_counter()
            total_tris += ifaces.n_cells
            if ifaces.n_cells == 0 and len(pos):
                empty_frames.append(k)
            tm = res.timings
            what = "triangles" if ifaces.dimensions == 3 else "segments"
            say(
                f"frame {k:>{width}d}  step {fr.step}  t={fr.time:.4g}: {ifaces.n_cells} "
                f"{what}, {len(pairs)} interfaces, {t2 - t0:.2f} s (density "
                f"{tm['density']:.2f}, labels {tm['labels']:.2f}, mesh {tm['mesh']:.2f}, "
                f"smooth {tm['smooth']:.2f}, write {t2 - t1:.2f})"
            )
            if quality and ifaces.dimensions == 3 and log is not None:
                q = quality_histogram(ifaces.points, ifaces.cells)
                bins = ", ".join(f"{b}: {v:.1%}" for b, v in q["bins"].items())
                say(f"  smallest angle (deg) {bins}; under 10 deg {q['under_10deg']:.2%}")
        if empty_frames:
            shown = ", ".join(str(k) for k in empty_frames[:5]) + (
                " ..." if len(empty_frames) > 5 else ""
            )
            hint = (
                "the grid may be too coarse for the particles"
                if auto
                else f"--threshold {thr:g} may be above the fluid's summed density; try auto"
            )
            warn(
                f"warning: {len(empty_frames)} frame(s) with particles gave no interface "
                f"({shown}): {hint}"
            )
        say(
            f"done: {len(indices)} frame(s), {total_tris} cells, threshold {thr:.4g}"
            f"{' (auto, from frame 0)' if auto else ''}"
        )
