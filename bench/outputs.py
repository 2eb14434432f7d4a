"""What every bench script does with its result: the JSON file (which starts with the command that made it)
and the plot, each only where asked for."""

from __future__ import annotations

import json
import shlex
import sys
from collections.abc import Callable
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent


def command_line(script: str, argv: list[str] | None) -> str:
    """How the result was made: ``python bench/NAME.py ARGS`` (``argv``: the arguments ``main`` was given, or
    the process's own when None), so a figure in the docs can be rerun from its JSON."""
    path = Path(script).resolve()
    shown = path.relative_to(ROOT) if path.is_relative_to(ROOT) else path
    return shlex.join(["python", str(shown), *(sys.argv[1:] if argv is None else argv)])


def save(result: dict, json_path: str | None, plot_path: str | None = None,
         plot: Callable[[dict, Path], object] | None = None, command: str | None = None) -> None:
    """``result`` as indented JSON at ``json_path`` (with ``command`` first, where given: :func:`command_line`)
    and ``plot(result, path)`` at ``plot_path`` (each where given; parent folders are made)."""
    for target in filter(None, (json_path, plot_path if plot else None)):
        Path(target).parent.mkdir(parents=True, exist_ok=True)
    if json_path:
        record = {"command": command, **result} if command else result
        Path(json_path).write_text(json.dumps(record, indent=1) + "\n")
    if plot_path and plot:
        plot(result, Path(plot_path))


def save_figure(fig, path: Path) -> Path:
    """Lay out, write (110 dpi, parent folders made) and close a bench's matplotlib figure; returns ``path``."""
    from app.risk.plots import pyplot

    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    pyplot().close(fig)
    return path
