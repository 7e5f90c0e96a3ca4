"""Scene validation: defaults, and bad input as a one-line error naming the key (exit code 2)."""

import copy
import subprocess
import sys
from pathlib import Path

import pytest
from click.testing import CliRunner

from mfsim.cli import main
from mfsim.config import scene_from_dict
from mfsim.errors import InputError

MINIMAL = """
[domain]
min = [0.0, 0.0, 0.0]
max = [4.0, 4.0, 4.0]

[[fluids]]
name = "water"

[[blocks]]
fluid = "water"
min = [0.0, 0.0, 0.0]
max = [2.0, 2.0, 2.0]
"""


def test_defaults_fill_a_minimal_scene():
    import tomllib

    sc = scene_from_dict(tomllib.loads(MINIMAL))
    assert sc.simulation.solver == "ddr" and sc.simulation.dimensions == 3
    assert sc.simulation.dt == 0.2 and sc.simulation.n_steps == 400
    assert sc.gravity == [0.0, -0.02, 0.0]
    assert sc.ddr.stiffness == 0.004 and sc.ddr.interface_strength == 0.0
    assert sc.fluids[0].rest_density == 10.0 and sc.fluids[0].tension == 1.0
    assert sc.output.path == "out.h5" and sc.output.every == 10


def test_end_time_sets_steps(base2d):
    base2d["simulation"].pop("steps")
    base2d["simulation"]["end_time"] = 3.0
    assert scene_from_dict(base2d).simulation.n_steps == 15


def _set(d, path, value):
    keys = path.split(".")
    node = d
    for k in keys[:-1]:
        node = node[int(k)] if k.isdigit() else node[k]
    last = keys[-1]
    if value is _DELETE:
        del node[int(last) if last.isdigit() else last]
    else:
        node[int(last) if last.isdigit() else last] = value


_DELETE = object()

# (change to the valid base scene, the text the one-line error must contain)
BAD = [
    ("simulation.dtt", 0.1, "simulation.dtt: unknown key"),
    ("typo_table", {}, "typo_table: unknown key"),
    ("fluids.0.colour", [1, 0, 0], "fluids[0].colour: unknown key"),
    ("simulation.dt", "0.1", "simulation.dt:"),
    ("simulation.dt", 0.0, "simulation.dt:"),
    ("simulation.dt", -1.0, "simulation.dt:"),
    ("simulation.kernel_radius", 0.0, "simulation.kernel_radius:"),
    ("simulation.kernel_radius", -2.0, "simulation.kernel_radius:"),
    ("simulation.steps", -5, "simulation.steps:"),
    ("simulation.steps", 2.5, "simulation.steps:"),
    ("simulation.dimensions", 4, "simulation.dimensions:"),
    ("simulation.solver", "sph2", "simulation.solver:"),
    ("simulation.end_time", 10.0, "give steps or end_time, not both"),
    ("simulation.gravity", [0.0, -1.0, 0.0], "simulation.gravity: expected 2 entries"),
    ("simulation.dt", float("nan"), "simulation.dt:"),
    ("ddr.stiffness", -0.1, "ddr.stiffness:"),
    ("ddr.gravity_scaling", "mass", "ddr.gravity_scaling:"),
    (
        "ddr.interface_pairs",
        [{"fluids": ["water", "tar"], "strength": 0.1}],
        'ddr.interface_pairs[0].fluids: unknown fluid "tar"',
    ),
    ("domain.max", [10.0], "domain.max: expected 2 entries"),
    ("domain.max", [10.0, -1.0], "domain.max[1]: must be greater than domain.min[1]"),
    ("domain", _DELETE, "domain: required key is missing"),
    (
        "domain.open",
        ["x_max", "up"],
        'domain.open: unknown side "up" (allowed: x_min, x_max, y_min, y_max)',
    ),
    ("domain.open", ["z_min"], 'domain.open: "z_min" is not a side of a 2D domain (allowed: '),
    ("domain.open", ["x_min", "x_min"], 'domain.open: side "x_min" is listed twice (allowed: '),
    ("domain.open", "x_max", "domain.open: Input should be a valid list"),
    ("domain.open", [1], "domain.open[0]:"),
    ("fluids", [], "fluids:"),
    ("fluids.0.rest_density", 0.0, "fluids[0].rest_density:"),
    ("fluids.0.viscosity", -1.0, "fluids[0].viscosity:"),
    ("fluids.0.name", "", "fluids[0].name:"),
    ("fluids.0.name", "has space", "fluids[0].name:"),
    ("blocks.0.fluid", "oil", 'blocks[0].fluid: unknown fluid "oil"'),
    ("blocks.0.spacing", 0.0, "blocks[0].spacing:"),
    ("blocks.0.spacing", -0.5, "blocks[0].spacing:"),
    ("blocks.0.spacing", 1e-4, "blocks[0].spacing: 0.0001 would seed"),
    ("blocks.0.max", [4.0, 12.0], "blocks[0].min: block extends outside the domain along axis 1"),
    ("blocks.0.min", [-1.0, 1.0], "blocks[0].min: block extends outside the domain along axis 0"),
    ("blocks.0.max", [0.5, 4.0], "blocks[0].max[0]: must be greater than blocks[0].min[0]"),
    ("blocks.0.shape", "cube", "blocks[0].shape:"),
    ("blocks.0.shape", "sphere", "blocks[0].center: a sphere block needs center and radius"),
    ("blocks.0.velocity", [1.0, 2.0, 3.0], "blocks[0].velocity: expected 2 entries"),
    ("blocks.0.jitter", 0.9, "blocks[0].jitter:"),
    ("blocks", [], "blocks:"),
    ("output.every", 0, "output.every:"),
    ("output.precision", "float16", "output.precision:"),
]


