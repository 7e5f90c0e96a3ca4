"""Explicit vector code for three inner loops, each beside a plain form with the same results.

The helpers take 8 entries at a time; the kernels call them in strides of 8 and do the last
entries of an array one at a time:

* :func:`hits8` (the 3D list sweep, :func:`mfsim.solvers.neighbours.sorted_upper_3d`): of the
  candidates ``j0 .. j0 + lanes - 1``, append those with ``|x_j - x_i|^2 < c2`` to a row;
* :func:`near8` (the cut to h, :func:`mfsim.solvers.neighbours.near_upper`): of 8 listed
  entries, append those with ``not (|x_j - x_i|^2 >= h2)``;
* :func:`dist8` (relaxation, :func:`mfsim.solvers.ddr_kernels_3d.relax_multi`): r and
  ``max(1 - r / h, 0)`` of 8 listed entries.

LLVM does not vectorize the list-building loops by itself: each hit is appended to a row (a
compress), and the loops are short (a few candidates a run in the sweep, about 18 entries an
upper row in the cut). Each helper has three forms, one per *vector path*
(:func:`mfsim.jit.vector_path` picks one per process; ``MFSIM_SIMD`` overrides it):

``"8"`` (CPUs with AVX-512)
    8 lanes as LLVM IR: the hits packed in a register (``llvm.experimental.vector.compress``,
    one instruction with AVX-512), then one store masked to the first ``count`` lanes. Not a
    compress *to memory* (``llvm.masked.compressstore``): AMD Zen 4 runs ``vpcompressd m32{k}``
    as slow microcode. x[j] of listed entries is loaded lane by lane, not gathered: Zen 4's
    8-lane gathers are slower even than scalar loads. :func:`dist8` takes the square root on
    8 lanes (the scalar one is relaxation's slowest step there).
``"4"`` (AVX2)
    Two groups of 4 lanes. AVX2 has no compress: LLVM expands one into a store per lane and
    its masked stores are slow, so the sweep packs its hits with a table: the lanes of the
    hits of each 4-bit mask, added to j0 (the candidates are consecutive), stored unmasked
    (slots after the hits, within the 8, get junk the next store overwrites). The cut's
    entries are not consecutive and its stores must stay within the row (rows are cut in
    parallel): it runs the plain form, faster on AMD Zen 3 than either vector form.
    :func:`dist8` on two 4-lane vectors.
``"0"`` (any CPU)
    Plain numba, one entry at a time, stores branch-free: every entry stored at the row's end,
    the end advanced on a hit.

All forms give the same values, bit for bit: the same IEEE operations in the same order per
lane (``((t0*t0) + (t1*t1)) + (t2*t2)``; no fast-math flags, so no FMA contraction), the same
comparisons, and the hits in order. The kernels call :func:`hits8`, :func:`near8` and
:func:`dist8`, numba overloads that resolve to the path's forms when a kernel is compiled; the
path is part of every kernel's cache key (:mod:`mfsim.jit`). The forms are also importable by
name (``HITS8[path]``, ``NEAR8[path]``, ``DIST8[path]``) for the tests.

The IR names its intrinsics as the llvmlite of numba 0.68 (LLVM 22) spells them, with opaque
pointers (``.p0``); the masked store is called in its older form, with the alignment as an
``i32`` operand, which LLVM still reads (it upgrades the call). If a later LLVM stops reading
them, :func:`probe` fails and the plain path runs. Numba caches the kernels that call these per
*their* source files (neighbours/sweeps.py, neighbours/cut.py, ddr_kernels_3d.py): after
editing this module, clear the ``__pycache__`` ``*.nbi``/``*.nbc`` files or use a fresh
``NUMBA_CACHE_DIR``.
"""

from __future__ import annotations

import math
import os
import signal
import subprocess
import sys
import types as pytypes
from pathlib import Path

import numba
import numpy as np
from llvmlite import ir
from numba import types
from numba.core import cgutils
from numba.extending import intrinsic, overload

from mfsim.jit import PATHS, kernel, vector_path

