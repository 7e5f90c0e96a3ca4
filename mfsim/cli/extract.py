"""``mfsim extract``: interface meshes from the frames of an ``mfsim run`` file.

The work is :func:`mfsim.extract.batch.extract_run` (which validates everything before
anything is written); this command parses the options and passes them on.
"""

from __future__ import annotations

import click

from mfsim.cli.common import status_log, to_stderr


@click.command("extract")
@click.argument("run_file", type=click.Path(path_type=str))
@click.option(
    "-o",
    "--output",
    "out_dir",
    type=click.Path(path_type=str),
    default=None,
    help="Output folder [default: RUN_FILE without .h5 + '_meshes'].",
)
@click.option(
    "--frames",
    default=None,
    metavar="SPEC",
    help="Frames to extract: START:STOP:STEP (stop exclusive), N, or N,M,... [default: all].",
)
@click.option(
    "--spacing",
    type=float,
    default=None,
    metavar="DX",
    help="Grid cell size (scene length units) [default: 64 cells on the longest axis].",
)
@click.option(
    "--resolution",
    default=None,
    metavar="NX,NY[,NZ]",
    help="Grid cells per axis over the padded domain (instead of --spacing).",
)
@click.option(
    "--threshold",
    default="auto",
    metavar="T",
    help="Free-surface threshold on the summed density, eq. (11); 'auto' = half the "
    "bulk value of the run's frame 0, whatever frames are extracted (recorded "
    "in extraction.json) [default: auto].",
)
@click.option(
    "--format",
    "formats",
    default="obj,vtu",
    metavar="LIST",
    help="Comma list of obj, vtk (legacy binary), vtu (XML; indexed by "
    "interfaces.pvd) [default: obj,vtu].",
)
@click.option(
    "--vertices",
    type=click.Choice(["interpolate", "midpoint"]),
    default="interpolate",
    help="Where an edge vertex goes: where the two labels' densities cross, or the "
    "edge midpoint [default: interpolate].",
)
@click.option(
    "--relax",
    type=click.IntRange(min=0),
    default=3,
    metavar="N",
    help="Tangential relaxation iterations (triangle quality, shape kept) [default: 3].",
)
@click.option(
    "--smooth",
    type=click.IntRange(min=0),
    default=0,
    metavar="N",
    help="Taubin smoothing iterations on all interfaces at once [default: 0].",
)
@click.option(
    "--check",
    is_flag=True,
    help="Verify closedness and junction sharing of every frame; fail if broken.",
)
@click.option("--quality", is_flag=True, help="Print the smallest-angle distribution per frame.")
@click.option(
    "--max-memory",
    type=float,
    default=None,
    metavar="GB",
    help="Memory the extraction may use [default: 90% of what is available].",
)
@click.option(
    "--clean",
    is_flag=True,
    help="Remove mesh files of other frames from the output folder first (without "
    "it, such files are refused: the new interfaces.pvd would not list them).",
)
@click.option("-q", "--quiet", is_flag=True, help="No per-frame summary lines.")
@click.option(
    "--workers",
    type=int,
    default=None,
    metavar="N",
    help="Extract frames in parallel on a local Dask cluster of N worker processes "
    "(same meshes; needs mfsim[dask]).",
)
@click.option(
    "--scheduler",
    default=None,
    metavar="ADDRESS",
    help="Extract frames in parallel on a running Dask scheduler's workers (files on "
    "storage they all see).",
)
def extract_command(
    run_file,
    out_dir,
    frames,
    spacing,
    resolution,
    threshold,
    formats,
    vertices,
    relax,
    smooth,
    check,
    quality,
    max_memory,
    clean,
    quiet,
    workers=None,
    scheduler=None,
):
    """Extract the interface meshes between all fluids and empty space from RUN_FILE.

    One mesh per interface pair and frame, e.g. 0040_water-oil.obj, 0040_water-air.vtu, all
    sharing their junction vertices exactly; normals point from the first-named side to the
    second (fluids in file order, empty space last). Particles that left the simulation
    through an open side (/frames/active) are left out. OBJ files use materials.mtl (one
    material per fluid in its colour, one for empty space) and their first side's material.
    """

    from mfsim.extract.batch import extract_run

    extract_run(
        run_file,
        out_dir,
        frames=frames,
        spacing=spacing,
        resolution=resolution,
        threshold=threshold,
        formats=formats,
        vertices=vertices,
        relax=relax,
        smooth=smooth,
        check=check,
        quality=quality,
        max_memory=max_memory,
        clean=clean,
        workers=workers,
        scheduler=scheduler,
        log=status_log(quiet),
        warn=to_stderr,  # warnings even when quiet
    )
