"""Bad input through the real command line: one line, exit code 2, no traceback, and
nothing written.

``tests/bad_scenes/*.toml`` is a corpus of malformed scene files, each starting with a line
``# expect: <fragment>``: the fragment the one-line error must contain. Every file runs through
``mfsim run`` with click's CliRunner; a sample of them through a real ``python -m mfsim``
subprocess. A property-based test (hypothesis) builds random, often broken, scene dicts: each
either runs a few steps or is rejected with an ``MfsimError`` (InputError; BlowUpError for a
scene that validates but explodes), never another exception.
"""

from __future__ import annotations

import copy
import subprocess
import sys
from pathlib import Path

import numba
import pytest
from click.testing import CliRunner
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from mfsim.cli import main
from mfsim.config import scene_from_dict
from mfsim.config.schema import SIDES
from mfsim.errors import BlowUpError, InputError

CORPUS = sorted((Path(__file__).parent / "bad_scenes").glob("*.toml"))


def expected(path: Path) -> str:
    first = path.read_bytes().split(b"\n", 1)[0].decode().removeprefix("\ufeff")
    assert first.startswith("# expect: "), path
    return first[len("# expect: ") :].strip()


@pytest.fixture(autouse=True)
def _one_thread():
    old = numba.get_num_threads()
    numba.set_num_threads(1)
    yield
    numba.set_num_threads(old)


def test_corpus_is_large_and_varied():
    assert len(CORPUS) >= 40
    kinds = {p.name.split("_")[0] for p in CORPUS}
    assert {
        "syntax",
        "type",
        "unknown",
        "zero",
        "negative",
        "block",
        "not",
        "too",
        "output",
    } <= kinds


@pytest.mark.parametrize("path", CORPUS, ids=lambda p: p.stem)
def test_bad_scene_one_line_exit_2_nothing_written(path, tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)  # relative output paths land here
    res = CliRunner().invoke(main, ["run", str(path), "-q"])
    lines = [ln for ln in res.output.splitlines() if ln.strip()]
    assert res.exit_code == 2, res.output
    assert len(lines) == 1 and lines[0].startswith("error: "), lines
    assert "Traceback" not in res.output
    want = expected(path)
    assert want in lines[0], lines[0]
    if "output" not in path.stem:
        assert lines[0].startswith(f"error: {path}: "), lines[0]  # names the file
    assert list(tmp_path.iterdir()) == []  # no output file, no temporary file


SAMPLE = [
    p
    for p in CORPUS
    if p.stem
    in {
        "syntax_unclosed_table",
        "not_toml_binary",
        "too_many_particles_for_memory",
        "output_directory_unwritable",
    }
]


@pytest.mark.parametrize("path", SAMPLE, ids=lambda p: p.stem)
def test_bad_scene_real_process(path, tmp_path):
    p = subprocess.run(
        [sys.executable, "-m", "mfsim", "run", str(path)],
        capture_output=True,
        text=True,
        cwd=tmp_path,
    )
    assert p.returncode == 2
    assert p.stdout == "" and "Traceback" not in p.stderr
    assert p.stderr.count("\n") == 1 and expected(path) in p.stderr
    assert list(tmp_path.iterdir()) == []


def test_existing_output_needs_overwrite(tmp_path, monkeypatch):
    good = CORPUS[0].parent / "zero_dt.toml"
    text = good.read_text().replace("dt = 0.0", "dt = 0.2")
    scene = tmp_path / "ok.toml"
    scene.write_text(text)
    monkeypatch.chdir(tmp_path)
    (tmp_path / "out.h5").write_text("precious")
    res = CliRunner().invoke(main, ["run", str(scene), "-q"])
    assert res.exit_code == 2 and "output file exists; pass --overwrite" in res.output
    assert (tmp_path / "out.h5").read_text() == "precious"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["ok.toml", "out.h5"]


def test_memory_estimate_refuses_before_allocating(base2d, monkeypatch, tmp_path):
    import mfsim.driver.checks as checks
    from mfsim.driver import run_scene

    monkeypatch.setattr(checks, "available_memory", lambda: 1 << 10)  # 1 KiB
    with pytest.raises(InputError, match=r"^s\.toml: blocks: about 49 particles need about"):
        run_scene(scene_from_dict(base2d), tmp_path / "m.h5", progress=False, scene_path="s.toml")
    assert list(tmp_path.iterdir()) == []


# ----------------------------------------------------------------- property-based
_BAD_VALUES = [0.0, -1.0, float("nan"), float("inf"), "1.0", True, [1.0], None, 10**9]


