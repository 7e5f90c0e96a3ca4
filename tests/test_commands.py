"""mfsim validate / info / schema / preview through click's runner."""

import json
from pathlib import Path

import pytest
from click.testing import CliRunner

from mfsim.cli import main
from mfsim.config import scene_from_dict
from mfsim.driver import run_scene

ROOT = Path(__file__).resolve().parents[1]


def test_validate_reports_counts_memory_plan_and_hint():
    r = CliRunner().invoke(main, ["validate", str(ROOT / "configs" / "three_fluids.toml")])
    assert r.exit_code == 0, r.output
    assert "valid (ddr, 3D, 800 steps" in r.output
    for name in ("heavy", "mid", "light"):
        assert f"  {name}: 1260 particles" in r.output
    assert "total: 3780 particles; solver arrays about" in r.output
    assert "plan: gravity" in r.output and "dt hint:" in r.output


def test_validate_bad_scene_is_exit_2(tmp_path):
    p = tmp_path / "s.toml"
    p.write_text("[simulation]\ndt = -1\n")
    r = CliRunner().invoke(main, ["validate", str(p)])
    assert r.exit_code == 2 and r.output.startswith("error: ") and "simulation.dt" in r.output


@pytest.fixture
def run_file(tmp_path, base2d):
    base2d["fluids"].append({"name": "oil", "rest_density": 2.0, "color": [0.9, 0.6, 0.1]})
    base2d["blocks"].append({"fluid": "oil", "min": [5.0, 1.0], "max": [7.0, 3.0]})
    out = tmp_path / "run.h5"
    run_scene(scene_from_dict(base2d), out, progress=False)
    return out


def test_info(run_file):
    r = CliRunner().invoke(main, ["info", str(run_file)])
    assert r.exit_code == 0, r.output
    assert "solver ddr, 2D" in r.output and "fluid 1 oil: rest_density 2" in r.output
    assert "frames: 3, steps 0..10" in r.output and "completed: yes" in r.output
    assert "checkpoints: step 10, step 0" in r.output
    r = CliRunner().invoke(main, ["info", str(run_file.parent / "nope.h5")])
    assert r.exit_code == 2 and "file not found" in r.output


def test_schema_is_the_pydantic_json_schema(tmp_path):
    r = CliRunner().invoke(main, ["schema"])
    assert r.exit_code == 0
    schema = json.loads(r.output)
    assert {"simulation", "ddr", "domain", "fluids", "blocks", "output"} <= set(
        schema["properties"]
    )
    assert schema["required"] == ["domain", "fluids", "blocks"]
    out = tmp_path / "scene.schema.json"
    assert CliRunner().invoke(main, ["schema", "-o", str(out)]).exit_code == 0
    assert json.loads(out.read_text()) == schema


def test_preview_writes_a_png(run_file, tmp_path):
    pytest.importorskip("matplotlib")
    png = tmp_path / "f.png"
    r = CliRunner().invoke(main, ["preview", str(run_file), "--frame", "1", "-o", str(png)])
    assert r.exit_code == 0, r.output
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and png.stat().st_size > 2000
    r = CliRunner().invoke(main, ["preview", str(run_file), "--frame", "9", "-o", str(png)])
    assert r.exit_code == 2 and "--frame" in r.output
    r = CliRunner().invoke(main, ["preview", str(run_file), "--axes", "xz", "-o", str(png)])
    assert r.exit_code == 2 and "needs 3D" in r.output


def test_run_verbose_reports_pass_split_and_threads_option(tmp_path, base2d, toml_text):
    base2d["simulation"]["steps"] = 4
    scene = tmp_path / "s.toml"
    scene.write_text(toml_text(base2d))
    out = tmp_path / "o.h5"
    import numba

    try:
        r = CliRunner().invoke(main, ["run", str(scene), "-o", str(out), "-v", "--threads", "1"])
    finally:
        numba.set_num_threads(numba.config.NUMBA_NUM_THREADS)
    assert r.exit_code == 0, r.output
    assert "time per step by pass: " in r.output and "relax" in r.output
    assert "neighbour lists: " in r.output
    r = CliRunner().invoke(
        main, ["run", str(scene), "-o", str(out), "--overwrite", "--threads", "999"]
    )
    assert r.exit_code == 2 and "--threads: 999" in r.output