_DBL = ir.DoubleType()
_I1 = ir.IntType(1)
_I8 = ir.IntType(8)
_I32 = ir.IntType(32)
_I64 = ir.IntType(64)
_V24D = ir.VectorType(_DBL, 24)
_V8I32 = ir.VectorType(_I32, 8)
_U = numba.uint32  # unsigned indices: no negative-index wraparound select per access


def _vd(w):
    return ir.VectorType(_DBL, w)


def _vi(w):
    return ir.VectorType(_I32, w)


def _splat(builder, value, vty):
    """A vector of vty with every lane = value."""
    undef = ir.Constant(vty, ir.Undefined)
    one = builder.insert_element(undef, value, ir.Constant(_I32, 0))
    return builder.shuffle_vector(
        one, undef, ir.Constant(ir.VectorType(_I32, vty.count), [0] * vty.count)
    )


def _r2(builder, comps, xi):
    """|x_j - x_i|^2 per lane, in the scalar code's order: ((t0*t0) + (t1*t1)) + (t2*t2)."""
    vty = comps[0].type
    t = [builder.fsub(c, _splat(builder, v, vty)) for c, v in zip(comps, xi)]
    return builder.fadd(
        builder.fadd(builder.fmul(t[0], t[0]), builder.fmul(t[1], t[1])), builder.fmul(t[2], t[2])
    )


def _live(builder, lanes, first, w):
    """Which of lanes first .. first + w - 1 (of 8) are below ``lanes`` (i64, 0..8): <w x i1>."""
    lane = ir.Constant(_vi(w), list(range(first, first + w)))
    return builder.icmp_signed("<", lane, _splat(builder, builder.trunc(lanes, _I32), _vi(w)))


def _group(builder, j8, first, w):
    """Lanes first .. first + w - 1 of the <8 x i32> j8, as <w x i32>."""
    if w == 8:
        return j8
    return builder.shuffle_vector(
        j8, ir.Constant(_V8I32, ir.Undefined), ir.Constant(_vi(w), list(range(first, first + w)))
    )


def _rows(builder, data, j, live):
    """The 3 components of x[j] for the lanes of j (<w x i32>), as three <w x double>; a dead
    lane (not live) reads row 0 (valid whenever x has a row). Loaded lane by lane (scalar
    loads into the vectors), not by masked gathers (slower on AMD Zen 4 even than scalar
    code)."""
    w = j.type.count
    comps = [ir.Constant(_vd(w), None)] * 3
    for k in range(w):
        lane = ir.Constant(_I32, k)
        jk = builder.select(
            builder.extract_element(live, lane),
            builder.zext(builder.extract_element(j, lane), _I64),
            ir.Constant(_I64, 0),
        )
        row = builder.mul(jk, ir.Constant(_I64, 3))
        for c in range(3):
            at = builder.gep(data, [builder.add(row, ir.Constant(_I64, c))], inbounds=True)
            comps[c] = builder.insert_element(comps[c], builder.load(at, align=8), lane)
    return comps


def _mask_bits(builder, keep):
    """The <w x i1> keep as an i8 of bits (lane k = bit k)."""
    bits = builder.bitcast(keep, ir.IntType(keep.type.count))
    return bits if keep.type.count == 8 else builder.zext(bits, _I8)


def _popcount(builder, keep):
    """How many lanes of keep are set (i64)."""
    fn = cgutils.get_or_insert_function(
        builder.module, ir.FunctionType(_I8, [_I8]), "llvm.ctpop.i8"
    )
    return builder.zext(builder.call(fn, [_mask_bits(builder, keep)]), _I64)


def _append_compress(builder, j, dest, keep):
    """Store the lanes of j (<w x i32>) where keep, packed and in order, from dest; return how
    many (i64). Packed in a register, then stored under a mask of the first ``count`` lanes
    (the same slots a compress store writes; see the module's docstring)."""
    w = j.type.count
    vi, vb = _vi(w), ir.VectorType(_I1, w)
    mod = builder.module
    compress = cgutils.get_or_insert_function(
        mod, ir.FunctionType(vi, [vi, vb, vi]), f"llvm.experimental.vector.compress.v{w}i32"
    )
    packed = builder.call(compress, [j, keep, ir.Constant(vi, ir.Undefined)])
    count = _popcount(builder, keep)
    store = cgutils.get_or_insert_function(
        mod,
        ir.FunctionType(ir.VoidType(), [vi, dest.type, _I32, vb]),
        f"llvm.masked.store.v{w}i32.p0",
    )
    builder.call(store, [packed, dest, ir.Constant(_I32, 4), _live(builder, count, 0, w)])
    return count


