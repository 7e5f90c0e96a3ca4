"""Explicit 8-lane vector code for the neighbour sweep, written as LLVM IR (numba intrinsic).

LLVM does not vectorize the sweep's candidate loop by itself: each hit is appended to the
row (a compress), and the runs of candidates are short (about 6 particles). :func:`hits8`
tests 8 consecutive candidates at once and appends the hits with one masked compress store;
LLVM lowers the 8-lane vectors to what the CPU has (one AVX-512 register, two AVX2 ones, or
scalar code where there is no vector unit), so the kernels stay portable.

Results are the scalar code's, bit for bit: the same IEEE operations in the same order per
lane (``((t0*t0) + (t1*t1)) + (t2*t2) < c2``, no fast-math flags, so no FMA contraction), and
the compress store keeps the hits in ascending order. On three_fluids at 89k (2 threads, same
input, same lists) the 3D sweep ran 7.1 against 16.7 ms (median of 20), 2.4x; at 963k 86
against 147 ms.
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
            and buf.dtype == types.int32):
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
        t = []
        for c, xi in enumerate((a0, a1, a2)):
            comp = builder.shuffle_vector(block, undef,
                                          ir.Constant(_V8I32, [3 * k + c for k in range(8)]))
            t.append(builder.fsub(comp, _splat(builder, xi, _V8D)))
        r2 = builder.fadd(builder.fadd(builder.fmul(t[0], t[0]), builder.fmul(t[1], t[1])),
                          builder.fmul(t[2], t[2]))
        hit = builder.fcmp_ordered("<", r2, _splat(builder, c2v, _V8D))
        lane = ir.Constant(_V8I32, list(range(8)))
        live = builder.icmp_signed("<", lane, _splat(builder, builder.trunc(lanes_v, _I32),
                                                     _V8I32))
        keep = builder.and_(hit, live)
        j = builder.add(_splat(builder, builder.trunc(j0v, _I32), _V8I32), lane)
        dest = builder.gep(bary.data, [pv], inbounds=True)
        mod = builder.module
        store = cgutils.get_or_insert_function(
            mod, ir.FunctionType(ir.VoidType(), [_V8I32, dest.type, _V8I1]),
            "llvm.masked.compressstore.v8i32")
        builder.call(store, [j, dest, keep])
        popcount = cgutils.get_or_insert_function(mod, ir.FunctionType(_I8, [_I8]),
                                                  "llvm.ctpop.i8")
        return builder.zext(builder.call(popcount, [builder.bitcast(keep, _I8)]), _I64)

    return sig, codegen
