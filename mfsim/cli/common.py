"""What every ``mfsim`` command shares: errors become one line on stderr and an exit code, and
status lines go to stderr."""

from __future__ import annotations

import re
import sys
from typing import Callable

import click

from mfsim.errors import MfsimError


class MfsimGroup(click.Group):
    """A click group that turns MfsimError into a one-line message and its exit code (2 for
    bad input, 3 for a blow-up, 128 + the signal number for an interrupted run), a bad option
    into one line with click's exit code 2, and Ctrl-C into "interrupted" and 130."""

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


def to_stderr(msg: str) -> None:
    """One status or warning line on stderr (stdout is for what a command reports)."""
    click.echo(msg, err=True)


def status_log(quiet: bool) -> Callable[[str], None] | None:
    """The ``log`` a command passes on: None with ``-q``, else :func:`to_stderr`."""
    return None if quiet else to_stderr
