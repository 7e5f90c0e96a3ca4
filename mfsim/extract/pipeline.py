"""One frame from particles to interface meshes, and the helpers the command line needs.

particles --eq. (9)--> densities (grid) --eqs. (10)-(11)--> labels --tables--> Interfaces
          --(relax, smooth on the shared point set)--> one mesh per label pair
"""

from __future__ import annotations

import os
import re
import time
from dataclasses import dataclass, field

import numpy as np

from mfsim.errors import InputError
from mfsim.extract import tetra
from mfsim.extract.density import Grid, sample_density
from mfsim.extract.labels import auto_threshold, label_vertices
from mfsim.extract.mesh import Interfaces, extract_interfaces, smooth
from mfsim.jit import kernel, start_threads


@dataclass
class FrameResult:
    interfaces: Interfaces
    threshold: float
    timings: dict  # seconds: density, labels, mesh, smooth
    memory: dict = field(default_factory=dict)  # peak resident bytes during each stage


def reset_peak_memory() -> bool:
    """Restart the process's peak resident-memory count (Linux ``clear_refs``); False if the
    system does not allow it (the peak then runs from the start of the process)."""
    try:
        with open("/proc/self/clear_refs", "w") as f:
            f.write("5")
        return True
    except OSError:
        return False


def peak_memory() -> int:
    """Peak resident bytes of this process since the last ``reset_peak_memory``."""
    try:
        with open("/proc/self/status") as f:
            for line in f:
                if line.startswith("VmHWM:"):
                    return int(line.split()[1]) * 1024
    except OSError:
        pass
    import resource

    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss * 1024


def extract_frame(
    positions: np.ndarray,
    labels: np.ndarray,
    n_fluids: int,
    h: float,
    grid: Grid,
    threshold: float | None = None,
    midpoint: bool = False,
    relax: int = 3,
    smooth_iterations: int = 0,
) -> FrameResult:
    """Interfaces of one frame of particles.

    positions (n, d) float, labels (n,) 0-based fluid index, h the kernel radius (length).
    threshold: eq. (11) threshold on sum_L D_L, None for ``auto_threshold``. relax: iterations
    of tangential relaxation (the triangle-quality fix, shape kept); smooth_iterations: Taubin
    smoothing iterations. Both keep junction curves on their curve and four-label points fixed.
    """
    start_threads("passive")  # no governor watches extraction (mfsim.jit.start_threads)
    memory = {}

    def mark(stage):
        memory[stage] = peak_memory()
        reset_peak_memory()

    reset_peak_memory()
    t0 = time.perf_counter()
    dens = sample_density(positions, labels, n_fluids, h, grid)
    t1 = time.perf_counter()
    mark("density")
    if threshold is None:
        threshold = auto_threshold(dens)
    lab = label_vertices(dens, threshold)
    t2 = time.perf_counter()
    mark("labels")
    ifaces = extract_interfaces(dens, lab, grid, threshold, midpoint=midpoint)
    del dens, lab
    t3 = time.perf_counter()
    mark("mesh")
    smooth(ifaces, relax, mode="relax")
    smooth(ifaces, smooth_iterations, mode="taubin")
    t4 = time.perf_counter()
    mark("smooth")
    return FrameResult(
        ifaces,
        float(threshold),
        {"density": t1 - t0, "labels": t2 - t1, "mesh": t3 - t2, "smooth": t4 - t3},
        memory,
    )


# ---------------------------------------------------------------------------------------------
# 2D curves: chaining segments into polylines
# ---------------------------------------------------------------------------------------------


