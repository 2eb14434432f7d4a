"""Metric plots as PNG files (matplotlib, Agg backend): confusion matrices and per-class IoU bars."""

from __future__ import annotations

from pathlib import Path

import numpy as np


def pyplot():
    """matplotlib.pyplot on the Agg backend (no display; imported on first use)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def _save(plt, fig, path: str | Path) -> Path:
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return Path(path)


def _finish(plt, fig, ax, title: str, path: str | Path) -> Path:
    """Title, legend and grid of a line plot, then :func:`_save`."""
    ax.set_title(title, fontsize=9)
    ax.legend(fontsize=8)
    ax.grid(alpha=0.3)
    return _save(plt, fig, path)


def plot_confusion(confusion: np.ndarray, names: list[str], path: str | Path, title: str) -> Path:
    """Row-normalised confusion matrix (each true class sums to 1) with the shares printed in cells."""
    plt = pyplot()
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
    return _save(plt, fig, path)


def plot_iou_bars(per_class_iou: list[float | None], names: list[str], path: str | Path, title: str,
                  colors: list[tuple[int, int, int]] | None = None) -> Path:
    """Horizontal bars of per-class IoU; classes without a value (absent) are marked 'n/a'."""
    plt = pyplot()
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
    return _save(plt, fig, path)


def plot_decision_curve(rows: list[dict], path: str | Path, title: str, chosen: dict | None = None) -> Path:
    """Safety against cost of the decision-rule sweep: level-4/5 (and people) called safe vs risk accuracy."""
    plt = pyplot()
    fig, ax = plt.subplots(figsize=(6, 4))
    acc = [100 * r["risk_acc"] for r in rows]
    ax.plot(acc, [100 * r["high_risk_called_safe"] for r in rows], "o-", label="level 4/5 called level <= 1")
    ax.plot(acc, [100 * (r["people_called_safe"] or 0) for r in rows], "s--", label="people called level <= 1")
    for r, x in zip(rows, acc):
        t = r["rule"]["thresholds"].get("5")
        ax.annotate("argmax" if t is None else f"t={t:g}", (x, 100 * r["high_risk_called_safe"]), fontsize=7,
                    textcoords="offset points", xytext=(3, 4))
    if chosen is not None:
        ax.plot([100 * chosen["risk_acc"]], [100 * chosen["high_risk_called_safe"]], "r*", ms=14, label="shipped rule")
    ax.axhline(1.0, color="grey", lw=0.8, ls=":")
    ax.set_xlabel("risk pixel accuracy (%)")
    ax.set_ylabel("true pixels called safe (%)")
    return _finish(plt, fig, ax, title, path)


def plot_reliability(before: dict, after: dict, path: str | Path, title: str) -> Path:
    """Reliability diagram: per-bin accuracy against confidence before and after temperature scaling."""
    plt = pyplot()
    fig, ax = plt.subplots(figsize=(4.5, 4.5))
    ax.plot([0, 1], [0, 1], color="grey", lw=0.8, ls=":")
    for cal, style, name in ((before, "o--", "before"), (after, "s-", "after")):
        pts = [(b["confidence"], b["accuracy"]) for b in cal["bins"] if b["count"]]
        ax.plot(*zip(*pts), style, label=f"{name} (ECE {cal['ece']:.3f})")
    ax.set_xlabel("confidence (top-1 probability)")
    ax.set_ylabel("accuracy")
    ax.set_xlim(0, 1)
    ax.set_ylim(0, 1)
    return _finish(plt, fig, ax, title, path)
