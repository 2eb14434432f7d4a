"""Landing-zone parameters: what a zone must satisfy and how zones are ranked (:class:`ZoneParams`,
:class:`ScoreWeights`), checked when made; :meth:`ZoneParams.resolve` turns their lengths into pixels for one
ground scale (:class:`ResolvedParams`). The rules they set, the centre grid and the score are described in
:mod:`app.risk.zones`, which searches with them.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, field

import numpy as np

from app.risk.scale import GroundScale
from app.risk.taxonomy import NUM_LEVELS

DEFAULT_BUFFER_FACTORS = {3: 1.0, 4: 2.0, 5: 4.0}
"""Default buffers as multiples of the zone radius (people get the widest)."""

DEFAULT_MAX_DOUBT = 0.2
"""A zone's pixels may have at most this calibrated probability of level >= k (chosen on val by
bench/discrimination.py, docs/discrimination.md)."""

SCORE_FORMULA = ("score = (w_risk*mean_level/max(k-1,1) + w_hazard*exp(-clearance/hazard_scale_px) "
                 "+ w_uncertain*uncertain_share + w_centre*centre_distance/(diagonal/2)) / sum(w); lower is better")


def check_number(name: str, value: object, *, minimum: float = 0.0, allow_none: bool = False,
                 strict: bool = False) -> float | None:
    """``value`` as a finite float >= ``minimum`` (> when ``strict``), or ValueError naming ``name``."""
    if value is None and allow_none:
        return None
    if isinstance(value, bool) or not isinstance(value, int | float | np.integer | np.floating):
        raise ValueError(f"{name} must be a number, got {value!r}")
    v = float(value)
    if not math.isfinite(v) or v < minimum or (strict and v == minimum):
        rel = ">" if strict else ">="
        raise ValueError(f"{name} must be a finite number {rel} {minimum:g}, got {value!r}")
    return v


def check_integer(name: str, value: object, lo: int, hi: int | None = None, *,
                  allow_none: bool = False) -> int | None:
    """``value`` as an int in ``lo..hi`` (no upper bound when ``hi`` is None), or ValueError naming ``name``."""
    if value is None and allow_none:
        return None
    if isinstance(value, bool) or not isinstance(value, int | np.integer):
        raise ValueError(f"{name} must be an integer, got {value!r}")
    v = int(value)
    if v < lo or (hi is not None and v > hi):
        span = f"in {lo}..{hi}" if hi is not None else f">= {lo}"
        raise ValueError(f"{name} must be {span}, got {v}")
    return v


def _buffers(name: str, value: object) -> dict[int, float] | None:
    if value is None:
        return None
    if not isinstance(value, Mapping):
        raise ValueError(f"{name} must be a mapping level -> distance, got {type(value).__name__}")
    out: dict[int, float] = {}
    for lv, dist in value.items():
        if isinstance(lv, str) and lv.strip().isdigit():  # JSON object keys
            lv = int(lv)
        lv = check_integer(f"{name} level", lv, 0, NUM_LEVELS - 1)
        out[lv] = check_number(f"{name}[{lv}]", dist)
    return out


@dataclass(frozen=True)
class ScoreWeights:
    """Weights of the score terms (the score in :mod:`app.risk.zones`); non-negative, finite."""

    risk: float = 1.0
    hazard: float = 1.0
    uncertain: float = 1.0
    centre: float = 0.25

    def __post_init__(self) -> None:
        for f in ("risk", "hazard", "uncertain", "centre"):
            object.__setattr__(self, f, check_number(f"weights.{f}", getattr(self, f)))

    def to_dict(self) -> dict:
        return {"risk": self.risk, "hazard": self.hazard, "uncertain": self.uncertain, "centre": self.centre}


@dataclass(frozen=True)
class ZoneParams:
    """What a landing zone must satisfy and how zones are ranked.

    * ``max_level`` (k, 1..6): zones contain no pixel of level >= k (default 2: only levels 0 and 1);
    * ``radius_m`` is used when a ground scale is known, else ``radius_px``; at least one is required;
    * ``buffers_m`` (with a scale) or ``buffers_px``: level -> clearance around pixels of that level and up;
      when neither applies, :data:`DEFAULT_BUFFER_FACTORS` times the radius;
    * ``top_n`` zones at most; ``min_separation_px`` between centres (default 2 * radius);
    * ``border_forbidden``: the disc must lie inside the image;
    * ``confidence_threshold``: pixels below it are *uncertain* (confidence in 0..1; uint8 maps are / 255);
    * ``max_doubt``: with a doubt map (the calibrated ``P(level >= k)``, :func:`app.risk.zones.find_zones`), a
      disc holds only pixels whose doubt is at most this: ground that is *confidently* safe (None: not checked;
      the product passes no doubt map under the argmax rule, which ignores the probabilities);
    * ``hazard_scale_px``: decay length of the hazard term (default in :mod:`app.risk.zones`);
    * ``stride`` (px) of the centre grid, or None for ``ceil(sqrt(H*W / max_candidates))``.
    """

    max_level: int = 2
    radius_px: float | None = None
    radius_m: float | None = None
    buffers_px: Mapping[int, float] | None = None
    buffers_m: Mapping[int, float] | None = None
    top_n: int = 5
    min_separation_px: float | None = None
    border_forbidden: bool = True
    confidence_threshold: float = 0.5
    max_doubt: float | None = DEFAULT_MAX_DOUBT
    weights: ScoreWeights = field(default_factory=ScoreWeights)
    hazard_scale_px: float | None = None
    stride: int | None = None
    max_candidates: int = 250_000

    def __post_init__(self) -> None:
        s = object.__setattr__
        s(self, "max_level", check_integer("max_level", self.max_level, 1, NUM_LEVELS))
        s(self, "radius_px", check_number("radius_px", self.radius_px, allow_none=True))
        s(self, "radius_m", check_number("radius_m", self.radius_m, allow_none=True))
        if self.radius_px is None and self.radius_m is None:
            raise ValueError("give radius_px and/or radius_m (radius_m is used when a ground scale is known)")
        s(self, "buffers_px", _buffers("buffers_px", self.buffers_px))
        s(self, "buffers_m", _buffers("buffers_m", self.buffers_m))
        s(self, "top_n", check_integer("top_n", self.top_n, 0))
        s(self, "min_separation_px", check_number("min_separation_px", self.min_separation_px, allow_none=True))
        if not isinstance(self.border_forbidden, bool):
            raise ValueError(f"border_forbidden must be true or false, got {self.border_forbidden!r}")
        thr = check_number("confidence_threshold", self.confidence_threshold)
        if thr > 1:
            raise ValueError(f"confidence_threshold must be in 0..1, got {thr:g}")
        s(self, "confidence_threshold", thr)
        doubt = check_number("max_doubt", self.max_doubt, allow_none=True)
        if doubt is not None and doubt > 1:
            raise ValueError(f"max_doubt must be in 0..1, got {doubt:g}")
        s(self, "max_doubt", doubt)
        if isinstance(self.weights, Mapping):
            unknown = set(self.weights) - {"risk", "hazard", "uncertain", "centre"}
            if unknown:
                raise ValueError(f"unknown score weights: {', '.join(sorted(map(str, unknown)))}")
            s(self, "weights", ScoreWeights(**self.weights))
        elif not isinstance(self.weights, ScoreWeights):
            raise ValueError(f"weights must be ScoreWeights or a mapping, got {type(self.weights).__name__}")
        s(self, "hazard_scale_px",
          check_number("hazard_scale_px", self.hazard_scale_px, allow_none=True, strict=True))
        s(self, "stride", check_integer("stride", self.stride, 1, allow_none=True))
        s(self, "max_candidates", check_integer("max_candidates", self.max_candidates, 1))

    def resolve(self, scale: GroundScale | None = None) -> ResolvedParams:
        """All lengths in pixels for ``scale`` (ValueError when only metres are given and there is no scale)."""
        if scale is not None and not isinstance(scale, GroundScale):
            raise ValueError(f"scale must be a GroundScale or None, got {type(scale).__name__}")
        if scale is not None and self.radius_m is not None:
            radius = scale.to_pixels(self.radius_m)
        elif self.radius_px is not None:
            radius = self.radius_px
        else:
            raise ValueError("radius_m needs a ground scale (altitude and camera); give radius_px as a fallback")
        if scale is not None and self.buffers_m is not None:
            buffers, source = {lv: scale.to_pixels(m) for lv, m in self.buffers_m.items()}, "buffers_m"
        elif self.buffers_px is not None:
            buffers, source = dict(self.buffers_px), "buffers_px"
        else:
            buffers, source = {lv: f * radius for lv, f in DEFAULT_BUFFER_FACTORS.items()}, "default multiples"
        sep = 2 * radius if self.min_separation_px is None else self.min_separation_px
        return ResolvedParams(self, float(radius), dict(sorted(buffers.items())), source, float(sep), scale)


@dataclass(frozen=True)
class ResolvedParams:
    """``params`` with every length in pixels for one ground ``scale`` (made by :meth:`ZoneParams.resolve`)."""

    params: ZoneParams
    radius_px: float
    buffers_px: dict[int, float]
    buffers_source: str
    min_separation_px: float
    scale: GroundScale | None

    def stride_for(self, shape: tuple[int, int]) -> int:
        """Stride (px) of the centre grid on an image of ``shape`` (H, W)."""
        if self.params.stride is not None:
            return self.params.stride
        return max(1, math.ceil(math.sqrt(shape[0] * shape[1] / self.params.max_candidates)))
