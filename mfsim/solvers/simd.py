"""Explicit 8-lane vector code, written as LLVM IR (numba intrinsics): the neighbour lists' sweep
and cut (:func:`hits8`, :func:`near8`) and relaxation's distances (:func:`dist8`).

LLVM does not vectorize the list-building loops by itself: each hit is appended to a row (a
compress), and the loops are short (about 6 candidates a run in the sweep, 18 entries an upper
row in the cut). :func:`hits8` (the sweep: 8 consecutive candidates) and :func:`near8` (the
cut to h: 8 listed entries, loaded lane by lane) test 8 at once and append the hits in one go:
packed in a register (``llvm.experimental.vector.compress``), then one store masked to the
first ``count`` lanes. LLVM lowers the 8-lane vectors to what the CPU has (one AVX-512
register, two AVX2 ones, or scalar code where there is no vector unit), so the kernels stay
portable.

Results are the scalar code's, bit for bit: the same IEEE operations in the same order per
lane (``((t0*t0) + (t1*t1)) + (t2*t2)``, no fast-math flags, so no FMA contraction), the same
comparison, and the packing keeps the hits in order. On three_fluids at 89k (2 threads, same
input, same lists, medians), on the host of sessions 6-8: the 3D sweep 7.1 against 16.7 ms (at 963k
86 against 147), the cut 1.32 against 2.45 ms.

Session 9's host is an AMD EPYC Zen 4 (``znver4``), where two forms that were fast before are
slow: a compress *to memory* (``llvm.masked.compressstore``, ``vpcompressd m32{k}``) runs as
microcode, and the 8-lane gathers (``llvm.masked.gather``) are slower than scalar loads.
There, at 89k on two threads, the whole neighbour pass took 38 ms a step with the compress
store and 17 ms with the register compress and masked store, and the cut 2.8 ms with gathers,
1.9 ms with lane-by-lane loads and 2.4 ms as scalar code. The scalar square root is slow
there too: :func:`dist8` takes relaxation's (and its weights) 8 entries at a time, and the
pass went from 17.0-18.3 to 13.6-14.8 ms a step (same values, bit for bit).

Numba caches the kernels that call these per *their* source file (neighbours.py,
ddr_kernels_3d.py): after editing this module, clear the ``__pycache__`` ``*.nbi``/``*.nbc``
files or use a fresh ``NUMBA_CACHE_DIR``, or the old compiled code loads. The intrinsic names
are LLVM's spelling with opaque pointers (``.p0``), which the llvmlite of numba 0.68 (LLVM 22)
uses. The masked store is called in its older form, with the alignment as an ``i32`` operand,
which LLVM still reads (it upgrades the call to the current form); the tests would fail to
compile if it stopped.
"""

from __future__ import annotations

from llvmlite import ir
from numba import types
from numba.core import cgutils
from numba.extending import intrinsic

_DBL = ir.DoubleType()
_I1 = ir.IntType(1)
_I8 = ir.IntType(8)
_I32 = ir.IntType(32)
_I64 = ir.IntType(64)
_V8D = ir.VectorType(_DBL, 8)
_V24D = ir.VectorType(_DBL, 24)
_V8I32 = ir.VectorType(_I32, 8)
_V8I1 = ir.VectorType(_I1, 8)


def _splat(builder, value, vty):
    """A vector of vty with every lane = value."""
    undef = ir.Constant(vty, ir.Undefined)
    one = builder.insert_element(undef, value, ir.Constant(_I32, 0))
    return builder.shuffle_vector(one, undef,
                                  ir.Constant(ir.VectorType(_I32, vty.count), [0] * vty.count))


def _r2(builder, comps, xi):
    """|x_j - x_i|^2 per lane, in the scalar code's order: ((t0*t0) + (t1*t1)) + (t2*t2)."""
    t = [builder.fsub(c, _splat(builder, v, _V8D)) for c, v in zip(comps, xi)]
    return builder.fadd(builder.fadd(builder.fmul(t[0], t[0]), builder.fmul(t[1], t[1])),
                        builder.fmul(t[2], t[2]))


def _live(builder, lanes):
    """Lanes 0 .. lanes-1 of 8 (lanes: i64, 0..8)."""
    lane = ir.Constant(_V8I32, list(range(8)))
    return builder.icmp_signed("<", lane, _splat(builder, builder.trunc(lanes, _I32), _V8I32))


