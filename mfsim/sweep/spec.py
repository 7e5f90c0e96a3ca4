"""The sweep file: a base scene, lists of values for dotted scene keys, an output folder.

    base = "bubbles.toml"            # a scene file, relative to this file
    [parameters]                     # dotted scene keys; the product of the lists is the grid
    "ddr.interface_strength" = [0.1, 0.2, 0.3]
    "simulation.dt" = [0.1, 0.2]
    "fluids.water.viscosity" = [0.2, 0.5]      # a fluid by name (or fluids[0].viscosity)
    [output]
    dir = "sweep_bubbles"            # relative to this file; one frame file per variant
    measures = ["layer_heights", "density_deviation", "wall_seconds"]   # summary columns

:func:`load_sweep` checks the file and every variant (each one validated as a scene, its
memory estimated) before anything runs, and raises :class:`InputError` with one line naming the
sweep file, the variant and the key.
"""

from __future__ import annotations

import copy
import itertools
import re
import tomllib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from mfsim.config import scene_from_dict
from mfsim.config.schema import Scene
from mfsim.errors import InputError

#: summary columns a sweep may ask for (see mfsim.sweep.measures)
MEASURES = ("wall_seconds", "compile_seconds", "layer_heights", "density_deviation", "rms_speed")
DEFAULT_MEASURES = ("layer_heights", "density_deviation", "wall_seconds")
SUMMARY = "summary"  #: summary.csv and summary.json in the output folder


@dataclass
class Variant:
    """One point of the grid: its parameter values, validated scene and frame file."""

    index: int
    name: str  #: file-name stem, e.g. ``interface_strength=0.1_dt=0.2``
    params: dict[str, Any]  #: dotted key -> value
    data: dict  #: the scene as a TOML-shaped dict (output.path set to ``path``)
    scene: Scene
    path: Path  #: absolute path of the frame file

    @property
    def record_path(self) -> Path:
        """The variant's result record (JSON) beside its frame file."""
        return self.path.with_suffix(".json")


@dataclass
class Sweep:
    path: Path
    base: Path
    parameters: dict[str, list]
    out_dir: Path  #: absolute
    measures: list[str]
    variants: list[Variant] = field(default_factory=list)


_TOKEN = re.compile(r"([^.\[\]]+)|\[(\d+)\]")


def parse_key(key: str) -> list[str | int]:
    """``"fluids[0].viscosity"`` -> ``["fluids", 0, "viscosity"]``; ``"fluids.water.x"`` keeps
    ``"water"`` (a list entry by name); a part of digits is an index."""
    parts: list[str | int] = []
    pos = 0
    while pos < len(key):
        if key[pos] == "." and parts:
            pos += 1
        m = _TOKEN.match(key, pos)
        if m is None:
            raise ValueError(f"cannot read key {key!r} (use dotted names, e.g. ddr.stiffness)")
        word, idx = m.groups()
        parts.append(int(idx) if idx is not None else (int(word) if word.isdigit() else word))
        pos = m.end()
    if not parts:
        raise ValueError("empty key")
    return parts


def set_key(data: dict, key: str, value: Any) -> None:
    """Set the dotted ``key`` in a TOML-shaped scene dict (tables are created as needed; list
    entries by index, or by their ``name``). ValueError names what is wrong."""
    parts = parse_key(key)
    node: Any = data
    for i, part in enumerate(parts):
        last = i == len(parts) - 1
        where = key if last else ".".join(str(p) for p in parts[: i + 1])
        if isinstance(node, list):
            if isinstance(part, str):
                hits = [
                    k for k, e in enumerate(node) if isinstance(e, dict) and e.get("name") == part
                ]
                if not hits:
                    raise ValueError(f"no entry named {part!r} in {_str(parts[:i])}")
                part = hits[0]
            if not 0 <= part < len(node):
                raise ValueError(f"{_str(parts[:i])} has {len(node)} entries, no [{part}]")
        elif isinstance(node, dict):
            if isinstance(part, int):
                raise ValueError(f"{_str(parts[:i])} is a table, not a list ([{part}])")
            if not last and part not in node:
                node[part] = {}
        else:
            raise ValueError(f"{where}: {_str(parts[:i])} is a value, not a table")
        if last:
            node[part] = copy.deepcopy(value)
        else:
            node = node[part]


def _str(parts: list) -> str:
    s = ""
    for p in parts:
        s += f"[{p}]" if isinstance(p, int) else ("." if s else "") + str(p)
    return s or "the scene"


def value_text(v: Any) -> str:
    """A parameter value as it appears in a variant name: 0.1, 2, true, 0x-0.05 (lists)."""
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, float):
        return repr(v)
    if isinstance(v, (list, tuple)):
        return "x".join(value_text(e) for e in v)
    return re.sub(r"[^A-Za-z0-9_.+-]+", "_", str(v)).strip("_") or "_"


def variant_names(keys: list[str], combos: list[tuple]) -> list[str]:
    """``label=value`` joined by ``_``; a key's label is its last part, or the whole key where
    two keys share a last part."""
    lasts = [str(parse_key(k)[-1]) for k in keys]
    labels = [
        (last if lasts.count(last) == 1 else re.sub(r"[^A-Za-z0-9_.+-]+", "_", k))
        for k, last in zip(keys, lasts)
    ]
    names = [
        "_".join(f"{lab}={value_text(v)}" for lab, v in zip(labels, combo)) for combo in combos
    ]
    return [n if len(n) <= 200 else f"variant{i:04d}" for i, n in enumerate(names)]


