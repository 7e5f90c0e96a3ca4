"""Small files written whole: through a temporary file in the same folder, then renamed, so a
reader never sees half of one."""

from __future__ import annotations

import os
from pathlib import Path

from mfsim.errors import InputError


def write_atomic(p: Path, data: bytes, key: str) -> None:
    """Write ``p`` through a temporary file in its folder (one-line error naming ``key``, the
    option or key the path came from, if it cannot)."""
    parent = p.parent if str(p.parent) else Path(".")
    if not parent.is_dir():
        raise InputError(f"{key} {p}: the folder {parent} does not exist; create it first")
    tmp = parent / f".{p.name}.{os.getpid()}.part"
    try:
        tmp.write_bytes(data)
        os.replace(tmp, p)
    except OSError as exc:
        try:
            tmp.unlink(missing_ok=True)
        except OSError:
            pass
        raise InputError(f"{key} {p}: cannot write it ({exc.strerror or exc})") from None
