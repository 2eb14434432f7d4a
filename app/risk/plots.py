"""Metric plots as PNG files (matplotlib, Agg backend): confusion matrices and per-class IoU bars."""

from __future__ import annotations

from pathlib import Path

import numpy as np


def _plt():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def plot_confusion(confusion: np.ndarray, names: list[str], path: str | Path, title: str) -> Path:
    """Row-normalised confusion matrix (each true class sums to 1) with the shares printed in cells."""
    plt = _plt()
    cm = np.asarray(confusion, dtype=np.float64)
    rows = cm.sum(axis=1, keepdims=True)
    norm = np.divide(cm, rows, out=np.zeros_like(cm), where=rows > 0)
    n = len(names)
    size = max(4.5, 0.42 * n + 2)
    fig, ax = plt.subplots(figsize=(size, size * 0.9))
    im = ax.imshow(norm, cmap="Blues", vmin=0, vmax=1)
    ax.set_xticks(range(n), names, rotation=60 if n > 8 else 30, ha="right", fontsize=8)
    ax.set_yticks(range(n), names, fontsize=8)
    ax.set_xlabel("predicted")
    ax.set_ylabel("true")
    ax.set_title(title)
    if n <= 12:
        for i in range(n):
            for j in range(n):
                ax.text(j, i, f"{norm[i, j]:.2f}", ha="center", va="center", fontsize=8,
                        color="white" if norm[i, j] > 0.5 else "black")
    fig.colorbar(im, ax=ax, fraction=0.046)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return Path(path)


def plot_iou_bars(per_class_iou: list[float | None], names: list[str], path: str | Path, title: str,
                  colors: list[tuple[int, int, int]] | None = None) -> Path:
    """Horizontal bars of per-class IoU; classes without a value (absent) are marked 'n/a'."""
    plt = _plt()
    vals = [v if v is not None else 0.0 for v in per_class_iou]
    fig, ax = plt.subplots(figsize=(6, 0.28 * len(names) + 1.2))
    col = [tuple(c / 255 for c in rgb) for rgb in colors] if colors else None
    ax.barh(range(len(names)), vals, color=col, edgecolor="black", linewidth=0.4)
    for i, v in enumerate(per_class_iou):
        ax.text((v or 0) + 0.01, i, "n/a" if v is None else f"{v:.2f}", va="center", fontsize=7)
    ax.set_yticks(range(len(names)), names, fontsize=8)
    ax.invert_yaxis()
    ax.set_xlim(0, 1.1)
    ax.set_xlabel("IoU")
    ax.set_title(title)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return Path(path)
