"""Emission (``[[emitters]]``): reserved particles enter the active set, layer by layer.

The solver arrays hold every particle the emitters' schedule can emit
(:mod:`mfsim.scene.emitters`) from the start. In the solver's order they sit behind the
active prefix ``[0, n_active)`` and the particles that left through an open side::

    [ active | left | reserved ]        n_exist = active + left (the particles that exist)

A reserved particle has never been permuted (the passes, re-sorts and the outflow step touch
the active prefix only), so the one at ``n_exist`` is seeding index ``n_exist``: particles get
their seeding indices in the order they are emitted, and the particles that exist are always
the first ``n_exist`` of the seeding order (what frames store). Emitting k particles rotates
the rows ``[n_active, n_exist + k)`` by k (the k reserved ones come first, the left ones move
back), writes their state there and grows ``n_active`` by k; the solver then re-makes its
plan over the longer prefix and rebuilds its neighbour lists at the next refresh.

:meth:`Emission.emit` runs after every step (and once at time 0, before the first frame),
with the time after the step: layer k of emitter e is due at ``t_k = t_a + (k - k_a)
interval_e`` (``t_a = start``, ``k_a = 0`` until a pause), and a due layer enters
``speed (t - t_k)`` downstream of the opening with the emitter's velocity, so consecutive
layers are one spacing apart along the flow for fixed and adaptive steps alike. Due layers
enter in the order of their due times (ties: the emitter listed first). A layer with a
particle closer than :data:`~mfsim.scene.emitters.CLEARANCE` spacing to a particle in the
simulation (or to one of the same layer's, which cannot happen on the lattice) waits: the
emitter pauses, says so once, and restarts at the opening when it is clear, its schedule
shifted (``t_a`` = that time); a paused emitter's layers are given up at its end time.
"""

from __future__ import annotations

import sys

import numpy as np

from mfsim.jit import kernel
from mfsim.scene.emitters import CLEARANCE, DUE_SLACK, EmitterArrays


@kernel
def too_close(pts, x, r2):
    """Whether some point of pts (m, d) lies closer than sqrt(r2) to some row of x (n, d).

    One pass over x: a row outside the points' bounding box grown by the radius is skipped
    after d comparisons, so the cost is about n d plus m per row near the opening."""
    m, d = pts.shape
    if m == 0:
        return False
    r = np.sqrt(r2)
    lo = np.empty(d)
    hi = np.empty(d)
    for a in range(d):
        lo[a] = pts[0, a]
        hi[a] = pts[0, a]
        for p in range(1, m):
            lo[a] = min(lo[a], pts[p, a])
            hi[a] = max(hi[a], pts[p, a])
        lo[a] -= r
        hi[a] += r
    for i in range(x.shape[0]):
        near = True
        for a in range(d):
            if x[i, a] < lo[a] or x[i, a] > hi[a]:
                near = False
                break
        if not near:
            continue
        for p in range(m):
            s = 0.0
            for a in range(d):
                t = x[i, a] - pts[p, a]
                s += t * t
            if s < r2:
                return True
    return False


def rotate_in(arr: np.ndarray, n_active: int, n_exist: int, k: int) -> None:
    """Rows ``[n_exist, n_exist + k)`` of arr move to ``n_active``; ``[n_active, n_exist)``
    (the particles that left) move back by k, keeping their order."""
    if n_exist > n_active:
        seg = arr[n_active : n_exist + k]
        seg[...] = np.concatenate((seg[n_exist - n_active :], seg[: n_exist - n_active]))


