"""``mfsim preview``: one frame of a run file drawn as a PNG (a 2D scatter, or a 3D
projection), with matplotlib (``pip install 'mfsim[plot]'``)."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from mfsim.errors import InputError
from mfsim.io.files import write_atomic


def draw_preview(path: str, frame_index: int = -1, output: str = "preview.png", axes: str = "xy"):
    """Draw frame ``frame_index`` (negative counts from the end) of the run file ``path`` onto
    the axes ``axes`` (two of x, y, z) into the PNG file ``output`` (:func:`preview_path`).

    Particles that left the simulation through an open side are not drawn. Returns the PNG's
    path, the frame index and its step. Bad input raises :class:`InputError`, before anything
    is written.
    """
    try:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt
    except ImportError:
        raise InputError("mfsim preview needs matplotlib: pip install 'mfsim[plot]'") from None
    from mfsim.io.hdf5 import open_run

    png = preview_path(output, path)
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
    write_atomic(png, buf.getvalue(), "-o")
    return png, k, fr.step


PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"


def preview_path(output: str, run_path: str) -> Path:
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
