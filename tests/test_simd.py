"""The vector paths of mfsim.solvers.simd: every form of the three helpers against the scalar
loops they replace, the choice of path (MFSIM_SIMD, the CPU, the probe), and whole runs: the
same frames, bit for bit, on every path, each path cached under its own key."""

from __future__ import annotations

import json
import math
import os
import subprocess
import sys
import warnings
from pathlib import Path

import h5py
import numba
import numpy as np
import pytest

from mfsim import jit
from mfsim.solvers import simd

ROOT = Path(__file__).resolve().parents[1]


def _wrap(form, arity):
    """A jitted caller of form (an intrinsic or a plain kernel) with ``arity`` arguments."""
    if arity == 9:
        return numba.njit(lambda a, b, c, d, e, f, g, h, i: form(a, b, c, d, e, f, g, h, i))
    if arity == 10:
        return numba.njit(lambda a, b, c, d, e, f, g, h, i, j: form(a, b, c, d, e, f, g, h, i, j))
    return numba.njit(
        lambda a, b, c, d, e, f, g, h, i, j, k: form(a, b, c, d, e, f, g, h, i, j, k)
    )


@pytest.mark.parametrize("path", jit.PATHS)
def test_hits8_appends_exactly_the_scalar_tests_hits_in_order(path):
    """The sweep's test, candidate by candidate as the scalar sweep does it, against each
    path's hits8, on blocks with candidates exactly at the cutoff and NaN coordinates: the
    same hits in order, and nothing written outside the 8 slots from p."""
    call = _wrap(simd.HITS8[path], 9)
    rng = np.random.default_rng(8)
    cutoff = 1.1
    seen = set()
    for trial in range(300):
        x = rng.uniform(-1.5, 1.5, (24, 3))
        xi = rng.uniform(-0.5, 0.5, 3)
        x[rng.integers(0, 24)] = xi + np.array([cutoff, 0.0, 0.0])  # exactly at the cutoff
        if trial % 5 == 0:
            x[rng.integers(0, 24), 1] = np.nan  # never a hit (the scalar r2 < c2 is False)
        j0, lanes, p = int(rng.integers(0, 17)), int(rng.integers(0, 9)), int(rng.integers(0, 5))
        buf = np.full(16, -1, dtype=np.int32)
        got = call(x, j0, lanes, xi[0], xi[1], xi[2], cutoff * cutoff, buf, p)
        want = []
        for j in range(j0, j0 + lanes):
            t0, t1, t2 = x[j, 0] - xi[0], x[j, 1] - xi[1], x[j, 2] - xi[2]
            if t0 * t0 + t1 * t1 + t2 * t2 < cutoff * cutoff:
                want.append(j)
        assert got == len(want), trial
        np.testing.assert_array_equal(buf[p : p + got], want)
        assert np.all(buf[:p] == -1) and np.all(buf[p + 8 :] == -1)
        seen.add(min(got, 1) + (got == lanes > 0))
    assert seen == {0, 1, 2}  # none, some and all of the lanes were hits


@pytest.mark.parametrize("path", jit.PATHS)
def test_near8_keeps_exactly_the_listed_entries_the_pair_kernels_take(path):
    """The cut's test against each path's near8: entries at exactly h are dropped, a NaN
    distance is kept (the kernels skip only r2 >= h2). The dead lanes hold indices far outside
    x: they must not be read. Only the live lanes' slots may be written (rows are cut in
    parallel: a write past them could land in the next row)."""
    call = _wrap(simd.NEAR8[path], 10)
    rng = np.random.default_rng(9)
    for trial in range(300):
        x = rng.uniform(-1.2, 1.2, (40, 3))
        xi = rng.uniform(-0.3, 0.3, 3)
        x[rng.integers(0, 40)] = xi + np.array([0.0, 1.0, 0.0])  # exactly at h = 1
        if trial % 5 == 0:
            x[rng.integers(0, 40), 2] = np.nan
        indices = rng.integers(0, 40, 24).astype(np.int32)
        p, lanes, q = int(rng.integers(0, 17)), int(rng.integers(0, 9)), int(rng.integers(0, 5))
        indices[p + lanes : p + 8] = 2**31 - 1  # dead lanes: read row 0 or nothing
        out = np.full(16, -1, dtype=np.int32)
        got = call(x, indices, p, lanes, xi[0], xi[1], xi[2], 1.0, out, q)
        want = []
        for j in indices[p : p + lanes]:
            t0, t1, t2 = x[j, 0] - xi[0], x[j, 1] - xi[1], x[j, 2] - xi[2]
            if not (t0 * t0 + t1 * t1 + t2 * t2 >= 1.0):
                want.append(j)
        assert got == len(want), trial
        np.testing.assert_array_equal(out[q : q + got], want)
        assert np.all(out[:q] == -1) and np.all(out[q + lanes :] == -1)


