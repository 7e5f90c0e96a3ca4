"""One writer per run file: a second run (with or without --overwrite) or a resume of a file
that another process is writing is refused with one line and exit code 2, the first run's file
is untouched, and a killed writer leaves no stale lock."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
from click.testing import CliRunner

from mfsim.cli import main
from mfsim.io.lock import RunLock, lock_path, writer_pid

SCENE = """\
[simulation]
dimensions = 2
dt = 0.1
steps = 2000000
kernel_radius = 1.0
order = "sequential"

[domain]
min = [0.0, 0.0]
max = [6.0, 6.0]

[[fluids]]
name = "water"

[[blocks]]
fluid = "water"
min = [1.0, 1.0]
max = [3.0, 3.0]
spacing = 0.5

[output]
path = "w.h5"
every = 1000000
checkpoint_every = 0
"""


def _wait_for_writer(out: Path, proc: subprocess.Popen, limit: float = 240.0) -> int:
    t0 = time.monotonic()
    while time.monotonic() - t0 < limit:
        pid = writer_pid(out)
        if pid and out.exists():
            return pid
        if proc.poll() is not None:
            raise AssertionError(f"the first run ended: {proc.communicate()}")
        time.sleep(0.2)
    raise AssertionError("the first run did not start writing in time")


def test_second_writer_is_refused_and_a_killed_run_leaves_no_stale_lock(tmp_path, monkeypatch):
    scene = tmp_path / "w.toml"
    scene.write_text(SCENE)
    out = tmp_path / "w.h5"
    first = subprocess.Popen(
        [sys.executable, "-m", "mfsim", "run", str(scene), "-q"],
        cwd=tmp_path,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    try:
        pid = _wait_for_writer(out, first)
        assert pid == first.pid
        inode = out.stat().st_ino
        index = (tmp_path / "w.xdmf").read_bytes()
        monkeypatch.chdir(tmp_path)
        held = f"process {first.pid} is writing this run file"
        for argv, words in (
            (["run", str(scene), "-q", "--overwrite"], held),
            (["run", str(scene), "-q"], "output file exists"),
            (["run", str(scene), "-q", "--resume"], held),
            (["resume", str(out), "-q"], held),
        ):
            r = CliRunner().invoke(main, argv)
            lines = r.output.strip().splitlines()
            assert r.exit_code == 2, (argv, r.output)
            assert len(lines) == 1 and words in lines[0], (argv, r.output)
        # a real second process too
        second = subprocess.run(
            [sys.executable, "-m", "mfsim", "run", str(scene), "-q", "--overwrite"],
            cwd=tmp_path,
            capture_output=True,
            text=True,
            timeout=300,
        )
        assert second.returncode == 2 and second.stdout == ""
        assert second.stderr.count("\n") == 1 and "is writing this run file" in second.stderr
        # the first run's file and index are the ones it is writing
        assert out.stat().st_ino == inode and first.poll() is None
        assert (tmp_path / "w.xdmf").read_bytes() == index
        # readers say who holds it, not that it is damaged
        r = CliRunner().invoke(main, ["info", str(out)])
        assert r.exit_code == 2 and f"process {first.pid} is writing" in r.output
    finally:
        first.send_signal(signal.SIGKILL)
        first.wait(timeout=60)
    # killed: the lock file may stay, but the lock is free
    assert writer_pid(out) is None
    with RunLock(out):  # taken at once, and it names this process
        assert writer_pid(out) == os.getpid()
    assert not lock_path(out).exists()


def test_lock_is_released_and_removed_after_a_run(tmp_path, base2d):
    from mfsim.config import scene_from_dict
    from mfsim.driver import run_scene

    base2d["simulation"]["steps"] = 2
    out = tmp_path / "r.h5"
    seen = []
    run_scene(
        scene_from_dict(base2d),
        out,
        progress=False,
        after_step=lambda s: seen.append(lock_path(out).exists()),
    )
    assert seen and all(seen)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["r.h5", "r.xdmf"]


def test_lock_in_the_same_process_refuses_a_second_holder(tmp_path):
    out = tmp_path / "x.h5"
    with RunLock(out):
        from mfsim.errors import InputError

        with pytest.raises(InputError, match=rf"process {os.getpid()} is writing this run"):
            RunLock(out).acquire()
    assert not lock_path(out).exists()
