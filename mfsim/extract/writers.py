"""Mesh files: OBJ and VTU (fast, own writers), legacy VTK (own writer), ParaView .pvd.

Coordinates are written as float32 in every format, and the OBJ text holds each float32 with
enough digits (9 significant) to read back bit-for-bit, so a junction vertex shared by two
interfaces has identical coordinates in both files, in any format.

OBJ text is produced by a numba kernel, in chunks formatted in parallel into one byte buffer;
VTU arrays go to the file as they lie in memory (raw appended data). Each file carries its
pair's labels: OBJ in an ``o`` name and a ``# mfsim-interface`` comment line, VTK/VTU as cell
data ``label_a`` and ``label_b`` (extraction labels: 0 empty space, k + 1 fluid k of the run
file) and point data ``kind`` (2 on one interface, 3 on a junction curve, 4 where four labels
meet).

OBJ files name a material library beside them (``mtllib materials.mtl``, written once per
output folder by :func:`write_mtl`: one material per fluid, ``Kd`` = the fluid's colour from
the run file, and one for empty space) and put their faces under ``usemtl <first side>``: the
material of the pair's first-named fluid, the side the face normals point out of (so a free
surface carries its fluid's material; the second side's faces are the same faces seen from
behind). Blender's OBJ importer turns these into one material slot per file.

Legacy ``.vtk`` files come from an own writer (unstructured grids; data arrays are FIELD arrays
of 32-bit ``int``, which VTK 9 and meshio both read). 2D interfaces (curves) are written as
line segments in order along each curve with a ``curve`` index (``.vtk``), as OBJ ``l``
elements, or as VTU line segments. meshio's OBJ reader reads faces only: it skips ``l``
elements, so read 2D curves with meshio from the ``.vtk`` or ``.vtu`` files.
"""

from __future__ import annotations

import os
from pathlib import Path
from xml.sax.saxutils import quoteattr

import meshio
import numba
import numpy as np

from mfsim.jit import kernel


@kernel
def _put_uint_plain(buf, pos, m):
    """Decimal digits of m >= 0 at buf[pos:], returns the new position (the reference form of
    ``_put_uint``)."""
    if m == 0:
        buf[pos] = 48
        return pos + 1
    n = 0
    x = m
    while x > 0:
        n += 1
        x //= 10
    for i in range(n - 1, -1, -1):
        buf[pos + i] = 48 + m % 10
        m //= 10
    return pos + n


@kernel
def _put_float32_plain(buf, pos, x, digits):
    """x (a float32 value held in a float64) with 9 significant digits, trailing zeros dropped.

    9 significant digits identify every float32 uniquely, so the text reads back exactly.
    digits: (9,) uint8 scratch (one per thread: an allocation per number would cost more
    than the formatting). The reference form: ``_put_float32`` gives the same bytes faster.
    """
    if x == 0.0:
        buf[pos] = 48
        return pos + 1
    if x < 0:
        buf[pos] = 45  # '-'
        pos += 1
        x = -x
    e = int(np.floor(np.log10(x)))
    if e <= 8:
        m = int(np.rint(x * 10.0 ** (8 - e)))
    else:
        m = int(np.rint(x / 10.0 ** (e - 8)))
    return _put_decimal_plain(buf, pos, m, e, digits)


@kernel
def _pow10_table():
    """(54,) float64: entry n is ``10.0 ** n`` exactly as ``_put_float32_plain`` computes it at
    run time (numba's float ** int), for the exponents 8 - e and e - 8 it can use."""
    out = np.empty(54)
    for n in range(54):
        out[n] = 10.0**n
    return out


#: 10^k correctly rounded to float64, k = -46..39 (entry k + 46): the decade bounds of float32
_P10 = np.array([float(f"1e{k}") for k in range(-46, 40)])


