"""Checkpoints inside the frame file: two slots, a checksum, and a completion record written last.

A checkpoint is whatever the solver's ``state()`` returns: a dict of numpy arrays (x, v, labels,
and anything else the solver needs, such as the particle order or the positions its neighbour
lists were built from) and JSON scalars (step, time, ...). It is stored in one of two slots::

    /checkpoint/data    (2, capacity) uint8   the arrays of the state, packed one after another
    /checkpoint/meta    (2,) |S8192          JSON record of the slot (written last)

Both datasets are allocated, contiguously, when the file is created, so writing a checkpoint
writes raw bytes at fixed places in the file and never touches HDF5's own structures (object
headers, B-trees, heaps): a kill at any moment cannot leave the file unreadable.

Writing slot ``s`` (the one not holding the newest checkpoint):

1. its record is cleared (an empty record is never valid) and the file flushed;
2. the arrays are written into ``data[s]``, flushed and ``fsync``-ed;
3. the record is written: ``{"seq", "crc", "body": {"arrays": [[key, dtype, shape, offset],
   ...], "scalars": {...}}}``, flushed and ``fsync``-ed.

A slot is valid when its record parses and the CRC-32 of (the canonical JSON of ``body``, then
the bytes of every array) matches ``crc``. :meth:`CheckpointSlots.latest` returns the valid slot
with the highest ``seq``. A kill during steps 1-3 leaves the slot invalid (an empty, torn or
stale-checksum record) and the other slot, holding the previous checkpoint, untouched.
"""

from __future__ import annotations

import json
import os
import zlib
from typing import Any

import h5py
import numpy as np

SLOTS = 2
META_BYTES = 8192


def contiguous_dataset(
    group: h5py.Group, name: str, shape: tuple, dtype, fill: Any = None
) -> h5py.Dataset:
    """A dataset whose storage is allocated now, in one contiguous block of the file.

    Later writes go straight to that block (no HDF5 metadata changes). Without ``fill`` the
    block is not written at creation (it stays a hole in the file until data arrives); with it,
    ``fill`` is written into every element (explicitly: HDF5 fill values on fixed-length string
    types crash sporadically with h5py 3.16 / HDF5 2.0).
    """
    dtype = np.dtype(dtype)
    dcpl = h5py.h5p.create(h5py.h5p.DATASET_CREATE)
    dcpl.set_layout(h5py.h5d.CONTIGUOUS)
    dcpl.set_alloc_time(h5py.h5d.ALLOC_TIME_EARLY)
    dcpl.set_fill_time(h5py.h5d.FILL_TIME_NEVER)
    ds = group.create_dataset(name, shape=shape, dtype=dtype, dcpl=dcpl)
    if fill is not None:
        ds[...] = np.full(shape, fill, dtype=dtype)
    return ds


def fsync_file(file: h5py.File) -> None:
    """Flush HDF5's buffers and ask the OS to put the file on disk."""
    file.flush()
    try:
        os.fsync(file.id.get_vfd_handle())
    except (OSError, TypeError, ValueError):  # pragma: no cover - drivers without a handle
        pass


def _split_state(state: dict) -> tuple[list[tuple[str, np.ndarray]], dict]:
    arrays, scalars = [], {}
    for key in sorted(state):
        val = state[key]
        if isinstance(val, np.ndarray):
            arrays.append((key, np.ascontiguousarray(val)))
        elif (
            isinstance(val, (bool, int, float, str, np.integer, np.floating, np.bool_))
            or val is None
        ):
            scalars[key] = val.item() if isinstance(val, np.generic) else val
        else:
            raise TypeError(
                f"solver state {key!r}: {type(val).__name__} cannot be checkpointed "
                "(arrays and JSON scalars only)"
            )
    return arrays, scalars


def state_capacity(template: dict, n: int) -> int:
    """Bytes a slot needs for states shaped like ``template`` whose arrays have <= n rows."""
    arrays, _ = _split_state(template)
    total = 0
    for _, a in arrays:
        row = a.dtype.itemsize * (int(np.prod(a.shape[1:])) if a.ndim > 1 else 1)
        total += max(a.nbytes, row * n if a.ndim >= 1 else a.nbytes)
        total += 16  # alignment slack
    return max(total, 1)


def _raw(a: np.ndarray):
    """The bytes of a C-contiguous array (memoryview cannot cast an empty one)."""
    return memoryview(a).cast("B") if a.size else b""


def _crc(body_json: bytes, arrays: list[np.ndarray]) -> int:
    c = zlib.crc32(body_json)
    for a in arrays:
        c = zlib.crc32(_raw(a), c)
    return c


