"""The working scale of an image from its ground sampling distance (GSD): objects at training scale.

A model sees objects at the size its training images showed them. SDD was flown at 5-30 m, so a car
at 100 m covers a tenth of the pixels it had in training and a whole-image downscale shrinks it further.
With a known GSD (metres per pixel of the input image) the image is therefore scaled by::

    working_scale = gsd / reference_gsd

where ``reference_gsd`` (the model card's ``gsd.reference_cm_per_px``) is the GSD of a median training image
at the network input. The scaled image is run in one pass when it fits one working-size tile, else covered
by overlapping tiles (:mod:`app.ml.segmenter`). A budget caps the cost: at most ``max_upscale`` (upsampling
adds no detail) and ``max_tiles`` tiles; a capped plan says so, and its working GSD tells how far from the
reference it stayed. Without a GSD the image is fitted into the working box as before and the plan records
``status: unknown``. :func:`plan_scale` is pure arithmetic; the segmenter executes the plan.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass

from app.ml.processing import STRIDE, fit_scale
from app.ml.views import view_count

DEFAULT_MAX_TILES = 96
"""About 5 s of int8 network time on 2 AMD EPYC (AVX2) cores and ~130 MB of 1/4-resolution logits."""
DEFAULT_MAX_UPSCALE = 2.5


@dataclass(frozen=True)
class GsdRange:
    """What a model card says about ground scale (cm/px): ``reference`` at the network input; ``validated``:
    native image GSDs for which the scale-aware rule was measured (``bench/altitude.py``)."""

    reference_cm: float
    validated_cm: tuple[float, float]

    @classmethod
    def from_card_extra(cls, extra: dict) -> GsdRange | None:
        g = extra.get("gsd")
        if not g:
            return None
        lo, hi = g["validated_cm_per_px"]
        return cls(float(g["reference_cm_per_px"]), (float(lo), float(hi)))


@dataclass(frozen=True)
class Budget:
    max_tiles: int = DEFAULT_MAX_TILES
    max_upscale: float = DEFAULT_MAX_UPSCALE


@dataclass(frozen=True)
class ScalePlan:
    """How one image is run: ``policy`` (downscale or tile), the factor applied to it and what that means."""

    status: str  # "known" (scale-aware) | "unknown" (no GSD: fitted into the working box) | "fixed" (--policy)
    policy: str
    working_scale: float
    tiles: int
    gsd_cm: float | None = None  # input image, cm per pixel
    gsd_source: str | None = None
    working_gsd_cm: float | None = None  # what the network sees
    capped: str | None = None  # why the scale is not the reference one
    in_validated_range: bool | None = None
    note: str = ""
    views: str = "none"  # test-time views per tile (app.ml.views)

    @property
    def warning(self) -> bool:
        """Whether a reader should be warned: the scale is unknown, capped or outside the validated range."""
        return self.status == "unknown" or bool(self.capped) or self.in_validated_range is False

    def summary(self) -> str:
        """One line for people (viewer, reports), e.g. ``GSD 2 cm/px (flight) -> network at 3.5 cm/px ...``."""
        tiles = f"{self.tiles} tile{'' if self.tiles == 1 else 's'}"
        if self.views != "none":
            tiles += f" x {view_count(self.views)} views ({self.views})"
        if self.status == "unknown":
            return f"scale: unknown ({self.note}) · {tiles}"
        if self.status == "fixed":
            return f"scale: fixed {self.policy} x{self.working_scale:.3g} · {tiles}"
        text = (f"scale: GSD {self.gsd_cm:.3g} cm/px ({self.gsd_source}) → network at {self.working_gsd_cm:.3g} cm/px, "
                f"x{self.working_scale:.3g} · {tiles}")
        return f"{text} · {self.note}" if self.note else text

    def to_dict(self) -> dict:
        out = {k: (round(v, 4) if isinstance(v, float) else v) for k, v in asdict(self).items()}
        return out | {"warning": self.warning, "summary": self.summary()}


def tile_starts(length: int, tile: int, overlap: float) -> list[int]:
    """Start offsets of tiles of ``tile`` px covering ``length`` px with ``overlap`` (last one grid-aligned)."""
    if length <= tile:
        return [0]
    step = max(STRIDE, int(tile * (1 - overlap)) // STRIDE * STRIDE)
    starts = list(range(0, length - tile, step))
    # the last tile is aligned to the logit grid (a multiple of 4); it may run past the edge and is padded
    return starts + [-(-(length - tile) // 4) * 4]


def scaled_size(width: int, height: int, scale: float) -> tuple[int, int]:
    return max(1, round(width * scale)), max(1, round(height * scale))


def tile_box(width: int, height: int, input_w: int, input_h: int) -> tuple[int, int]:
    """Tile size for an image of (width, height): the working box in the image's orientation, no larger."""
    tw, th = (input_w, input_h) if width >= height else (input_h, input_w)
    return min(tw, width), min(th, height)


