"""Slabs of the slowest grid axis, the unit of the parallel passes, and their schedule."""

from __future__ import annotations

import numpy as np

from mfsim.jit import kernel


def slab_edges(work: np.ndarray, thick: int) -> np.ndarray:
    """Where to cut L layers of the slowest axis into slabs: (P+1,) layer indices from 0 to L.

    work (L,) is each layer's share of a pass (row entries plus particles); every slab is at
    least ``thick`` layers (two cutoffs), and the cuts make the slabs' work as equal as that
    allows. P depends on the layers alone, never on the thread count (the slabs fix the
    visiting order, hence the results): with P_max = L // thick slabs possible, P is P_max
    below 4, 4 up to 7, and from 8 on the largest multiple of 8 up to 3/4 of P_max (at
    least 8). So each parity has 4 or more slabs of nearly equal work when there is room
    (balanced on 2 and 4 threads, all busy up to 4 or more) and each cut has room to move.
    """
    n_layers = int(work.shape[0])
    p_max = max(n_layers // thick, 1)
    if p_max < 8:
        p = p_max if p_max < 4 else 4
    else:
        p = max(8, 8 * ((3 * p_max) // 32))
    return _slab_cuts(np.ascontiguousarray(work, dtype=np.float64), p, int(thick))


@kernel
def _slab_cuts(work, p, thick):
    """The cuts of :func:`slab_edges` for p slabs (compiled: it runs at every build)."""
    n_layers = work.shape[0]
    cum = np.zeros(n_layers + 1)
    for i in range(n_layers):
        cum[i + 1] = cum[i] + work[i]
    edges = np.zeros(p + 1, dtype=np.int64)
    edges[p] = n_layers
    for k in range(1, p):  # nearest cut to the ideal share, kept room for the slabs left
        lo, hi = edges[k - 1] + thick, n_layers - (p - k) * thick
        target = cum[n_layers] * k / p
        c = min(max(np.searchsorted(cum, target), lo), hi)
        if c > lo and abs(cum[c - 1] - target) <= abs(cum[c] - target):
            c -= 1
        edges[k] = c
    return edges


def slab_schedule(work: np.ndarray, tasks: int) -> np.ndarray:
    """Which slabs each of ``tasks`` parallel tasks runs, per parity: (2, tasks, L) int64,
    rows padded with -1. work (m,): each slab's cost (its list entries). Longest slab first
    to the least loaded task (LPT), so a parity's slabs are spread by work, not by count
    (slabs differ by 25 % where a lattice of particles aliases with the cells). Ties go to
    the lower task and slab: the schedule depends on the inputs only.
    """
    m = work.shape[0]
    tasks = max(1, int(tasks))
    lanes: list[list[list[int]]] = [[[] for _ in range(tasks)] for _ in range(2)]
    for parity in range(2):
        load = [0] * tasks
        slabs = sorted(range(parity, m, 2), key=lambda s: (-int(work[s]), s))
        for s in slabs:
            g = min(range(tasks), key=lambda t: (load[t], t))
            lanes[parity][g].append(s)
            load[g] += int(work[s])
    width = max(1, max(len(lane) for par in lanes for lane in par))
    out = np.full((2, tasks, width), -1, dtype=np.int64)
    for parity in range(2):
        for g, lane in enumerate(lanes[parity]):
            out[parity, g, : len(lane)] = sorted(lane)
    return out