@pytest.mark.parametrize("path", jit.PATHS)
def test_dist8_gives_relaxations_scalar_distances_and_weights(path):
    """Relaxation's scalar loop against each path's dist8, bit for bit: entries at h (w = 0 or
    the last bits of 1 - r/h), beyond h (w clamped to 0), coincident (r = 0) and NaN, each put
    in the live lanes; the dead lanes hold indices far outside x (they must read row 0 or
    nothing); nothing is written outside the 8 slots from q."""
    call = _wrap(simd.DIST8[path], 11)
    rng = np.random.default_rng(11)
    seen = set()
    for trial in range(300):
        h = [1.0, 0.7, 1.3][trial % 3]
        x = rng.uniform(-1.5 * h, 1.5 * h, (40, 3))
        xi = rng.uniform(-0.3, 0.3, 3)
        x[1] = xi + np.array([0.0, 0.0, h])  # at h
        x[2] = xi  # coincident
        x[3] = xi + np.array([2.0 * h, 0.0, 0.0])  # beyond h
        x[4, 0] = np.nan
        indices = rng.integers(0, 40, 24).astype(np.int32)
        p, lanes, q = int(rng.integers(0, 17)), int(rng.integers(1, 9)), int(rng.integers(0, 5))
        special = rng.permutation([1, 2, 3, 4])[:lanes]
        indices[p : p + len(special)] = special
        indices[p + lanes : p + 8] = 2**31 - 1
        rbuf, wbuf = np.full(16, -7.0), np.full(16, -7.0)
        call(x, indices, p, lanes, xi[0], xi[1], xi[2], 1.0 / h, rbuf, wbuf, q)
        for k in range(lanes):
            j = indices[p + k]
            t0, t1, t2 = x[j, 0] - xi[0], x[j, 1] - xi[1], x[j, 2] - xi[2]
            r = math.sqrt(t0 * t0 + t1 * t1 + t2 * t2)
            w = max(1.0 - r * (1.0 / h), 0.0)
            np.testing.assert_array_equal([rbuf[q + k], wbuf[q + k]], [r, w], err_msg=trial)
            seen.add(
                "nan"
                if math.isnan(r)
                else "zero-r"
                if r == 0.0
                else "clamped"
                if 1.0 - r * (1.0 / h) < 0.0
                else "live"
            )
        assert np.all(rbuf[:q] == -7.0) and np.all(rbuf[q + 8 :] == -7.0)
        assert np.all(wbuf[:q] == -7.0) and np.all(wbuf[q + 8 :] == -7.0)
    assert seen == {"nan", "zero-r", "clamped", "live"}


def test_auto_path_follows_the_cpu_features():
    assert jit.auto_path("+64bit,+avx2,+avx512f,+avx512vl") == "8"
    assert jit.auto_path("+avx,+avx2,-avx512f,-avx512vl") == "4"
    assert jit.auto_path("+sse2,+sse4.2,-avx2,-avx512f") == "0"
    assert jit.auto_path("+neon,+fp-armv8") == "0"
    assert jit.auto_path("") == "0"


@pytest.mark.parametrize("path", ["8", "4"])
def test_vector_paths_pass_their_probe(path):
    """Both vector paths compile here and agree with the plain code on the probe's case."""
    assert simd.probe(path) is None


def test_a_probe_that_crashes_is_survived_and_the_plain_path_chosen(monkeypatch):
    """An LLVM that does not know an intrinsic can crash while compiling: the first probe runs
    in a child process, whose crash becomes the reason; the path then falls back to the plain
    code, with one warning."""
    monkeypatch.setattr(simd, "_in_cache", lambda disp, case: False)
    monkeypatch.setattr(simd, "_CHILD", "import ctypes; ctypes.string_at(0)  # {path}")
    why = simd.probe("8")
    assert why is not None and "SIGSEGV" in why
    monkeypatch.setattr(jit, "_path", None)
    monkeypatch.setenv("MFSIM_SIMD", "8")
    with pytest.warns(RuntimeWarning, match="8-lane vector code is unusable.*SIGSEGV"):
        assert jit.vector_path() == "0"
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        assert jit.vector_path() == "0"  # resolved once: no second probe, no second warning


def test_a_probe_with_wrong_results_is_refused(monkeypatch):
    """A vector form that compiles but gives other results (here: the sweep's test with <=)
    is refused by the probe."""

    @numba.njit(inline="always")
    def hits_le(x, j0, lanes, xi0, xi1, xi2, c2, buf, p):
        c = 0
        for k in range(lanes):
            j = j0 + k
            t0, t1, t2 = x[j, 0] - xi0, x[j, 1] - xi1, x[j, 2] - xi2
            buf[p + c] = j
            c += t0 * t0 + t1 * t1 + t2 * t2 <= c2 + 1e-3
        return c

    wrong = simd._probe_kernel("_probe_wrong", hits_le, simd.NEAR8["0"], simd.DIST8["0"])
    monkeypatch.setitem(simd._PROBES, "8", wrong)
    monkeypatch.setattr(simd, "_in_cache", lambda disp, case: True)
    assert simd.probe("8") == "its results differ from the plain code's"