@kernel(inline="always")
def _put_float32(buf, pos, x, bits, pw, p10, digits):
    """``_put_float32_plain`` without its log10 and power: the same bytes.

    bits: x's float32 bit pattern (uint32); pw from ``_pow10_table``, p10 = ``_P10``. The decade
    e = floor(log10 |x|) comes from the binary exponent (floor(k log10 2) = (78913 k) >> 18
    for |k| < 1000; x in [2^k, 2^(k+1)) lies in decade e or e + 1, told by one comparison).
    Subnormals and values within 1e-9 (relative) of a power of ten, where a rounded table
    entry or log10's rounding could tell another decade, take the plain path.
    """
    if x == 0.0:
        buf[pos] = 48
        return pos + 1
    be = (bits >> 23) & 0xFF
    if be == 0:
        return _put_float32_plain(buf, pos, x, digits)
    if x < 0:
        buf[pos] = 45  # '-'
        pos += 1
        x = -x
    k = np.int64(be) - 127
    e = (k * 78913) >> 18
    if x >= p10[e + 47]:
        e += 1
    lo = p10[e + 46]
    hi = p10[e + 47]
    if x - lo < 1e-9 * x or hi - x < 1e-9 * x:
        e = int(np.floor(np.log10(x)))
    if e <= 8:
        m = int(np.rint(x * pw[8 - e]))
    else:
        m = int(np.rint(x / pw[e - 8]))
    return _put_decimal(buf, pos, m, e, digits)


@kernel(inline="always")
def _put_decimal_plain(buf, pos, m, e, digits):
    """m (about 9 digits) x 10^(e - 8) as text at buf[pos:]: fixed for -5 <= e < 9, else
    d.ddde<exp>; trailing zeros dropped. Returns the new position (the reference form of
    ``_put_decimal``)."""
    if m >= 1000000000:
        m = (m + 5) // 10
        e += 1
    elif m < 100000000:
        m *= 10
        e -= 1
    for i in range(8, -1, -1):
        digits[i] = 48 + m % 10
        m //= 10
    nd = 9
    while nd > 1 and digits[nd - 1] == 48:
        nd -= 1
    if -5 <= e < 0:
        buf[pos] = 48
        buf[pos + 1] = 46
        pos += 2
        for _ in range(-e - 1):
            buf[pos] = 48
            pos += 1
        for i in range(nd):
            buf[pos] = digits[i]
            pos += 1
    elif 0 <= e < 9:
        for i in range(max(nd, e + 1)):
            if i == e + 1:
                buf[pos] = 46
                pos += 1
            buf[pos] = digits[i] if i < nd else 48
            pos += 1
    else:
        buf[pos] = digits[0]
        pos += 1
        if nd > 1:
            buf[pos] = 46
            pos += 1
            for i in range(1, nd):
                buf[pos] = digits[i]
                pos += 1
        buf[pos] = 101  # 'e'
        pos += 1
        if e < 0:
            buf[pos] = 45
            pos += 1
            e = -e
        pos = _put_uint_plain(buf, pos, e)
    return pos


#: "00" "01" ... "99": two decimal digits per table lookup
_PAIRS = np.frombuffer(b"".join(b"%02d" % i for i in range(100)), np.uint8).copy()


@kernel(inline="always")
def _put_uint(buf, pos, m):
    """``_put_uint_plain`` two digits at a time: the same bytes."""
    n = 1
    t = 10
    while n < 19 and m >= t:
        n += 1
        t *= 10
    i = pos + n
    while m >= 100:
        q = m // 100
        r = 2 * (m - 100 * q)
        buf[i - 1] = _PAIRS[r + 1]
        buf[i - 2] = _PAIRS[r]
        i -= 2
        m = q
    if m >= 10:
        buf[i - 1] = _PAIRS[2 * m + 1]
        buf[i - 2] = _PAIRS[2 * m]
    else:
        buf[i - 1] = 48 + m
    return pos + n


@kernel(inline="always")
def _put_decimal(buf, pos, m, e, digits):
    """``_put_decimal_plain`` with the digits taken two at a time and the trailing zeros
    dropped after writing: the same bytes."""
    if m >= 1000000000:
        m = (m + 5) // 10
        e += 1
    elif m < 100000000:
        m *= 10
        e -= 1
    d0 = m // 100000000
    r = m - 100000000 * d0
    q = r // 10000
    r -= 10000 * q
    digits[0] = 48 + d0
    a = q // 100
    digits[1] = _PAIRS[2 * a]
    digits[2] = _PAIRS[2 * a + 1]
    a = q - 100 * a
    digits[3] = _PAIRS[2 * a]
    digits[4] = _PAIRS[2 * a + 1]
    a = r // 100
    digits[5] = _PAIRS[2 * a]
    digits[6] = _PAIRS[2 * a + 1]
    a = r - 100 * a
    digits[7] = _PAIRS[2 * a]
    digits[8] = _PAIRS[2 * a + 1]
    if -5 <= e < 0:  # 0.000ddd
        buf[pos] = 48
        buf[pos + 1] = 46
        pos += 2
        for _ in range(-e - 1):
            buf[pos] = 48
            pos += 1
        for i in range(9):
            buf[pos + i] = digits[i]
        pos += 9
        while buf[pos - 1] == 48:  # digits[0] is not 0
            pos -= 1
        return pos
    lead = e + 1 if 0 <= e < 9 else 1  # digits before the point
    for i in range(lead):
        buf[pos + i] = digits[i]
    pos += lead
    if lead < 9:
        buf[pos] = 46
        for i in range(lead, 9):
            buf[pos + 1 + i - lead] = digits[i]
        pos += 10 - lead
        while buf[pos - 1] == 48:
            pos -= 1
        if buf[pos - 1] == 46:
            pos -= 1
    if lead == e + 1:
        return pos
    buf[pos] = 101  # 'e'
    pos += 1
    if e < 0:
        buf[pos] = 45
        pos += 1
        e = -e
    return _put_uint(buf, pos, e)