def _lane_table(builder, w):
    """A constant [2^w x <w x i32>]: row m holds the lanes of m's set bits, in order (then 0)."""
    mod = builder.module
    name = f"mfsim_simd_lanes{w}"
    table = mod.globals.get(name)
    if table is None:
        rows = []
        for m in range(1 << w):
            lanes = [k for k in range(w) if m >> k & 1]
            rows.append(ir.Constant(_vi(w), lanes + [0] * (w - len(lanes))))
        value = ir.Constant(ir.ArrayType(_vi(w), 1 << w), rows)
        table = ir.GlobalVariable(mod, value.type, name)
        table.linkage = "internal"
        table.global_constant = True
        table.initializer = value
    return table


def _append_table(builder, jbase, dest, keep):
    """Store jbase + k (i32) for the lanes k of keep (<w x i1>), packed and in order, from
    dest, by one unmasked store of w slots (after the hits: junk); return how many (i64)."""
    w = keep.type.count
    row = builder.zext(_mask_bits(builder, keep), _I64)
    at = builder.gep(_lane_table(builder, w), [ir.Constant(_I64, 0), row], inbounds=True)
    packed = builder.add(_splat(builder, jbase, _vi(w)), builder.load(at, align=4 * w))
    builder.store(packed, builder.bitcast(dest, _vi(w).as_pointer()), align=4)
    return _popcount(builder, keep)


def _is(a, ndim, dtype):
    return isinstance(a, types.Array) and a.ndim == ndim and a.layout == "C" and a.dtype == dtype


def _make_hits8(w, table):
    """hits8 in groups of w lanes, appended by compress (table False) or by the lane table."""

    @intrinsic
    def hits8_ir(typingctx, x, j0, lanes, xi0, xi1, xi2, c2, buf, p):
        if not (_is(x, 2, types.float64) and _is(buf, 1, types.int32)):
            return None
        sig = types.int64(
            x,
            types.int64,
            types.int64,
            types.float64,
            types.float64,
            types.float64,
            types.float64,
            buf,
            types.int64,
        )

        def codegen(context, builder, signature, args):
            xa, j0v, lanes_v, a0, a1, a2, c2v, ba, pv = args
            xary = context.make_array(signature.args[0])(context, builder, xa)
            bary = context.make_array(signature.args[7])(context, builder, ba)
            # rows j0..j0+7 as one load of 24 doubles, split into the three components
            row = builder.gep(xary.data, [builder.mul(j0v, ir.Constant(_I64, 3))], inbounds=True)
            block = builder.load(builder.bitcast(row, _V24D.as_pointer()), align=8)
            undef = ir.Constant(_V24D, ir.Undefined)
            dest = builder.gep(bary.data, [pv], inbounds=True)
            count = ir.Constant(_I64, 0)
            for g in range(0, 8, w):
                comps = [
                    builder.shuffle_vector(
                        block, undef, ir.Constant(_vi(w), [3 * (g + k) + c for k in range(w)])
                    )
                    for c in range(3)
                ]
                hit = builder.fcmp_ordered(
                    "<", _r2(builder, comps, (a0, a1, a2)), _splat(builder, c2v, _vd(w))
                )
                keep = builder.and_(hit, _live(builder, lanes_v, g, w))
                at = builder.gep(dest, [count], inbounds=True)
                jbase = builder.add(builder.trunc(j0v, _I32), ir.Constant(_I32, g))
                if table:
                    n = _append_table(builder, jbase, at, keep)
                else:
                    j = builder.add(
                        _splat(builder, jbase, _vi(w)), ir.Constant(_vi(w), list(range(w)))
                    )
                    n = _append_compress(builder, j, at, keep)
                count = builder.add(count, n)
            return count

        return sig, codegen

    return hits8_ir


