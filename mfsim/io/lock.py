"""One writer per run file: an advisory lock on a hidden file beside it.

``mfsim run`` and ``mfsim resume`` hold :func:`lock_path` (``.NAME.lock`` in the run file's
folder) with ``fcntl.flock(LOCK_EX)`` from their checks to their end. The kernel drops the lock
when the process ends, however it ends, so a killed run never leaves a stale lock: the file may
stay behind, but the next run takes it at once. The file holds the writer's process id, for
messages. A second writer (another run with or without ``--overwrite``, or a resume) fails
at once with :class:`~mfsim.errors.InputError`; commands that only read use
:func:`writer_pid` to say why a file cannot be opened while a run holds it.

On release the lock file is removed while still held; a process that opened it just before
finds, once it holds the lock, that the name now points elsewhere, and starts over.
"""

from __future__ import annotations

import os
from pathlib import Path

from mfsim.errors import InputError

try:
    import fcntl
except ImportError:  # pragma: no cover - not on POSIX: no locking (documented)
    fcntl = None


def lock_path(path: str | Path) -> Path:
    """``dir/out.h5`` -> ``dir/.out.h5.lock``."""
    p = Path(path)
    return p.with_name(f".{p.name}.lock")


def _read_pid(fd: int) -> int | None:
    try:
        os.lseek(fd, 0, os.SEEK_SET)
        text = os.read(fd, 32).decode("ascii", "replace").strip()
        return int(text) if text.isdigit() else None
    except OSError:
        return None


class RunLock:
    """The exclusive lock of a run file (a context manager; :meth:`release` is idempotent)."""

    def __init__(self, path: str | Path):
        self.path = Path(path)
        self.file = lock_path(path)
        self.fd: int | None = None

    def acquire(self) -> "RunLock":
        """Take the lock or raise InputError naming the file and the process that holds it."""
        if fcntl is None:  # pragma: no cover
            return self
        while True:
            try:
                fd = os.open(self.file, os.O_RDWR | os.O_CREAT, 0o644)
            except OSError as exc:
                raise InputError(
                    f"{self.path}: cannot create the lock file {self.file.name} "
                    f"beside it ({exc.strerror or exc})"
                ) from None
            try:
                fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
            except OSError:
                pid = _read_pid(fd)
                os.close(fd)
                who = f"process {pid}" if pid else "another process"
                raise InputError(
                    f"{self.path}: {who} is writing this run file (mfsim run or resume); wait "
                    "for it to finish or stop it, or write to another file"
                ) from None
            try:  # the holder before us may have removed the name: lock what it names now
                same = os.fstat(fd).st_ino == os.stat(self.file).st_ino
            except FileNotFoundError:
                same = False
            if same:
                break
            os.close(fd)
        os.ftruncate(fd, 0)
        os.write(fd, f"{os.getpid()}\n".encode())
        self.fd = fd
        return self

    def release(self) -> None:
        if self.fd is None:
            return
        try:
            self.file.unlink(missing_ok=True)
        except OSError:  # pragma: no cover - a read-only folder: the lock file stays (harmless)
            pass
        os.close(self.fd)  # closing drops the lock
        self.fd = None

    def __enter__(self) -> "RunLock":
        return self.acquire() if self.fd is None else self

    def __exit__(self, *exc) -> None:
        self.release()


def writer_pid(path: str | Path) -> int | None:
    """The process id of the run holding ``path``'s lock, 0 if held by an unknown process,
    None if no run holds it. Creates nothing."""
    if fcntl is None:  # pragma: no cover
        return None
    try:
        fd = os.open(lock_path(path), os.O_RDONLY)
    except OSError:
        return None
    try:
        try:
            fcntl.flock(fd, fcntl.LOCK_SH | fcntl.LOCK_NB)
        except OSError:
            return _read_pid(fd) or 0
        fcntl.flock(fd, fcntl.LOCK_UN)
        return None
    finally:
        os.close(fd)