def _read_toml(p: Path, what: str) -> dict:
    if not p.exists():
        raise InputError(f"{p}: {what} not found")
    if p.is_dir():
        raise InputError(f"{p}: is a directory, expected a TOML {what}")
    try:
        return tomllib.loads(p.read_bytes().decode("utf-8"))
    except UnicodeDecodeError:
        raise InputError(f"{p}: not a text file (TOML must be UTF-8)") from None
    except tomllib.TOMLDecodeError as exc:
        raise InputError(f"{p}: invalid TOML: {exc}") from None
    except OSError as exc:
        raise InputError(f"{p}: cannot read {what} ({exc.strerror})") from None


def load_sweep(path: str | Path, check_memory: bool = True) -> Sweep:
    """Read and check a sweep file and every variant; nothing is written."""
    from mfsim.driver.checks import check_memory as memory

    p = Path(path)
    raw = _read_toml(p, "sweep file")
    unknown = sorted(set(raw) - {"base", "parameters", "output"})
    if unknown:
        raise InputError(
            f"{p}: {unknown[0]}: unknown key (a sweep file has base, [parameters] and [output])"
        )
    base = raw.get("base")
    if not isinstance(base, str) or not base:
        raise InputError(f'{p}: base: give the scene file to vary, e.g. base = "scene.toml"')
    base_path = (p.parent / base).resolve()
    base_data = _read_toml(base_path, "base scene")
    params = raw.get("parameters")
    if not isinstance(params, dict) or not params:
        raise InputError(
            f"{p}: [parameters]: give at least one dotted scene key with a list of "
            'values, e.g. "simulation.dt" = [0.1, 0.2]'
        )
    for key, values in params.items():
        if not isinstance(values, list) or not values:
            raise InputError(f'{p}: parameters."{key}": give a non-empty list of values')
        if _is_path(key, "output.path"):
            raise InputError(
                f'{p}: parameters."{key}": the sweep names each variant\'s file (set [output] dir)'
            )
        texts = [value_text(v) for v in values]
        dup = next((t for t in texts if texts.count(t) > 1), None)
        if dup is not None:
            raise InputError(f'{p}: parameters."{key}": the value {dup} is given twice')
        try:
            set_key(copy.deepcopy(base_data), key, values[0])
        except ValueError as exc:
            raise InputError(f'{p}: parameters."{key}": {exc}') from None
    out = raw.get("output", {})
    if not isinstance(out, dict):
        raise InputError(f"{p}: output: must be a table ([output] with dir and measures)")
    bad = sorted(set(out) - {"dir", "measures"})
    if bad:
        raise InputError(f"{p}: output.{bad[0]}: unknown key ([output] has dir and measures)")
    out_dir = out.get("dir", f"{p.stem}_runs")
    if not isinstance(out_dir, str) or not out_dir:
        raise InputError(f"{p}: output.dir: give a folder name")
    measures = out.get("measures", list(DEFAULT_MEASURES))
    if not isinstance(measures, list) or not all(isinstance(m, str) for m in measures):
        raise InputError(f"{p}: output.measures: give a list of names from {', '.join(MEASURES)}")
    for m in measures:
        if m not in MEASURES:
            raise InputError(
                f"{p}: output.measures: unknown measure {m!r} (choose from {', '.join(MEASURES)})"
            )
    out_abs = (p.parent / out_dir).resolve()
    if out_abs.exists() and not out_abs.is_dir():
        raise InputError(f"{p}: output.dir: {out_dir} exists and is not a folder")

    sweep = Sweep(p, base_path, dict(params), out_abs, list(dict.fromkeys(measures)))
    keys = list(params)
    combos = list(itertools.product(*(params[k] for k in keys)))
    for i, (combo, name) in enumerate(zip(combos, variant_names(keys, combos))):
        data = copy.deepcopy(base_data)
        for k, v in zip(keys, combo):
            set_key(data, k, v)
        _mesh_files_from(data, base_path.parent)
        target = out_abs / f"{name}.h5"
        data.setdefault("output", {})
        if isinstance(data["output"], dict):
            data["output"]["path"] = str(target)
        src = f"{p}: variant {name}"
        scene = scene_from_dict(data, src)
        if check_memory:
            memory(scene, src)
        sweep.variants.append(Variant(i, name, dict(zip(keys, combo)), data, scene, target))
    return sweep


def _mesh_files_from(data: dict, folder: Path) -> None:
    """Make the relative ``[[obstacles]] file`` paths of a variant absolute, from the base
    scene's folder (variants run from their data, wherever the workers are)."""
    obstacles = data.get("obstacles")
    if not isinstance(obstacles, list):
        return
    for obs in obstacles:
        f = obs.get("file") if isinstance(obs, dict) else None
        if isinstance(f, str) and f and not Path(f).expanduser().is_absolute():
            obs["file"] = str(folder / f)


def _is_path(key: str, target: str) -> bool:
    try:
        return [str(x) for x in parse_key(key)] == target.split(".")
    except ValueError:
        return False