class CheckpointSlots:
    """The two checkpoint slots of an open frame file (see the module docstring)."""

    def __init__(self, file: h5py.File):
        self.file = file
        g = file["checkpoint"]
        self.data = g["data"]
        self.meta = g["meta"]
        self.capacity = int(self.data.shape[1])
        latest = self._scan()
        self.seq = latest[0] if latest else -1
        self.slot = latest[1] if latest else SLOTS - 1

    @classmethod
    def create(cls, file: h5py.File, template: dict, n: int) -> "CheckpointSlots":
        g = file.create_group("checkpoint")
        contiguous_dataset(g, "data", (SLOTS, state_capacity(template, n)), np.uint8)
        contiguous_dataset(g, "meta", (SLOTS,), f"S{META_BYTES}", fill=b"")
        return cls(file)

    # -- writing --------------------------------------------------------------------------
    def write(self, state: dict, extra: dict | None = None) -> int:
        """Store ``state`` (plus JSON ``extra``) in the older slot; returns its sequence number."""
        arrays, scalars = _split_state(state)
        layout, offset = [], 0
        for key, a in arrays:
            offset = (offset + 7) // 8 * 8
            layout.append([key, a.dtype.str, list(a.shape), offset])
            offset += a.nbytes
        if offset > self.capacity:
            raise ValueError(
                f"solver state needs {offset} bytes, checkpoint slots hold {self.capacity}"
            )
        body = {"arrays": layout, "scalars": scalars, "extra": extra or {}}
        body_json = json.dumps(body, sort_keys=True).encode()
        seq, slot = self.seq + 1, (self.slot + 1) % SLOTS
        record = json.dumps(
            {"seq": seq, "crc": _crc(body_json, [a for _, a in arrays]), "body": body},
            sort_keys=True,
        ).encode()
        if len(record) > META_BYTES:
            raise ValueError(f"checkpoint record of {len(record)} bytes exceeds {META_BYTES}")
        # 1. invalidate the slot
        self.meta[slot] = b""
        self.file.flush()
        # 2. the arrays (whole slot in one write, padding zeroed)
        buf = np.zeros(offset, dtype=np.uint8)
        for (key, a), (_, _, _, off) in zip(arrays, layout):
            buf[off : off + a.nbytes] = np.frombuffer(_raw(a), dtype=np.uint8)
        if offset:
            self.data[slot, :offset] = buf
        fsync_file(self.file)
        # 3. the record, last
        self.meta[slot] = np.bytes_(record)
        fsync_file(self.file)
        self.seq, self.slot = seq, slot
        return seq

    # -- reading --------------------------------------------------------------------------
    def _read_slot(self, slot: int) -> tuple[int, dict, dict] | None:
        raw = bytes(self.meta[slot])
        if not raw:
            return None
        try:
            rec = json.loads(raw.decode())
            body = rec["body"]
            body_json = json.dumps(body, sort_keys=True).encode()
            state: dict = dict(body["scalars"])
            arrays = []
            for key, dtype, shape, off in body["arrays"]:
                dt = np.dtype(dtype)
                nbytes = dt.itemsize * int(np.prod(shape, dtype=np.int64))
                if off < 0 or off + nbytes > self.capacity:
                    return None
                raw_a = self.data[slot, off : off + nbytes] if nbytes else np.zeros(0, np.uint8)
                a = np.frombuffer(raw_a.tobytes(), dtype=dt).reshape(shape).copy()
                arrays.append(a)
                state[key] = a
            if _crc(body_json, arrays) != int(rec["crc"]):
                return None
            return int(rec["seq"]), state, dict(body.get("extra", {}))
        except (ValueError, KeyError, TypeError, UnicodeDecodeError):
            return None

    def _scan(self) -> tuple[int, int, dict, dict] | None:
        best = None
        for s in range(SLOTS):
            got = self._read_slot(s)
            if got is not None and (best is None or got[0] > best[0]):
                best = (got[0], s, got[1], got[2])
        return best

    def latest(self) -> tuple[dict, dict] | None:
        """``(state, extra)`` of the newest valid checkpoint, or None if there is none."""
        best = self._scan()
        return None if best is None else (best[2], best[3])

    def valid_steps(self) -> list[int]:
        """Steps of the valid checkpoints, newest first (for reports and tests)."""
        got = [self._read_slot(s) for s in range(SLOTS)]
        got = sorted((g for g in got if g is not None), key=lambda g: -g[0])
        return [int(g[1].get("step", -1)) for g in got]


__all__ = ["CheckpointSlots", "contiguous_dataset", "fsync_file", "state_capacity"]