@st.composite
def scenes(draw):
    """A valid small scene (some with open sides, so particles may leave), then (half the time)
    one corruption: a bad value for a random key, an unknown key, a block leaving the domain,
    an unknown fluid, a wrong-length vector, a side that is not one of the domain's."""
    d = draw(st.sampled_from([2, 3]))
    size = [draw(st.floats(1.0, 3.0)) for _ in range(d)]
    h = draw(st.floats(0.5, 1.5))
    nf = draw(st.integers(1, 3))
    names = [f"f{k}" for k in range(nf)]
    sc = {
        "simulation": {
            "dimensions": d,
            "dt": draw(st.floats(0.01, 0.5)),
            "steps": draw(st.integers(0, 3)),
            "kernel_radius": h,
            "gravity": [draw(st.floats(-0.1, 0.1)) for _ in range(d)],
            "seed": draw(st.integers(0, 5)),
            "order": "sequential",
        },
        "ddr": {
            "stiffness": draw(st.floats(0.0, 2.0)),
            "near_stiffness": draw(st.floats(0.0, 3.0)),
            "interface_strength": draw(st.sampled_from([0.0, 0.3, 1.0])),
        },
        "domain": {
            "min": [0.0] * d,
            "max": size,
            "open": draw(st.lists(st.sampled_from(SIDES[: 2 * d]), unique=True, max_size=2 * d)),
        },
        "fluids": [
            {
                "name": n,
                "rest_density": draw(st.floats(0.5, 5.0)),
                "viscosity": draw(st.sampled_from([0.0, 0.1, 1.0])),
                "tension": draw(st.floats(0.0, 2.0)),
            }
            for n in names
        ],
        "blocks": [],
        "output": {
            "every": draw(st.integers(1, 2)),
            "checkpoint_every": draw(st.integers(0, 2)),
            "precision": draw(st.sampled_from(["float32", "float64"])),
        },
    }
    for _ in range(draw(st.integers(1, 3))):
        lo = [draw(st.floats(0.0, 0.9)) * s for s in size]
        hi = [a + draw(st.floats(0.05, 1.0)) * (s - a) for a, s in zip(lo, size)]
        blk = {
            "fluid": draw(st.sampled_from(names)),
            "min": lo,
            "max": hi,
            "spacing": draw(st.floats(0.4, 1.0)) * h,
            "jitter": draw(st.floats(0.0, 0.5)),
        }
        if draw(st.booleans()):
            blk["velocity"] = [draw(st.floats(-1.0, 1.0)) for _ in range(d)]
        sc["blocks"].append(blk)
    kind = draw(
        st.sampled_from(["none"] * 6 + ["value", "unknown", "outside", "fluid", "length", "side"])
    )
    if kind == "value":
        table = draw(st.sampled_from(["simulation", "ddr", "output"]))
        key = draw(st.sampled_from(sorted(sc[table])))
        # 10**9 steps is valid, and a scene of a few particles fits it on disk: a real run of
        # a billion steps, not bad input (it hung a CI run)
        sc[table][key] = draw(
            st.sampled_from([b for b in _BAD_VALUES if not (key == "steps" and b == 10**9)])
        )
    elif kind == "unknown":
        sc[draw(st.sampled_from(["simulation", "ddr", "output"]))]["typo"] = 1
    elif kind == "outside":
        sc["blocks"][0]["max"][draw(st.integers(0, d - 1))] += 10.0
    elif kind == "fluid":
        sc["blocks"][-1]["fluid"] = "nope"
    elif kind == "length":
        sc["domain"]["max"] = size + [1.0]
    elif kind == "side":
        sc["domain"]["open"].append(draw(st.sampled_from(["top", "x_max", "z_min", "w_max"])))
    return sc


# derandomize: the same 60 examples on every machine, so a CI failure can be replayed here
@settings(
    max_examples=60,
    deadline=None,
    database=None,
    derandomize=True,
    suppress_health_check=[HealthCheck.function_scoped_fixture, HealthCheck.too_slow],
)
@given(data=scenes())
def test_random_scenes_run_or_are_rejected_cleanly(tmp_path, data):
    from mfsim.driver import run_scene

    try:
        scene = scene_from_dict(copy.deepcopy(data), "random.toml")
    except InputError as exc:
        assert "\n" not in str(exc) and str(exc).startswith("random.toml: ")
        return
    out = tmp_path / "r.h5"
    try:
        res = run_scene(scene, out, overwrite=True, progress=False)
    except (InputError, BlowUpError) as exc:
        assert "\n" not in str(exc)
        return
    assert res.frames >= 1 and out.exists()
