"""Test-time views: the network run on flipped and transposed copies of its input, logits mapped back and averaged.

A nadir image has no preferred orientation (training already flips and rotates its crops), so each symmetry
of the square (the dihedral group D4: horizontal / vertical flips and the transpose) gives another valid
look at the same ground. Averaging the logits of several views removes part of the network's orientation
noise at the price of one forward pass per view:

- ``none``: the image as it is (1 pass, the default);
- ``flips``: identity, horizontal, vertical and both flips (4 passes; keeps the input's shape);
- ``d8``: the four flips of the image and of its transpose (8 passes).

The views are taken of the normalised input *after* padding it to the network's stride, so every view's
1/4-resolution logit grid maps back onto the original's exactly (a flip of an unpadded width that is not a
multiple of 4 would shift it by part of a logit pixel). Measured gains are in docs/inference.md (*Test-time views*).
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

View = tuple[bool, bool, bool]  # (transpose, flip rows, flip columns), applied in that order
_FLIPS: tuple[View, ...] = ((False, False, False), (False, False, True), (False, True, False), (False, True, True))
VIEW_SETS: dict[str, tuple[View, ...]] = {
    "none": _FLIPS[:1],
    "flips": _FLIPS,
    "d8": _FLIPS + tuple((True, v, h) for _, v, h in _FLIPS),
}
VIEW_NAMES = tuple(VIEW_SETS)


def view_count(views: str) -> int:
    """Forward passes per tile for the named view set."""
    return len(_view_set(views))


def _view_set(views: str) -> tuple[View, ...]:
    try:
        return VIEW_SETS[views]
    except KeyError:
        raise ValueError(f"unknown test-time views {views!r}; choose one of {', '.join(VIEW_NAMES)}") from None


def _apply(x: np.ndarray, view: View) -> np.ndarray:
    """The view of a (K, H, W) array (K channels or classes)."""
    transpose, rows, cols = view
    if transpose:
        x = x.transpose(0, 2, 1)
    if rows:
        x = x[:, ::-1]
    if cols:
        x = x[:, :, ::-1]
    return x


def _invert(x: np.ndarray, view: View) -> np.ndarray:
    """Undo :func:`_apply` (the flips first, then the transpose)."""
    transpose, rows, cols = view
    if cols:
        x = x[:, :, ::-1]
    if rows:
        x = x[:, ::-1]
    if transpose:
        x = x.transpose(0, 2, 1)
    return x


def averaged_logits(run: Callable[[np.ndarray], np.ndarray], chw: np.ndarray, views: str) -> np.ndarray:
    """Mean logits of ``run`` ((1, 3, H, W) -> (C, H/4, W/4)) over the named views of the padded input ``chw``."""
    view_set = _view_set(views)
    total: np.ndarray | None = None
    for view in view_set:
        out = _invert(run(np.ascontiguousarray(_apply(chw, view))[None]), view)
        total = np.array(out, dtype=np.float32) if total is None else np.add(total, out, out=total)
    assert total is not None
    return total if len(view_set) == 1 else total / np.float32(len(view_set))