class Emission:
    """The emitters' progress in one run and the step that emits their due layers.

    State (in :meth:`state`, so a checkpoint continues exactly): ``layers`` (e,) int64 layers
    emitted, ``anchor_time``, ``anchor_layer`` (e,) the schedule's origin (start and 0 until
    a pause), ``paused``, ``told`` (e,) whether the emitter waits for a clear opening and
    whether it has said so, ``n_exist``. ``notes``: the messages said (also written to
    stderr unless ``quiet``).
    """

    def __init__(self, em: EmitterArrays):
        self.em = em
        e = em.count
        self.layers = np.zeros(e, dtype=np.int64)
        self.anchor_time = em.start.astype(np.float64).copy()
        self.anchor_layer = np.zeros(e, dtype=np.int64)
        self.paused = np.zeros(e, dtype=np.bool_)
        self.told = np.zeros(e, dtype=np.bool_)
        self.n_exist = em.first
        self.notes: list[str] = []
        self.quiet = False
        self.last_count = 0  #: particles the last :meth:`emit` emitted

    def due_time(self, e: int) -> float:
        """When the next layer of emitter e is (or was) due."""
        return float(
            self.anchor_time[e] + (self.layers[e] - self.anchor_layer[e]) * self.em.interval[e]
        )

    def emitted(self) -> int:
        """Particles emitted so far."""
        return self.n_exist - self.em.first

    def emit(self, solver) -> int:
        """Emit every layer due at ``solver.time`` into the solver (see the module docstring);
        returns the particles emitted."""
        em, t = self.em, float(solver.time)
        n_active0 = solver.n_active
        waiting: set[int] = set()
        while True:
            best, best_t = -1, 0.0
            for e in range(em.count):
                if e in waiting or self.layers[e] >= em.layers[e]:
                    continue
                slack = DUE_SLACK * em.interval[e]
                if t >= em.end[e] - slack:  # past its end: no layer is due any more
                    continue
                te = self.due_time(e)
                if te >= em.end[e] - slack or te > t + slack:
                    continue
                if best < 0 or te < best_t:
                    best, best_t = e, te
            if best < 0:
                break
            e = best
            lag = 0.0 if self.paused[e] else max(t - best_t, 0.0)
            pts = em.points[e] + em.velocity[e] * lag
            r = CLEARANCE * em.spacing[e]
            na = solver.n_active
            if too_close(pts, solver.x[:na], r * r):
                waiting.add(e)
                if not self.paused[e]:
                    self.paused[e] = True
                    if not self.told[e]:
                        self.told[e] = True
                        self._say(
                            f"emitters[{e}]: paused at t = {t:.6g}: particles within "
                            f"{r:g} of the opening; it restarts when the opening is clear"
                        )
                continue
            if self.paused[e]:
                self.paused[e] = False
                self.anchor_time[e] = t
                self.anchor_layer[e] = self.layers[e]
            self._insert(solver, e, pts)
            self.layers[e] += 1
        k = solver.n_active - n_active0
        self.last_count = k
        if k:
            solver._emitted(n_active0)
        return k

    def _insert(self, solver, e: int, pts: np.ndarray) -> None:
        em = self.em
        k = pts.shape[0]
        na, ne = solver.n_active, self.n_exist
        if ne + k > solver.x.shape[0]:  # the schedule's count bounds what is emitted
            raise RuntimeError("emitters: more particles due than reserved")
        for arr in solver._emission_arrays():
            rotate_in(arr, na, ne, k)
        s = slice(na, na + k)
        solver.x[s] = pts
        solver.v[s] = em.velocity[e]
        solver.labels[s] = em.label[e]
        solver._place(s, e)
        solver.n_active = na + k
        self.n_exist = ne + k

    def _say(self, msg: str) -> None:
        self.notes.append(msg)
        if not self.quiet:
            print(msg, file=sys.stderr)

    def state(self) -> dict:
        """The emitters' progress (copies), keys prefixed ``emit_``."""
        return {
            "emit_layers": self.layers.copy(),
            "emit_anchor_time": self.anchor_time.copy(),
            "emit_anchor_layer": self.anchor_layer.copy(),
            "emit_paused": self.paused.astype(np.uint8),
            "emit_told": self.told.astype(np.uint8),
            "emit_n_exist": int(self.n_exist),
        }

    def set_state(self, state: dict) -> None:
        """Restore a :meth:`state`."""
        self.layers[...] = state["emit_layers"]
        self.anchor_time[...] = state["emit_anchor_time"]
        self.anchor_layer[...] = state["emit_anchor_layer"]
        self.paused[...] = np.asarray(state["emit_paused"]).astype(np.bool_)
        self.told[...] = np.asarray(state["emit_told"]).astype(np.bool_)
        self.n_exist = int(state["emit_n_exist"])