@kernel
def _chain(n_points, segs):
    """Polylines from directed segments (each point at most one out, one in).

    Returns (order, start): polyline i is order[start[i]:start[i + 1]]; a closed loop repeats
    its first point at the end. Open chains start at points with no incoming segment.
    """
    nxt = np.full(n_points, -1, np.int64)
    indeg = np.zeros(n_points, np.int64)
    for s in range(segs.shape[0]):
        nxt[segs[s, 0]] = segs[s, 1]
        indeg[segs[s, 1]] += 1
    seen = np.zeros(n_points, np.bool_)
    order = np.empty(2 * segs.shape[0] + 1, np.int64)
    start = np.zeros(segs.shape[0] + 1, np.int64)
    n = 0
    m = 0
    for phase in range(2):
        for s in range(segs.shape[0]):
            p = segs[s, 0]
            if seen[p] or (phase == 0 and indeg[p] != 0):
                continue
            first = p
            while True:
                order[n] = p
                n += 1
                seen[p] = True
                q = nxt[p]
                if q < 0:
                    break
                if q == first:
                    order[n] = q
                    n += 1
                    break
                if seen[q]:
                    order[n] = q
                    n += 1
                    break
                p = q
            m += 1
            start[m] = n
    return order[:n], start[: m + 1]


def polylines(n_points: int, segs: np.ndarray) -> list[np.ndarray]:
    """Chain directed segments (S, 2) into polylines (lists of point ids)."""
    order, start = _chain(n_points, np.ascontiguousarray(segs, dtype=np.int64))
    return [order[start[i] : start[i + 1]] for i in range(start.shape[0] - 1)]


# ---------------------------------------------------------------------------------------------
# Names, frames, memory
# ---------------------------------------------------------------------------------------------


def empty_name(fluid_names: list[str]) -> str:
    """File-name word for empty space: "air", or "empty" if a fluid is called "air"."""
    lowered = {n.lower() for n in fluid_names}
    for cand in ("air", "empty", "void"):
        if cand not in lowered:
            return cand
    return "label0"


def safe_name(name: str) -> str:
    """A fluid name usable in a file name (runs of other characters become '_')."""
    return re.sub(r"[^A-Za-z0-9_.+]+", "_", name).strip("_") or "fluid"


def pair_name(pair: tuple[int, int], fluid_names: list[str], empty: str) -> str:
    """``water-oil`` for labels (1, 2), ``water-air`` for (1, 0): first name = lower rank."""

    def nm(label):
        return empty if label == tetra.EMPTY else safe_name(fluid_names[label - 1])

    return f"{nm(pair[0])}-{nm(pair[1])}"


def material_name(label: int, fluid_names: list[str], empty: str) -> str:
    """OBJ/MTL material of an extraction label: the fluid's file-name word, or ``empty``."""
    return empty if label == tetra.EMPTY else safe_name(fluid_names[label - 1])


def materials(
    fluid_names: list[str], colors, empty: str
) -> list[tuple[str, tuple[float, float, float], float]]:
    """The ``materials.mtl`` entries: (name, rgb, opacity) per fluid (its colour in the run
    file's ``/fluids`` table, opaque), then empty space (white, fully transparent)."""
    out = [
        (material_name(k + 1, fluid_names, empty), tuple(float(c) for c in colors[k]), 1.0)
        for k in range(len(fluid_names))
    ]
    out.append((empty, (1.0, 1.0, 1.0), 0.0))
    return out


def all_pairs(n_fluids: int) -> list[tuple[int, int]]:
    """Every possible interface, in file order: fluid-fluid (a < b), then fluid-empty."""
    pairs = [(a, b) for a in range(1, n_fluids + 1) for b in range(a + 1, n_fluids + 1)]
    return pairs + [(a, tetra.EMPTY) for a in range(1, n_fluids + 1)]


