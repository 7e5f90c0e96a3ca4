"""Read a scene from TOML (or a dict) and turn validation failures into one-line errors."""

from __future__ import annotations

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


def _one_line(err: dict[str, Any]) -> str:
    msg = str(err.get("msg", "invalid value"))
    for prefix in ("Value error, ", "Assertion failed, "):
        if msg.startswith(prefix):
            msg = msg[len(prefix):]
    path = _key_path(tuple(err.get("loc", ())))
    kind = err.get("type", "")
    if kind == "extra_forbidden":
        return f"{path}: unknown key (check its spelling against docs/scene.md)"
    if kind == "missing":
        return f"{path}: required key is missing"
    if "input" in err and kind not in ("model_type",) and not isinstance(err["input"], dict):
        got = repr(err["input"])
        if len(got) > 60:
            got = got[:57] + "..."
        msg = f"{msg} (got {got})"
    return f"{path}: {msg}" if path else msg


def format_validation_error(exc: ValidationError) -> str:
    """The first error as ``key.path: what is wrong``, plus a count of the others."""
    errors = exc.errors()
    line = _one_line(errors[0])
    if len(errors) > 1:
        line += f" (and {len(errors) - 1} more error{'s' if len(errors) > 2 else ''})"
    return line


def scene_from_dict(data: dict[str, Any], source: str = "scene") -> Scene:
    """Validate a scene given as a (TOML-shaped) dict; raise :class:`InputError` if bad."""
    try:
        return Scene.model_validate(data)
    except ValidationError as exc:
        raise InputError(f"{source}: {format_validation_error(exc)}") from None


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
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise InputError(f"{p}: invalid TOML: {exc}") from None
    return scene_from_dict(data, source=str(p))
