"""Parameter sweeps and parallel extraction on Dask (``mfsim sweep``, ``mfsim extract
--workers | --scheduler``), on a local cluster of 2 worker processes and tiny 2D scenes:

* a 4-variant sweep: one file per variant named by its parameters, frames equal to a serial
  ``run_scene`` of the same scene bit for bit, a summary with the measures; a re-run skips;
* a variant whose file holds an interrupted run resumes from its checkpoint (frames equal an
  uninterrupted run's); a stop request (what Ctrl-C sends) checkpoints running variants;
* a bad variant, a bad size or a file of another scene is refused before anything runs;
* a blowing-up variant is reported, the others complete;
* a parallel extraction writes the same files, byte for byte, as the serial one;
* without Dask the commands say how to install it (exit 2).

The sweep file, its variant names and the cluster sizing are also checked without Dask.
"""

from __future__ import annotations

import copy
import csv
import importlib.util
import json
import math
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from click.testing import CliRunner

from mfsim.cli import main
from mfsim.driver import RunInterrupted, run_scene
from mfsim.errors import InputError
from mfsim.io import open_run
from mfsim.sweep.cluster import local_shape
from mfsim.sweep.spec import load_sweep, parse_key, set_key, variant_names

HAVE_DASK = (
    importlib.util.find_spec("dask") is not None
    and importlib.util.find_spec("distributed") is not None
)
needs_dask = pytest.mark.skipif(
    not HAVE_DASK, reason="dask / distributed not installed (pip install 'mfsim[dask]')"
)

BASE = """
[simulation]
dimensions = 2
dt = 0.2
steps = {steps}
kernel_radius = 1.0
gravity = [0.0, {g}]
seed = 3

[ddr]
stiffness = 1.0
near_stiffness = 2.5
interface_strength = 0.3

[domain]
min = [0.0, 0.0]
max = [10.0, 10.0]

[[fluids]]
name = "water"
rest_density = 3.0
viscosity = 0.3

[[fluids]]
name = "oil"
rest_density = 2.0
viscosity = 0.2

[[blocks]]
fluid = "water"
min = [{wmin}]
max = [{wmax}]
spacing = 0.4
jitter = {jitter}

[[blocks]]
fluid = "oil"
min = [{omin}]
max = [{omax}]
spacing = 0.4

[output]
every = 3
checkpoint_every = 4
precision = "float64"
"""

STACK = dict(g=-0.05, wmin="0.0, 0.0", wmax="10.0, 4.0", omin="0.0, 4.0", omax="10.0, 6.0")


def _write_base(folder: Path, steps=12, jitter=0.1, **kw) -> Path:
    p = folder / "base.toml"
    p.write_text(BASE.format(steps=steps, jitter=jitter, **{**STACK, **kw}))
    return p


def _write_sweep(folder: Path, params: str, out="runs", measures=None) -> Path:
    m = "" if measures is None else f"measures = {json.dumps(measures)}\n"
    p = folder / "sweep.toml"
    p.write_text(f'base = "base.toml"\n[parameters]\n{params}\n[output]\ndir = "{out}"\n{m}')
    return p


def _frames(path):
    with open_run(path) as run:
        return [run.frame(k) for k in range(run.n_frames)], run.status


def _assert_same_frames(a, b):
    fa, sa = _frames(a)
    fb, sb = _frames(b)
    assert sa == sb == "complete"
    assert len(fa) == len(fb) > 2
    for x, y in zip(fa, fb):
        assert x.step == y.step and x.time == y.time
        assert np.array_equal(x.positions, y.positions), f"frame {x.index} positions"
        assert np.array_equal(x.velocities, y.velocities), f"frame {x.index} velocities"
        assert np.array_equal(x.labels, y.labels)


