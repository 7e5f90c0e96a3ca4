"""The documentation tells the truth: the README's set-up commands work as written, the scene
reference is the one the schema generates, and the docs speak only of mfsim."""

from __future__ import annotations

import re
import shlex
import subprocess
import sys
import tomllib
from pathlib import Path

import pytest

from mfsim.config import reference
from mfsim.io import open_run

ROOT = Path(__file__).resolve().parents[1]
README = ROOT / "README.md"


def readme_commands() -> list[str]:
    """The command lines of the README's first code block."""
    text = README.read_text(encoding="utf-8")
    m = re.search(r"^```[a-z]*\n(.*?)^```", text, re.S | re.M)
    assert m, "README.md has no code block"
    return [
        line.strip()
        for line in m.group(1).splitlines()
        if line.strip() and not line.strip().startswith("#")
    ]


def test_readme_is_short():
    assert README.stat().st_size < 12_000


def test_readme_opens_with_the_two_setup_commands():
    install_and_run, tests = readme_commands()
    assert " && " in install_and_run
    assert tests.startswith("python -m pytest")


def test_readme_install_names_extras_that_exist():
    install = readme_commands()[0].split(" && ")[0]
    m = re.fullmatch(r'python -m pip install -e "\.\[([a-z,-]+)\]"', install)
    assert m, install
    extras = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"][
        "optional-dependencies"
    ]
    for extra in m.group(1).split(","):
        assert extra in extras


def test_readme_test_command_is_what_ci_runs():
    tests = readme_commands()[1]
    ci = [line.strip() for line in (ROOT / ".ci" / "run").read_text().splitlines()]
    assert tests in ci
    # and CI installs at least the extras the README's install command names
    want = re.search(r"\[([a-z,-]+)\]", readme_commands()[0]).group(1).split(",")
    installs = [re.search(r"\[([a-z,-]+)\]", line) for line in ci if "pip install -e" in line]
    got = {e for m in installs if m for e in m.group(1).split(",")}
    assert set(want) <= got


def test_readme_run_command_runs(tmp_path):
    """The README's run command, as written, in a copy of the tree whose scene is cut to 4
    steps: it exits 0 and leaves a complete frame file."""
    run = readme_commands()[0].split(" && ")[1]
    argv = shlex.split(run)
    assert argv[:2] == ["mfsim", "run"]
    scene = Path(argv[2])
    text = (ROOT / scene).read_text(encoding="utf-8")
    short, n = re.subn(r"(?m)^steps\s*=.*$", "steps = 4", text)
    assert n == 1, f"{scene}: expected one 'steps =' line to shorten"
    short = re.sub(r"(?m)^every\s*=.*$", "every = 2", short)
    (tmp_path / scene).parent.mkdir(parents=True)
    (tmp_path / scene).write_text(short, encoding="utf-8")
    res = subprocess.run(
        [sys.executable, "-m", "mfsim", *argv[1:]],
        cwd=tmp_path,
        capture_output=True,
        text=True,
        timeout=1800,
    )
    assert res.returncode == 0, res.stderr
    out = tmp_path / argv[argv.index("-o") + 1]
    with open_run(out) as r:
        assert r.status == "complete"
        assert r.n_frames == 3  # steps 0, 2, 4
        assert r.frame(2).step == 4


def test_scene_reference_is_current():
    """docs/scene.md is what the schema generates (run the command below after a change)."""
    current = (ROOT / "docs" / "scene.md").read_text(encoding="utf-8")
    assert current == reference.render(), (
        "docs/scene.md is stale: python -m mfsim.config.reference -o docs/scene.md"
    )


def test_scene_reference_check_option(tmp_path):
    stale = tmp_path / "scene.md"
    stale.write_text("old\n")
    assert reference.main(["--check", str(stale)]) == 1
    assert reference.main(["-o", str(stale)]) == 0
    assert reference.main(["--check", str(stale)]) == 0


def test_scene_example_names_every_key():
    """The reference scene at the top of docs/scene.md shows every key of every table."""
    lines: dict[str, set[str]] = {}
    header = ""
    for line in reference.EXAMPLE.splitlines():
        m = re.match(r"\s*(\[\[?[a-z_.]+\]\]?)", line)
        if m:
            header = m.group(1)
            continue
        k = re.match(r"\s*#?\s*([a-z_]+)\s*=", line)
        if k:
            lines.setdefault(header, set()).add(k.group(1))
    for table, keys in reference.table_keys().items():
        missing = set(keys) - lines.get(table, set())
        assert not missing, f"{table}: the example scene lacks {sorted(missing)}"


def test_scene_reference_lists_every_field():
    text = reference.render()
    for table, keys in reference.table_keys().items():
        assert f"### `{table}`" in text
        for key in keys:
            assert f"| `{key}` |" in text


# What the docs must not speak of: work sessions and rounds, the machines things ran on, issue
# numbers, paths on a build machine, files outside the repository.
FORBIDDEN = [
    r"\bsessions?\s+\d",
    r"\bsession's\b",
    r"\bissues?\s+#?\d",
    r"(?-i:METHOD)\.md",
    r"\.\./shared",
    r"(?<![\w.~])/tmp/",
    r"(?<![\w.~])/work/",
    r"\bthe host\b",
    r"\bnew host\b",
    r"\bthis box\b",
]


def doc_files() -> list[Path]:
    docs = ROOT / "docs"
    return [README, *sorted(docs.glob("*.md")), *sorted(docs.glob("*.json"))]


@pytest.mark.parametrize("path", doc_files(), ids=lambda p: p.name)
def test_docs_speak_only_of_mfsim(path):
    text = path.read_text(encoding="utf-8")
    for pattern in FORBIDDEN:
        m = re.search(pattern, text, re.I)
        assert m is None, (
            f"{path.name}: {m.group(0)!r} near {text[max(0, m.start() - 60) : m.end() + 60]!r}"
        )


def test_shipped_sweep_file_checks_every_variant():
    """The README's sweep example: configs/sweeps/bubbles.toml names a shipped base scene and
    every one of its variants passes the scene checks (nothing runs)."""
    from mfsim.sweep import load_sweep

    sweep = load_sweep(ROOT / "configs" / "sweeps" / "bubbles.toml")
    assert len(sweep.variants) == 4
    assert "mfsim sweep configs/sweeps/bubbles.toml" in README.read_text(encoding="utf-8")
