"""An XDMF index beside a frame file, so ParaView opens the particles as a time series.

``write_xdmf("out.h5")`` writes ``out.xdmf``: a temporal collection with one grid per complete
frame (``/frames/step >= 0``), each a Polyvertex of the n particles with

* Geometry ``XYZ`` (3D) or ``XY`` (2D; the reader adds z = 0),
* Attribute ``velocity`` (Vector, per particle; absent when the run stores no velocities),
* Attribute ``label`` (Scalar, uint8: the row of ``/fluids``),
* Attribute ``active`` (Scalar, uint8: 1 in the simulation, 0 left through an open side; only
  in files with ``/frames/active``, i.e. scenes with ``[domain] open``: threshold on it),
* ``<Time Value=...>`` from ``/frames/time``.

Nothing is copied: every array is a HyperSlab of the (F, n, d) / (F, n) datasets of the HDF5
file, named relative to the XDMF file, so the two files move together. Version 1 files (one
group per frame) are indexed too, by plain references to each frame's datasets.

The file is XDMF 2 (``Version="2.0"``): open it in ParaView with the **"Xdmf Reader"**
(VTK's ``vtkXdmfReader``, the reader in the ``vtk`` wheels too), which resolves HyperSlab
items, gives one vertex cell per particle and pads 2D points and velocities to 3 components.
ParaView's "Xdmf3 Reader S/T" are not for this file: tested with ParaView 5.11 they read no
values from any HyperSlab item (they also make no cells for a Polyvertex topology without
connectivity), and the only alternatives, separate per-frame datasets or copies of the data,
are not available in a frame file that must not change once written.

Writing is cheap (string formatting of the small step/time arrays; about 1 KB per frame) and
atomic (a temporary file in the same folder, then ``os.replace``), so a run can rewrite it after
every frame: whatever a reader sees is a complete index of complete frames.
"""

from __future__ import annotations

import os
from pathlib import Path
from xml.sax.saxutils import escape

import h5py
import numpy as np

from mfsim.errors import InputError

XDMF_VERSION = "2.0"

_FLOAT = {4: "4", 8: "8"}


def xdmf_path_for(h5_path: str | Path) -> Path:
    """``out.h5`` -> ``out.xdmf`` (same folder)."""
    return Path(h5_path).with_suffix(".xdmf")


def _number(dtype: np.dtype) -> tuple[str, str]:
    """XDMF (NumberType, Precision) of a numpy dtype."""
    dt = np.dtype(dtype)
    if dt.kind == "f" and dt.itemsize in _FLOAT:
        return "Float", _FLOAT[dt.itemsize]
    if dt.kind == "u":
        return ("UChar" if dt.itemsize == 1 else "UInt"), str(dt.itemsize)
    if dt.kind == "i":
        return ("Char" if dt.itemsize == 1 else "Int"), str(dt.itemsize)
    raise ValueError(f"no XDMF number type for {dt}")


def _dims(shape) -> str:
    return " ".join(str(int(s)) for s in shape)


def _heavy(ref: str, ds: h5py.Dataset) -> str:
    """A Format="HDF" DataItem for the whole dataset ``ds`` (``ref`` = "file:/path")."""
    nt, prec = _number(ds.dtype)
    return (
        f'<DataItem Dimensions="{_dims(ds.shape)}" NumberType="{nt}" Precision="{prec}" '
        f'Format="HDF">{escape(ref)}</DataItem>'
    )