#: Upper bounds of the OBJ text of one vertex ('v' and three floats of at most 16 characters)
#: and of one cell index (a space and at most 20 digits), in bytes.
_VERTEX_BYTES = 1 + 3 * 17 + 1
_INDEX_BYTES = 21

#: Most lines per chunk of the OBJ text: the chunks of one batch (two per thread) are formatted
#: in parallel into one reused buffer, then written (the bytes do not depend on it). Large, so
#: that a file takes few parallel regions: each waits for its slowest thread.
OBJ_LINES = 131072


@kernel(parallel=True, nogil=True)
def _obj_vertex_lines(points, bits, first, step, plain, pw, p10, buf, stop):
    """'v x y z' lines of points[first + c step : first + (c + 1) step] into buf stretch c.

    points (P, 3) float32, bits the same array viewed as uint32; plain: the reference
    formatter ``_put_float32_plain`` instead of ``_put_float32`` (same bytes). Stretch c is
    buf[c w : (c + 1) w], w = step x _VERTEX_BYTES, for c < stop.shape[0]; stop[c] gets the
    end of its text.
    """
    n = points.shape[0]
    width = step * _VERTEX_BYTES
    for c in numba.prange(stop.shape[0]):
        pos = c * width
        digits = np.empty(9, np.uint8)
        for i in range(first + c * step, min(first + (c + 1) * step, n)):
            buf[pos] = 118  # 'v'
            pos += 1
            for j in range(3):
                buf[pos] = 32
                x = np.float64(points[i, j])
                if plain:
                    pos = _put_float32_plain(buf, pos + 1, x, digits)
                else:
                    pos = _put_float32(buf, pos + 1, x, bits[i, j], pw, p10, digits)
            buf[pos] = 10
            pos += 1
        stop[c] = pos


@kernel(parallel=True, nogil=True)
def _obj_cell_lines(cells, tag, first, step, plain, buf, stop):
    """'f a b c' (tag 102) or 'l a b' (tag 108) lines, 1-based, of cells[first + c step :
    first + (c + 1) step] (C, k) into buf stretch c (width step x (k _INDEX_BYTES + 2)), for
    c < stop.shape[0]; stop[c] gets the end of its text. plain: ``_put_uint_plain`` instead
    of ``_put_uint`` (same bytes)."""
    n = cells.shape[0]
    k = cells.shape[1]
    width = step * (k * _INDEX_BYTES + 2)
    for c in numba.prange(stop.shape[0]):
        pos = c * width
        for i in range(first + c * step, min(first + (c + 1) * step, n)):
            buf[pos] = tag
            pos += 1
            for j in range(k):
                buf[pos] = 32
                if plain:
                    pos = _put_uint_plain(buf, pos + 1, cells[i, j] + 1)
                else:
                    pos = _put_uint(buf, pos + 1, cells[i, j] + 1)
            buf[pos] = 10
            pos += 1
        stop[c] = pos


_PW = None