@pytest.mark.parametrize(
    "path,value,expected", BAD, ids=[b[0] + ":" + repr(b[1])[:20] for b in BAD]
)
def test_bad_scene_is_one_line_naming_the_key(base2d, path, value, expected):
    d = copy.deepcopy(base2d)
    _set(d, path, value)
    with pytest.raises(InputError) as err:
        scene_from_dict(d, "scene.toml")
    msg = str(err.value)
    assert "\n" not in msg
    assert msg.startswith("scene.toml: ")
    assert expected in msg, msg


def test_duplicate_fluid_names(base2d):
    base2d["fluids"].append({"name": "water", "rest_density": 1.0})
    with pytest.raises(InputError, match=r'fluids\[1\]\.name: fluid name "water" is used twice'):
        scene_from_dict(base2d)


def test_sphere_outside_domain(base2d):
    base2d["blocks"].append(
        {"fluid": "water", "shape": "sphere", "center": [9.5, 5.0], "radius": 1.0}
    )
    with pytest.raises(InputError, match=r"blocks\[1\]\.center: block extends outside"):
        scene_from_dict(base2d)


# ------------------------------------------------------------------ through the CLI
def write(tmp_path, text, name="scene.toml"):
    p = tmp_path / name
    p.write_text(text)
    return p


CLI_BAD = [
    ("[simulation\ndt = 0.1\n", "invalid TOML"),
    ("just words, not toml", "invalid TOML"),
    (MINIMAL + "\n[output]\nevry = 3\n", "output.evry: unknown key"),
    (MINIMAL.replace('name = "water"', "name = 3"), "fluids[0].name:"),
]


@pytest.mark.parametrize("text,expected", CLI_BAD)
def test_cli_bad_scene_exit_2_no_output(tmp_path, text, expected):
    scene = write(tmp_path, text)
    out = tmp_path / "out.h5"
    res = CliRunner().invoke(main, ["run", str(scene), "-o", str(out), "-q"])
    assert res.exit_code == 2, res.output
    lines = [ln for ln in res.output.splitlines() if ln.strip()]
    assert len(lines) == 1 and lines[0].startswith("error: ") and expected in lines[0], lines
    assert str(scene) in lines[0]
    assert not out.exists()


def test_cli_missing_file_binary_and_bad_output_dir(tmp_path):
    r = CliRunner().invoke(main, ["run", str(tmp_path / "nope.toml")])
    assert r.exit_code == 2 and "scene file not found" in r.output
    b = tmp_path / "b.toml"
    b.write_bytes(b"\xff\xfe\x00binary")
    r = CliRunner().invoke(main, ["run", str(b)])
    assert r.exit_code == 2 and "not a text file" in r.output
    good = write(tmp_path, MINIMAL)
    r = CliRunner().invoke(main, ["run", str(good), "-o", str(tmp_path / "no" / "dir.h5")])
    assert r.exit_code == 2 and "does not exist" in r.output
    r = CliRunner().invoke(main, ["run", str(good), "-o", str(tmp_path)])
    assert r.exit_code == 2 and "is a directory" in r.output


def test_cli_subprocess_exit_code_and_no_traceback(tmp_path):
    """The real process: exit status 2, one stderr line, no traceback, nothing written."""
    scene = write(tmp_path, MINIMAL.replace("max = [2.0, 2.0, 2.0]", "max = [2.0, 9.0, 2.0]"))
    out = tmp_path / "x.h5"
    p = subprocess.run(
        [sys.executable, "-m", "mfsim", "run", str(scene), "-o", str(out)],
        capture_output=True,
        text=True,
        cwd=tmp_path,
    )
    assert p.returncode == 2
    assert "Traceback" not in p.stderr and p.stdout == ""
    assert p.stderr.strip().count("\n") == 0
    assert "blocks[0].min: block extends outside the domain along axis 1" in p.stderr
    assert not out.exists()


def test_cli_runs_a_scene(tmp_path, base2d, toml_text):
    base2d["simulation"]["steps"] = 6
    scene = write(tmp_path, toml_text(base2d))
    out = tmp_path / "o.h5"
    r = CliRunner().invoke(main, ["run", str(scene), "-o", str(out)])
    assert r.exit_code == 0, r.output
    assert "plan: gravity" in r.output and "wrote 3 frames" in r.output
    assert "particle-steps/s" in r.output
    r = CliRunner().invoke(main, ["run", str(scene), "-o", str(out), "-q"])
    assert r.exit_code == 2 and "--overwrite" in r.output
    r = CliRunner().invoke(main, ["run", str(scene), "-o", str(out), "-q", "--overwrite"])
    assert r.exit_code == 0 and r.output == ""


def test_readme_reference_scene_is_valid():
    """The scene reference's commented scene (every key) validates as written."""
    readme = Path(__file__).resolve().parents[1] / "docs" / "scene.md"
    text = readme.read_text()
    start = text.index("```toml\n# reference scene")
    body = text[start + len("```toml\n") : text.index("```", start + 7)]
    import tomllib

    sc = scene_from_dict(tomllib.loads(body), "README reference scene")
    assert sc.simulation.dimensions == 3
