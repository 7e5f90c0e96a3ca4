"""Read a scene from TOML (or a dict) and turn validation failures into one-line errors."""

from __future__ import annotations

import math
import re
import tomllib
from pathlib import Path
from typing import Any

from pydantic import ValidationError

from mfsim.config.schema import Scene
from mfsim.errors import InputError


def _key_path(loc: tuple[Any, ...]) -> str:
    out = ""
    for part in loc:
        if isinstance(part, int):
            out += f"[{part}]"
        else:
            out += ("." if out else "") + str(part)
    return out


def toml_value(v: Any, limit: int = 60) -> str:
    """A value as it would be written in TOML (strings in double quotes, true/false), cut to
    ``limit`` characters: messages show what the user wrote, not Python reprs."""
    if isinstance(v, bool):
        t = "true" if v else "false"
    elif isinstance(v, str):
        t = '"' + v.replace("\\", "\\\\").replace('"', '\\"').replace("\n", "\\n") + '"'
    elif isinstance(v, float):
        t = (
            ("nan" if math.isnan(v) else ("inf" if v > 0 else "-inf"))
            if not math.isfinite(v)
            else f"{v:.6g}"
            if abs(v) >= 1e6 or (v != 0 and abs(v) < 1e-4)
            else repr(v)
        )
    elif isinstance(v, (list, tuple)):
        t = "[" + ", ".join(toml_value(e, limit) for e in v) + "]"
    elif isinstance(v, dict):
        t = "{" + ", ".join(f"{k} = {toml_value(e, limit)}" for k, e in v.items()) + "}"
    elif v is None:
        t = "(nothing)"
    else:
        t = str(v)
    return t if len(t) <= limit else t[: limit - 3] + "..."


#: single-quoted words in pydantic's and tomllib's own texts, shown in TOML's double quotes
_QUOTED = re.compile(r"'([^'\n]*)'")


def _one_line(err: dict[str, Any]) -> str:
    msg = str(err.get("msg", "invalid value"))
    for prefix in ("Value error, ", "Assertion failed, "):
        if msg.startswith(prefix):
            msg = msg[len(prefix) :]
    path = _key_path(tuple(err.get("loc", ())))
    kind = err.get("type", "")
    if kind == "extra_forbidden":
        return f"{path}: unknown key (check its spelling; `mfsim schema` lists every key)"
    if kind == "missing":
        return f"{path}: required key is missing"
    if kind in ("value_error", "assertion_error"):
        # our validators put the key path first; a model-level one repeats the model's name
        if path and (
            msg.startswith(path + ":") or msg.startswith(path + ".") or msg.startswith(path + "[")
        ):
            return msg
        return f"{path}: {msg}" if path else msg
    msg = _QUOTED.sub(lambda m: f'"{m.group(1)}"', msg)
    if "input" in err and kind not in ("model_type",) and not isinstance(err["input"], dict):
        msg = f"{msg} (got {toml_value(err['input'])})"
    return f"{path}: {msg}" if path else msg


def format_validation_error(exc: ValidationError) -> str:
    """The first error as ``key.path: what is wrong``, then the others, on one line:
    ``(and 2 more errors: key: what; key: what)`` (at most five listed, then a count)."""
    errors = exc.errors()
    line = _one_line(errors[0])
    rest = [_one_line(e) for e in errors[1:]]
    if rest:
        shown = "; ".join(rest[:5]) + (f"; {len(rest) - 5} more" if len(rest) > 5 else "")
        line += f" (and {len(rest)} more error{'s' if len(rest) > 1 else ''}: {shown})"
    return line


def _toml_message(exc: tomllib.TOMLDecodeError) -> str:
    """tomllib's message without Python reprs: ``('domain',)`` -> ``[domain]``."""
    msg = str(exc)
    msg = re.sub(
        r"\(((?:'[^']*',? ?)+)\)",
        lambda m: "[" + ".".join(re.findall(r"'([^']*)'", m.group(1))) + "]",
        msg,
    )
    msg = msg.replace("'\\n'", "(a line break)").replace("'\\t'", "(a tab)")
    return _QUOTED.sub(lambda m: f'"{m.group(1)}"', msg)


def scene_from_dict(
    data: dict[str, Any], source: str = "scene", base_dir: str | Path | None = None
) -> Scene:
    """Validate a scene given as a (TOML-shaped) dict; raise :class:`InputError` if bad.

    ``base_dir``: where the scene's relative paths (``[[obstacles]] file``) start (default:
    the working directory)."""
    try:
        scene = Scene.model_validate(data)
    except ValidationError as exc:
        raise InputError(f"{source}: {format_validation_error(exc)}") from None
    if base_dir is not None:
        scene._base_dir = Path(base_dir)
    return scene


def load_scene(path: str | Path) -> Scene:
    """Read and validate a TOML scene file; raise :class:`InputError` naming file and key."""
    p = Path(path)
    if not p.exists():
        raise InputError(f"{p}: scene file not found")
    if p.is_dir():
        raise InputError(f"{p}: is a directory, expected a TOML scene file")
    try:
        raw = p.read_bytes()
    except OSError as exc:
        raise InputError(f"{p}: cannot read scene file ({exc.strerror})") from None
    try:
        text = raw.decode("utf-8")
    except UnicodeDecodeError:
        raise InputError(f"{p}: not a text file (TOML must be UTF-8)") from None
    # editors on some systems start UTF-8 files with a byte-order mark, which TOML does not
    # allow; it carries no meaning, so it is dropped
    text = text.removeprefix("\ufeff")
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise InputError(f"{p}: invalid TOML: {_toml_message(exc)}") from None
    return scene_from_dict(data, source=str(p), base_dir=p.parent)
