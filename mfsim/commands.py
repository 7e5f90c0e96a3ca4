"""Inspection commands: ``mfsim validate``, ``mfsim info``, ``mfsim schema``, ``mfsim preview``.

Each is a click command registered on the ``mfsim`` group in :mod:`mfsim.cli`; errors meant for
the user raise :class:`mfsim.errors.InputError` (one line, exit code 2).
"""

from __future__ import annotations

import json
from pathlib import Path

import click
import numpy as np

from mfsim.errors import InputError


def estimate_memory(n: int, d: int, candidates: float = 80.0) -> int:
    """Bytes the DDR solver holds for n particles in d dimensions (state, work arrays, lists).

    x, v, x_prev, x_ref and one work array of (n, d) float64; labels, ids and four index
    arrays; neighbour lists of about ``candidates`` int32 entries per particle, 25 % spare.
    """
    return int(n * (5 * d * 8 + 4 + 8 * 5) + n * candidates * 4 * 1.25)


def _mb(b: float) -> str:
    return f"{b / 2**20:.0f} MB" if b < 2**30 else f"{b / 2**30:.2f} GB"


@click.command("validate")
@click.argument("scene", type=click.Path(path_type=str))
@click.option(
    "-o",
    "--output",
    type=click.Path(path_type=str),
    default=None,
    help="Output HDF5 file to check (as for mfsim run; overrides [output] path).",
)
@click.option("--overwrite", is_flag=True, help="Check as for mfsim run --overwrite.")
@click.option("--resume", is_flag=True, help="Check as for mfsim run --resume.")
def validate_command(scene: str, output: str | None, overwrite: bool, resume: bool) -> None:
    """Check SCENE without running it: particles per fluid, memory, disk, output, a dt hint.

    Makes the checks of `mfsim run` (with the same options) in the same order, with the same
    messages, before a particle is seeded: the scene, memory from the blocks' particle counts,
    the output path (or the file to resume), the disk. Only then does it seed the blocks, to
    count the particles of each fluid.
    """
    from mfsim.config import load_scene
    from mfsim.driver import preflight
    from mfsim.driver.hints import seeding_hints
    from mfsim.scene import build_arrays
    from mfsim.simulation import Simulation

    sc = load_scene(scene)
    pre = preflight(sc, output, overwrite=overwrite, resume=resume, scene_path=scene, lock=False)
    # seeded (a bar on stderr when seeding takes a while) and planned; nothing compiled
    sim = Simulation(sc, arrays=build_arrays(sc, progress=True), warm_up=False)
    a = sim.arrays
    click.echo(
        f"{scene}: valid ({sc.simulation.solver}, {a.d}D, {a.n_steps} steps of "
        f"dt = {a.dt:g}, h = {a.h:g})"
    )
    for k, name in enumerate(a.fluid_names):
        click.echo(f"  {name}: {int((a.labels == k).sum())} particles")
    click.echo(f"  total: {a.n} particles; solver arrays about {_mb(estimate_memory(a.n, a.d))}")
    if pre.resuming:
        what = (
            "complete: nothing to resume"
            if pre.done is not None
            else "resumable from its last checkpoint"
        )
        click.echo(f"  output: {pre.out} exists, same scene, {what}")
    else:
        state = "replaced (--overwrite)" if pre.out.exists() else "new"
        click.echo(f"  output: {pre.out} ({state}; frames and checkpoints about {_mb(pre.disk)})")
    click.echo(f"  plan: {sim.describe()}")
    # dt hint: how far the fastest particle may move per step, against h
    g = float(np.abs(a.gravity).max(initial=0.0) if a.gravity.size else 0.0)
    height = float(np.max(a.domain_max - a.domain_min))
    v0 = float(np.sqrt((a.velocities**2).sum(axis=1)).max(initial=0.0))
    v_fall = float(np.sqrt(2.0 * g * height))
    per_step = (v0 + v_fall) * a.dt / a.h
    verdict = "fine" if per_step < 0.5 else "large: consider a smaller dt"
    click.echo(
        f"  dt hint: fastest plausible motion (initial {v0:.3g} + free fall over the box "
        f"{v_fall:.3g}) moves {per_step:.3g} h per step ({verdict})"
    )
    from mfsim.scene.masses import mass_hints

    for hint in seeding_hints(sc) + mass_hints(sc):
        click.echo(f"  {hint}")


