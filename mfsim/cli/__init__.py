"""The ``mfsim`` command line: ``mfsim run scene.toml``, ``mfsim resume out.h5``,
``mfsim extract out.h5``, ...: the only place mfsim uses click.

Each command parses its options and calls plain functions of the stage packages (config,
driver, io, extract, sweep, validation), which raise :class:`mfsim.errors.MfsimError` for
errors meant for the user. The ``mfsim`` group (:class:`~mfsim.cli.common.MfsimGroup`) turns
those into one line on stderr and the error's exit code (2 for bad input, 3 for a numerical
blow-up); a run stopped by SIGINT or SIGTERM writes a checkpoint and exits with 130 or 143
(128 + the signal number).

* :mod:`~mfsim.cli.run`      run, resume, validate, calibrate
* :mod:`~mfsim.cli.files`    info, preview, xdmf, schema
* :mod:`~mfsim.cli.extract`  extract
* :mod:`~mfsim.cli.sweep`    sweep
* :mod:`~mfsim.cli.common`   the error handling and status lines they share
"""

from __future__ import annotations

import click

from mfsim import __version__
from mfsim.cli.common import MfsimGroup
from mfsim.cli.extract import extract_command
from mfsim.cli.files import info_command, preview_command, schema_command, xdmf_command
from mfsim.cli.run import calibrate_command, resume_command, run_command, validate_command
from mfsim.cli.sweep import sweep_command


@click.group(cls=MfsimGroup, context_settings={"help_option_names": ["-h", "--help"]})
@click.version_option(__version__, prog_name="mfsim")
def main() -> None:
    """mfsim: stable multi-fluid particle simulation and consistent interface meshes."""


for _cmd in (
    run_command,
    resume_command,
    validate_command,
    calibrate_command,
    info_command,
    schema_command,
    preview_command,
    xdmf_command,
    extract_command,
    sweep_command,
):
    main.add_command(_cmd)
