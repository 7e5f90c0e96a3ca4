"""The ``mfsim`` command line: ``mfsim run scene.toml``, ``mfsim resume out.h5``,
``mfsim extract out.h5``.

Errors meant for the user (:class:`mfsim.errors.MfsimError`) become one line on stderr and the
error's exit code (2 for bad input, 3 for a numerical blow-up); a run stopped by SIGINT or
SIGTERM writes a checkpoint and exits with 130 or 143 (128 + the signal number).
"""

from __future__ import annotations

import re
import sys

import click

from mfsim import __version__
from mfsim.errors import MfsimError


class _Group(click.Group):
    """A click group that turns MfsimError into a one-line message and its exit code."""

    def invoke(self, ctx: click.Context):
        try:
            return super().invoke(ctx)
        except click.UsageError as exc:
            # a bad option of a command (parsed here, in the group): one line, not click's
            # usage block
            where = f"mfsim {exc.ctx.info_name}" if exc.ctx is not None else "mfsim"
            msg = re.sub(r"'([^'\n]*)'", r'"\1"', exc.format_message()).replace("\n", " ")
            click.echo(f"error: {where}: {msg} (see {where} --help)", err=True)
            sys.exit(exc.exit_code)
        except MfsimError as exc:
            prefix = "" if getattr(exc, "signum", None) else "error: "  # interrupts: no "error:"
            click.echo(f"{prefix}{exc}", err=True)
            sys.exit(exc.exit_code)
        except KeyboardInterrupt:
            click.echo("interrupted", err=True)
            sys.exit(130)


@click.group(cls=_Group, context_settings={"help_option_names": ["-h", "--help"]})
@click.version_option(__version__, prog_name="mfsim")
def main() -> None:
    """mfsim: stable multi-fluid particle simulation and consistent interface meshes."""


@main.command("run")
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
    type=click.IntRange(min=1),
    default=None,
    help="Threads for the parallel passes (default: all cores, or NUMBA_NUM_THREADS); "
    "results do not depend on it.",
)
def run_command(
    scene: str,
    output: str | None,
    overwrite: bool,
    resume: bool,
    quiet: bool,
    verbose: bool,
    threads: int | None,
) -> None:
    """Run the TOML SCENE and store its frames in an HDF5 file.

    SIGINT (Ctrl-C) or SIGTERM finishes the current step, writes a checkpoint and exits with
    130 or 143; `mfsim resume OUT.h5` (or this command with --resume) continues the run.
    """
    from mfsim.config import load_scene
    from mfsim.driver import run_scene

    sc = load_scene(scene)
    _set_threads(threads)
    log = None if quiet else (lambda msg: click.echo(msg, err=True))
    run_scene(
        sc,
        output,
        overwrite=overwrite,
        resume=resume,
        progress=not quiet,
        log=log,
        scene_path=scene,
        verbose=verbose and not quiet,
    )


def _set_threads(threads: int | None) -> None:
    """numba.set_num_threads, with a one-line error past the machine's thread limit."""
    if threads is None:
        return
    import numba

    from mfsim.errors import InputError

    if threads > numba.config.NUMBA_NUM_THREADS:
        raise InputError(
            f"--threads: {threads} is more than the {numba.config.NUMBA_NUM_THREADS} "
            "threads numba was started with (set NUMBA_NUM_THREADS)"
        )
    numba.set_num_threads(threads)


@main.command("resume")
@click.argument("output", type=click.Path(path_type=str))
@click.option("-q", "--quiet", is_flag=True, help="No progress bar and no status lines.")
def resume_command(output: str, quiet: bool) -> None:
    """Continue the run stored in OUTPUT (an mfsim run file) from its last checkpoint.

    Uses the scene stored in the file, so the continued frames equal those of an uninterrupted
    run bit for bit. A complete run is left as it is.
    """
    from mfsim.driver import resume_run

    log = None if quiet else (lambda msg: click.echo(msg, err=True))
    resume_run(output, progress=not quiet, log=log)


from mfsim.commands import (  # noqa: E402
    info_command,
    preview_command,
    schema_command,
    validate_command,
)
from mfsim.extract.cli import extract  # noqa: E402
from mfsim.io.xdmf import xdmf_command  # noqa: E402
from mfsim.sweep.cli import sweep_command  # noqa: E402
from mfsim.validation.calibration import calibrate_command  # noqa: E402

main.add_command(extract)
main.add_command(sweep_command)
main.add_command(xdmf_command)
main.add_command(calibrate_command)
for _cmd in (validate_command, info_command, schema_command, preview_command):
    main.add_command(_cmd)


if __name__ == "__main__":  # pragma: no cover
    main()
