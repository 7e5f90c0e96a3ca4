"""``mfsim sweep sweep.toml``: a parameter sweep, each variant one Dask task (docs/sweeps.md).

The work is :mod:`mfsim.sweep`; this command checks the Dask set-up and passes the options on.
"""

from __future__ import annotations

import click

from mfsim.cli.common import status_log


@click.command("sweep")
@click.argument("sweep_file", type=click.Path(dir_okay=False, path_type=str))
@click.option(
    "--scheduler",
    default=None,
    metavar="ADDRESS",
    help="A running Dask scheduler (e.g. tcp://head:8786) [default: a local cluster "
    "sized to this machine].",
)
@click.option(
    "--workers",
    type=int,
    default=None,
    metavar="N",
    help="Worker processes of the local cluster [default: the cores, at most one per variant].",
)
@click.option(
    "--threads-per-worker",
    type=int,
    default=None,
    metavar="T",
    help="Numba threads each variant runs on [default: the cores shared among the "
    "workers]; workers x T may not exceed the cores.",
)
@click.option(
    "--overwrite", is_flag=True, help="Start every variant over, replacing its frame file."
)
@click.option("-q", "--quiet", is_flag=True, help="No progress bar and no status lines.")
def sweep_command(
    sweep_file: str,
    scheduler: str | None,
    workers: int | None,
    threads_per_worker: int | None,
    overwrite: bool,
    quiet: bool,
) -> None:
    """Run every combination of the [parameters] of SWEEP_FILE on a base scene.

    Every variant is checked before anything runs. Each runs as `mfsim run` would, into
    [output] dir/<parameters>.h5; summary.csv and summary.json list parameters, status,
    particle-steps per second and the chosen measures. Running the same command again skips
    finished variants and resumes interrupted ones from their checkpoints. Ctrl-C stops the
    running variants after their current step, with checkpoints written (exit code 130).
    """
    from mfsim.sweep.cluster import local_shape, machine_cores, require_dask
    from mfsim.sweep.run import run_sweep
    from mfsim.sweep.spec import load_sweep

    require_dask()
    if scheduler is None:  # bad sizes fail before the variants are read
        local_shape(machine_cores(), None, workers, threads_per_worker)
    sweep = load_sweep(sweep_file)
    run_sweep(
        sweep,
        scheduler=scheduler,
        workers=workers,
        threads_per_worker=threads_per_worker,
        overwrite=overwrite,
        progress=not quiet,
        log=status_log(quiet),
    )
