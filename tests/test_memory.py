"""available_memory: MemAvailable, lowered to the room under every cgroup memory limit (v1 and
v2) above the process, read from a fake proc file system and fake cgroup folders; and
keep_freed_memory, the reuse of freed pages."""

from __future__ import annotations

from pathlib import Path

import pytest

from mfsim.memory import available_memory, cgroup_limits

GiB = 1 << 30
MiB = 1 << 20
V1_UNLIMITED = "9223372036854771712"  # what the kernel writes for "no limit"


def _write(path: Path, text: str) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(text)


def _proc(tmp_path: Path, cgroup: str, mountinfo: list[str], avail_kb: int = 8 * 1024 * 1024):
    proc = tmp_path / "proc"
    _write(proc / "meminfo", f"MemTotal: 16777216 kB\nMemAvailable: {avail_kb} kB\n")
    _write(proc / "self" / "cgroup", cgroup)
    _write(proc / "self" / "mountinfo", "\n".join(mountinfo) + "\n")
    return proc


def test_the_tightest_limit_of_both_hierarchies_wins(tmp_path):
    v2, v1, cpu = tmp_path / "unified", tmp_path / "memory", tmp_path / "cpu"
    proc = _proc(
        tmp_path,
        "0::/jobs/run7\n4:memory:/batch/task\n3:cpu:/batch/task\n",
        [
            f"30 25 0:26 / {v2} rw,nosuid - cgroup2 cgroup2 rw,nsdelegate",
            f"40 36 0:36 / {v1} rw,relatime - cgroup cgroup rw,memory",
            f"41 36 0:37 / {cpu} rw,relatime - cgroup cgroup rw,cpu",
            "22 1 8:1 / / rw,relatime - ext4 /dev/sda1 rw",
        ],
    )
    _write(v2 / "memory.max", "max")  # no limit at the top
    _write(v2 / "memory.current", str(7 * GiB))
    _write(v2 / "jobs" / "memory.max", str(6 * GiB))  # 4 GiB of room
    _write(v2 / "jobs" / "memory.current", str(2 * GiB))
    _write(v2 / "jobs" / "run7" / "memory.max", "max")
    _write(v2 / "jobs" / "run7" / "memory.current", str(1 * GiB))
    _write(v1 / "memory.limit_in_bytes", V1_UNLIMITED)
    _write(v1 / "memory.usage_in_bytes", str(5 * GiB))
    _write(v1 / "batch" / "memory.limit_in_bytes", str(3 * GiB))  # 512 MiB of room: the least
    _write(v1 / "batch" / "memory.usage_in_bytes", str(2 * GiB + 512 * MiB))
    _write(v1 / "batch" / "task" / "memory.limit_in_bytes", str(4 * GiB))  # 3 GiB of room
    _write(v1 / "batch" / "task" / "memory.usage_in_bytes", str(1 * GiB))
    # a limit of a controller other than memory is not one
    _write(cpu / "batch" / "task" / "memory.limit_in_bytes", str(1 * MiB))
    _write(cpu / "batch" / "task" / "memory.usage_in_bytes", "0")

    assert sorted(cgroup_limits(proc)) == sorted(
        [(6 * GiB, 2 * GiB), (3 * GiB, 2 * GiB + 512 * MiB), (4 * GiB, 1 * GiB)]
    )
    assert available_memory(proc) == 512 * MiB  # min(8 GiB, 4 GiB, 512 MiB, 3 GiB)


def test_a_container_seeing_its_host_path_reads_the_limit_at_the_mount(tmp_path):
    v1 = tmp_path / "memory"
    proc = _proc(
        tmp_path,
        "4:memory:/docker/abc\n",
        [f"40 36 0:36 /docker/abc {v1} rw,relatime - cgroup cgroup rw,memory"],
    )
    _write(v1 / "memory.limit_in_bytes", str(1 * GiB))
    _write(v1 / "memory.usage_in_bytes", str(768 * MiB))
    assert available_memory(proc) == 256 * MiB


def test_usage_over_the_limit_leaves_nothing(tmp_path):
    v2 = tmp_path / "cg"
    proc = _proc(tmp_path, "0::/\n", [f"30 25 0:26 / {v2} rw - cgroup2 cgroup2 rw"])
    _write(v2 / "memory.max", str(1 * GiB))
    _write(v2 / "memory.current", str(1 * GiB + 4096))
    assert available_memory(proc) == 0


def test_without_limits_it_is_memavailable(tmp_path):
    v2 = tmp_path / "cg"
    proc = _proc(
        tmp_path,
        "0::/user.slice\n",
        [f"30 25 0:26 / {v2} rw - cgroup2 cgroup2 rw"],
        avail_kb=1234567,
    )
    _write(v2 / "user.slice" / "memory.max", "max")
    _write(v2 / "user.slice" / "memory.current", str(5 * GiB))
    assert cgroup_limits(proc) == []
    assert available_memory(proc) == 1234567 * 1024


def test_kept_memory_is_reused_without_page_faults():
    """After keep_freed_memory, a large array freed and allocated again is served from the
    pages already mapped: (almost) no new page faults; without it, each allocation faults
    its pages in again. In child processes: the setting holds for the whole process."""
    import subprocess
    import sys

    code = (
        "import resource, numpy as np\n"
        "from mfsim.memory import keep_freed_memory\n"
        "kept = keep_freed_memory() if KEEP else False\n"
        "def touch():\n"
        "    a = np.empty(64 * 2**20, np.uint8); a.fill(1)\n"
        "touch()\n"
        "f0 = resource.getrusage(resource.RUSAGE_SELF).ru_minflt\n"
        "touch()\n"
        "print(kept, resource.getrusage(resource.RUSAGE_SELF).ru_minflt - f0)\n"
    )
    out = {}
    for keep in (True, False):
        r = subprocess.run(
            [sys.executable, "-c", code.replace("KEEP", str(keep))],
            capture_output=True,
            text=True,
            check=True,
        )
        kept, faults = r.stdout.split()
        out[keep] = (kept == "True", int(faults))
    if not out[True][0]:
        pytest.skip("the C library has no mallopt (not glibc)")
    assert out[True][1] < 50  # 64 MiB is 16384 pages of 4 KiB (or 32 huge pages)
    assert out[False][1] > out[True][1]