# ----------------------------------------------------------------- no Dask needed
def test_keys_are_set_by_path_index_and_name(base2d):
    assert parse_key("fluids[1].viscosity") == ["fluids", 1, "viscosity"]
    assert parse_key("fluids.0.viscosity") == ["fluids", 0, "viscosity"]
    d = copy.deepcopy(base2d)
    d["fluids"].append({"name": "oil", "rest_density": 2.0})
    set_key(d, "fluids.oil.viscosity", 0.7)
    set_key(d, "fluids[0].tension", 0.5)
    set_key(d, "ddr.interface_strength", 0.2)
    set_key(d, "sph.stiffness", 30.0)  # a table the scene does not have yet
    assert d["fluids"][1]["viscosity"] == 0.7 and d["fluids"][0]["tension"] == 0.5
    assert d["ddr"]["interface_strength"] == 0.2 and d["sph"] == {"stiffness": 30.0}
    for bad in ("fluids[4].viscosity", "fluids.gas.viscosity", "ddr[0]", "simulation.dt.x"):
        with pytest.raises(ValueError):
            set_key(copy.deepcopy(d), bad, 1.0)


def test_variant_names_use_the_last_key_part_unless_ambiguous():
    assert variant_names(["ddr.interface_strength", "simulation.dt"], [(0.1, 0.2)]) == [
        "interface_strength=0.1_dt=0.2"
    ]
    names = variant_names(["fluids[0].viscosity", "fluids[1].viscosity"], [(0.1, 1)])
    assert names == ["fluids_0_.viscosity=0.1_fluids_1_.viscosity=1"]
    assert variant_names(["simulation.gravity"], [([0.0, -0.05],)]) == ["gravity=0.0x-0.05"]


def test_load_sweep_builds_the_grid_and_checks_every_variant(tmp_path):
    _write_base(tmp_path)
    sw = load_sweep(
        _write_sweep(
            tmp_path,
            '"ddr.interface_strength" = [0.1, 0.2, 0.3]\n"fluids.oil.viscosity" = [0.1, 0.4]',
        )
    )
    assert len(sw.variants) == 6 and sw.out_dir == (tmp_path / "runs").resolve()
    assert len({v.path for v in sw.variants}) == 6
    v = sw.variants[5]  # the product, last key fastest
    assert v.params == {"ddr.interface_strength": 0.3, "fluids.oil.viscosity": 0.4}
    assert v.scene.ddr.interface_strength == 0.3 and v.scene.fluids[1].viscosity == 0.4
    assert v.path == sw.out_dir / "interface_strength=0.3_viscosity=0.4.h5"
    assert sw.measures == ["layer_heights", "density_deviation", "wall_seconds"]
    assert not (tmp_path / "runs").exists()  # loading writes nothing

    with pytest.raises(InputError, match=r"variant dt=-0\.1: simulation\.dt: "):
        load_sweep(_write_sweep(tmp_path, '"simulation.dt" = [0.2, -0.1]'))
    with pytest.raises(
        InputError,
        match=r"variant interface_strenght=0\.1: "
        r"ddr\.interface_strenght: unknown key",
    ):
        load_sweep(_write_sweep(tmp_path, '"ddr.interface_strenght" = [0.1]'))
    for params, what in (
        ('"fluids[3].viscosity" = [0.1]', "fluids has 2 entries"),
        ('"simulation.dt" = []', "non-empty list"),
        ('"simulation.dt" = [0.1, 0.1]', "given twice"),
        ('"output.path" = ["a.h5"]', "names each variant"),
    ):
        with pytest.raises(InputError, match=what):
            load_sweep(_write_sweep(tmp_path, params))
    with pytest.raises(InputError, match="unknown measure 'speed'"):
        load_sweep(_write_sweep(tmp_path, '"simulation.dt" = [0.1]', measures=["speed"]))


def test_local_cluster_shape_never_exceeds_the_cores():
    assert local_shape(8, 3, None, None) == (3, 2)  # one worker per task, cores shared
    assert local_shape(8, 20, None, None) == (8, 1)
    assert local_shape(8, 20, 2, None) == (2, 4)
    assert local_shape(8, 20, None, 3) == (2, 3)
    assert local_shape(2, None, 2, 1) == (2, 1)
    for w, t in ((3, None), (2, 2), (1, 3)):
        with pytest.raises(InputError, match="more than the 2 cores"):
            local_shape(2, None, w, t)
    with pytest.raises(InputError, match="--workers 0"):
        local_shape(2, None, 0, None)


