"""Verlet neighbour lists: the plain build and the list classes the solvers hold."""

from __future__ import annotations

import numba
import numpy as np

from mfsim.jit import kernel
from mfsim.solvers.neighbours.cut import near_upper
from mfsim.solvers.neighbours.grid import cell_sort, grid_for
from mfsim.solvers.neighbours.patching import (
    displacements_sq,
    fill_offsets,
    gather_pairs,
    patch_pairs,
)
from mfsim.solvers.neighbours.permutations import permute_rows_ref
from mfsim.solvers.neighbours.slabs import slab_edges, slab_schedule
from mfsim.solvers.neighbours.sweeps import (
    SINK,
    assemble_lists,
    run_reach,
    sorted_upper_2d,
    sorted_upper_3d,
)


@kernel
def _stencil(d: int) -> np.ndarray:
    """All offsets in {-1, 0, 1}^d, lexicographic order: (3**d, d) int64."""
    m = 3**d
    out = np.empty((m, d), dtype=np.int64)
    for s in range(m):
        t = s
        for a in range(d - 1, -1, -1):
            out[s, a] = t % 3 - 1
            t //= 3
    return out


@kernel
def build_verlet_lists(x, cutoff, lo, cell, dims):
    """CSR neighbour lists of all pairs closer than ``cutoff``.

    x (n, d); lo (d,), cell (>= cutoff), dims (d,) describe the grid. Returns
    ``(offsets (n+1,) int64, indices (m,) int32, upper (n,) int64)``: neighbours of i are
    ``indices[offsets[i]:offsets[i+1]]`` sorted ascending; those with j > i start at ``upper[i]``.

    Rows come out sorted without a sort: the fill sweeps j in ascending order and appends j to
    the row of every i near it (the relation is symmetric), so each row grows in order of j.
    """
    n, d = x.shape
    ncells = 1
    for a in range(d):
        ncells *= dims[a]
    order = np.empty(n, dtype=np.int64)  # particles sorted by cell, stable
    key = np.empty(n, dtype=np.int64)
    start = np.empty(ncells + 1, dtype=np.int64)
    cell_of = np.empty(n, dtype=np.int64)
    cell_sort(x, lo, cell, dims, np.arange(d), order, key, start, cell_of)
    sten = _stencil(d)
    ns = sten.shape[0]
    c2 = cutoff * cutoff
    coord = np.empty(d, dtype=np.int64)
    counts = np.zeros(n + 1, dtype=np.int64)
    indices = np.empty(0, dtype=np.int32)
    fill = np.empty(0, dtype=np.int64)
    # sweep 0 counts, sweep 1 fills (no per-row reallocation)
    for sweep in range(2):
        if sweep == 1:
            for i in range(n):
                counts[i + 1] += counts[i]
            indices = np.empty(counts[n], dtype=np.int32)
            fill = counts[:n].copy()
        for j in range(n):
            c = cell_of[j]
            for a in range(d - 1, -1, -1):
                coord[a] = c % dims[a]
                c //= dims[a]
            for s in range(ns):
                nc = 0
                ok = True
                for a in range(d):
                    k = coord[a] + sten[s, a]
                    if k < 0 or k >= dims[a]:
                        ok = False
                        break
                    nc = nc * dims[a] + k
                if not ok:
                    continue
                for p in range(start[nc], start[nc + 1]):
                    i = order[p]
                    if i == j:
                        continue
                    r2 = 0.0
                    for a in range(d):
                        dx = x[j, a] - x[i, a]
                        r2 += dx * dx
                    if r2 < c2:
                        if sweep == 0:
                            counts[i + 1] += 1
                        else:
                            indices[fill[i]] = j
                            fill[i] += 1
    upper = np.empty(n, dtype=np.int64)
    for i in range(n):
        u = counts[i]
        while u < counts[i + 1] and indices[u] < i:
            u += 1
        upper[i] = u
    return counts, indices, upper


