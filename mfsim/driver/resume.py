"""Whether an existing run file can be resumed with a scene.

A resumed run must give the frames of an uninterrupted one, so the scene stored in the file
(with the defaults filled in, :func:`effective_scene`) must equal the scene given, but for the
keys that change no frame (:data:`RESUMABLE_CHANGES`). :func:`check_resumable` is what
:func:`mfsim.driver.checks.preflight` (and ``mfsim sweep``) asks; the resumed run itself is
:func:`mfsim.driver.run.resume_run`.
"""

from __future__ import annotations

import json
from pathlib import Path

from mfsim.config.schema import Scene
from mfsim.errors import InputError
from mfsim.io.hdf5 import RunFile, versions


def effective_scene(scene: Scene) -> dict:
    """The scene as a TOML-shaped dict with defaults that depend on other keys filled in."""
    data = scene.model_dump(mode="json")
    data["simulation"]["gravity"] = scene.gravity
    h = scene.simulation.kernel_radius
    for blk in data["blocks"]:
        if blk["spacing"] is None:
            blk["spacing"] = 0.5 * h
    if not data.get("emitters"):  # as files written before emitters existed store it
        data.pop("emitters", None)
    for em, model in zip(data.get("emitters", []), scene.emitters):
        if em["spacing"] is None:
            from mfsim.scene.emitters import emitter_spacing

            em["spacing"] = emitter_spacing(scene, model)
    return data


#: keys a resumed run may change: they do not affect any frame
RESUMABLE_CHANGES = {
    ("output", "path"),
    ("output", "checkpoint_every"),
    ("simulation", "threads"),
}


def scene_differences(stored: dict, current: dict) -> list[str]:
    """Key paths whose values differ, as ``path: stored -> current`` (for resume checks)."""
    out: list[str] = []

    def walk(a, b, path: tuple):
        if path in RESUMABLE_CHANGES:
            return
        name = _path_str(path)
        if isinstance(a, dict) and isinstance(b, dict):
            for k in sorted(set(a) | set(b)):
                if k not in a:
                    out.append(f"{_path_str(path + (k,))}: not in the file's scene")
                elif k not in b:
                    out.append(f"{_path_str(path + (k,))}: missing from the new scene")
                else:
                    walk(a[k], b[k], path + (k,))
        elif (
            isinstance(a, list)
            and isinstance(b, list)
            and len(a) == len(b)
            and any(isinstance(e, (dict, list)) for e in a + b)
        ):
            for i, (ea, eb) in enumerate(zip(a, b)):
                walk(ea, eb, path + (i,))
        elif (
            isinstance(a, list)
            and isinstance(b, list)
            and len(a) != len(b)
            and any(isinstance(e, dict) for e in a + b)
        ):
            out.append(f"{name}: {len(a)} entries in the file, {len(b)} now")
        elif a != b:
            out.append(f"{name}: {_short(a)} in the file, {_short(b)} now")

    walk(stored, current, ())
    return out


def _path_str(path: tuple) -> str:
    s = ""
    for p in path:
        s += f"[{p}]" if isinstance(p, int) else ("." if s else "") + str(p)
    return s


def _short(v) -> str:
    t = json.dumps(v)
    return t if len(t) <= 40 else t[:37] + "..."


def check_resumable(scene: Scene, out: Path, src: str) -> int | None:
    """Refuse to resume ``out`` with a different scene. Returns its frame count if complete."""
    with RunFile(out) as run:
        if run.format_version < 2:
            raise InputError(
                f"{out}: cannot resume: format version {run.format_version} files "
                "have no checkpoints"
            )
        stored = run.scene
        try:  # re-validate with this mfsim: keys added since then compare at their defaults
            from mfsim.config import scene_from_dict

            stored = json.loads(
                json.dumps(effective_scene(scene_from_dict(stored, str(out))), sort_keys=True)
            )
        except InputError:
            pass
        current = json.loads(json.dumps(effective_scene(scene), sort_keys=True))
        diff = scene_differences(stored, current)
        if diff:
            more = f" (and {len(diff) - 1} more)" if len(diff) > 1 else ""
            raise InputError(
                f"{out}: cannot resume with a changed scene: {diff[0]}{more} ({src}); "
                "run with --overwrite to start over"
            )
        _check_meshes_unchanged(scene, run.attrs.get("obstacle_meshes"), out)
        if run.status == "complete":
            return run.n_frames
        if not run.checkpoint_steps():
            raise InputError(f"{out}: cannot resume: no complete checkpoint in the file")
        stored_versions = {k: decode_attr(run.attrs.get(k)) for k in versions()}
    now = versions()
    changed = [k for k in now if stored_versions.get(k) != now[k]]
    if changed:
        import sys

        print(
            f"warning: {out} was written with other versions ({', '.join(changed)}); "
            "resumed frames may differ in the last bits",
            file=sys.stderr,
        )
    return None


def _check_meshes_unchanged(scene: Scene, stored, out: Path) -> None:
    """Refuse to resume when a mesh obstacle's file is not the one the run started with (the
    SHA-256 of its bytes, recorded in ``obstacle_meshes``)."""
    if stored is None:
        return
    import hashlib

    from mfsim.scene.meshes import mesh_path

    try:
        records = json.loads(decode_attr(stored))
    except ValueError:
        return
    for rec in records:
        k = rec.get("obstacle")
        if not isinstance(k, int) or k >= len(scene.obstacles):
            continue
        path = mesh_path(scene, k)
        try:
            now = hashlib.sha256(path.read_bytes()).hexdigest()
        except OSError:
            continue  # the mesh checks say what is wrong with it
        if now != rec.get("sha256"):
            raise InputError(
                f"obstacles[{k}].file: {path} is not the mesh {out} was started with (its "
                "SHA-256 differs); run with --overwrite to start over"
            )


def decode_attr(v) -> str:
    return v.decode() if isinstance(v, bytes) else str(v)