def _rows8(builder, data, j, live):
    """The 3 components of x[j] for the 8 lanes of j (<8 x i32>), as three <8 x double>; a
    dead lane (not live) reads row 0 (valid whenever x has a row).

    Loaded lane by lane (scalar loads into the vectors), not by masked gathers: on AMD Zen 4
    the 8-lane gathers are slower than this, and slower even than scalar code (see the
    module's docstring)."""
    comps = [ir.Constant(_V8D, None)] * 3
    for k in range(8):
        lane = ir.Constant(_I32, k)
        jk = builder.select(builder.extract_element(live, lane),
                            builder.zext(builder.extract_element(j, lane), _I64),
                            ir.Constant(_I64, 0))
        row = builder.mul(jk, ir.Constant(_I64, 3))
        for c in range(3):
            at = builder.gep(data, [builder.add(row, ir.Constant(_I64, c))], inbounds=True)
            comps[c] = builder.insert_element(comps[c], builder.load(at, align=8), lane)
    return comps


def _append(builder, j, dest, keep):
    """Store the lanes of j (<8 x i32>) where keep, packed and in order, from dest; return
    how many (i64).

    Packed in a register, then stored under a mask of the first ``count`` lanes: the same
    slots written as a compress store, but AMD Zen 4 runs a compress *to memory* (``vpcompressd
    m32{k}``) as slow microcode, where the register form and the masked store are fast.
    """
    mod = builder.module
    compress = cgutils.get_or_insert_function(
        mod, ir.FunctionType(_V8I32, [_V8I32, _V8I1, _V8I32]),
        "llvm.experimental.vector.compress.v8i32")
    packed = builder.call(compress, [j, keep, ir.Constant(_V8I32, ir.Undefined)])
    popcount = cgutils.get_or_insert_function(mod, ir.FunctionType(_I8, [_I8]), "llvm.ctpop.i8")
    count = builder.zext(builder.call(popcount, [builder.bitcast(keep, _I8)]), _I64)
    store = cgutils.get_or_insert_function(
        mod, ir.FunctionType(ir.VoidType(), [_V8I32, dest.type, _I32, _V8I1]),
        "llvm.masked.store.v8i32.p0")
    builder.call(store, [packed, dest, ir.Constant(_I32, 4), _live(builder, count)])
    return count


@intrinsic
def hits8(typingctx, x, j0, lanes, xi0, xi1, xi2, c2, buf, p):
    """Append to ``buf[p:]`` the j in ``j0 .. j0 + lanes - 1`` with
    ``|x_j - x_i|^2 < c2``, in ascending order, and return how many (int64).

    x (n, 3) C-contiguous float64 with ``j0 + 8 <= n`` (rows j0 .. j0 + 7 are read as one
    block; the lanes past ``lanes`` (0..8) are not kept); xi0..xi2 the position of i; buf
    int32, of which at most the 8 slots from p are written (the hits, then nothing).
    """
    if not (isinstance(x, types.Array) and x.ndim == 2 and x.layout == "C"
            and x.dtype == types.float64 and isinstance(buf, types.Array) and buf.ndim == 1
            and buf.layout == "C" and buf.dtype == types.int32):
        return None
    sig = types.int64(x, types.int64, types.int64, types.float64, types.float64,
                      types.float64, types.float64, buf, types.int64)

    def codegen(context, builder, signature, args):
        xa, j0v, lanes_v, a0, a1, a2, c2v, ba, pv = args
        xary = context.make_array(signature.args[0])(context, builder, xa)
        bary = context.make_array(signature.args[7])(context, builder, ba)
        # rows j0..j0+7 as one load of 24 doubles, split into the three components
        row = builder.gep(xary.data, [builder.mul(j0v, ir.Constant(_I64, 3))], inbounds=True)
        block = builder.load(builder.bitcast(row, _V24D.as_pointer()), align=8)
        undef = ir.Constant(_V24D, ir.Undefined)
        comps = [builder.shuffle_vector(block, undef,
                                        ir.Constant(_V8I32, [3 * k + c for k in range(8)]))
                 for c in range(3)]
        hit = builder.fcmp_ordered("<", _r2(builder, comps, (a0, a1, a2)),
                                   _splat(builder, c2v, _V8D))
        j = builder.add(_splat(builder, builder.trunc(j0v, _I32), _V8I32),
                        ir.Constant(_V8I32, list(range(8))))
        dest = builder.gep(bary.data, [pv], inbounds=True)
        return _append(builder, j, dest, builder.and_(hit, _live(builder, lanes_v)))

    return sig, codegen


