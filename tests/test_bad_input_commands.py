"""Bad input to every command: one line naming the key or file, the documented exit code, no
traceback, and no file that existed before changed (checksums before and after) or added.

One small scene and its complete run file are made once for the module; the damaged files are
copies of that run file, each broken in one way. Every case runs in-process through click's
CliRunner, in the folder holding those files, with seeding patched to fail: a refusal must
come before a particle is seeded. ``tests/bad_scenes`` runs through ``mfsim validate`` too,
which must give exactly ``mfsim run``'s line (the same checks in the same order).
"""

from __future__ import annotations

import hashlib
import os
import re
import shutil
from pathlib import Path

import h5py
import numpy as np
import pytest
from click.testing import CliRunner

from mfsim.cli import main
from mfsim.config import load_scene
from mfsim.driver import run_scene

BAD_SCENES = sorted((Path(__file__).parent / "bad_scenes").glob("*.toml"))

SCENE = """\
[simulation]
dimensions = 2
dt = 0.2
steps = 4
kernel_radius = 1.0
order = "sequential"

[ddr]
stiffness = 1.0
near_stiffness = 2.5

[domain]
min = [0.0, 0.0]
max = [10.0, 10.0]

[[fluids]]
name = "water"
rest_density = 3.0

[[fluids]]
name = "oil"
rest_density = 2.0

[[blocks]]
fluid = "water"
min = [1.0, 1.0]
max = [4.0, 4.0]
spacing = 0.4

[[blocks]]
fluid = "oil"
min = [5.0, 1.0]
max = [7.0, 3.0]
spacing = 0.4

[output]
path = "run.h5"
every = 2
"""

#: messages must not show Python's internals
REPR = re.compile(r"\('|'\)|\[Errno|np\.\w+\(|PosixPath\(|Traceback|\\n|<class ")


def _copy_run(d: Path, name: str, edit) -> None:
    shutil.copy(d / "run.h5", d / name)
    with h5py.File(d / name, "r+") as f:
        edit(f)


