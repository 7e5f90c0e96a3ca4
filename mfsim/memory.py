"""How much memory this process may use: the one source for ``mfsim run``'s and ``mfsim
extract``'s memory checks.

:func:`available_memory` is the kernel's ``MemAvailable`` lowered to the room left under every
cgroup memory limit above the process: cgroup v2 (``memory.max`` less ``memory.current``) and
v1 (``memory.limit_in_bytes`` less ``memory.usage_in_bytes``), in the process's own group and
each group above it, wherever the hierarchies are mounted. A container or batch job limit is
often far below the machine's free memory, and going over it gets the process killed.
"""

from __future__ import annotations

import os
from pathlib import Path

#: a v1 limit at or above this is "no limit" (the kernel writes about 2**63 there)
_NO_LIMIT = 1 << 60

#: (limit file, usage file) of each cgroup version
_V2_FILES = ("memory.max", "memory.current")
_V1_FILES = ("memory.limit_in_bytes", "memory.usage_in_bytes")

#: where the hierarchies usually are, when /proc/self/mountinfo cannot be read
_DEFAULT_MOUNTS = [("v2", "/", "/sys/fs/cgroup"), ("v1", "/", "/sys/fs/cgroup/memory")]


def available_memory(proc: str | Path = "/proc") -> int:
    """Bytes of memory this process can still use: ``MemAvailable`` of ``proc``/meminfo (or
    the free pages, without it), at most the room left under each cgroup memory limit.

    ``proc`` is the proc file system to read (``meminfo``, ``self/cgroup``,
    ``self/mountinfo``); the cgroup folders are those its mountinfo names.
    """
    proc = Path(proc)
    avail = _meminfo_available(proc / "meminfo")
    for limit, usage in cgroup_limits(proc):
        avail = min(avail, max(0, limit - usage))
    return int(avail)


def total_memory() -> int:
    """Bytes of physical memory of the machine (1 << 62 where the system does not say)."""
    try:
        return os.sysconf("SC_PAGE_SIZE") * os.sysconf("SC_PHYS_PAGES")
    except (ValueError, OSError, AttributeError):  # pragma: no cover
        return 1 << 62


def _meminfo_available(meminfo: Path) -> int:
    try:
        for line in meminfo.read_text().splitlines():
            if line.startswith("MemAvailable:"):
                return int(line.split()[1]) * 1024  # the kernel writes kB
    except (OSError, ValueError, IndexError):
        pass
    try:
        return os.sysconf("SC_PAGE_SIZE") * os.sysconf("SC_AVPHYS_PAGES")
    except (ValueError, OSError, AttributeError):
        return 1 << 62


def cgroup_limits(proc: str | Path = "/proc") -> list[tuple[int, int]]:
    """(limit, usage) in bytes of every cgroup memory limit above the process, its own group
    first, v2 then v1; groups without a limit (``max``, or v1's huge value) are left out."""
    proc = Path(proc)
    own = _own_groups(proc / "self" / "cgroup")
    out = []
    for version, root, mountpoint in _memory_mounts(proc / "self" / "mountinfo"):
        limit_name, usage_name = _V2_FILES if version == "v2" else _V1_FILES
        for folder in _up_to_mount(own.get(version, "/"), root, Path(mountpoint)):
            try:
                limit = (folder / limit_name).read_text().strip()
                usage = int((folder / usage_name).read_text().strip())
            except (OSError, ValueError):
                continue
            if limit.isdigit() and int(limit) < _NO_LIMIT:
                out.append((int(limit), usage))
    return out


def _own_groups(cgroup_file: Path) -> dict[str, str]:
    """The process's memory cgroup path in each version, from ``/proc/self/cgroup``
    (``0::/path`` is v2's; ``N:...memory...:/path`` v1's)."""
    try:
        lines = cgroup_file.read_text().splitlines()
    except OSError:
        return {}
    out = {}
    for line in lines:
        parts = line.split(":", 2)
        if len(parts) != 3:
            continue
        num, controllers, path = parts
        if num == "0" and controllers == "":
            out["v2"] = path
        elif "memory" in controllers.split(","):
            out["v1"] = path
    return out


def _memory_mounts(mountinfo: Path) -> list[tuple[str, str, str]]:
    """(version, root in the hierarchy, mount point) of the cgroup2 mounts and the v1 mounts
    of the memory controller, from ``/proc/self/mountinfo``."""
    try:
        lines = mountinfo.read_text().splitlines()
    except OSError:
        return list(_DEFAULT_MOUNTS)
    out = []
    for line in lines:
        fields = line.split()
        if "-" not in fields:
            continue
        sep = fields.index("-")
        if sep < 5 or len(fields) < sep + 4:
            continue
        fstype, options = fields[sep + 1], fields[sep + 3]
        root, point = _unescape(fields[3]), _unescape(fields[4])
        if fstype == "cgroup2":
            out.append(("v2", root, point))
        elif fstype == "cgroup" and "memory" in options.split(","):
            out.append(("v1", root, point))
    return out


def _unescape(field: str) -> str:
    """mountinfo writes space, tab, newline and backslash as octal escapes (``\\040``)."""
    for code, char in (("\\040", " "), ("\\011", "\t"), ("\\012", "\n"), ("\\134", "\\")):
        field = field.replace(code, char)
    return field


def _up_to_mount(group: str, root: str, mountpoint: Path) -> list[Path]:
    """The folders of ``group`` and each group above it, up to the mount point.

    ``root`` is the hierarchy's folder mounted there; a group outside it (a container that
    sees its host's path) is looked up at the mount point only.
    """
    rel = os.path.relpath(group, root) if _inside(group, root) else "."
    folder = mountpoint / rel if rel != "." else mountpoint
    out = [folder]
    while folder != mountpoint and folder.parent != folder:
        folder = folder.parent
        out.append(folder)
    return out


def _inside(path: str, root: str) -> bool:
    path, root = path.rstrip("/") or "/", root.rstrip("/") or "/"
    return root == "/" or path == root or path.startswith(root + "/")


#: glibc ``mallopt`` parameters
_M_TRIM_THRESHOLD = -1
_M_MMAP_MAX = -4

_kept = False


def keep_freed_memory() -> bool:
    """Let this process keep the memory it frees for its own later allocations (glibc).

    Large arrays are otherwise mapped for each allocation and unmapped when freed, so every
    frame of ``mfsim extract`` pays again for the first touch of all its arrays (page faults;
    far more on virtual machines whose hypervisor reclaims the pages a guest frees). With
    every block taken from the heap (``mallopt(M_MMAP_MAX, 0)``) and the heap never trimmed
    (``M_TRIM_THRESHOLD`` at its largest), the next frame reuses the pages the last one
    freed: the resident memory stays at the largest frame's peak until the process ends.
    Returns True where the C library took both settings (glibc), False elsewhere (no
    change). Idempotent.
    """
    global _kept
    if _kept:
        return True
    import ctypes
    import ctypes.util

    try:
        libc = ctypes.CDLL(ctypes.util.find_library("c") or "libc.so.6")
        mallopt = libc.mallopt
    except (OSError, AttributeError):
        return False
    mallopt.argtypes = [ctypes.c_int, ctypes.c_int]
    mallopt.restype = ctypes.c_int
    _kept = bool(mallopt(_M_MMAP_MAX, 0)) and bool(mallopt(_M_TRIM_THRESHOLD, 2**31 - 1))
    return _kept