def parse_frames(spec: str | None, n_frames: int, path: str) -> list[int]:
    """Frame indices from "A:B:C" (Python slice, stop exclusive), "A:B", "A", "A,B,C" or None (all).

    Indices must lie in [0, n_frames); a negative index counts from the end.
    """
    if n_frames == 0:
        raise InputError(f"{path}: the file holds no complete frame")
    if spec is None or spec.strip() in ("", ":", "all"):
        return list(range(n_frames))

    def index(text, what):
        try:
            k = int(text)
        except ValueError:
            raise InputError(f'--frames "{spec}": {what} "{text}" is not an integer') from None
        if k < 0:
            k += n_frames
        return k

    out: list[int] = []
    for part in spec.split(","):
        part = part.strip()
        if ":" in part:
            bits = part.split(":")
            if len(bits) > 3:
                raise InputError(f'--frames "{spec}": use START:STOP:STEP')
            start = index(bits[0], "start") if bits[0] else 0
            stop = index(bits[1], "stop") if len(bits) > 1 and bits[1] else n_frames
            try:
                step = int(bits[2]) if len(bits) > 2 and bits[2] else 1
            except ValueError:
                raise InputError(
                    f'--frames "{spec}": step "{bits[2]}" is not an integer'
                ) from None
            if step <= 0:
                raise InputError(f'--frames "{spec}": the step must be positive')
            if 0 <= start < n_frames and 0 <= stop <= n_frames and stop <= start:
                raise InputError(
                    f'--frames "{spec}": {part} selects no frame (STOP is '
                    "exclusive: give a STOP greater than START)"
                )
            if not 0 <= start < n_frames or not start < stop <= n_frames:
                raise InputError(
                    f'--frames "{spec}": outside the file\'s frames 0:{n_frames} '
                    f"({path} has {n_frames})"
                )
            out.extend(range(start, stop, step))
        else:
            k = index(part, "frame")
            if not 0 <= k < n_frames:
                raise InputError(
                    f'--frames "{spec}": frame {part} outside 0..{n_frames - 1} '
                    f"({path} has {n_frames})"
                )
            out.append(k)
    out = list(dict.fromkeys(out))  # each frame once, in the order given
    return out


# ---------------------------------------------------------------------------------------------
# The run's threshold, the output folder's mesh files
# ---------------------------------------------------------------------------------------------


def run_threshold(
    positions: np.ndarray, labels: np.ndarray, n_fluids: int, h: float, grid: Grid
) -> float:
    """The automatic eq. (11) threshold of a whole run: ``auto_threshold`` of its first frame.

    positions (n, d), labels (n,) of frame 0 (particles in the simulation, finite positions).
    Taken from frame 0 whatever frames are extracted, so a frame's meshes do not depend on
    which other frames are extracted with it.
    """
    dens = sample_density(positions, labels, n_fluids, h, grid)
    return float(auto_threshold(dens))


#: names of the per-frame mesh files: ``<frame>_<pair>.<format>``
MESH_FILE = re.compile(r"^(\d+)_[^/\\]+\.(obj|vtk|vtu)$")

#: the extraction's record in its output folder
RECORD_NAME = "extraction.json"


def mesh_files(folder) -> dict[int, list[str]]:
    """Mesh files (names) already in ``folder``, by frame index."""
    out: dict[int, list[str]] = {}
    try:
        entries = sorted(os.listdir(folder))
    except OSError:
        return out
    for name in entries:
        m = MESH_FILE.match(name)
        if m and os.path.isfile(os.path.join(folder, name)):
            out.setdefault(int(m.group(1)), []).append(name)
    return out


#: Share of grid cubes assumed to hold an interface when sizing the mesh part of the estimate.
INTERFACE_SHARE = 0.08


def estimate_memory(grid: Grid, n_fluids: int, n_particles: int) -> int:
    """Peak bytes of one frame's extraction (dense arrays + particles + a mesh allowance).

    Per vertex: densities 4 F, labels 1, scan buffers 2; per particle: 8 d + 32 for
    positions, labels and the slab sort; mesh: INTERFACE_SHARE of the cubes at ~6 triangles
    (24 + 2 bytes) and ~3 points (24 + 6 bytes) each, twice for smoothing and float32 copies.
    """
    nv = grid.n_vertices
    cubes = int(np.prod(grid.cells, dtype=np.int64))
    dense = nv * (4 * n_fluids + 3)
    parts = n_particles * (8 * grid.dimensions + 32)
    mesh = int(INTERFACE_SHARE * cubes * (6 * 26 + 3 * 30) * 2)
    return dense + parts + mesh