def test_measures_of_a_seeded_stack(tmp_path):
    """layer_heights of a seeded (step 0, no jitter) water-under-oil stack lie at the blocks'
    tops within a lattice spacing, with gravity along -y and, mirrored, along +y;
    density_deviation is |rho / rho0 - 1| of the lattice's own kernel sum."""
    from mfsim.scene.calibrate import lattice_density
    from mfsim.sweep.measures import measure_file

    lat = lattice_density(0.4, 1.0, 2)
    out = {}
    for name, kw in (
        ("down", STACK),
        (
            "up",
            dict(g=0.05, wmin="0.0, 6.0", wmax="10.0, 10.0", omin="0.0, 4.0", omax="10.0, 6.0"),
        ),
    ):
        # one step in the file (a scene of 0 steps is refused), none run: the seeded frame
        text = BASE.format(steps=1, jitter=0.0, **kw).replace(
            "rest_density = 3.0", f"rest_density = {1.25 * lat!r}"
        )
        p = tmp_path / f"{name}.toml"
        p.write_text(text)
        from mfsim.config import load_scene

        scene = load_scene(p)
        scene.simulation.steps = 0
        run_scene(scene, tmp_path / f"{name}.h5", progress=False)
        out[name] = measure_file(tmp_path / f"{name}.h5", ["layer_heights", "density_deviation"])
    down, up = out["down"]["layer_heights"], out["up"]["layer_heights"]
    assert abs(down["water"] - 4.0) < 0.4 and abs(down["oil"] - 6.0) < 0.4
    assert abs(up["water"] - 6.0) < 0.4 and abs(up["oil"] - 4.0) < 0.4
    # the bulk is all water (the oil layer is 2 thick: none of it lies both 1.5 h below the
    # top and h from the water): water's kernel sum is the lattice's, its rest_density 1.25 x
    for m in out.values():
        assert m["density_deviation"] == pytest.approx(abs(1.0 / 1.25 - 1.0), rel=1e-9)


def test_without_dask_the_commands_say_how_to_install_it(tmp_path, monkeypatch):
    for mod in ("dask", "distributed"):
        monkeypatch.setitem(sys.modules, mod, None)  # import raises ImportError
    _write_base(tmp_path)
    sweep = _write_sweep(tmp_path, '"simulation.dt" = [0.1]')
    r = CliRunner().invoke(main, ["sweep", str(sweep)])
    assert r.exit_code == 2 and "pip install 'mfsim[dask]'" in r.output
    assert len(r.output.strip().splitlines()) == 1
    run = tmp_path / "x.h5"
    run.write_bytes(b"")
    r = CliRunner().invoke(main, ["extract", str(run), "--workers", "2"])
    assert r.exit_code == 2 and "pip install 'mfsim[dask]'" in r.output
    assert not (tmp_path / "runs").exists() and not (tmp_path / "x_meshes").exists()


# ----------------------------------------------------------------- on a Dask cluster
@pytest.fixture(scope="module")
def pool(tmp_path_factory):
    """A local cluster of 2 worker processes x 1 thread; the kernels are compiled first in this
    process, so the workers load them from the cache."""
    if not HAVE_DASK:
        pytest.skip("dask / distributed not installed")
    from mfsim.config import load_scene
    from mfsim.sweep.cluster import DaskPool

    warm = tmp_path_factory.mktemp("warm")
    run_scene(load_scene(_write_base(warm, steps=2)), warm / "w.h5", progress=False)
    with DaskPool(workers=2, threads_per_worker=1) as p:
        yield p


