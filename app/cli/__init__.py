"""The ``groundrisk`` command line, one module per command group, each declaring its subcommands' options beside
their handlers (:class:`app.cli.common.CommandGroup`): :mod:`~app.cli.server` (serve, worker, audit, db),
:mod:`~app.cli.inference` (predict, evaluate), :mod:`~app.cli.model` (train, export, calibrate, quantize,
retrain), :mod:`~app.cli.accounts` (user, token), :mod:`~app.cli.records` (report, backup, restore,
export-labels).

One error path, :func:`main`: an expected failure (an :class:`app.errors.DomainError`: a command's own
:class:`~app.cli.common.CommandError`, a service's refusal, a bad setting, model, risk table, decision rule,
image, video or backup; or a file that cannot be read) prints one line,
``groundrisk: error: <message>``, and exits with 2; a database that cannot be reached exits with 1; anything
else is a bug and shows its traceback. Heavy imports (torch, the web stack) happen inside the handler that
needs them.
"""

from __future__ import annotations

import argparse

from app.cli import accounts, geo, inference, model, records, server
from app.cli.common import EXIT_INPUT_ERROR, print_error
from app.errors import DomainError

GROUPS = (server.commands, inference.commands, geo.commands, model.commands, accounts.commands, records.commands)


def build_parser() -> argparse.ArgumentParser:
    names = ", ".join(c.name for group in GROUPS for c in group.commands)
    parser = argparse.ArgumentParser(prog="groundrisk", description=f"The groundrisk command line: {names}.")
    sub = parser.add_subparsers(dest="command", required=True)
    for group in GROUPS:
        group.add_to(sub)
    return parser


def _failure(exc: Exception) -> tuple[str, int] | None:
    """(one-line message, exit code) of an expected failure; None for anything else."""
    from sqlalchemy.exc import OperationalError

    if isinstance(exc, DomainError):
        return str(exc), EXIT_INPUT_ERROR
    if isinstance(exc, OSError) and exc.filename is not None:  # a missing or unreadable input file
        return f"{exc.filename}: {exc.strerror}", EXIT_INPUT_ERROR
    if isinstance(exc, OperationalError):  # e.g. no such database, the server is down, the login is refused
        return f"database: {str(exc.orig).strip()}", 1
    return None


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    try:
        return args.func(args)
    except KeyboardInterrupt:
        return 130
    except Exception as exc:
        failure = _failure(exc)
        if failure is None:
            raise
        message, code = failure
        print_error(message)
        return code