class NeighbourList:
    """Verlet neighbour lists with a skin, rebuilt on demand.

    ``refresh(x)`` rebuilds when any particle moved more than ``skin / 2`` since the last build
    (or always when ``skin == 0``), and returns whether it did.
    """

    def __init__(self, h: float, skin: float):
        self.h = float(h)
        self.skin = float(skin)
        self.cutoff = self.h + self.skin
        self.offsets = np.zeros(1, dtype=np.int64)
        self.indices = np.zeros(0, dtype=np.int32)
        self.upper = np.zeros(0, dtype=np.int64)
        self._x_ref: np.ndarray | None = None
        self._disp2 = np.empty(0)  # squared displacements since the build (scratch)
        self._movers = np.empty(0, dtype=np.int64)  # who moved past half the skin (scratch)
        self._box = (np.empty(0), np.empty(0))  # x's bounds, from the last _displacements
        self.builds = 0
        # the upper halves cut to the pairs within h for the impulse passes (see cut_near)
        self.near_ends = np.zeros(1, dtype=np.int64)
        self.near_indices = np.zeros(0, dtype=np.int32)

    def invalidate(self) -> None:
        """Forget the current lists: the next :meth:`refresh` rebuilds (and, sorted, re-sorts)."""
        self._x_ref = None

    def build(self, x: np.ndarray) -> None:
        lo, cell, dims = grid_for(x, self.cutoff)
        self.offsets, self.indices, self.upper = build_verlet_lists(x, self.cutoff, lo, cell, dims)
        if self._x_ref is None or self._x_ref.shape != x.shape:
            self._x_ref = np.empty_like(x)
        self._x_ref[...] = x
        self.builds += 1

    def refresh(self, x: np.ndarray) -> bool:
        if self._x_ref is None or self.skin == 0.0 or self._x_ref.shape != x.shape:
            self.build(x)
            return True
        if self._displacements(x, (0.5 * self.skin) ** 2)[0] > (0.5 * self.skin) ** 2:
            self.build(x)
            return True
        return False

    def cut_near(self, x: np.ndarray) -> None:
        """Cut the current lists' upper halves to the pairs within h at x (n, d)
        (:func:`~mfsim.solvers.neighbours.cut.near_upper`): ``(near_ends, near_indices,
        upper)`` is then a list over the same rows, for passes that do not move particles (the
        impulse passes)."""
        n = x.shape[0]
        if self.near_ends.shape[0] != n + 1:
            self.near_ends = np.zeros(n + 1, dtype=np.int64)
        if self.near_indices.shape[0] < self.indices.shape[0]:
            self.near_indices = np.empty(self.indices.shape[0], dtype=np.int32)
        near_upper(
            x, self.h, self.offsets, self.indices, self.upper, self.near_indices, self.near_ends
        )

    def _displacements(self, x: np.ndarray, move2: float) -> tuple[float, int]:
        """Squared displacements since the build into ``self._disp2`` (n,) and the indices of
        the movers (beyond move2) into ``self._movers[:count]``, reused scratch; returns the
        largest and the count."""
        n, d = x.shape
        if self._disp2.shape[0] != n:
            self._disp2 = np.empty(n)
            self._movers = np.empty(n, dtype=np.int64)
        if self._box[0].shape[0] != d:
            self._box = (np.empty(d), np.empty(d))
        return displacements_sq(x, self._x_ref, self._disp2, move2, self._movers, *self._box)


def brute_force_pairs(x: np.ndarray, cutoff: float) -> list[list[int]]:
    """Oracle: for each i, the sorted j != i with ``|x_j - x_i| < cutoff``. O(n^2) numpy."""
    diff = x[None, :, :] - x[:, None, :]
    r2 = np.einsum("ijk,ijk->ij", diff, diff)
    np.fill_diagonal(r2, np.inf)
    return [list(np.nonzero(row < cutoff * cutoff)[0]) for row in r2]