@pytest.fixture(scope="module")
def corpus(tmp_path_factory):
    """A folder with scene.toml, its run file run.h5 (+ run.xdmf) and damaged copies."""
    d = tmp_path_factory.mktemp("corpus")
    (d / "scene.toml").write_text(SCENE)
    (d / "changed.toml").write_text(SCENE.replace("dt = 0.2", "dt = 0.1"))
    (d / "clobber.xdmf").write_text(SCENE)  # a scene whose name is a run file's index name
    run_scene(
        load_scene(d / "scene.toml"),
        d / "run.h5",
        progress=False,
        scene_path=str(d / "scene.toml"),
    )
    data = (d / "run.h5").read_bytes()
    (d / "text.h5").write_text("not a run file\n")
    (d / "empty.h5").write_bytes(b"")
    (d / "trunc.h5").write_bytes(data[: len(data) // 2])
    (d / "trunc_head.h5").write_bytes(data[:600])
    (d / "zeros.h5").write_bytes(data[:96] + bytes(len(data) - 96))
    with h5py.File(d / "foreign.h5", "w") as f:
        f["x"] = np.arange(3)
    _copy_run(d, "no_dims.h5", lambda f: f.attrs.__delitem__("dimensions"))
    _copy_run(d, "no_step.h5", lambda f: f["frames"].__delitem__("step"))
    _copy_run(d, "no_fluids.h5", lambda f: f.__delitem__("fluids"))
    _copy_run(d, "newer.h5", lambda f: f.attrs.__setitem__("format_version", 99))
    _copy_run(d, "bad_domain.h5", lambda f: f.attrs.__setitem__("domain_max", [0.0, 0.0]))
    _copy_run(d, "bad_json.h5", lambda f: f.attrs.__setitem__("scene_json", "{not json"))

    def labels(f):
        f["frames/labels"][2] = np.full(f["frames/labels"].shape[1], 9, np.uint8)

    _copy_run(d, "bad_labels.h5", labels)
    _copy_run(
        d,
        "nan_frame.h5",
        lambda f: f["frames/positions"].__setitem__(
            1, np.full(f["frames/positions"].shape[1:], np.nan, np.float32)
        ),
    )
    (d / "adir").mkdir()
    (d / "notdir").write_text("a file\n")
    (d / "fake.xdmf").write_text("not xml\n")
    (d / "clash.xdmf").write_text("my notes\n")
    (d / "fake.png").write_text("not a png\n")
    (d / "notjson.json").write_text("not json\n")
    (d / "stale").mkdir()
    (d / "stale" / "0002_water-air.obj").write_text("o water-air\n")
    return d


def snapshot(d: Path) -> dict[str, str]:
    out = {}
    for root, dirs, files in os.walk(d):
        for name in dirs:
            out[os.path.relpath(os.path.join(root, name), d) + "/"] = "dir"
        for name in files:
            p = os.path.join(root, name)
            out[os.path.relpath(p, d)] = hashlib.sha256(Path(p).read_bytes()).hexdigest()
    return out


@pytest.fixture
def invoke(corpus, monkeypatch):
    """Run argv in the corpus folder with seeding disabled; returns (result, the one line)."""
    import mfsim.scene.build as build

    def no_seeding(*a, **k):
        raise AssertionError("a particle was seeded before the refusal")

    monkeypatch.setattr(build, "seed_blocks_with_spacing", no_seeding)
    monkeypatch.chdir(corpus)

    def call(argv, code=2):
        before = snapshot(corpus)
        res = CliRunner().invoke(main, argv)
        after = snapshot(corpus)
        assert res.exception is None or isinstance(res.exception, SystemExit), repr(res.exception)
        lines = [ln for ln in res.output.splitlines() if ln.strip()]
        assert res.exit_code == code, res.output
        assert len(lines) == 1, res.output
        assert lines[0].startswith("error: "), lines
        assert not REPR.search(lines[0]), lines[0]
        assert after == before, "files changed: " + ", ".join(
            sorted(k for k in set(before) | set(after) if before.get(k) != after.get(k))
        )
        return res, lines[0]

    return call


# ----------------------------------------------------------------- scene files: run = validate
@pytest.mark.parametrize("path", BAD_SCENES, ids=lambda p: p.stem)
def test_validate_refuses_as_run_does(invoke, path):
    _, run_line = invoke(["run", str(path), "-q"])
    _, validate_line = invoke(["validate", str(path)])
    assert validate_line == run_line
    want = path.read_bytes().split(b"\n", 1)[0].decode().removeprefix("\ufeff")
    assert want.removeprefix("# expect: ").strip() in validate_line


# ----------------------------------------------------------------- run and validate: outputs
OUTPUT_CASES = [
    ("exists", [], "run.h5: output file exists; pass --overwrite"),
    ("scene_itself", ["-o", "scene.toml", "--overwrite"], "-o: scene.toml is the scene file"),
    ("xdmf_name", ["-o", "run.xdmf"], "-o: run.xdmf does not end in .h5 or .hdf5"),
    ("xdmf_name_overwrite", ["-o", "run.xdmf", "--overwrite"], "-o: run.xdmf does not end in"),
    ("folder_slash", ["-o", "sub/"], "-o: sub/ is a directory"),
    ("folder", ["-o", "adir"], "-o: adir is a directory"),
    ("text_file", ["-o", "text.h5", "--overwrite"], "text.h5: exists and is not an HDF5 file"),
    ("empty_file", ["-o", "empty.h5", "--overwrite"], "empty.h5: exists and is not an HDF5"),
    (
        "foreign_hdf5",
        ["-o", "foreign.h5", "--overwrite"],
        "foreign.h5: is an HDF5 file not written by mfsim run",
    ),
    ("index_taken", ["-o", "clash.h5"], "clash.h5's XDMF index clash.xdmf exists and is not"),
    ("missing_folder", ["-o", "missing/x.h5"], "output directory missing does not exist"),
    ("unwritable", ["-o", "/sys/x.h5"], "output directory /sys is not writable"),
    ("txt_suffix", ["-o", "out.txt"], "-o: out.txt does not end in .h5"),
    ("no_suffix", ["-o", "out"], "-o: out does not end in .h5"),
    ("under_a_file", ["-o", "notdir/x.h5"], "output directory notdir does not exist"),
    ("resume_and_overwrite", ["--resume", "--overwrite"], "give --resume or --overwrite"),
    (
        "resume_changed",
        ["--resume", "-o", "run.h5", "--scene-is", "changed.toml"],
        "run.h5: cannot resume with a changed scene: simulation.dt: 0.2 in the file, 0.1 now",
    ),
    ("resume_foreign", ["--resume", "-o", "foreign.h5"], "foreign.h5: not an mfsim frame file"),
    ("resume_text", ["--resume", "-o", "text.h5"], "text.h5: not an HDF5 file"),
    ("resume_truncated", ["--resume", "-o", "trunc.h5"], "trunc.h5: truncated HDF5 file"),
    (
        "index_is_scene",
        ["-o", "clobber.h5", "--scene-is", "clobber.xdmf"],
        "clobber.h5's XDMF index clobber.xdmf would replace the scene file",
    ),
]


@pytest.mark.parametrize("cmd", ["run", "validate"])
@pytest.mark.parametrize("case,args,words", OUTPUT_CASES, ids=[c[0] for c in OUTPUT_CASES])
def test_output_refusals(invoke, cmd, case, args, words):
    args = list(args)
    scene = "scene.toml"
    if "--scene-is" in args:
        i = args.index("--scene-is")
        scene = args[i + 1]
        del args[i : i + 2]
    _, line = invoke([cmd, scene, *args] + (["-q"] if cmd == "run" else []))
    assert words in line


@pytest.mark.parametrize(
    "args,words",
    [
        (["nope.toml"], "nope.toml: scene file not found"),
        (["adir"], "adir: is a directory"),
        (["run.h5"], "run.h5: not a text file"),
        (["scene.toml", "--threads", "100000"], "--threads: 100000 is more than"),
        (["scene.toml", "--threads", "0"], 'mfsim run: Invalid value for "--threads"'),
        (["scene.toml", "--bogus"], 'mfsim run: No such option "--bogus"'),
    ],
    ids=["missing", "folder", "hdf5_as_scene", "threads", "threads_zero", "unknown_option"],
)
def test_run_arguments(invoke, args, words):
    _, line = invoke(["run", *args, "-q"])
    assert words in line


# ----------------------------------------------------------------- damaged run files
DAMAGED = [
    ("nope.h5", "nope.h5: file not found"),
    ("adir", "adir: is a directory"),
    ("text.h5", "text.h5: not an HDF5 file"),
    ("empty.h5", "empty.h5: not an HDF5 file"),
    ("trunc.h5", "trunc.h5: truncated HDF5 file ("),
    ("trunc_head.h5", "trunc_head.h5: truncated HDF5 file (600 of its"),
    ("zeros.h5", "zeros.h5: "),
    ("foreign.h5", "foreign.h5: not an mfsim frame file"),
    (
        "no_dims.h5",
        "no_dims.h5: damaged mfsim frame file: the root attribute dimensions is missing",
    ),
    ("no_step.h5", "no_step.h5: damaged mfsim frame file: /frames/step is missing"),
]
READERS = DAMAGED + [
    ("no_fluids.h5", "no_fluids.h5: damaged mfsim frame file: /fluids is missing"),
    ("newer.h5", "newer.h5: format version 99 is newer than this mfsim reads"),
    ("bad_domain.h5", "bad_domain.h5: damaged mfsim frame file: domain_min, domain_max"),
]


@pytest.mark.parametrize("cmd", ["info", "preview", "extract", "resume"])
@pytest.mark.parametrize("name,words", READERS, ids=[c[0] for c in READERS])
def test_damaged_run_files(invoke, cmd, name, words):
    extra = {"preview": ["-o", "p.png"], "extract": ["-o", "m"], "resume": ["-q"]}
    _, line = invoke([cmd, name, *extra.get(cmd, [])])
    assert words in line


@pytest.mark.parametrize("name,words", DAMAGED, ids=[c[0] for c in DAMAGED])
def test_damaged_run_files_xdmf(invoke, name, words):
    _, line = invoke(["xdmf", name, "-o", "x.xdmf"])
    assert words in line


def test_truncated_file_names_the_recoverable_frames(invoke):
    _, line = invoke(["info", "trunc.h5"])
    assert "truncated HDF5 file" in line and "in another process" not in line
    assert re.search(r"(frames 0\.\.\d+ are|frame 0 is) complete in it|no frame can be", line)
    _, line = invoke(["info", "trunc_head.h5"])
    assert "no frame can be recovered" in line


@pytest.mark.parametrize(
    "cmd,argv",
    [
        ("info", []),
        ("preview", ["-o", "p.png"]),
        ("extract", ["-o", "m"]),
    ],
    ids=["info", "preview", "extract"],
)
def test_labels_past_the_fluids_table(invoke, cmd, argv):
    _, line = invoke([cmd, "bad_labels.h5", *argv])
    assert (
        "bad_labels.h5: frame 2 has fluid labels up to 9, but the /fluids table has 2 rows" in line
    )


def test_resume_with_a_stored_scene_that_is_not_json(invoke):
    _, line = invoke(["resume", "bad_json.h5", "-q"])
    assert "bad_json.h5: damaged mfsim frame file: its stored scene" in line


# ----------------------------------------------------------------- extract options
EXTRACT = [
    (["--spacing", "inf"], "--spacing inf: must be a positive, finite length"),
    (["--spacing", "nan"], "--spacing nan: must be a positive, finite length"),
    (["--spacing", "0"], "--spacing 0: must be a positive"),
    (["--spacing", "-1"], "--spacing -1: must be a positive"),
    (["--spacing", "1e30"], "--spacing 1e+30: the grid would have fewer than two cells"),
    (["--spacing", "abc"], 'mfsim extract: Invalid value for "--spacing"'),
    (["--threshold", "nan"], "--threshold nan: must be a positive, finite number"),
    (["--threshold", "inf"], "--threshold inf: must be a positive, finite number"),
    (["--threshold", "-1"], "--threshold -1: must be a positive"),
    (["--threshold", "abc"], '--threshold "abc": give a number or auto'),
    (["--max-memory", "nan"], "--max-memory nan: give a positive number of GB"),
    (["--max-memory", "inf"], "--max-memory inf: give a positive number of GB"),
    (["--max-memory", "-1"], "--max-memory -1: give a positive number of GB"),
    (["--max-memory", "0"], "--max-memory 0: give a positive number of GB"),
    (["--max-memory", "1e9"], "--max-memory 1e+09: more than the"),
    (["--frames", "1:1"], '--frames "1:1": 1:1 selects no frame'),
    (["--frames", "0:9"], '--frames "0:9": outside the file\'s frames 0:3'),
    (["--frames", "7"], '--frames "7": frame 7 outside 0..2'),
    (["--frames", "-9"], '--frames "-9": frame -9 outside 0..2'),
    (["--frames", "x"], '--frames "x": frame "x" is not an integer'),
    (["--frames", "0:2:0"], '--frames "0:2:0": the step must be positive'),
    (["--frames", "0:2:x"], '--frames "0:2:x": step "x" is not an integer'),
    (["--frames", "0:1:2:3"], '--frames "0:1:2:3": use START:STOP:STEP'),
    (["--resolution", "2,2"], '--resolution "2,2": give 2 cell counts of at least 3'),
    (["--resolution", "a,b"], '--resolution "a,b": give 2 integers'),
    (["--resolution", "10,10,10"], '--resolution "10,10,10": give 2 cell counts'),
    (["--resolution", "100000,100000"], "GiB, more than the"),
    (["--spacing", "0.1", "--resolution", "10,10"], "--spacing and --resolution: give one"),
    (["--format", "stl"], '--format "stl": choose from obj,vtk,vtu'),
    (["--format", ","], '--format ",": choose from'),
    (["--relax", "-1"], 'mfsim extract: Invalid value for "--relax"'),
    (["--vertices", "corner"], 'mfsim extract: Invalid value for "--vertices"'),
]


@pytest.mark.parametrize("args,words", EXTRACT, ids=[" ".join(c[0]) for c in EXTRACT])
def test_extract_options(invoke, args, words):
    _, line = invoke(["extract", "run.h5", "-o", "never", *args])
    assert words in line


@pytest.mark.parametrize(
    "args,words",
    [
        (["-o", "notdir"], "-o notdir: exists and is not a folder"),
        (["-o", "notdir/sub"], "-o notdir/sub: notdir is not a folder"),
        (["-o", "/sys/meshes"], "-o /sys/meshes: cannot write in /sys"),
        (
            ["-o", "stale", "--frames", "0"],
            "-o stale: holds 1 mesh files of 1 other frame (2) "
            "that the new interfaces.pvd would not list",
        ),
    ],
    ids=["file", "under_a_file", "unwritable", "stale_files"],
)
def test_extract_output_folders(invoke, args, words):
    _, line = invoke(["extract", "run.h5", *args])
    assert words in line


def test_extract_default_folder_not_writable(invoke, monkeypatch):
    import tempfile

    def refuse(*a, **k):
        raise PermissionError(13, "Permission denied")

    monkeypatch.setattr(tempfile, "mkstemp", refuse)  # as a read-only folder (root writes all)
    _, line = invoke(["extract", "run.h5"])
    assert line.startswith("error: output folder run_meshes: cannot write in ")
    assert "Permission denied" in line


# ----------------------------------------------------------------- preview, schema, xdmf
@pytest.mark.parametrize(
    "args,words",
    [
        (["--frame", "9"], "--frame: 9 is outside the file's 3 frames"),
        (["--frame", "-9"], "--frame: -9 is outside"),
        (["--frame", "x"], 'mfsim preview: Invalid value for "--frame"'),
        (["--axes", "xq"], '--axes: "xq" is not two different letters'),
        (["--axes", "xx"], '--axes: "xx" is not two different letters'),
        (["--axes", "xz"], '--axes: "xz" needs 3D frames'),
        (["-o", "p.jpg"], "-o p.jpg: preview writes PNG images"),
        (["-o", "run.h5"], "-o run.h5: preview writes PNG images"),
        (["-o", "scene.toml"], "-o scene.toml: preview writes PNG images"),
        (["-o", "adir"], "-o adir: is a folder"),
        (["-o", "fake.png"], "-o fake.png: exists and is not a PNG image"),
        (["-o", "missing/p.png"], "-o missing/p.png: the folder missing does not exist"),
        (["-o", "/sys/p.png"], "-o /sys/p.png: cannot write it"),
    ],
    ids=[
        "frame",
        "frame_negative",
        "frame_text",
        "axes",
        "axes_same",
        "axes_3d",
        "jpg",
        "run_file",
        "scene_file",
        "folder",
        "not_png",
        "missing_folder",
        "unwritable",
    ],
)
def test_preview(invoke, args, words):
    pytest.importorskip("matplotlib")
    _, line = invoke(["preview", "run.h5", *args])
    assert words in line


@pytest.mark.parametrize(
    "args,words",
    [
        (["-o", "/sys/s.json"], "-o /sys/s.json: cannot write it"),
        (["-o", "adir"], "-o adir: is a folder"),
        (["-o", "s.txt"], "-o s.txt: the schema is JSON"),
        (["-o", "scene.toml"], "-o scene.toml: the schema is JSON"),
        (["-o", "notjson.json"], "-o notjson.json: exists and is not a JSON file"),
        (["-o", "missing/s.json"], "-o missing/s.json: the folder missing does not exist"),
    ],
    ids=["unwritable", "folder", "txt", "scene_file", "not_json", "missing_folder"],
)
def test_schema(invoke, args, words):
    _, line = invoke(["schema", *args])
    assert words in line


@pytest.mark.parametrize(
    "args,words",
    [
        (["-o", "x.txt"], "x.txt: an XDMF index is named .xdmf"),
        (["-o", "scene.toml"], "scene.toml: an XDMF index is named .xdmf"),
        (["-o", "fake.xdmf"], "fake.xdmf: exists and is not an XDMF file"),
        (["-o", "/sys/x.xdmf"], "/sys/x.xdmf: cannot write the XDMF file"),
        (["-o", "missing/x.xdmf"], "missing/x.xdmf: cannot write the XDMF file"),
        (["-o", "run.h5"], "run.h5: that is the HDF5 file itself"),
    ],
    ids=["txt", "scene_file", "not_xdmf", "unwritable", "missing_folder", "itself"],
)
def test_xdmf(invoke, args, words):
    _, line = invoke(["xdmf", "run.h5", *args])
    assert words in line


# ----------------------------------------------------------------- warned, not refused
def _outside(corpus, tmp_path, argv):
    """Run argv (writing under tmp_path) and check no file of the corpus changed."""
    before = snapshot(corpus)
    res = CliRunner().invoke(main, argv)
    assert snapshot(corpus) == before
    return res


def test_nan_frame_is_extracted_with_a_warning(corpus, tmp_path):
    out = tmp_path / "m"
    res = _outside(
        corpus,
        tmp_path,
        ["extract", str(corpus / "nan_frame.h5"), "-o", str(out), "-q", "--spacing", "0.25"],
    )
    assert res.exit_code == 0, res.output
    assert (
        "warning: frame 1: 74 of 74 particles have non-finite positions (NaN or inf); "
        "they are left out of its meshes" in res.output
    )
    assert "warning: 1 frame(s) with particles gave no interface" not in res.output
    assert any(p.name.startswith("0000_") for p in out.iterdir())


def test_threshold_above_the_density_warns(corpus, tmp_path):
    res = _outside(
        corpus,
        tmp_path,
        [
            "extract",
            str(corpus / "run.h5"),
            "-o",
            str(tmp_path / "m"),
            "-q",
            "--threshold",
            "1e30",
        ],
    )
    assert res.exit_code == 0, res.output
    assert (
        "warning: 3 frame(s) with particles gave no interface (0, 1, 2): --threshold "
        "1e+30 may be above" in res.output
    )


def test_validate_aggregates_block_warnings(tmp_path):
    blocks = "".join(
        f"""
[[blocks]]
fluid = "water"
min = [{1 + 0.5 * (i % 10)}, {1 + 0.5 * (i // 10)}]
max = [{1.5 + 0.5 * (i % 10)}, {1.5 + 0.5 * (i // 10)}]
spacing = 0.25
"""
        for i in range(50)
    )
    text = SCENE.split("[[blocks]]")[0] + blocks + '\n[output]\npath = "run.h5"\n'
    p = tmp_path / "many.toml"
    p.write_text(text.replace("rest_density = 3.0", "rest_density = 1.0"))
    res = CliRunner().invoke(main, ["validate", str(p), "-o", str(tmp_path / "r.h5")])
    assert res.exit_code == 0, res.output
    warnings = [ln for ln in res.output.splitlines() if "warning:" in ln]
    assert len(warnings) == 1, warnings
    assert "warning: blocks[0], [1], [2] and 47 more: spacing 0.25 seeds" in warnings[0]


def test_byte_order_mark_is_accepted(corpus, tmp_path):
    p = tmp_path / "bom.toml"
    p.write_bytes(b"\xef\xbb\xbf" + SCENE.encode())
    res = CliRunner().invoke(main, ["validate", str(p), "-o", str(tmp_path / "r.h5")])
    assert res.exit_code == 0, res.output
    assert "valid (ddr, 2D, 4 steps" in res.output


def test_dt_hint_numbers_are_short(tmp_path):
    p = tmp_path / "fast.toml"
    p.write_text(
        SCENE.replace(
            "spacing = 0.4\n\n[[blocks]]",
            "spacing = 0.4\nvelocity = [1e150, 0.0]\n\n[[blocks]]",
            1,
        )
    )
    res = CliRunner().invoke(main, ["validate", str(p), "-o", str(tmp_path / "r.h5")])
    assert res.exit_code == 0, res.output
    hint = next(ln for ln in res.output.splitlines() if "dt hint" in ln)
    assert not re.search(r"\d{12}", hint), hint
    assert "large: consider a smaller dt" in hint