def tile_count(width: int, height: int, scale: float, input_w: int, input_h: int, overlap: float) -> int:
    w, h = scaled_size(width, height, scale)
    tw, th = tile_box(w, h, input_w, input_h)
    return len(tile_starts(w, tw, overlap)) * len(tile_starts(h, th, overlap))


def plan_scale(width: int, height: int, input_w: int, input_h: int, gsd_m: float | None,
               gsd_source: str | None, gsd_range: GsdRange | None, overlap: float = 0.25,
               budget: Budget = Budget()) -> ScalePlan:
    """The scale-aware plan for one image (see the module docstring); ``gsd_m`` in metres per pixel."""
    if gsd_m is not None and not (math.isfinite(gsd_m) and gsd_m > 0):
        raise ValueError(f"ground sampling distance must be a positive number of metres per pixel, got {gsd_m!r}")
    fit = fit_scale(width, height, input_w, input_h)
    if gsd_m is None or gsd_range is None:
        why = "no ground scale for this image" if gsd_m is None else "the model card has no GSD range"
        return ScalePlan("unknown", "downscale", fit, 1, gsd_m * 100 if gsd_m else None, gsd_source,
                         note=f"{why}: fitted into the working size, objects may not appear at training scale")
    gsd_cm = gsd_m * 100
    scale, capped = gsd_cm / gsd_range.reference_cm, None
    if scale > budget.max_upscale:
        scale, capped = budget.max_upscale, f"upscaling limited to {budget.max_upscale:g}x"
    if tile_count(width, height, scale, input_w, input_h, overlap) > budget.max_tiles:
        lo, hi = 0.0, scale  # largest scale within the tile budget (tile count grows with the scale)
        for _ in range(30):
            mid = (lo + hi) / 2
            lo, hi = (mid, hi) if tile_count(width, height, mid, input_w, input_h, overlap) <= budget.max_tiles \
                else (lo, mid)
        scale, capped = max(lo, fit), f"tile budget of {budget.max_tiles} tiles"
    tiles = tile_count(width, height, scale, input_w, input_h, overlap)
    lo_cm, hi_cm = gsd_range.validated_cm
    inside = lo_cm <= gsd_cm <= hi_cm
    working = gsd_cm / scale
    notes = []
    if capped:
        notes.append(f"{capped}: the network sees {working:.2g} cm/px instead of {gsd_range.reference_cm:.2g}")
    if not inside:
        notes.append(f"{gsd_cm:.2g} cm/px is outside the validated {lo_cm:.2g}-{hi_cm:.2g} cm/px")
    return ScalePlan("known", "tile", scale, tiles, gsd_cm, gsd_source, working, capped, inside, "; ".join(notes))


def fixed_plan(width: int, height: int, input_w: int, input_h: int, policy: str, tile_scale: float,
               overlap: float = 0.25) -> ScalePlan:
    """The plan of an explicitly chosen policy (``--policy downscale|tile``), whatever the GSD."""
    if policy == "downscale":
        return ScalePlan("fixed", "downscale", fit_scale(width, height, input_w, input_h), 1)
    return ScalePlan("fixed", "tile", tile_scale, tile_count(width, height, tile_scale, input_w, input_h, overlap))