def _make_near8(w):
    """near8 in groups of w lanes, appended by compress and masked store."""

    @intrinsic
    def near8_ir(typingctx, x, indices, p, lanes, xi0, xi1, xi2, h2, out, q):
        if not (
            _is(x, 2, types.float64) and _is(indices, 1, types.int32) and _is(out, 1, types.int32)
        ):
            return None
        sig = types.int64(
            x,
            indices,
            types.int64,
            types.int64,
            types.float64,
            types.float64,
            types.float64,
            types.float64,
            out,
            types.int64,
        )

        def codegen(context, builder, signature, args):
            xa, ia, pv, lanes_v, a0, a1, a2, h2v, oa, qv = args
            xary = context.make_array(signature.args[0])(context, builder, xa)
            iary = context.make_array(signature.args[1])(context, builder, ia)
            oary = context.make_array(signature.args[8])(context, builder, oa)
            src = builder.gep(iary.data, [pv], inbounds=True)
            j8 = builder.load(builder.bitcast(src, _V8I32.as_pointer()), align=4)
            dest = builder.gep(oary.data, [qv], inbounds=True)
            count = ir.Constant(_I64, 0)
            for g in range(0, 8, w):
                j = _group(builder, j8, g, w)
                live = _live(builder, lanes_v, g, w)
                comps = _rows(builder, xary.data, j, live)
                # the kernels skip r2 >= h2: keep "not (r2 >= h2)", i.e. unordered or less
                keep = builder.fcmp_unordered(
                    "<", _r2(builder, comps, (a0, a1, a2)), _splat(builder, h2v, _vd(w))
                )
                at = builder.gep(dest, [count], inbounds=True)
                count = builder.add(
                    count, _append_compress(builder, j, at, builder.and_(keep, live))
                )
            return count

        return sig, codegen

    return near8_ir


def _make_dist8(w):
    """dist8 in groups of w lanes."""

    @intrinsic
    def dist8_ir(typingctx, x, indices, p, lanes, xi0, xi1, xi2, inv_h, rbuf, wbuf, q):
        if not (
            _is(x, 2, types.float64)
            and _is(indices, 1, types.int32)
            and _is(rbuf, 1, types.float64)
            and _is(wbuf, 1, types.float64)
        ):
            return None
        sig = types.none(
            x,
            indices,
            types.int64,
            types.int64,
            types.float64,
            types.float64,
            types.float64,
            types.float64,
            rbuf,
            wbuf,
            types.int64,
        )

        def codegen(context, builder, signature, args):
            xa, ia, pv, lanes_v, a0, a1, a2, ih, ra, wa, qv = args
            xary = context.make_array(signature.args[0])(context, builder, xa)
            iary = context.make_array(signature.args[1])(context, builder, ia)
            rary = context.make_array(signature.args[8])(context, builder, ra)
            wary = context.make_array(signature.args[9])(context, builder, wa)
            src = builder.gep(iary.data, [pv], inbounds=True)
            j8 = builder.load(builder.bitcast(src, _V8I32.as_pointer()), align=4)
            vd = _vd(w)
            sqrt = cgutils.get_or_insert_function(
                builder.module, ir.FunctionType(vd, [vd]), f"llvm.sqrt.v{w}f64"
            )
            one = _splat(builder, ir.Constant(_DBL, 1.0), vd)
            zero = ir.Constant(vd, None)
            for g in range(0, 8, w):
                j = _group(builder, j8, g, w)
                comps = _rows(builder, xary.data, j, _live(builder, lanes_v, g, w))
                r = builder.call(sqrt, [_r2(builder, comps, (a0, a1, a2))])
                a = builder.fsub(one, builder.fmul(r, _splat(builder, ih, vd)))
                # numba's max(a, 0.0): 0.0 where 0.0 > a (ordered), else a (so NaN stays NaN)
                wt = builder.select(builder.fcmp_ordered(">", zero, a), zero, a)
                at = builder.add(qv, ir.Constant(_I64, g))
                for buf, val in ((rary, r), (wary, wt)):
                    dest = builder.gep(buf.data, [at], inbounds=True)
                    builder.store(val, builder.bitcast(dest, vd.as_pointer()), align=8)
            return context.get_dummy_value()

        return sig, codegen

    return dist8_ir


