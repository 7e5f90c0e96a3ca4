"""``scripts/speed_vs_error.py`` on a Dask cluster: the same protocol, case for case.

A tiny configuration (the 2D bubbles cross-section to T = 3, two compression levels per solver,
a coarse bisection) runs once in-process (``main``) and once as the command on a local cluster
of 2 worker processes (``--workers 2``); every number of ``results.json`` but the wall times must agree exactly (the
runs are deterministic), cases in the same order. Bad cluster options exit 2, writing nothing.
"""

from __future__ import annotations

import importlib.util
import json
import math
import os
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
HAVE_DASK = (
    importlib.util.find_spec("dask") is not None
    and importlib.util.find_spec("distributed") is not None
)

#: what differs between two runs of the same protocol: wall and CPU time, the thread counts
WALL = {"seconds", "wall_per_time", "wall_per_second", "cpu_over_wall", "calibration_seconds"}
TINY = [
    "--scenes",
    "bubbles",
    "--time",
    "3",
    "--levels",
    "0.1,0.05",
    "--curve",
    "0.5",
    "--rel",
    "0.5",
    "--splash",
    "no",
]


@pytest.fixture(scope="module")
def sve():
    """The script as a module (its name registered, as an import would)."""
    spec = importlib.util.spec_from_file_location(
        "speed_vs_error", ROOT / "scripts" / "speed_vs_error.py"
    )
    mod = importlib.util.module_from_spec(spec)
    sys.modules["speed_vs_error"] = mod
    spec.loader.exec_module(mod)
    yield mod
    sys.modules.pop("speed_vs_error", None)


def _numbers(obj):
    """``obj`` without its wall times and thread counts."""
    if isinstance(obj, dict):
        return {k: _numbers(v) for k, v in obj.items() if k not in WALL | {"threads"}}
    if isinstance(obj, list):
        return [_numbers(v) for v in obj]
    return obj


@pytest.mark.skipif(not HAVE_DASK, reason="dask / distributed not installed")
def test_cases_on_two_workers_equal_the_in_process_loop(sve, tmp_path):
    serial, pooled = tmp_path / "serial", tmp_path / "pooled"
    # in-process first: its kernels go to the numba cache the workers then load
    assert sve.main([*TINY, "--threads", "1", "--out", str(serial)]) == 0
    # the command itself (its tasks pickled by value, as a script's are), on this mfsim
    env = dict(
        os.environ, PYTHONPATH=os.pathsep.join([str(ROOT), os.environ.get("PYTHONPATH", "")])
    )
    cmd = [sys.executable, str(ROOT / "scripts" / "speed_vs_error.py"), *TINY]
    done = subprocess.run(
        [*cmd, "--workers", "2", "--out", str(pooled)],
        env=env,
        capture_output=True,
        text=True,
        timeout=900,
    )
    assert done.returncode == 0, done.stderr[-3000:]
    assert "local Dask cluster: 2 worker process(es)" in done.stderr
    a = json.loads((serial / "results.json").read_text())
    b = json.loads((pooled / "results.json").read_text())
    assert (a["workers"], b["workers"]) == (None, 2)
    from mfsim.sweep.cluster import machine_cores

    assert b["threads"] == max(1, machine_cores() // 2)  # each task's share of the cores
    cases = a["cases"]["bubbles"]
    assert list(cases) == ["ddr@0.1", "ddr@0.05", "sph@0.1", "sph@0.05"]
    assert list(b["cases"]["bubbles"]) == list(cases)  # the loop's order, not the tasks'
    for key, c in cases.items():
        d = b["cases"]["bubbles"][key]
        assert c["reached"] and d["reached"], key
        for field in ("stiffness", "compression", "dt_stable", "dt_unstable", "n"):
            assert d[field] == c[field], (key, field)
        assert [r["dt"] for r in d["runs"]] == [r["dt"] for r in c["runs"]], key
        stable = [r for r in c["runs"] if r["stable"]]
        assert stable and len(stable) < len(c["runs"]), key  # a bracket: both kinds of run
        for r, s in zip(c["runs"], d["runs"]):
            for field in ("stable", "height_error", "density_error"):
                assert s.get(field) == r.get(field), (key, r["dt"], field)
        assert all(math.isfinite(r["height_error"]) for r in stable), key
    for solver in ("ddr", "sph"):
        # the second level's calibration started where the first one's left it, in both
        first, second = cases[f"{solver}@0.1"], cases[f"{solver}@0.05"]
        want = first["stiffness"] * first["compression"] / 0.1
        assert second["calibration"][0]["stiffness"] == want
    assert _numbers(b["cases"]) == _numbers(a["cases"])


@pytest.mark.skipif(not HAVE_DASK, reason="dask / distributed not installed")
@pytest.mark.parametrize(
    "extra, words",
    [
        (["--workers", "0"], "--workers 0"),
        (["--workers", "1", "--scheduler", "tcp://127.0.0.1:1"], "--scheduler and --workers"),
    ],
)
def test_bad_cluster_options_exit_2_and_write_nothing(sve, tmp_path, capsys, extra, words):
    out = tmp_path / "never"
    assert sve.main([*TINY, *extra, "--out", str(out)]) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("error: ") and words in err and "\n" not in err
    assert not out.exists()
