"""The SPlisHSPlasH peer runner's pure parts (scripts/splash_peer.py), without SPlisHSPlasH:
reading its exit summary, counting steps, sizing the fluid block, and the one-line reason it
gives where the peer is not set up (as in CI)."""

import importlib.util
from pathlib import Path

import pytest

SCRIPT = Path(__file__).resolve().parents[1] / "scripts" / "splash_peer.py"


@pytest.fixture(scope="module")
def peer():
    spec = importlib.util.spec_from_file_location("splash_peer", SCRIPT)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


LOG = """\
SPlisHSPlasH version: 2.19.0
Number of fluid particles: 10143
Loaded cached volume map
Average time: SimStep: 35.8 ms
Time sum: SimStep: 716 ms
Average time: neighborhood_search: 10.5 ms
Time sum: neighborhood_search: 210 ms
Average number: Time step size: 0.005
Total number: Time step size: 0.1
Average number: DFSPH - iterations: 4.05
Total number: DFSPH - iterations: 81
"""


def test_exit_summary_is_read_and_steps_counted_two_ways(peer):
    log = peer.parse_log(LOG)
    assert log["version"] == "2.19.0" and log["fluid_particles"] == 10143
    assert log["cache_hit"] is True
    assert log["sum_ms"]["SimStep"] == 716.0 and log["avg_ms"]["neighborhood_search"] == 10.5
    assert log["count_avg"]["DFSPH - iterations"] == 4.05
    steps, from_dt = peer.step_counts(log)
    assert steps == 20 and from_dt == 20  # 716 / 35.8 and 0.1 / 0.005


@pytest.mark.parametrize("target", [1000, 10_000, 88_740, 100_000])
def test_block_is_sized_to_the_particle_count(peer, target):
    n, nz = peer.block_counts(target)
    assert abs(n * n * nz - target) / target < 0.05
    with pytest.raises(ValueError):
        peer.block_counts(0)


def test_missing_peer_gives_a_one_line_reason(peer, monkeypatch, tmp_path):
    monkeypatch.setenv("MFSIM_SPLASH", str(tmp_path / "nowhere" / "splash"))
    monkeypatch.setenv("PATH", str(tmp_path))
    monkeypatch.setattr(peer, "DEFAULT_VENVS", (tmp_path / "none",))
    why = peer.setup_problem()
    assert why is not None and "\n" not in why and "pip install pysplishsplash" in why
    with pytest.raises(RuntimeError):
        peer.run_splash(1000, 1, 0.01, tmp_path)