# ---------------------------------------------------------------- the plain forms
@kernel(inline="always")
def hits8_plain(x, j0, lanes, xi0, xi1, xi2, c2, buf, p):
    """The plain :func:`hits8`: candidate by candidate, every one stored at the row's end and
    the end advanced on a hit (slots after the hits, within ``lanes``, get junk)."""
    c = 0
    for k in range(lanes):
        j = _U(j0 + k)
        t0 = x[j, 0] - xi0
        t1 = x[j, 1] - xi1
        t2 = x[j, 2] - xi2
        buf[_U(p + c)] = j
        c += t0 * t0 + t1 * t1 + t2 * t2 < c2
    return c


@kernel(inline="always")
def near8_plain(x, indices, p, lanes, xi0, xi1, xi2, h2, out, q):
    """The plain :func:`near8`, branch-free as :func:`hits8_plain`."""
    c = 0
    for k in range(lanes):
        j = indices[_U(p + k)]
        ju = _U(j)
        t0 = x[ju, 0] - xi0
        t1 = x[ju, 1] - xi1
        t2 = x[ju, 2] - xi2
        out[_U(q + c)] = j
        c += not (t0 * t0 + t1 * t1 + t2 * t2 >= h2)  # the kernels' skip, negated
    return c


@kernel(inline="always")
def dist8_plain(x, indices, p, lanes, xi0, xi1, xi2, inv_h, rbuf, wbuf, q):
    """The plain :func:`dist8`: the ``lanes`` live entries only."""
    for k in range(lanes):
        j = _U(indices[_U(p + k)])
        t0 = x[j, 0] - xi0
        t1 = x[j, 1] - xi1
        t2 = x[j, 2] - xi2
        r = math.sqrt(t0 * t0 + t1 * t1 + t2 * t2)
        rbuf[_U(q + k)] = r
        wbuf[_U(q + k)] = max(1.0 - r * inv_h, 0.0)


# the forms of each path
HITS8 = {"8": _make_hits8(8, table=False), "4": _make_hits8(4, table=True), "0": hits8_plain}
NEAR8 = {"8": _make_near8(8), "4": near8_plain, "0": near8_plain}
DIST8 = {"8": _make_dist8(8), "4": _make_dist8(4), "0": dist8_plain}


# ---------------------------------------------------------------- what the kernels call
def hits8(x, j0, lanes, xi0, xi1, xi2, c2, buf, p):
    """Append to ``buf[p:]`` the j in ``j0 .. j0 + lanes - 1`` with ``|x_j - x_i|^2 < c2``, in
    ascending order, and return how many (int64).

    x (n, 3) C-contiguous float64 with ``j0 + 8 <= n`` (rows j0 .. j0 + 7 may be read; lanes
    0..8); xi0..xi2 the position of i; buf int32: only its 8 slots from p are written (the
    hits, then, depending on the path, junk or nothing).
    """
    return HITS8["0"](x, j0, lanes, xi0, xi1, xi2, c2, buf, p)


def near8(x, indices, p, lanes, xi0, xi1, xi2, h2, out, q):
    """Append to ``out[q:]`` the j of ``indices[p : p + lanes]`` with
    ``not (|x_j - x_i|^2 >= h2)`` (the pair kernels' skip, negated), in order; return how many.

    x (n, 3) C-contiguous float64; indices, out int32 with ``p + 8 <= len(indices)`` (the 8
    indices may be read; the lanes past ``lanes`` read row 0 or nothing and are not kept); only
    out's slots ``q .. q + lanes - 1`` are written (the hits, then junk or nothing), so rows cut
    in parallel never write into each other.
    """
    return NEAR8["0"](x, indices, p, lanes, xi0, xi1, xi2, h2, out, q)