@intrinsic
def near8(typingctx, x, indices, p, lanes, xi0, xi1, xi2, h2, out, q):
    """Append to ``out[q:]`` the j of ``indices[p : p + lanes]`` with
    ``not (|x_j - x_i|^2 >= h2)`` (the pair kernels' skip, negated), in order; return how many.

    x (n, 3) C-contiguous float64; indices, out int32 with ``p + 8 <= len(indices)`` (the 8
    indices are read as one block; the lanes past ``lanes`` read row 0 and are not kept); at most
    the 8 slots of out from q are written (the hits, then nothing).
    """
    if not (isinstance(x, types.Array) and x.ndim == 2 and x.layout == "C"
            and x.dtype == types.float64 and all(
                isinstance(a, types.Array) and a.ndim == 1 and a.layout == "C"
                and a.dtype == types.int32 for a in (indices, out))):
        return None
    sig = types.int64(x, indices, types.int64, types.int64, types.float64, types.float64,
                      types.float64, types.float64, out, types.int64)

    def codegen(context, builder, signature, args):
        xa, ia, pv, lanes_v, a0, a1, a2, h2v, oa, qv = args
        xary = context.make_array(signature.args[0])(context, builder, xa)
        iary = context.make_array(signature.args[1])(context, builder, ia)
        oary = context.make_array(signature.args[8])(context, builder, oa)
        src = builder.gep(iary.data, [pv], inbounds=True)
        j = builder.load(builder.bitcast(src, _V8I32.as_pointer()), align=4)
        live = _live(builder, lanes_v)
        comps = _rows8(builder, xary.data, j, live)
        # the kernels skip r2 >= h2: keep "not (r2 >= h2)", i.e. unordered or less
        keep = builder.fcmp_unordered("<", _r2(builder, comps, (a0, a1, a2)),
                                      _splat(builder, h2v, _V8D))
        dest = builder.gep(oary.data, [qv], inbounds=True)
        return _append(builder, j, dest, builder.and_(keep, live))

    return sig, codegen


@intrinsic
def dist8(typingctx, x, indices, p, lanes, xi0, xi1, xi2, inv_h, rbuf, wbuf, q):
    """Relaxation's distances and weights for 8 listed entries: for k < 8, with j =
    ``indices[p + k]``, ``rbuf[q + k] = r = sqrt(|x_j - x_i|^2)`` and ``wbuf[q + k] =
    max(1 - r * inv_h, 0)``, the scalar code's operations lane by lane (so its values, bit for
    bit). The square root works on 8 lanes at once (the scalar one is relaxation's slowest
    step on AMD Zen 4).

    x (n, 3) C-contiguous float64; indices int32 with ``p + 8 <= len(indices)``; rbuf, wbuf
    float64 with ``q + 8`` slots: all 8 are written, the lanes past ``lanes`` (0..8) with
    values of row 0 that mean nothing (the caller reads only its live entries).
    """
    if not (isinstance(x, types.Array) and x.ndim == 2 and x.layout == "C"
            and x.dtype == types.float64 and isinstance(indices, types.Array)
            and indices.ndim == 1 and indices.layout == "C" and indices.dtype == types.int32
            and all(isinstance(b, types.Array) and b.ndim == 1 and b.layout == "C"
                    and b.dtype == types.float64 for b in (rbuf, wbuf))):
        return None
    sig = types.none(x, indices, types.int64, types.int64, types.float64, types.float64,
                     types.float64, types.float64, rbuf, wbuf, types.int64)

    def codegen(context, builder, signature, args):
        xa, ia, pv, lanes_v, a0, a1, a2, ih, ra, wa, qv = args
        xary = context.make_array(signature.args[0])(context, builder, xa)
        iary = context.make_array(signature.args[1])(context, builder, ia)
        rary = context.make_array(signature.args[8])(context, builder, ra)
        wary = context.make_array(signature.args[9])(context, builder, wa)
        src = builder.gep(iary.data, [pv], inbounds=True)
        j = builder.load(builder.bitcast(src, _V8I32.as_pointer()), align=4)
        comps = _rows8(builder, xary.data, j, _live(builder, lanes_v))
        sqrt = cgutils.get_or_insert_function(builder.module, ir.FunctionType(_V8D, [_V8D]),
                                              "llvm.sqrt.v8f64")
        r = builder.call(sqrt, [_r2(builder, comps, (a0, a1, a2))])
        one = _splat(builder, ir.Constant(_DBL, 1.0), _V8D)
        zero = ir.Constant(_V8D, None)
        a = builder.fsub(one, builder.fmul(r, _splat(builder, ih, _V8D)))
        # numba's max(a, 0.0): 0.0 where 0.0 > a (ordered), else a (so NaN stays NaN)
        w = builder.select(builder.fcmp_ordered(">", zero, a), zero, a)
        for buf, val in ((rary, r), (wary, w)):
            dest = builder.gep(buf.data, [qv], inbounds=True)
            builder.store(val, builder.bitcast(dest, _V8D.as_pointer()), align=8)
        return context.get_dummy_value()

    return sig, codegen
