"""The summary ``mfsim info`` prints of a run file: solver, fluids, frames, checkpoints,
versions and status."""

from __future__ import annotations

import numpy as np


def run_summary(path: str) -> list[str]:
    """The lines of ``mfsim info PATH``, read whole before any is returned (no half report
    before an error: a bad file raises :class:`mfsim.errors.InputError`)."""
    from mfsim.io.hdf5 import open_run

    out: list[str] = []  # printed once everything is read: no half report before an error
    with open_run(path) as run:
        at = run.attrs
        n = int(at.get("n_particles", 0))
        out.append(
            f"{path}: {at.get('format')} v{at.get('format_version')}, "
            f"solver {at.get('solver')}, {run.dimensions}D, {n} particles"
        )
        out.append(f"  scene: {at.get('scene_path') or '(not from a file)'}; status: {run.status}")
        out.append(f"  plan: {at.get('plan', '')}")
        last = run.frame(run.n_frames - 1) if run.n_frames else None
        # particles per fluid still in the simulation in the last frame
        counts = (
            np.bincount(last.labels[last.active], minlength=len(run.fluid_names)) if last else None
        )
        for k, name in enumerate(run.fluid_names):
            row = run.fluids[k]
            extra = f", {int(counts[k])} particles" if counts is not None else ""
            rho = (
                f"rest_density {float(row['rest_density']):g}"
                if "rest_density" in (row.dtype.names or ())
                else "(no rest_density)"
            )
            out.append(f"  fluid {k} {name}: {rho}{extra}")
        if "density" in (run.fluids.dtype.names or ()):
            dens = ", ".join(
                f"{name} {float(run.fluids[k]['density']):g}"
                for k, name in enumerate(run.fluid_names)
            )
            out.append(f"  particle mass: {at.get('particle_mass', '?')}; mass densities: {dens}")
        for rec in _mesh_records(at.get("obstacle_meshes")):
            out.append(
                f"  obstacles[{rec.get('obstacle')}]: mesh {rec.get('file')} (sha256 "
                f"{str(rec.get('sha256'))[:12]}..., scale {rec.get('scale')}, translate "
                f"{rec.get('translate')}), {rec.get('triangles')} triangles"
            )
        exist = int(last.labels.shape[0]) if last is not None else n
        if run.has_count:
            ems = run.scene.get("emitters", [])
            seeded = int(at.get("n_seeded", 0))
            line = f"  emitters: {len(ems)}, room for {n - seeded} particles"
            if last is not None:
                line += (
                    f"; {exist - seeded} emitted by the last frame (step {last.step}), "
                    f"{exist} particles exist"
                )
            out.append(line)
        if run.has_active:
            sides = ", ".join(run.scene.get("domain", {}).get("open", [])) or "?"
            if last is not None:
                out.append(
                    f"  outflow: open at {sides}; {last.n_active} of {exist} particles remain "
                    f"in the last frame (step {last.step}), {exist - last.n_active} left"
                )
            else:
                out.append(f"  outflow: open at {sides}")
        if run.n_frames:
            first = run.frame(0)
            out.append(
                f"  frames: {run.n_frames}, steps {first.step}..{last.step}, "
                f"time {first.time:g}..{last.time:g} ("
                + (
                    f"adaptive steps, a frame every {at.get('interval')} to t = "
                    f"{at.get('end_time')}"
                    if str(at.get("time_step", "fixed")) == "adaptive"
                    else f"planned {at.get('steps_planned')} steps, every {at.get('every')}"
                )
                + ")"
            )
        else:
            out.append("  frames: none")
        steps_ck = run.checkpoint_steps() if hasattr(run, "checkpoint_steps") else []
        out.append(
            f"  checkpoints: {', '.join(f'step {s}' for s in steps_ck) or 'none'}"
            + (
                f" (resume with: mfsim resume {path})"
                if steps_ck and str(run.status) != "complete"
                else ""
            )
        )
        vers = ", ".join(
            f"{k.removesuffix('_version')} {at[k]}"
            for k in ("mfsim_version", "numpy_version", "numba_version", "h5py_version")
            if k in at
        )
        out.append(f"  versions: {vers}; created {at.get('created', '?')}")
        complete = str(run.status) == "complete"
        out.append(f"  completed: {'yes' if complete else 'no'}")
    return out


def _mesh_records(attr) -> list[dict]:
    """The run file's ``obstacle_meshes`` records (none if absent or unreadable)."""
    import json

    if attr is None:
        return []
    try:
        recs = json.loads(attr.decode() if isinstance(attr, bytes) else str(attr))
    except ValueError:
        return []
    return [r for r in recs if isinstance(r, dict)] if isinstance(recs, list) else []