def dist8(x, indices, p, lanes, xi0, xi1, xi2, inv_h, rbuf, wbuf, q):
    """Relaxation's distances and weights for 8 listed entries: for k < lanes, with j =
    ``indices[p + k]``, ``rbuf[q + k] = r = sqrt(|x_j - x_i|^2)`` and ``wbuf[q + k] =
    max(1 - r * inv_h, 0)``, the scalar code's operations (so its values, bit for bit).

    x (n, 3) C-contiguous float64; indices int32 with ``p + 8 <= len(indices)``; rbuf, wbuf
    float64 with ``q + 8`` slots: the 8 from q may be written, those past ``lanes`` (0..8) with
    values that mean nothing (the caller reads only its live entries).
    """
    DIST8["0"](x, indices, p, lanes, xi0, xi1, xi2, inv_h, rbuf, wbuf, q)


@overload(hits8, inline="always")
def _hits8_of_path(x, j0, lanes, xi0, xi1, xi2, c2, buf, p):
    form = HITS8[vector_path()]
    return lambda x, j0, lanes, xi0, xi1, xi2, c2, buf, p: form(
        x, j0, lanes, xi0, xi1, xi2, c2, buf, p
    )


@overload(near8, inline="always")
def _near8_of_path(x, indices, p, lanes, xi0, xi1, xi2, h2, out, q):
    form = NEAR8[vector_path()]
    return lambda x, indices, p, lanes, xi0, xi1, xi2, h2, out, q: form(
        x, indices, p, lanes, xi0, xi1, xi2, h2, out, q
    )


@overload(dist8, inline="always")
def _dist8_of_path(x, indices, p, lanes, xi0, xi1, xi2, inv_h, rbuf, wbuf, q):
    form = DIST8[vector_path()]
    return lambda x, indices, p, lanes, xi0, xi1, xi2, inv_h, rbuf, wbuf, q: form(
        x, indices, p, lanes, xi0, xi1, xi2, inv_h, rbuf, wbuf, q
    )


# ---------------------------------------------------------------- the probe
def _probe_run(x, indices, c2, counts, buf, rbuf, wbuf):
    """Every (start, lanes) of the three helpers of one path (the globals _hits, _near,
    _dist of its copy, :func:`_probe_kernel`) over x (24, 3), indices (32,) int32, from row 0's
    position: counts (2, 9, 9) of hits (of hits8 and near8), buf (2, 9, 9, 8) the hits, rbuf
    and wbuf (9, 9, 8) the distances and weights of dist8's live lanes."""
    xi0, xi1, xi2 = x[0, 0], x[0, 1], x[0, 2]
    tmp = np.empty(16, dtype=np.int32)
    r = np.empty(16)
    w = np.empty(16)
    for s in range(9):
        for lanes in range(9):
            n = _hits(x, 2 * s, lanes, xi0, xi1, xi2, c2, tmp, 1)  # noqa: F821
            counts[0, s, lanes] = n
            buf[0, s, lanes, :n] = tmp[1 : 1 + n]
            n = _near(x, indices, 2 * s, lanes, xi0, xi1, xi2, c2, tmp, 1)  # noqa: F821
            counts[1, s, lanes] = n
            buf[1, s, lanes, :n] = tmp[1 : 1 + n]
            inv_h = 1.0 / math.sqrt(c2)
            _dist(x, indices, 2 * s, lanes, xi0, xi1, xi2, inv_h, r, w, 1)  # noqa: F821
            rbuf[s, lanes, :lanes] = r[1 : 1 + lanes]
            wbuf[s, lanes, :lanes] = w[1 : 1 + lanes]


def _probe_kernel(name, hits, near, dist):
    """A kernel named ``name`` (its own cache entry) running :func:`_probe_run` with these
    helpers."""
    env = {**globals(), "_hits": hits, "_near": near, "_dist": dist}
    fn = pytypes.FunctionType(_probe_run.__code__, env, name)
    fn.__qualname__ = name
    return kernel(fn, path_key=False)


_PROBES = {
    path: _probe_kernel(f"_probe{path}", HITS8[path], NEAR8[path], DIST8[path]) for path in PATHS
}