class SortedNeighbourList(NeighbourList):
    """Verlet lists over particles that are re-sorted by grid cell at every build.

    ``refresh(x)`` returns the permutation applied to the particles at a rebuild (``x[perm]``
    is the new order; the caller must permute its other per-particle arrays the same way with
    :func:`~mfsim.solvers.neighbours.permutations.permute_state`), or None when the lists were
    kept: still valid, or, with ``patch=True``, completed by the pairs in ``extra_offsets`` /
    ``extra_indices`` (``n_extra`` of them, rows ``extra_rows``), which a pass must take too. The
    longest grid axis varies slowest, so ``slabs`` (m+1,) cuts the sorted particles into
    contiguous slabs at least two cutoffs thick along it, cut where their work is equal
    (:func:`~mfsim.solvers.neighbours.slabs.slab_edges`): the unit of the parallel passes.
    """

    def __init__(self, h: float, skin: float):
        super().__init__(h, skin)
        self.slabs = np.zeros(2, dtype=np.int64)
        self.tasks = np.full((2, 1, 1), -1, dtype=np.int64)  # see slab_schedule
        self._slab_work = np.zeros(1, dtype=np.int64)
        self._tmp: np.ndarray | None = None
        self._buffers: dict[str, np.ndarray] = {}
        self.cell = self.cutoff
        # r: grid cells are cutoff / r; None: 1 in 3D, 2 in 2D (see sweeps.py)
        self.cells_per_cutoff: int | None = None
        self.chunk = 256  # particles per chunk of the one-sweep build (the unit of threads)
        self._cap = 16  # room per particle in a chunk's region; adapts after each build
        self.overflows = 0  # sweeps redone because a chunk did not fit (diagnostics)
        # pairs the lists lack, found by refresh(x, patch=True) (see patch_pairs): CSR over all
        # n rows, every entry j > i; empty (n_extra == 0) after a build or a plain refresh
        self.extra_offsets = np.zeros(1, dtype=np.int64)
        self.extra_indices = np.zeros(0, dtype=np.int32)
        self.n_extra = 0
        self.extra_rows = (0, 0)  # the rows [i0, i1) that hold the extra pairs
        self.patches = 0  # refreshes answered by a patch instead of a build (diagnostics)
        self.patched_pairs = 0  # missing pairs those patches found, in all (diagnostics)
        self._grid: tuple | None = None  # (start, sorted dims, lo, axes) of the last build
        self._patch_cap = 4  # room per mover for its missing pairs; grows when short

    def cells_per(self, d: int) -> int:
        """r, the grid cells per cutoff of a d-dimensional build (``cells_per_cutoff``, or the
        default of d: 1 in 3D, 2 in 2D); a scattered scene's grid may coarsen below it."""
        return self.cells_per_cutoff or (1 if d == 3 else 2)

    def _buffer(self, name: str, size: int, dtype) -> np.ndarray:
        """A reusable work array of at least ``size`` entries (grown by a quarter when short)."""
        buf = self._buffers.get(name)
        if buf is None or buf.shape[0] < size:
            buf = np.empty(size + size // 4 + 16, dtype=dtype)
            self._buffers[name] = buf
        return buf

    def build_sorted(self, x: np.ndarray, box: tuple | None = None) -> np.ndarray:
        """Sort x (n, d) by cell in place, build lists and slabs; return the permutation.
        box: x's (lo, hi) bounds when known (from the displacement check)."""
        n, d = x.shape
        lo, cell, dims = grid_for(x, self.cutoff / self.cells_per(d), box)
        r = int(np.ceil(self.cutoff / cell - 1e-12))  # stencil half-width in cells (or less)
        reach = run_reach(d, r, cell, self.cutoff)
        axes = np.argsort(-dims, kind="stable").astype(np.int64)
        ncells = int(np.prod(dims))
        perm = self._buffer("perm", n, np.int64)[:n]
        key = self._buffer("key", n, np.int64)[:n]
        start = self._buffer("start", ncells + 1, np.int64)[: ncells + 1]
        cell_sort(x, lo, cell, dims, axes, perm, key, start, self._buffer("scratch", n, np.int64))
        if self._tmp is None or self._tmp.shape != x.shape:
            self._tmp = np.empty_like(x)
        if self._x_ref is None or self._x_ref.shape != x.shape:
            self._x_ref = np.empty_like(x)
        permute_rows_ref(x, perm, self._tmp, self._x_ref)  # x_ref: the sorted x
        if self.offsets.shape[0] != n + 1:
            self.offsets = np.zeros(n + 1, dtype=np.int64)
        if self.upper.shape[0] != n:
            self.upper = np.empty(n, dtype=np.int64)
        if d == 3:
            kernel = sorted_upper_3d
        elif d == 2:
            kernel = sorted_upper_2d
        else:
            raise ValueError(f"sorted neighbour lists support 2 or 3 dimensions, not {d}")
        chunk = self.chunk
        nch = max((n + chunk - 1) // chunk, 1)
        counts = self._buffer("counts", n, np.int64)[:n]
        rstart = self._buffer("rstart", n, np.int64)[:n]
        need = self._buffer("need", nch, np.int64)[:nch]
        sdims = np.ascontiguousarray(dims[axes])
        while True:  # one sweep, unless the room per particle (cap) was too small
            cap = self._cap
            if nch * (chunk * cap + SINK) >= 2**32:  # the kernels index with uint32
                raise ValueError(
                    f"{n} particles need more than 2^32 list slots; use fewer "
                    "particles per run or a smaller neighbour_skin"
                )
            buf = self._buffer("upper_halves", nch * (chunk * cap + SINK), np.int32)
            bad = kernel(
                x, self.cutoff, key, start, sdims, r, reach, chunk, cap, buf, counts, rstart, need
            )
            # next time: room for the fullest chunk, with a margin
            self._cap = int(np.ceil(1.1 * int(need.max(initial=0)) / chunk)) + 2
            if bad == 0:
                break
            self.overflows += 1
        # slabs at least 2r cells of the slowest axis thick (two cutoffs): a slab's particles
        # reach r cells into each neighbour slab, so slabs of one parity never share one;
        # cut where they carry equal work (see slab_edges)
        plane = int(np.prod(sdims[1:]))
        layer_start = start[::plane]  # (layers+1,): particles of each layer of the slowest axis
        sizes = np.diff(layer_start)
        work = sizes.copy()
        if n:  # plus each layer's upper-half entries (reduceat: a value, not 0, when empty;
            # indices clamped to n - 1 for empty trailing layers, which drops nothing: the last
            # particle has no j > i)
            work += np.where(
                sizes > 0, np.add.reduceat(counts, np.minimum(layer_start[:-1], n - 1)), 0
            )
        edges = slab_edges(work, 2 * r)
        self.slabs = layer_start[edges].astype(np.int64)
        total = 2 * int(counts.sum())
        if self.indices.shape[0] < total:
            self.indices = np.empty(int(total * 1.25) + 16, dtype=np.int32)
        assemble_lists(
            buf,
            counts,
            rstart,
            self.slabs,
            self.offsets,
            self.upper,
            self.indices,
            self._buffer("fill", n, np.int64)[:n],
        )
        self._slab_work = np.diff(self.offsets[self.slabs])
        self.tasks = slab_schedule(self._slab_work, numba.get_num_threads())
        self.cell = cell
        self._grid = (start, sdims, lo, axes)
        self.n_extra = 0
        self.builds += 1
        return perm

    def reschedule(self, threads: int) -> None:
        """Spread the slabs over ``threads`` tasks (:func:`slab_schedule`) if the lists were
        built for another count: the stepper changed the thread count between rebuilds. The
        slabs, and so the results, stay the same."""
        if self.tasks.shape[1] != max(1, int(threads)) and self.builds:
            self.tasks = slab_schedule(self._slab_work, threads)

    def warm_up(self, d: int) -> None:
        """Compile (or load) the kernels of a patched refresh, which a run may first need many
        steps in: a throwaway list over two particles of dimension d, just beyond the cutoff,
        moved to within h of each other (one missing pair)."""
        if self.skin == 0.0:
            return  # every refresh builds: no patch
        x = np.zeros((2, d))
        x[1, 0] = self.cutoff + 0.01 * self.h  # not listed; both move to within h
        nb = SortedNeighbourList(self.h, self.skin)
        nb.patch_max_fraction, nb.patch_max_move = 1.0, np.inf
        nb.refresh(x)
        y = nb._x_ref.copy()
        step = 0.5 * self.skin + 0.01 * self.h
        y[np.argmin(y[:, 0]), 0] += step
        y[np.argmax(y[:, 0]), 0] -= step
        nb.refresh(y, patch=True)
        if nb.n_extra != 1:
            raise RuntimeError("neighbour-list warm-up: the patch found no pair")

    def build(self, x: np.ndarray) -> None:  # a plain build would break the sorted invariant
        raise TypeError("SortedNeighbourList rebuilds through refresh(), which re-sorts")

    # a patch is tried while movers are at most this fraction of the particles and have moved
    # at most this many h; beyond that a build is cheaper (or the scan too wide). A patch
    # costs about twice as much a mover as a build a particle, so it pays up to a quarter of
    # movers; tighter limits rebuilt far more often in a splash
    patch_max_fraction = 0.25
    patch_max_move = 2.0

    def refresh(self, x: np.ndarray, patch: bool = False):  # type: ignore[override]
        """Rebuild (and re-sort) when some particle moved more than half the skin; returns the
        permutation, or None when the lists were kept.

        With ``patch`` (for passes over upper halves that test r < h themselves: the impulse
        passes), a few movers are answered by
        :func:`~mfsim.solvers.neighbours.patching.patch_pairs` instead: the lists are kept and
        the pairs they lack are put in ``extra_offsets`` / ``extra_indices`` (j > i), which
        the pass must take as well. Deterministic: the choice and the pairs depend on x and the
        last build only.
        """
        self.n_extra = 0
        if self._x_ref is None or self.skin == 0.0 or self._x_ref.shape != x.shape:
            return self.build_sorted(x)
        n = x.shape[0]
        move2 = (0.5 * self.skin) ** 2
        m2, movers = self._displacements(x, move2)
        disp2 = self._disp2
        if m2 <= move2:
            return None
        if not patch or m2 > (self.patch_max_move * self.h) ** 2:
            return self.build_sorted(x, self._box)
        if movers > self.patch_max_fraction * n:
            return self.build_sorted(x, self._box)
        start, sdims, lo, axes = self._grid  # type: ignore[misc]
        mv = self._movers[:movers]
        found = self._buffer("found", movers, np.int64)[:movers]
        while True:  # room for a few pairs a mover (typically 0-2); regrown if short
            cap = self._patch_cap
            out = self._buffer("patch_out", 2 * cap * movers, np.int32)
            out = out[: 2 * cap * movers].reshape(movers, cap, 2)
            most = patch_pairs(
                x,
                self._x_ref,
                disp2,
                move2,
                mv,
                self.h,
                self.cutoff,
                self.cell,
                lo,
                axes,
                start,
                sdims,
                out,
                found,
            )
            if most <= cap:
                break
            self._patch_cap = 2 * most
        m = int(found.sum())
        pairs = self._buffer("extra_pairs", 2 * m + 2, np.int32)[: 2 * m].reshape(m, 2)
        gather_pairs(out, found, pairs)
        if m:  # pairs sorted by (i, j): temporaries of m (missing pairs), not of n
            pairs = pairs[np.lexsort((pairs[:m, 1], pairs[:m, 0]))]
            if self.extra_offsets.shape[0] != n + 1:
                self.extra_offsets = np.zeros(n + 1, dtype=np.int64)
            fill_offsets(np.ascontiguousarray(pairs[:, 0]), self.extra_offsets)
            self.extra_indices = np.ascontiguousarray(pairs[:, 1])
            self.extra_rows = (int(pairs[0, 0]), int(pairs[-1, 0]) + 1)
        self.n_extra = m
        self.patched_pairs += m
        self.patches += 1
        return None