def test_mfsim_simd_0_builds_no_vector_code(monkeypatch):
    """MFSIM_SIMD=0 never probes (the IR is never compiled)."""
    monkeypatch.setattr(jit, "_path", None)
    monkeypatch.setenv("MFSIM_SIMD", "0")
    monkeypatch.setattr(simd, "probe", lambda path: pytest.fail("probed"))
    assert jit.vector_path() == "0"


def test_bad_mfsim_simd_value_warns_and_chooses_by_cpu(monkeypatch):
    monkeypatch.setattr(jit, "_path", None)
    monkeypatch.setenv("MFSIM_SIMD", "avx9")
    monkeypatch.setattr(simd, "probe", lambda path: None)
    with pytest.warns(RuntimeWarning, match="MFSIM_SIMD='avx9' is not one of"):
        assert jit.vector_path() == jit.auto_path(jit.target_features())


# ------------------------------------------------------------------- whole runs, every path
_WORKER = """
import json, sys
import mfsim
from mfsim import jit
from mfsim.solvers import ddr_kernels_3d as K3, neighbours as N

scenes, out = json.loads(open(sys.argv[1]).read()), sys.argv[2]
for name, data in scenes.items():
    mfsim.run_scene(mfsim.scene_from_dict(data), f"{out}/{name}.h5", overwrite=True,
                    progress=False, handle_signals=False)
stats = {}
for name, disp in (("sweep", N.sorted_upper_3d), ("cut", N.near_upper),
                   ("relax", K3.relax_multi_slabs)):
    stats[name] = [sum(disp.stats.cache_hits.values()), sum(disp.stats.cache_misses.values())]
print(json.dumps({"path": jit.vector_path(), "stats": stats}))
"""


def _frames(path: Path) -> dict:
    with h5py.File(path, "r") as f:
        g = f["frames"]
        return {k: g[k][()] for k in ("step", "positions", "velocities", "labels")}


@pytest.mark.slow
def test_every_path_gives_the_same_frames_each_cached_under_its_own_key(tmp_path, two_fluid_scene):
    """2D and 3D, both orders, 30 steps: runs with MFSIM_SIMD unset (the CPU's path) and 0
    write the same frames bit for bit, and so do the other vector paths in 3D. They share one
    numba cache folder: a run on another path compiles its kernels (nothing loaded from the
    runs before), a second run on a path loads them all."""
    scenes = {}
    for d in (2, 3):
        for order in ("sequential", "parallel"):
            data = two_fluid_scene(d, order).model_dump(mode="json")
            data["simulation"]["steps"] = 30
            data["output"]["every"] = 5
            scenes[f"{d}d_{order}"] = data
    (tmp_path / "scenes.json").write_text(json.dumps(scenes))
    (tmp_path / "worker.py").write_text(_WORKER)
    cache = tmp_path / "numba-cache"
    auto = jit.auto_path(jit.target_features())
    # the vector path the CPU does not choose runs the 3D scenes only (2D calls no helper)
    runs = [("auto", None)] + [(p, p) for p in ("0", "8", "4") if p != auto] + [("again", "0")]
    (tmp_path / "scenes3d.json").write_text(
        json.dumps({name: data for name, data in scenes.items() if name.startswith("3d")})
    )
    results, frames = {}, {}
    for label, value in runs:
        which = "scenes3d.json" if value in ("8", "4") else "scenes.json"
        env = {k: v for k, v in os.environ.items() if k != "MFSIM_SIMD"}
        env["NUMBA_CACHE_DIR"] = str(cache)
        env["PYTHONPATH"] = os.pathsep.join([str(ROOT), env.get("PYTHONPATH", "")])
        if value is not None:
            env["MFSIM_SIMD"] = value
        out = tmp_path / label
        out.mkdir()
        done = subprocess.run(
            [sys.executable, str(tmp_path / "worker.py"), str(tmp_path / which), str(out)],
            env=env,
            capture_output=True,
            text=True,
            timeout=1800,
        )
        assert done.returncode == 0, done.stderr[-3000:]
        results[label] = json.loads(done.stdout.strip().splitlines()[-1])
        frames[label] = {
            name: _frames(out / f"{name}.h5") for name in scenes if (out / f"{name}.h5").exists()
        }

    assert results["auto"]["path"] == auto
    for label, value in runs[1:]:
        assert results[label]["path"] == value
    for label, value in runs:
        assert len(frames[label]) == (2 if value in ("8", "4") else 4), label
    for label in frames:
        for name in frames[label]:
            ref, got = frames["auto"][name], frames[label][name]
            assert len(ref["step"]) == 7, name
            for key in ref:
                assert np.array_equal(ref[key], got[key]), (label, name, key)
    # a path compiles its own builds of the kernels that call the helpers ...
    for label, _ in runs[1:-1]:
        for kernel, (hits, misses) in results[label]["stats"].items():
            assert hits == 0 and misses > 0, (label, kernel, hits, misses)
    # ... and loads them in its next run
    for kernel, (hits, misses) in results["again"]["stats"].items():
        assert hits > 0 and misses == 0, ("again", kernel, hits, misses)