def _slab(ref: str, ds: h5py.Dataset):
    """A function (k, m) -> frame k of the (F, n, ...) dataset ``ds`` as a HyperSlab DataItem
    of its first m rows (m None: all n; everything but the start index and the row count is
    formatted once: h5py's ``shape`` and ``dtype`` are slow to ask a thousand times)."""
    shape = tuple(int(x) for x in ds.shape)
    rank = len(shape)
    nt, prec = _number(ds.dtype)
    inner = _dims(shape[2:])
    # the number type is repeated on the outer item, as some readers take it from there
    heavy = _heavy(ref, ds)
    stride = " ".join(["0"] * (rank - 1) + ["1"] * rank + ["1"])

    def item(k: int, m: int | None = None) -> str:
        rows = shape[1] if m is None else int(m)
        dims = f"{rows} {inner}".strip() if rank > 1 else ""
        return (
            f'<DataItem ItemType="HyperSlab" Dimensions="{dims}" '
            f'NumberType="{nt}" Precision="{prec}">'
            f'<DataItem Dimensions="3 {rank}" NumberType="UInt" Format="XML">'
            f"{k} {stride} {dims}</DataItem>{heavy}</DataItem>"
        )

    return item


def _grid(
    name: str,
    time: float,
    n: int,
    d: int,
    pos: str,
    vel: str | None,
    lab: str,
    act: str | None = None,
) -> str:
    geo = "XYZ" if d == 3 else "XY"
    out = [
        f'<Grid Name="{name}" GridType="Uniform">',
        f'<Time Value="{float(time)!r}"/>',
        f'<Topology TopologyType="Polyvertex" NumberOfElements="{n}" NodesPerElement="1"/>',
        f'<Geometry GeometryType="{geo}">{pos}</Geometry>',
    ]
    if vel is not None:
        out.append(
            f'<Attribute Name="velocity" AttributeType="Vector" Center="Node">{vel}</Attribute>'
        )
    out.append(f'<Attribute Name="label" AttributeType="Scalar" Center="Node">{lab}</Attribute>')
    if act is not None:
        out.append(
            f'<Attribute Name="active" AttributeType="Scalar" Center="Node">{act}</Attribute>'
        )
    out.append("</Grid>")
    return "".join(out)


def _decode(v) -> str:
    return v.decode() if isinstance(v, bytes) else str(v)


def xdmf_text(f: h5py.File, h5_name: str, ref: str | None = None) -> str:
    """The XDMF document for the open frame file ``f`` (named ``h5_name`` in messages),
    referring to it as ``ref`` (default ``h5_name``)."""
    try:
        return _xdmf_text(f, h5_name, h5_name if ref is None else ref)
    except (KeyError, ValueError, TypeError, RuntimeError) as exc:
        what = (
            f"no {exc.args[0]}"
            if isinstance(exc, KeyError) and exc.args
            else str(exc).split("(")[0].strip()[:80]
        )
        raise InputError(f"{h5_name}: damaged mfsim frame file ({what})") from None


def _xdmf_text(f: h5py.File, h5_name: str, ref: str) -> str:
    if _decode(f.attrs.get("format", "")) != "mfsim-frames":
        raise InputError(
            f'{h5_name}: not an mfsim frame file (no format = "mfsim-frames" attribute)'
        )
    from mfsim.io.hdf5 import _missing_items

    missing = _missing_items(
        f, int(f.attrs.get("format_version", 0)), ("dimensions",), tables=False
    )
    if missing:
        raise InputError(f"{h5_name}: damaged mfsim frame file: {missing} is missing")
    if ":" in ref:
        # XDMF splits "file:/dataset" at the first colon
        raise InputError(f"{h5_name}: XDMF cannot name an HDF5 file whose path contains a colon")
    version = int(f.attrs.get("format_version", 0))
    d = int(f.attrs["dimensions"])
    grids = []
    if version >= 2:
        g = f["frames"]
        pos, lab, vel = g["positions"], g["labels"], g.get("velocities")
        n = int(pos.shape[1])
        steps = g["step"][()]
        times = g["time"][()]
        pos_k = _slab(f"{ref}:/frames/positions", pos)
        vel_k = None if vel is None else _slab(f"{ref}:/frames/velocities", vel)
        lab_k = _slab(f"{ref}:/frames/labels", lab)
        act = g.get("active")
        act_k = None if act is None else _slab(f"{ref}:/frames/active", act)
        # scenes with emitters: frame k holds its first count[k] rows
        counts = g["count"][()] if "count" in g else None
        for k in np.flatnonzero(steps >= 0).tolist():
            m = None if counts is None else int(counts[k])
            grids.append(
                _grid(
                    f"frame_{k:06d}",
                    times[k],
                    n if m is None else m,
                    d,
                    pos_k(k, m),
                    None if vel_k is None else vel_k(k, m),
                    lab_k(k, m),
                    None if act_k is None else act_k(k, m),
                )
            )
    else:
        names = sorted(
            k for k, grp in f["frames"].items() if "step" in grp.attrs and "positions" in grp
        )
        for k, name in enumerate(names):
            grp = f["frames"][name]
            base = f"{ref}:/frames/{name}"
            n = int(grp["positions"].shape[0])
            grids.append(
                _grid(
                    f"frame_{k:06d}",
                    float(grp.attrs["time"]),
                    n,
                    d,
                    _heavy(f"{base}/positions", grp["positions"]),
                    _heavy(f"{base}/velocities", grp["velocities"])
                    if "velocities" in grp
                    else None,
                    _heavy(f"{base}/labels", grp["labels"]),
                )
            )
    head = (
        '<?xml version="1.0" encoding="utf-8"?>\n'
        f'<Xdmf Version="{XDMF_VERSION}">\n'
        "<Domain>\n"
        '<Grid Name="particles" GridType="Collection" '
        'CollectionType="Temporal">\n'
    )
    tail = "</Grid>\n</Domain>\n</Xdmf>\n"
    return head + "".join(s + "\n" for s in grids) + tail