def _obj_text(points, cells, tag, plain=False, lines=None, chunks=None):
    """The OBJ vertex lines of points (P, 3) float32, then the element lines of cells (C, k),
    as a sequence of byte views (valid until the next one is taken).

    Batches of ``chunks`` chunks (default two per thread) of ``lines`` lines (default: as
    many as fill the chunks once, at most OBJ_LINES) are formatted in parallel into one
    buffer reused for every batch. plain=True: the reference float formatter, one chunk of
    every line at a time (the same bytes).
    """
    global _PW
    if _PW is None:
        _PW = _pow10_table()
    pts = np.ascontiguousarray(points, np.float32)
    cells = np.ascontiguousarray(cells, np.int64)
    chunks = 1 if plain else (2 * numba.get_num_threads() if chunks is None else int(chunks))
    if lines is None:
        most = max(pts.shape[0], cells.shape[0])
        lines = min(OBJ_LINES, max(1, -(-most // chunks)))
    lines = int(lines)
    width = max(_VERTEX_BYTES, cells.shape[1] * _INDEX_BYTES + 2) * lines
    buf = np.empty(chunks * width, np.uint8)
    view = memoryview(buf)
    bits = pts.view(np.uint32)
    for first in range(0, pts.shape[0], chunks * lines):
        nch = min(chunks, -(-(pts.shape[0] - first) // lines))
        stop = np.empty(nch, np.int64)
        _obj_vertex_lines(pts, bits, first, lines, plain, _PW, _P10, buf, stop)
        w = lines * _VERTEX_BYTES
        for c in range(nch):
            yield view[c * w : int(stop[c])]
    for first in range(0, cells.shape[0], chunks * lines):
        nch = min(chunks, -(-(cells.shape[0] - first) // lines))
        stop = np.empty(nch, np.int64)
        _obj_cell_lines(cells, tag, first, lines, plain, buf, stop)
        w = lines * (cells.shape[1] * _INDEX_BYTES + 2)
        for c in range(nch):
            yield view[c * w : int(stop[c])]


MTL_NAME = "materials.mtl"


def write_obj(
    path: Path,
    points: np.ndarray,
    cells: np.ndarray,
    name: str,
    comment: str,
    *,
    mtllib: str | None = None,
    material: str | None = None,
    plain: bool = False,
) -> None:
    """Wavefront OBJ of triangles (cells (T, 3)) or polylines/segments (cells (S, 2)).

    points (P, 2 or 3) float32 (2D gets z = 0); ``name`` becomes the ``o`` line. ``mtllib``:
    the material library file (relative to the OBJ) named by a ``mtllib`` line; ``material``:
    the ``usemtl`` name put before the faces. ``plain``: the serial reference formatting
    (the same bytes, for tests).
    """
    pts = np.asarray(points, np.float32)
    if pts.shape[1] == 2:
        pts = np.concatenate([pts, np.zeros((pts.shape[0], 1), np.float32)], axis=1)
    cells = np.ascontiguousarray(cells, dtype=np.int64)
    tag = 102 if cells.shape[1] == 3 else 108
    head = f"# {comment}\n"
    if mtllib is not None:
        head += f"mtllib {mtllib}\n"
    head += f"o {name}\n"
    pts = np.ascontiguousarray(pts)
    with open(path, "wb") as f:
        f.write(head.encode())
        # the vertices, then 'usemtl' right before the first face (or line) element
        for piece in _obj_text(pts, cells[:0], tag, plain=plain):
            f.write(piece)
        if material is not None:
            f.write(f"usemtl {material}\n".encode())
        for piece in _obj_text(pts[:0], cells, tag, plain=plain):
            f.write(piece)


def write_mtl(
    path: Path, materials: list[tuple[str, tuple[float, float, float], float]], comment: str = ""
) -> None:
    """Wavefront material library: materials (name, (r, g, b) in [0, 1], opacity ``d``).

    Written atomically (temporary name, then rename), so OBJ files never name a half-written
    library.
    """
    lines = ["# mfsim interface materials" + (f": {comment}" if comment else "")]
    for name, rgb, opacity in materials:
        r, g, b = (min(max(float(c), 0.0), 1.0) for c in rgb)
        lines += [
            "",
            f"newmtl {name}",
            "Ka 0 0 0",
            f"Kd {r:.6g} {g:.6g} {b:.6g}",
            "Ks 0.25 0.25 0.25",
            "Ns 100",
            f"d {float(opacity):.6g}",
            "illum 2",
        ]
    tmp = Path(path).with_name(f".{Path(path).name}.{os.getpid()}.part")
    tmp.write_text("\n".join(lines) + "\n")
    os.replace(tmp, path)


def read_mtl(path: Path) -> dict[str, dict[str, list[str]]]:
    """Materials of an .mtl file: {name: {keyword: values}} (for tests and tools)."""
    out: dict[str, dict[str, list[str]]] = {}
    cur = None
    for line in Path(path).read_text().splitlines():
        bits = line.split()
        if not bits or bits[0].startswith("#"):
            continue
        if bits[0] == "newmtl":
            cur = out.setdefault(" ".join(bits[1:]), {})
        elif cur is not None:
            cur[bits[0]] = bits[1:]
    return out


def _mesh(points, cells, pair, kind):
    pts = np.asarray(points, np.float32)
    if pts.shape[1] == 2:
        pts = np.concatenate([pts, np.zeros((pts.shape[0], 1), np.float32)], axis=1)
    ctype = "triangle" if cells.shape[1] == 3 else "line"
    n = cells.shape[0]
    return meshio.Mesh(
        pts,
        [(ctype, np.asarray(cells, np.int64))],
        point_data={"kind": np.asarray(kind, np.int32)},
        cell_data={
            "label_a": [np.full(n, pair[0], np.int32)],
            "label_b": [np.full(n, pair[1], np.int32)],
        },
    )


#: VTK cell types of the legacy files: VTK_LINE, VTK_TRIANGLE
VTK_LINE, VTK_TRIANGLE = 3, 5


def _write_legacy(
    path: Path,
    title: str,
    points: np.ndarray,
    cells: np.ndarray,
    cell_fields: dict,
    point_fields: dict,
) -> None:
    """Legacy binary VTK UNSTRUCTURED_GRID (version 4.2: CELLS and CELL_TYPES) of one cell
    kind, triangles (C, 3) or line segments (C, 2); points (P, 3) float32.

    Data arrays are FIELD arrays of type ``int`` (32-bit): every legacy reader reads all of
    them, VTK 9's included (it drops arrays of the ``vtktypeint32`` type that meshio writes,
    and reads only the first of several SCALARS unless told otherwise), and so does meshio.
    """
    pts = np.ascontiguousarray(points, ">f4")
    cells = np.asarray(cells, np.int64)
    c, k = cells.shape
    conn = np.empty((c, k + 1), ">i4")
    conn[:, 0] = k
    conn[:, 1:] = cells
    ctype = VTK_TRIANGLE if k == 3 else VTK_LINE
    with open(path, "wb") as f:
        f.write(
            f"# vtk DataFile Version 4.2\n{title}\nBINARY\nDATASET UNSTRUCTURED_GRID\n"
            f"POINTS {pts.shape[0]} float\n".encode()
        )
        f.write(pts.tobytes())
        f.write(f"\nCELLS {c} {c * (k + 1)}\n".encode())
        f.write(conn.tobytes())
        f.write(f"\nCELL_TYPES {c}\n".encode())
        f.write(np.full(c, ctype, ">i4").tobytes())
        for section, count, fields in (
            ("CELL_DATA", c, cell_fields),
            ("POINT_DATA", pts.shape[0], point_fields),
        ):
            f.write(f"\n{section} {count}\nFIELD FieldData {len(fields)}\n".encode())
            for i, (name, values) in enumerate(fields.items()):
                f.write(f"{'' if i == 0 else chr(10)}{name} 1 {count} int\n".encode())
                f.write(np.ascontiguousarray(values, ">i4").tobytes())
        f.write(b"\n")


def _xyz(points) -> np.ndarray:
    pts = np.asarray(points, np.float32)
    if pts.shape[1] == 2:
        pts = np.concatenate([pts, np.zeros((pts.shape[0], 1), np.float32)], axis=1)
    return pts


def write_vtk(path: Path, points, cells, pair, kind) -> None:
    """Legacy binary VTK unstructured grid of triangles (T, 3) or line segments (S, 2): cell
    data ``label_a``, ``label_b``, point data ``kind``, all 32-bit ``int``."""
    n = np.asarray(cells).shape[0]
    _write_legacy(
        path,
        f"mfsim interface {pair[0]}-{pair[1]}",
        _xyz(points),
        cells,
        {"label_a": np.full(n, pair[0]), "label_b": np.full(n, pair[1])},
        {"kind": np.asarray(kind)},
    )


def write_vtu(path: Path, points, cells, pair, kind) -> None:
    """VTK XML unstructured grid of triangles (cells (T, 3)) or segments (cells (S, 2)).

    Raw appended binary (no base64, no compression: the arrays go to the file as they lie in
    memory), with the arrays and types meshio writes: Points Float32, connectivity and
    offsets Int64, types UInt8, point data ``kind`` and cell data ``label_a``/``label_b`` Int32.
    """
    pts = np.asarray(points, np.float32)
    if pts.shape[1] == 2:
        pts = np.concatenate([pts, np.zeros((pts.shape[0], 1), np.float32)], axis=1)
    pts = np.ascontiguousarray(pts, "<f4")
    conn = np.ascontiguousarray(cells, "<i8")
    n, k = conn.shape
    arrays = [
        ("Points", "Float32", pts, ' NumberOfComponents="3"'),
        ("connectivity", "Int64", conn, ""),
        ("offsets", "Int64", np.arange(k, k * n + 1, k, dtype="<i8"), ""),
        ("types", "UInt8", np.full(n, 5 if k == 3 else 3, np.uint8), ""),
        ("kind", "Int32", np.ascontiguousarray(kind, "<i4"), ""),
        ("label_a", "Int32", np.full(n, pair[0], "<i4"), ""),
        ("label_b", "Int32", np.full(n, pair[1], "<i4"), ""),
    ]
    offset = 0
    tags = []
    for name, vtype, arr, extra in arrays:
        tags.append(
            f'<DataArray type="{vtype}" Name="{name}"{extra} format="appended" offset="{offset}"/>'
        )
        offset += 8 + arr.nbytes
    head = "\n".join(
        [
            '<?xml version="1.0"?>',
            '<VTKFile type="UnstructuredGrid" version="0.1" byte_order="LittleEndian" '
            'header_type="UInt64">',
            "<UnstructuredGrid>",
            f'<Piece NumberOfPoints="{pts.shape[0]}" NumberOfCells="{n}">',
            "<Points>",
            tags[0],
            "</Points>",
            "<Cells>",
            *tags[1:4],
            "</Cells>",
            "<PointData>",
            tags[4],
            "</PointData>",
            "<CellData>",
            *tags[5:],
            "</CellData>",
            "</Piece>",
            "</UnstructuredGrid>",
            '<AppendedData encoding="raw">',
            "_",
        ]
    )
    with open(path, "wb") as f:
        f.write(head.encode())
        for _, _, arr, _ in arrays:
            f.write(np.array([arr.nbytes], "<u8").tobytes())
            f.write(memoryview(arr).cast("B"))
        f.write(b"\n</AppendedData>\n</VTKFile>\n")


def write_vtk_polylines(
    path: Path, points: np.ndarray, polylines: list[np.ndarray], pair, kind
) -> None:
    """Legacy binary VTK of 2D interfaces: one line segment per cell, in order along each
    curve, with cell data ``curve`` (the curve's index) beside ``label_a`` and ``label_b``.

    points (P, 2) or (P, 3); polylines: index arrays (a closed curve repeats its first index).
    An unstructured grid of segments is what both VTK's and meshio's legacy readers read
    (meshio reads no POLYDATA); :func:`read_vtk_polylines` chains the curves back.
    """
    segs = [np.stack([p[:-1], p[1:]], axis=1) for p in polylines if len(p) > 1]
    cells = np.concatenate(segs).astype(np.int64) if segs else np.zeros((0, 2), np.int64)
    curve = (
        np.concatenate([np.full(len(sg), i) for i, sg in enumerate(segs)])
        if segs
        else np.zeros(0, np.int64)
    )
    n = cells.shape[0]
    _write_legacy(
        path,
        f"mfsim interface {pair[0]}-{pair[1]}",
        _xyz(points),
        cells,
        {"label_a": np.full(n, pair[0]), "label_b": np.full(n, pair[1]), "curve": curve},
        {"kind": np.asarray(kind)},
    )


def read_vtk_polylines(path: Path):
    """Read back what ``write_vtk_polylines`` wrote: (points (P, 3), list of index arrays)."""
    m = meshio.read(str(path), file_format="vtk")
    segs = m.cells_dict.get("line", np.zeros((0, 2), np.int64))
    curve = np.asarray(m.cell_data_dict["curve"]["line"]) if len(segs) else np.zeros(0)
    lines = []
    for c in np.unique(curve):
        s = segs[curve == c]
        lines.append(np.concatenate([s[:, 0], s[-1:, 1]]).astype(np.int64))
    return m.points.astype(np.float32), lines


def write_pvd(path: Path, entries: list[tuple[float, int, str, str]]) -> None:
    """ParaView collection: entries (time, part, name, file relative to the .pvd)."""
    lines = [
        '<?xml version="1.0"?>',
        '<VTKFile type="Collection" version="0.1" byte_order="LittleEndian">',
        "  <Collection>",
    ]
    for time, part, name, file in entries:
        lines.append(
            f'    <DataSet timestep="{time!r}" group="" part="{part}" '
            f"name={quoteattr(name)} file={quoteattr(file)}/>"
        )
    lines += ["  </Collection>", "</VTKFile>", ""]
    tmp = Path(str(path) + ".tmp")
    tmp.write_text("\n".join(lines))
    os.replace(tmp, path)
