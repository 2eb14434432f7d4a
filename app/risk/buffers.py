"""Safety buffers: the paper's dilation of high-risk areas, in metres where the ground scale is known.

A buffer grows every pixel of a level by a disc (``app.risk.maps.buffer_levels``): a person seen at the edge
of a mask, or a half-segmented car, still keeps the drone away by a physical distance. The default grows
level 5 (people) by 2 m and level 4 (very high: vehicles, animals) by 1 m; without a ground scale it falls
back to pixel radii (of the full-resolution image) and says so. Buffers are applied after the decision rule,
wherever a risk map is shown or used: viewer layers and shares, landing-zone search and reports.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

from app.risk.taxonomy import LEVELS

BufferName = Literal["default", "none"]


@dataclass(frozen=True)
class SafetyBuffers:
    """Per level: a radius in metres (with a ground scale) and in full-resolution pixels (without one)."""

    name: str
    metres: dict[int, float]
    fallback_px: dict[int, float]

    def radii_px(self, metres_per_pixel: float | None) -> dict[int, float]:
        """Disc radius per level in full-resolution pixels of an image with this scale (None: unknown)."""
        if metres_per_pixel:
            return {lv: m / metres_per_pixel for lv, m in self.metres.items() if m > 0}
        return {lv: px for lv, px in self.fallback_px.items() if px > 0}

    def area_px(self, m2: float, metres_per_pixel: float | None) -> float:
        """A ground area (m²) in full-resolution pixels of an image with this scale; without one (None), at the
        scale the people buffer's pixel fallback implies (2 m = 16 px: 12.5 cm/px)."""
        mpp = metres_per_pixel or DEFAULT.metres[5] / DEFAULT.fallback_px[5]
        return m2 / mpp ** 2

    def describe(self, metres_per_pixel: float | None) -> str:
        if not self.metres and not self.fallback_px:
            return "no safety buffers"
        radii = self.radii_px(metres_per_pixel)
        if metres_per_pixel:
            parts = [f"{LEVELS[lv].name} {self.metres[lv]:g} m ({radii[lv]:.0f} px)"
                     for lv in sorted(radii, reverse=True)]
            return "safety buffers: " + ", ".join(parts)
        parts = [f"{LEVELS[lv].name} {radii[lv]:g} px" for lv in sorted(radii, reverse=True)]
        return "safety buffers (no ground scale, in pixels): " + ", ".join(parts)

    def to_dict(self, metres_per_pixel: float | None) -> dict:
        return {"name": self.name, "metres": {str(k): v for k, v in self.metres.items()},
                "fallback_px": {str(k): v for k, v in self.fallback_px.items()},
                "radii_px": {str(k): round(v, 2) for k, v in self.radii_px(metres_per_pixel).items()},
                "summary": self.describe(metres_per_pixel)}


DEFAULT = SafetyBuffers("default", {5: 2.0, 4: 1.0}, {5: 16.0, 4: 8.0})
NONE = SafetyBuffers("none", {}, {})


def buffers_by_name(name: BufferName) -> SafetyBuffers:
    return {"default": DEFAULT, "none": NONE}[name]