def _probe_case():
    """The probe's input: x (24, 3) with a point near the cutoff and a NaN, indices (32,)
    int32, c2, and zeroed outputs (see :func:`_probe_run`)."""
    rng = np.random.default_rng(0)
    x = rng.uniform(-1.0, 1.0, (24, 3))
    x[3] = x[0] + np.array([0.0, 0.9, 0.0])  # about at the cutoff
    x[5, 1] = np.nan
    indices = rng.integers(0, 24, 32).astype(np.int32)
    return (
        x,
        indices,
        0.81,
        np.zeros((2, 9, 9), np.int64),
        np.zeros((2, 9, 9, 8), np.int32),
        np.zeros((9, 9, 8)),
        np.zeros((9, 9, 8)),
    )


def _same(a: np.ndarray, b: np.ndarray) -> bool:
    """Equal bit for bit (floats: NaN where the other has NaN, any payload)."""
    if a.dtype.kind != "f":
        return np.array_equal(a, b)
    nan = np.isnan(a)
    return np.array_equal(nan, np.isnan(b)) and np.array_equal(
        a[~nan].view(np.int64), b[~nan].view(np.int64)
    )


def _compare(path: str) -> str | None:
    """Run path's probe and the plain one here (compiling them if needed): None if they agree,
    else why not."""
    outs = []
    for name in (path, "0"):
        case = _probe_case()
        try:
            _PROBES[name](*case)
        except Exception as exc:  # a failed compile: numba's or LLVM's error, of any type
            text = str(exc).strip().splitlines()
            return f"{type(exc).__name__}: {text[0] if text else ''}"[:200]
        outs.append(case[3:])
    if not all(_same(a, b) for a, b in zip(*outs)):
        return "its results differ from the plain code's"
    return None


def _in_cache(disp, case) -> bool:
    """Whether numba's cache holds a build of disp for these arguments (loaded, not compiled)."""
    try:
        sig = tuple(numba.typeof(a) for a in case)
        return disp._cache.load_overload(sig, disp.targetctx) is not None
    except Exception:  # no cache, or a numba whose cache works otherwise: not known
        return False


def _run_child(code: str, timeout: float = 900.0) -> str | None:
    """Run ``python -c code`` (this mfsim first on its path): None if it exits 0, else why not
    (its last line of error output, or the signal that ended it). The child runs with
    ``MFSIM_SIMD=0``: a kernel it compiles never probes again."""
    root = str(Path(__file__).resolve().parents[2])
    env = {
        **os.environ,
        "MFSIM_SIMD": "0",
        "PYTHONPATH": os.pathsep.join(
            [root] + [p for p in os.environ.get("PYTHONPATH", "").split(os.pathsep) if p]
        ),
    }
    try:
        done = subprocess.run(
            [sys.executable, "-c", code], env=env, capture_output=True, text=True, timeout=timeout
        )
    except (OSError, subprocess.TimeoutExpired) as exc:
        return f"the check could not run: {type(exc).__name__}"
    if done.returncode == 0:
        return None
    if done.returncode < 0:
        try:
            name = signal.Signals(-done.returncode).name
        except ValueError:
            name = f"signal {-done.returncode}"
        return f"compiling it ended the process with {name}"
    lines = done.stderr.strip().splitlines()
    return (lines[-1] if lines else f"exit status {done.returncode}")[:200]


# what the child process runs: exit status 0 if path's helpers work
_CHILD = (
    "import sys; from mfsim.solvers.simd import _compare; why = _compare({path!r}); "
    "why and sys.exit(why)"
)


def probe(path: str) -> str | None:
    """Whether path's helpers compile and give the plain ones' results, bit for bit, on a
    small case (points inside, at and beyond the cutoff, a NaN): None if so, else why not (one
    line). The first time (while no build of the probe is in numba's cache) they are compiled
    in a child process, as an LLVM that does not know an intrinsic may crash rather than raise;
    then here."""
    if not _in_cache(_PROBES[path], _probe_case()):
        why = _run_child(_CHILD.format(path=path))
        if why is not None:
            return why
    return _compare(path)