@needs_dask
def test_four_variant_sweep_then_a_rerun_that_skips(tmp_path, pool):
    from mfsim.sweep.run import run_sweep

    _write_base(tmp_path)
    sw = load_sweep(
        _write_sweep(
            tmp_path,
            '"ddr.interface_strength" = [0.1, 0.3]\n"simulation.dt" = [0.1, 0.2]',
            measures=["layer_heights", "density_deviation", "wall_seconds", "rms_speed"],
        )
    )
    rows = run_sweep(sw, pool, progress=False)
    assert [r["status"] for r in rows] == ["complete"] * 4
    names = sorted(p.name for p in sw.out_dir.glob("*.h5"))
    assert names == sorted(
        f"interface_strength={s}_dt={d}.h5" for s in (0.1, 0.3) for d in (0.1, 0.2)
    )
    for v, r in zip(sw.variants, rows):  # mfsim run's own frames, whatever the threads
        ref = tmp_path / f"serial_{v.index}.h5"
        run_scene(v.scene, ref, progress=False)
        _assert_same_frames(ref, v.path)
        assert r["particles"] * r["steps"] / r["wall_seconds"] == pytest.approx(
            r["particle_steps_per_second"]
        )
        assert r["steps"] == 12 and r["frames"] == 5 and r["resumed_from"] is None
        assert r["layer_heights"]["water"] < r["layer_heights"]["oil"]  # heavy fluid lowest
        assert 0.0 <= r["density_deviation"] < 1.0 and r["rms_speed"] > 0.0
    with open(sw.out_dir / "summary.csv") as fh:
        table = list(csv.DictReader(fh))
    assert [t["variant"] for t in table] == [v.name for v in sw.variants]
    assert {
        "ddr.interface_strength",
        "simulation.dt",
        "status",
        "particle_steps_per_second",
        "layer_heights.water",
        "layer_heights.oil",
        "density_deviation",
        "wall_seconds",
        "rms_speed",
    } <= set(table[0])
    assert float(table[3]["simulation.dt"]) == 0.2 and table[3]["status"] == "complete"
    summary = json.loads((sw.out_dir / "summary.json").read_text())
    assert summary["variants"][2]["parameters"] == {
        "ddr.interface_strength": 0.3,
        "simulation.dt": 0.1,
    }

    stamps = {p: p.stat().st_mtime_ns for p in sw.out_dir.glob("*.h5")}
    again = run_sweep(load_sweep(sw.path), pool, progress=False)
    assert {p: p.stat().st_mtime_ns for p in sw.out_dir.glob("*.h5")} == stamps  # nothing ran
    assert [r["wall_seconds"] for r in again] == [r["wall_seconds"] for r in rows]
    assert [r["status"] for r in again] == ["complete"] * 4


@needs_dask
def test_interrupted_variant_resumes_from_its_checkpoint(tmp_path, pool):
    from mfsim.sweep.run import run_sweep

    _write_base(tmp_path, steps=15)
    sw = load_sweep(_write_sweep(tmp_path, '"simulation.dt" = [0.1, 0.2]'))
    sw.out_dir.mkdir()
    cut = sw.variants[1]

    def die(step):
        if step == 10:
            raise KeyboardInterrupt  # a kill mid-run: the checkpoint of step 8 is the last

    with pytest.raises(RunInterrupted):
        run_scene(cut.scene, cut.path, progress=False, after_step=die)
    with open_run(cut.path) as run:
        assert run.status.startswith("interrupted") and run.checkpoint_steps()[0] == 8
    rows = run_sweep(load_sweep(sw.path), pool, progress=False)
    assert [r["status"] for r in rows] == ["complete", "complete"]
    assert rows[0]["resumed_from"] is None and rows[0]["steps"] == 15
    assert rows[1]["resumed_from"] == 8 and rows[1]["steps"] == 7
    ref = tmp_path / "ref.h5"
    run_scene(cut.scene, ref, progress=False)
    _assert_same_frames(ref, cut.path)


@needs_dask
def test_a_stop_request_checkpoints_the_running_variant(tmp_path, pool):
    """What Ctrl-C sends the workers: the running variant stops after its step with a
    checkpoint of that step; a variant not started yet is left untouched."""
    from mfsim.sweep.run import Job, run_variant

    _write_base(tmp_path, steps=1_000_000)
    sw = load_sweep(_write_sweep(tmp_path, '"simulation.dt" = [0.1, 0.2, 0.15]'))
    sw.out_dir.mkdir()
    jobs = [Job(v.name, v.params, v.data, str(v.path), "new", sw.measures) for v in sw.variants]
    futures = [pool.submit(run_variant, j) for j in jobs]  # 3 jobs, 2 workers
    t0 = time.monotonic()
    while not all(sw.variants[i].path.exists() for i in (0, 1)):
        assert time.monotonic() - t0 < 120, "the variants did not start"
        time.sleep(0.2)
    time.sleep(0.5)
    pool.request_stop()
    recs = [f.result(timeout=120) for f in futures]
    assert [r["status"] for r in recs] == ["interrupted", "interrupted", "not started"]
    assert not sw.variants[2].path.exists()
    for v, r in zip(sw.variants[:2], recs):
        step = int(r["message"].split("after step ")[1].split()[0])
        with open_run(v.path) as run:
            assert run.checkpoint_steps()[0] == step
            assert run.status == f"interrupted: by SIGINT after step {step}"
    # later tasks of the same pool run normally
    assert pool.submit(math.sqrt, 4.0).result() == 2.0
    from mfsim.sweep.cluster import stop_requested

    assert pool.submit(stop_requested).result() is None


