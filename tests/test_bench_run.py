"""scripts/bench_run.py's ratio against SPlisHSPlasH: taken within a round, never across."""

import math
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "scripts"))

import bench_run  # noqa: E402


def row(n, threads, speed, rnd, order="parallel"):
    return {
        "particles": n,
        "threads": threads,
        "particle_steps_per_second": speed,
        "round": rnd,
        "order": order,
    }


def test_each_peer_run_is_divided_by_mfsim_of_its_own_round_and_thread_count():
    rows = [
        row(88740, 1, 5.0e5, 0),
        row(88740, 2, 9.0e5, 0),
        row(88740, 1, 9.0e5, 0, "sequential"),
        row(88740, 1, 6.0e5, 1),
        row(88740, 2, 1.2e6, 1),
        row(88740, 1, 4.0e5, 2),
        row(88740, 2, 8.0e5, 2),
    ]
    peer = [
        row(89056, 1, 2.0e5, 0),
        row(89056, 2, 3.0e5, 0),
        row(89056, 1, 3.0e5, 1),
        row(89056, 2, 6.0e5, 1),
        row(89056, 1, 1.0e5, 2),
        row(89056, 2, 4.0e5, 2),
    ]
    cases = bench_run.ratios_by_case(rows, peer)
    assert cases[(89056, 1)] == [2.5, 2.0, 4.0]  # 5/2, 6/3, 4/1: never the sequential row
    assert cases[(89056, 2)] == [3.0, 2.0, 2.0]
    # a run with no mfsim row of its round, or none within 10 % of its particle count: no ratio
    assert math.isnan(bench_run.peer_ratio(rows, row(89056, 2, 1.0, 3)))
    assert math.isnan(bench_run.peer_ratio(rows, row(120000, 1, 1.0, 0)))


def test_rows_without_a_round_are_one_round():
    rows = [{k: v for k, v in row(8424, 2, 9.0e5, 0).items() if k != "round"}]
    peer = [{k: v for k, v in row(8400, 2, 4.5e5, 0).items() if k != "round"}]
    assert bench_run.ratios_by_case(rows, peer) == {(8400, 2): [2.0]}
