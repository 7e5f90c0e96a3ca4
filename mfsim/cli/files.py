"""Commands on files: ``mfsim info`` and ``mfsim preview`` (a run file), ``mfsim xdmf`` (its
ParaView index) and ``mfsim schema`` (the scene format's JSON Schema).

The work is done in :mod:`mfsim.io` and :mod:`mfsim.config.reference`; these commands parse
options and print what comes back.
"""

from __future__ import annotations

import click

from mfsim.cli.common import to_stderr


@click.command("info")
@click.argument("path", type=click.Path(path_type=str))
def info_command(path: str) -> None:
    """Summarise an HDF5 file written by mfsim run."""
    from mfsim.io.summary import run_summary

    for line in run_summary(path):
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
    from mfsim.config.reference import schema_json, write_schema

    if output:
        to_stderr(f"wrote the scene schema to {write_schema(output)}")
    else:
        click.echo(schema_json())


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
    from mfsim.io.preview import draw_preview

    png, k, step = draw_preview(path, frame_index, output, axes)
    click.echo(f"wrote {png} (frame {k}, step {step})")


@click.command("xdmf")
@click.argument("run_file", type=click.Path(path_type=str))
@click.option(
    "-o",
    "--output",
    type=click.Path(dir_okay=False, path_type=str),
    default=None,
    help="XDMF file to write [default: RUN_FILE with suffix .xdmf].",
)
def xdmf_command(run_file: str, output: str | None) -> None:
    """Write the XDMF index of RUN_FILE so ParaView opens its frames as a time series.

    One time step per complete frame: particle positions, velocity and label. The data stay in
    RUN_FILE (referenced by a relative path, not copied): move the two files together.
    """
    from mfsim.io.xdmf import write_xdmf

    to_stderr(f"wrote {write_xdmf(run_file, output)}")