def _looks_like_xdmf(path: Path) -> bool:
    try:
        with open(path, "rb") as f:
            head = f.read(512)
    except OSError:
        return False
    return head.lstrip().startswith(b"<?xml") and b"<Xdmf" in head


def write_xdmf(
    h5_path: str | Path, xdmf_path: str | Path | None = None, *, h5file: h5py.File | None = None
) -> Path:
    """Write (atomically) the XDMF index of the frame file ``h5_path``; returns its path.

    ``xdmf_path`` defaults to ``h5_path`` with suffix ``.xdmf``. The HDF5 file is named relative
    to the XDMF file's folder. ``h5file``: an h5py handle on the same file that is already open
    (the run's writer), read instead of opening ``h5_path`` again.
    """
    h5_path = Path(h5_path)
    xdmf = Path(xdmf_path) if xdmf_path is not None else xdmf_path_for(h5_path)
    if os.path.abspath(xdmf) == os.path.abspath(h5_path):
        raise InputError(f"{xdmf}: that is the HDF5 file itself; give the XDMF file another name")
    folder = xdmf.parent if str(xdmf.parent) else Path(".")
    rel = os.path.relpath(os.path.abspath(h5_path), os.path.abspath(folder))
    rel = Path(rel).as_posix()
    if h5file is not None:
        text = xdmf_text(h5file, rel)
    else:
        from mfsim.io.hdf5 import _open_h5

        if not h5_path.exists():
            raise InputError(f"{h5_path}: file not found")
        if h5_path.is_dir():
            raise InputError(f"{h5_path}: is a directory, expected an mfsim frame file")
        if xdmf.suffix.lower() not in (".xdmf", ".xmf"):
            raise InputError(f"{xdmf}: an XDMF index is named .xdmf (or .xmf); give such a name")
        if xdmf.exists() and not _looks_like_xdmf(xdmf):
            raise InputError(
                f"{xdmf}: exists and is not an XDMF file; move it or give another name"
            )
        with _open_h5(h5_path, "r") as f:
            text = xdmf_text(f, str(h5_path), rel)
    tmp = folder / f".{xdmf.name}.{os.getpid()}.tmp"
    try:
        tmp.write_text(text, encoding="utf-8")
        os.replace(tmp, xdmf)
    except OSError as exc:
        try:
            tmp.unlink(missing_ok=True)
        except OSError:
            pass
        raise InputError(f"{xdmf}: cannot write the XDMF file ({exc.strerror or exc})") from None
    return xdmf


__all__ = ["write_xdmf", "xdmf_path_for", "xdmf_text"]
