"""Running a scene: ``mfsim run``, ``mfsim resume``, ``mfsim validate`` (the checks of a run,
without running) and ``mfsim calibrate`` (stiffness and stable dt for a scene).

The work is done by :mod:`mfsim.driver` and :mod:`mfsim.validation.calibration`; these
commands parse options, pass them on and print what comes back.
"""

from __future__ import annotations

import click

from mfsim.cli.common import status_log


class _Threads(click.ParamType):
    """--threads: a positive integer, or auto."""

    name = "N|auto"

    def convert(self, value, param, ctx):
        if isinstance(value, int) or str(value).strip().lower() == "auto":
            return value if isinstance(value, int) else "auto"
        try:
            n = int(value)
        except ValueError:
            n = 0
        if n < 1:
            self.fail(f"{value!r} is not a positive integer or auto", param, ctx)
        return n


@click.command("run")
@click.argument("scene", type=click.Path(path_type=str))
@click.option(
    "-o",
    "--output",
    type=click.Path(path_type=str),
    default=None,
    help="Output HDF5 file (overrides [output] path).",
)
@click.option("--overwrite", is_flag=True, help="Replace the output file if it exists.")
@click.option(
    "--resume",
    is_flag=True,
    help="Continue the output file from its last checkpoint (the scene must be the "
    "one it was started with); start it if it does not exist.",
)
@click.option("-q", "--quiet", is_flag=True, help="No progress bar and no status lines.")
@click.option(
    "-v",
    "--verbose",
    is_flag=True,
    help="Also time every pass and report the split per step at the end.",
)
@click.option(
    "--threads",
    type=_Threads(),
    default=None,
    help="Threads for the parallel passes: N on every step, or auto: up to numba's count "
    "(all cores, or NUMBA_NUM_THREADS), fewer while other processes keep the cores busy "
    "(default: the scene's [simulation] threads, auto unless set); results do not depend "
    "on it.",
)
def run_command(
    scene: str,
    output: str | None,
    overwrite: bool,
    resume: bool,
    quiet: bool,
    verbose: bool,
    threads: int | str | None,
) -> None:
    """Run the TOML SCENE and store its frames in an HDF5 file.

    SIGINT (Ctrl-C) or SIGTERM finishes the current step, writes a checkpoint and exits with
    130 or 143; `mfsim resume OUT.h5` (or this command with --resume) continues the run.
    """
    from mfsim.config import load_scene
    from mfsim.driver import run_scene

    sc = load_scene(scene)
    run_scene(
        sc,
        output,
        overwrite=overwrite,
        resume=resume,
        progress=not quiet,
        log=status_log(quiet),
        scene_path=scene,
        verbose=verbose and not quiet,
        threads=_threads_option(threads),
    )


def _threads_option(threads: int | str | None) -> int | str | None:
    """--threads as run_scene takes it, with a one-line error past the thread limit numba
    was started with."""
    if threads is None or threads == "auto":
        return threads
    import numba

    from mfsim.errors import InputError

    if threads > numba.config.NUMBA_NUM_THREADS:
        raise InputError(
            f"--threads: {threads} is more than the {numba.config.NUMBA_NUM_THREADS} "
            "threads numba was started with (set NUMBA_NUM_THREADS)"
        )
    return threads


@click.command("resume")
@click.argument("output", type=click.Path(path_type=str))
@click.option("-q", "--quiet", is_flag=True, help="No progress bar and no status lines.")
def resume_command(output: str, quiet: bool) -> None:
    """Continue the run stored in OUTPUT (an mfsim run file) from its last checkpoint.

    Uses the scene stored in the file, so the continued frames equal those of an uninterrupted
    run bit for bit. A complete run is left as it is.
    """
    from mfsim.driver import resume_run

    resume_run(output, progress=not quiet, log=status_log(quiet))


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
    from mfsim.driver.checks import validation_report

    sc = load_scene(scene)
    for line in validation_report(sc, scene, output, overwrite=overwrite, resume=resume):
        click.echo(line)


@click.command("calibrate")
@click.argument("scene", type=click.Path(path_type=str))
@click.option(
    "--compression",
    "compression",
    default=None,
    metavar="FRACTION",
    help="Target compression of the scene's hydrostatic column (e.g. 0.03).",
)
@click.option(
    "--time",
    "t_end",
    default=None,
    metavar="T",
    help="Simulated time of each stability run (default: the scene's).",
)
@click.option("--no-dt", is_flag=True, help="Only the stiffness, no stable-dt bisection.")
@click.option(
    "--json",
    "json_path",
    default=None,
    type=click.Path(path_type=str),
    help="Also write every number to this JSON file.",
)
@click.option("-q", "--quiet", is_flag=True, help="No progress lines.")
def calibrate_command(
    scene: str,
    compression: str | None,
    t_end: str | None,
    no_dt: bool,
    json_path: str | None,
    quiet: bool,
) -> None:
    """Stiffness for a target compression of SCENE's hydrostatic column, and the largest
    stable dt of SCENE at that stiffness (bisection to 5 %).

    The column is the scene's heaviest fluid as deep as its deepest fluid; compression is
    the mean density excess of its bottom layer (h to 2h above the floor) over the at-rest
    lattice. DDR scales near_stiffness with stiffness.
    """
    from mfsim.validation.calibration import calibrate_scene_file, summary_lines, write_json

    out = calibrate_scene_file(
        scene,
        compression,
        t_end,
        find_dt=not no_dt,
        json_path=json_path,
        log=status_log(quiet),
    )
    for line in summary_lines(out):
        click.echo(line)
    if json_path is not None:
        write_json(json_path, out)