@needs_dask
def test_a_blowing_up_variant_is_reported_and_the_others_finish(tmp_path, pool):
    from mfsim.sweep.run import run_sweep

    _write_base(tmp_path)
    sw = load_sweep(_write_sweep(tmp_path, '"simulation.dt" = [0.2, 2.0]'))
    rows = run_sweep(sw, pool, progress=False)
    assert rows[0]["status"] == "complete"
    assert rows[1]["status"] == "failed" and "step 1" in rows[1]["message"]
    assert math.isnan(rows[1]["density_deviation"])
    again = run_sweep(load_sweep(sw.path), pool, progress=False)  # a blow-up is not re-run
    assert [r["status"] for r in again] == ["complete", "failed"]


@needs_dask
def test_cli_sweep_on_a_scheduler_and_refusals_before_anything_runs(tmp_path, pool):
    _write_base(tmp_path)
    address = pool.client.scheduler.address
    r = CliRunner().invoke(
        main,
        [
            "sweep",
            str(_write_sweep(tmp_path, '"simulation.dt" = [0.1, 0.2, 0.3]')),
            "--scheduler",
            address,
            "-q",
        ],
    )
    assert r.exit_code == 0, r.output
    with open(tmp_path / "runs" / "summary.csv") as fh:
        assert [t["status"] for t in csv.DictReader(fh)] == ["complete"] * 3

    def refused(params, *extra, out="fresh"):
        r = CliRunner().invoke(
            main, ["sweep", str(_write_sweep(tmp_path, params, out=out)), *extra]
        )
        assert r.exit_code == 2, r.output
        assert len(r.output.strip().splitlines()) == 1 and r.output.startswith("error: ")
        return r.output

    msg = refused('"simulation.dt" = [0.1, -0.2]\n"ddr.interface_strength" = [0.1, 0.2]')
    assert "variant dt=-0.2_interface_strength=0.1: simulation.dt:" in msg
    assert not (tmp_path / "fresh").exists()  # nothing started, nothing written
    assert "more than the" in refused(
        '"simulation.dt" = [0.1]', "--workers", "1", "--threads-per-worker", "100000"
    )
    assert "give one of them" in refused(
        '"simulation.dt" = [0.1]', "--workers", "1", "--scheduler", address
    )
    # files of another scene in the output folder: refused, untouched
    _write_base(tmp_path, steps=13)
    stamps = {p: p.stat().st_mtime_ns for p in (tmp_path / "runs").glob("*.h5")}
    msg = refused('"simulation.dt" = [0.1, 0.2, 0.3]', "--scheduler", address, out="runs")
    assert "variant dt=0.1:" in msg and "simulation.steps" in msg and "--overwrite" in msg
    assert {p: p.stat().st_mtime_ns for p in (tmp_path / "runs").glob("*.h5")} == stamps


@needs_dask
def test_parallel_extraction_writes_the_serial_files(tmp_path, pool):
    from mfsim.config import load_scene

    run = tmp_path / "run.h5"
    run_scene(load_scene(_write_base(tmp_path, steps=30)), run, progress=False)
    ser, par = tmp_path / "serial", tmp_path / "parallel"
    args = ["extract", str(run), "--format", "obj,vtk,vtu", "-q"]
    r = CliRunner().invoke(main, [*args, "-o", str(ser)])
    assert r.exit_code == 0, r.output
    r = CliRunner().invoke(
        main, [*args, "-o", str(par), "--scheduler", pool.client.scheduler.address]
    )
    assert r.exit_code == 0, r.output
    files = sorted(p.name for p in ser.iterdir())
    assert files == sorted(p.name for p in par.iterdir())
    # pvd, mtl, the threshold record and 11 frames x 3 interfaces x 3 formats
    assert {"interfaces.pvd", "materials.mtl", "extraction.json"} <= set(files)
    assert len(files) == 3 + 11 * 3 * 3
    for name in files:
        assert (ser / name).read_bytes() == (par / name).read_bytes(), name
