"""What every bench script does with its result: the JSON file and the plot, each only where asked for."""

from __future__ import annotations

import json
from collections.abc import Callable
from pathlib import Path


def save(result: dict, json_path: str | None, plot_path: str | None = None,
         plot: Callable[[dict, Path], object] | None = None) -> None:
    """``result`` as indented JSON at ``json_path`` and ``plot(result, path)`` at ``plot_path`` (each where
    given; parent folders are made)."""
    for target in filter(None, (json_path, plot_path if plot else None)):
        Path(target).parent.mkdir(parents=True, exist_ok=True)
    if json_path:
        Path(json_path).write_text(json.dumps(result, indent=1) + "\n")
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
