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

import numpy as np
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


@pytest.mark.slow
def test_3d_dam_break_mode_at_tiny_size(sve, tmp_path):
    """The 3D dam break (the mode whose full size is ``--dam-particles 100000``) at 100
    particles (5 across a, 10 up, 2 deep: the smallest whose calibration column has a bottom
    layer): one physical scene, the same spacing for both solvers, each calibrated and its dt
    bracketed, the front measured against Martin and Moyce over the run."""
    phys = sve.dam_break_physical(120, 0.5, 3, 0.5)
    ddr, sph = sve.realise(phys, "ddr"), sve.realise(phys, "sph")
    assert ddr["simulation"]["dimensions"] == sph["simulation"]["dimensions"] == 3
    assert ddr["protocol"]["spacing"] == sph["protocol"]["spacing"]  # one resolution
    s = phys["resolution"]
    assert sph["simulation"]["kernel_radius"] == pytest.approx(s / sve.SPH_SPACING[3])
    out = tmp_path / "dam3d"
    args = ["--scenes", "dam_break", "--dam-particles", "120", "--dam-time", "0.5"]
    args += ["--levels", "0.1", "--dam-rel", "0.5", "--dam-curve", "", "--splash", "no"]
    assert sve.main([*args, "--threads", "1", "--out", str(out)]) == 0
    res = json.loads((out / "results.json").read_text())
    cases = res["cases"]["dam_break"]
    assert list(cases) == ["ddr@0.1", "sph@0.1"]
    p = phys["protocol"]
    assert (p["n_across"], p["n_depth"]) == (5, 2)
    for key, c in cases.items():
        assert c["reached"], key
        # the calibration ends within 10 % of its target (calibrate_stiffness's tolerance)
        assert abs(c["compression"] - 0.1) <= 0.1 * 0.1 + 1e-12, key
        assert c["n"] == 5 * 10 * 2, key
        stable = [r for r in c["runs"] if r["stable"]]
        assert stable and c["dt_unstable"] is not None, key
        for r in stable:
            assert r["wall_per_second"] > 0.0, key
            T, Z = np.array(r["T"]), np.array(r["Z"])
            # sampled every 0.1 in T from the column's foot (Z = 1 + half a spacing) to the
            # end, the front inside the 6 a tank
            assert T[0] == 0.0 and T[-1] == pytest.approx(0.5, abs=0.1), key
            assert Z[0] == pytest.approx(1.0 + 0.5 * s / p["a"])
            assert np.all((Z > 0.0) & (Z < 6.0)), key
            # its error: Martin and Moyce's first point, T = 0.41, Z = 1.11
            z = np.interp(0.41, T, Z)
            assert r["front_error"] == pytest.approx(abs(z - 1.11), rel=1e-9), key
