"""What the command groups share: how a subcommand is declared (:class:`CommandGroup`, :func:`opt`), the error a
command raises for an expected failure (:class:`CommandError`), progress lines, JSON inputs and the database."""

from __future__ import annotations

import argparse
import json
import sys
from collections.abc import Callable
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path

from app.errors import DomainError

EXIT_INPUT_ERROR = 2

Option = Callable[[argparse.ArgumentParser], object]
"""Adds one option (or a group of them) to a subcommand's parser."""

Handler = Callable[[argparse.Namespace], int]


class CommandError(DomainError):
    """An expected failure of a command (a bad value, a missing input, a refused operation): ``main`` prints
    its message as one line and exits with :data:`EXIT_INPUT_ERROR`."""


def print_error(message: str) -> None:
    print(f"groundrisk: error: {message}", file=sys.stderr)


def opt(*flags: str, **kwargs) -> Option:
    """One ``add_argument(*flags, **kwargs)`` of a subcommand, made when the parser is built."""
    return lambda parser: parser.add_argument(*flags, **kwargs)


DATA_DIR = opt("--data-dir")


@dataclass(frozen=True)
class Command:
    name: str
    handler: Handler
    help: str
    options: tuple[Option, ...]
    parser_kwargs: dict


class CommandGroup:
    """The subcommands of one module, in the order they are declared::

        commands = CommandGroup()

        @commands.command("db", "database maintenance", opt("action", choices=("upgrade",)), DATA_DIR)
        def cmd_db(args) -> int: ...
    """

    def __init__(self) -> None:
        self.commands: list[Command] = []

    def command(self, name: str, help: str, *options: Option, **parser_kwargs) -> Callable[[Handler], Handler]:
        """Declare subcommand ``name`` with its ``options`` (``parser_kwargs`` go to ``add_parser``)."""

        def declare(handler: Handler) -> Handler:
            self.commands.append(Command(name, handler, help, options, parser_kwargs))
            return handler

        return declare

    def add_to(self, sub: argparse._SubParsersAction) -> None:
        for c in self.commands:
            parser = sub.add_parser(c.name, help=c.help, **c.parser_kwargs)
            for add in c.options:
                add(parser)
            parser.set_defaults(func=c.handler)


def progress(i: int, n: int, name: str, error: str | None, extra: str = "") -> None:
    """One line per input file on stderr: ``[i/n] NAME ok ...`` or ``[i/n] NAME error: ...``."""
    status = f"error: {error}" if error else extra
    print(f"[{i}/{n}] {name} {status}".rstrip(), file=sys.stderr, flush=True)


def read_json(path: str | Path):
    """The JSON in ``path``; a file that is not JSON is a :class:`CommandError` naming it."""
    try:
        return json.loads(Path(path).read_text())
    except json.JSONDecodeError as exc:
        raise CommandError(f"{path}: not JSON ({exc})") from exc


@contextmanager
def db_session(args, **overrides):
    """(session, settings) on the migrated database of ``--data-dir``/``$GROUNDRISK_*`` (settings ``overrides``
    from other flags)."""
    from app.config import Settings
    from app.db import make_engine, make_session_factory, upgrade
    from app.services import audit

    settings = Settings.from_env(data_dir=args.data_dir, **overrides)
    upgrade(settings.database_url, files_dir=settings.files_dir)
    engine = make_engine(settings.database_url)
    try:
        factory = make_session_factory(engine)
        audit.key_sessions(factory, settings.data_dir)
        with factory() as session:
            yield session, settings
    finally:
        engine.dispose()