@click.command("info")
@click.argument("path", type=click.Path(path_type=str))
def info_command(path: str) -> None:
    """Summarise an HDF5 file written by mfsim run."""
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
        if run.has_active:
            sides = ", ".join(run.scene.get("domain", {}).get("open", [])) or "?"
            if last is not None:
                out.append(
                    f"  outflow: open at {sides}; {last.n_active} of {n} particles remain "
                    f"in the last frame (step {last.step}), {n - last.n_active} left"
                )
            else:
                out.append(f"  outflow: open at {sides}")
        if run.n_frames:
            first = run.frame(0)
            out.append(
                f"  frames: {run.n_frames}, steps {first.step}..{last.step}, "
                f"time {first.time:g}..{last.time:g} (planned {at.get('steps_planned')} "
                f"steps, every {at.get('every')})"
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
    for line in out:
        click.echo(line)


@click.command("schema")
@click.option(
    "-o",
    "--output",
    type=click.Path(path_type=str),
    default=None,
    help="Write the schema to this file instead of standard output.",
)
def schema_command(output: str | None) -> None:
    """Print the JSON Schema of the scene format (for editor completion and checking)."""
    from mfsim.config.schema import Scene

    text = json.dumps(Scene.model_json_schema(), indent=2)
    if output:
        p = Path(output)
        if p.is_dir():
            raise InputError(
                f"-o {output}: is a folder; give a file name such as "
                f"{(p / 'scene.schema.json').as_posix()}"
            )
        if p.suffix.lower() != ".json":
            raise InputError(f"-o {output}: the schema is JSON; give a file name ending in .json")
        if p.exists() and not _is_json(p):
            raise InputError(
                f"-o {output}: exists and is not a JSON file; move it or give another name"
            )
        _write_atomic(p, (text + "\n").encode(), "-o")
        click.echo(f"wrote the scene schema to {p}", err=True)
    else:
        click.echo(text)


def _is_json(p: Path) -> bool:
    try:
        json.loads(p.read_text(encoding="utf-8"))
        return True
    except (OSError, ValueError):
        return False


def _write_atomic(p: Path, data: bytes, key: str) -> None:
    """Write ``p`` through a temporary file in its folder (one-line error if it cannot)."""
    import os

    parent = p.parent if str(p.parent) else Path(".")
    if not parent.is_dir():
        raise InputError(f"{key} {p}: the folder {parent} does not exist; create it first")
    tmp = parent / f".{p.name}.{os.getpid()}.part"
    try:
        tmp.write_bytes(data)
        os.replace(tmp, p)
    except OSError as exc:
        try:
            tmp.unlink(missing_ok=True)
        except OSError:
            pass
        raise InputError(f"{key} {p}: cannot write it ({exc.strerror or exc})") from None


@click.command("preview")
@click.argument("path", type=click.Path(path_type=str))
@click.option(
    "--frame",
    "frame_index",
    type=int,
    default=-1,
    show_default=True,
    help="Frame to draw (negative counts from the end).",
)
@click.option(
    "-o",
    "--output",
    type=click.Path(path_type=str),
    default="preview.png",
    show_default=True,
    help="PNG file to write (.png is added to a name without a suffix).",
)
@click.option(
    "--axes",
    default="xy",
    show_default=True,
    help="3D: the two axes to project onto (xy, xz, zy...).",
)
def preview_command(path: str, frame_index: int, output: str, axes: str) -> None:
    """Draw one frame of an mfsim run file as a PNG (2D scatter, or a 3D projection).

    Particles that left the simulation through an open side are not drawn.
    """
    try:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt
    except ImportError:
        raise InputError("mfsim preview needs matplotlib: pip install 'mfsim[plot]'") from None
    from mfsim.io.hdf5 import open_run

    png = _preview_path(output, path)
    names = "xyz"
    if len(axes) != 2 or any(c not in names for c in axes) or axes[0] == axes[1]:
        raise InputError(f'--axes: "{axes}" is not two different letters of x, y, z')
    with open_run(path) as run:
        if run.n_frames == 0:
            raise InputError(f"{path}: has no complete frame to draw")
        k = frame_index if frame_index >= 0 else run.n_frames + frame_index
        if not 0 <= k < run.n_frames:
            raise InputError(f"--frame: {frame_index} is outside the file's {run.n_frames} frames")
        fr = run.frame(k)
        ia, ib = names.index(axes[0]), names.index(axes[1])
        if max(ia, ib) >= run.dimensions:
            raise InputError(f'--axes: "{axes}" needs 3D frames; this file is 2D')
        x, labels = fr.positions[fr.active], fr.labels[fr.active]  # not those that left
        lo, hi = run.domain_min, run.domain_max
        fig, ax = plt.subplots(
            figsize=(6, 6 * (hi[ib] - lo[ib]) / max(hi[ia] - lo[ia], 1e-9)), dpi=120
        )
        # draw the deepest particles first so the nearest show (3D projection)
        depth = x[:, 3 - ia - ib] if run.dimensions == 3 else np.zeros(len(x))
        order = np.argsort(depth, kind="stable")
        colors = run.fluid_colors[labels[order]]
        ax.scatter(x[order, ia], x[order, ib], c=colors, s=6, linewidths=0)
        for f, name in enumerate(run.fluid_names):
            ax.scatter([], [], c=[run.fluid_colors[f]], s=20, label=name)
        ax.set_xlim(lo[ia], hi[ia])
        ax.set_ylim(lo[ib], hi[ib])
        ax.set_aspect("equal")
        ax.set_xlabel(axes[0])
        ax.set_ylabel(axes[1])
        ax.legend(loc="upper right", fontsize=8)
        gone = fr.labels.shape[0] - fr.n_active
        ax.set_title(
            f"{Path(path).name}: step {fr.step}, t = {fr.time:g}"
            + (f" ({gone} particles left)" if gone else "")
        )
        fig.tight_layout()
        import io

        buf = io.BytesIO()
        fig.savefig(buf, format="png")
        plt.close(fig)
    _write_atomic(png, buf.getvalue(), "-o")
    click.echo(f"wrote {png} (frame {k}, step {fr.step})")


PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"


def _preview_path(output: str, run_path: str) -> Path:
    """The PNG file ``preview -o`` writes: ``output``, with ``.png`` added if it has no suffix.
    Refuses other suffixes, folders, the run file and existing files that are not PNG."""
    p = Path(output)
    if output.endswith(("/", "\\")) or p.is_dir():
        raise InputError(
            f"-o {output}: is a folder; give a file name such as {(p / 'preview.png').as_posix()}"
        )
    if p.suffix == "":
        p = p.with_name(p.name + ".png")
    if p.suffix.lower() != ".png":
        raise InputError(f"-o {output}: preview writes PNG images; give a name ending in .png")
    try:
        if p.exists() and Path(run_path).exists() and p.samefile(run_path):
            raise InputError(f"-o {output}: is the run file itself")
        if p.exists():
            with open(p, "rb") as f:
                if f.read(8) != PNG_SIGNATURE:
                    raise InputError(
                        f"-o {output}: exists and is not a PNG image; move it or give another name"
                    )
    except OSError as exc:
        raise InputError(f"-o {output}: cannot read it ({exc.strerror or exc})") from None
    parent = p.parent if str(p.parent) else Path(".")
    if not parent.is_dir():
        raise InputError(f"-o {output}: the folder {parent} does not exist; create it first")
    return p
