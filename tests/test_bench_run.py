"""scripts/bench_run.py's ratio against SPlisHSPlasH: taken within a round, never across."""

import math
import sys
from pathlib import Path

import pytest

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


def test_competitors_are_killed_when_the_timed_run_fails():
    """--load's busy processes end with the with block, also when it raises (a failed run,
    Ctrl-C)."""
    import pytest

    procs = []
    with pytest.raises(RuntimeError):
        with bench_run.Competitors("busy", 2) as comp:
            procs = list(comp.procs)
            assert len(procs) == 2 and all(p.poll() is None for p in procs)
            raise RuntimeError("the run failed")
    assert procs and all(p.poll() is not None for p in procs)


def load_row(load, k, threads, speed, rnd=0, switches=()):
    return {
        "particles": 88740,
        "load": load,
        "load_k": k,
        "threads": threads,
        "round": rnd,
        "cpu_over_wall": 1.0,
        "particle_steps_per_second": speed,
        "thread_switches": [list(s) for s in switches],
    }


def test_load_table_divides_by_one_thread_under_the_same_load_and_two_quiet():
    rows = [
        load_row("none", 0, 1, 1.0e6),
        load_row("none", 0, 2, 2.0e6),
        load_row("busy", 1, 1, 8.0e5),
        load_row("busy", 1, 2, 2.0e5),
        load_row("busy", 1, "auto", 7.2e5, switches=[(5, 1)]),
    ]
    lines = bench_run.load_table(rows)
    cells = [[c.strip() for c in ln.strip("|").split("|")] for ln in lines[2:]]
    assert [c[6:8] for c in cells] == [
        ["1.00", "0.50"],
        ["2.00", "1.00"],
        ["1.00", "0.40"],
        ["0.25", "0.10"],
        ["0.90", "0.36"],
    ]
    assert cells[4][8] == "5: 1" and cells[3][8] == "fixed"


def test_the_two_runs_of_a_case_merge_over_their_summed_wall_time():
    """ABC CBA order: a row's throughput is its steps over the wall time of both runs (not the
    mean of their rates), its CPU share is weighted by wall time, each run is kept."""

    def run(seconds, cpu_over_wall, switches):
        r = load_row("busy", 1, "auto", 88740 * 100 / seconds, switches=switches)
        return {**r, "steps": 100, "seconds": seconds, "cpu_over_wall": cpu_over_wall}

    row = bench_run.merge_runs([run(4.0, 1.0, [(5, 1)]), run(12.0, 2.0, [])])
    assert row["particle_steps_per_second"] == pytest.approx(88740 * 200 / 16.0)
    assert row["cpu_over_wall"] == pytest.approx((4.0 + 24.0) / 16.0)
    assert row["runs_particle_steps_per_second"] == pytest.approx([88740 * 25, 88740 * 100 / 12])
    cells = [c.strip() for c in bench_run.load_table([row])[2].strip("|").split("|")]
    assert cells[5] == "1.11e+06 (2.22e+06, 7.4e+05)" and cells[8] == "5: 1 / -"


def test_doc_block_is_replaced_between_its_markers(tmp_path):
    doc = tmp_path / "perf.md"
    doc.write_text(
        f"# P\n\nbefore\n{bench_run.DOC_BEGIN}\nold table\n{bench_run.DOC_END}\nafter\n"
    )
    bench_run.write_doc(doc, ["| new |", "|---|"])
    assert doc.read_text() == (
        f"# P\n\nbefore\n{bench_run.DOC_BEGIN}\n| new |\n|---|\n{bench_run.DOC_END}\nafter\n"
    )


def test_the_competing_mfsim_run_is_a_long_run_of_the_shipped_scene(tmp_path):
    comp = bench_run.Competitors("mfsim", 1)
    comp.folder = type("F", (), {"name": str(tmp_path)})()
    cmd = comp._command(0)
    text = (tmp_path / "load.toml").read_text()
    assert "steps = 1000000" in text and "every = 1000" in text
    assert cmd[-2:] == ["--threads", "1"] and str(tmp_path / "load.toml") in cmd
