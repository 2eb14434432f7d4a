"""Carrying a label (a corrected class mask) from one video frame to another through the homography between them.

The two frames are registered with :func:`app.video.memory.align`, the risk memory's own registration (ORB
features, Lowe ratio test, RANSAC, refusal of implausible fits: flips, strong scale changes, extreme
perspective); the label is warped with that homography, nearest neighbour so class ids stay ids, and every
target pixel that maps from outside the source frame stays unlabelled (255, like the source's own 255s).

A label is carried only where the alignment is good enough for pixel-exact data an annotator is asked to
accept: at least :data:`MIN_INLIERS` RANSAC inliers (twice the risk memory's 15, which only decides whether
to keep remembering risk) and at least :data:`MIN_INLIER_SHARE` of the ratio-test matches being inliers
(random matches, as on noise or a cut, rarely agree on one homography). Neighbouring sampled frames of a
nadir flight have hundreds to thousands of inliers (the 1080p test video 1000-1700 at 0.6 s apart, a
160x120 synthetic clip 60-200) with 70-99 % of the matches inliers; a noise frame, a cut or a featureless
view has none. No database here: :func:`app.services.video.frames.propagate` picks the frames and stores the result.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from app.risk.taxonomy import IGNORE_INDEX
from app.video.memory import FEATURE_WIDTH, align

MIN_INLIERS = 30
MIN_INLIER_SHARE = 0.5


@dataclass(frozen=True)
class Carried:
    """A label carried onto a target frame (``label``), or ``None`` with the ``reason`` it was not."""

    label: np.ndarray | None  # (H, W) uint8 class ids on the target frame, 255 where the source does not reach
    inliers: int
    matches: int
    homography: np.ndarray | None  # source pixels -> target pixels
    reason: str | None = None
    coverage: float = 0.0  # share of target pixels given a class id

    def facts(self) -> dict:
        """JSON-able alignment facts (inliers, matches, coverage)."""
        return {"inliers": self.inliers, "matches": self.matches, "coverage": round(self.coverage, 4)}


def warp_label(label: np.ndarray, homography: np.ndarray, shape: tuple[int, int]) -> np.ndarray:
    """``label`` (uint8 ids) warped by ``homography`` onto an image of ``shape`` (H, W): nearest neighbour,
    255 where the target pixel maps from outside the source."""
    h, w = shape
    return cv2.warpPerspective(np.ascontiguousarray(label, np.uint8), np.asarray(homography, np.float64), (w, h),
                               flags=cv2.INTER_NEAREST, borderMode=cv2.BORDER_CONSTANT, borderValue=IGNORE_INDEX)


def carry_label(label: np.ndarray, source_gray: np.ndarray, target_gray: np.ndarray, *,
                min_inliers: int = MIN_INLIERS, min_inlier_share: float = MIN_INLIER_SHARE,
                feature_width: int = FEATURE_WIDTH) -> Carried:
    """``label`` of the frame ``source_gray`` carried onto the frame ``target_gray``, if they align well enough."""
    if label.shape != source_gray.shape[:2]:
        raise ValueError(f"label {label.shape} and source frame {source_gray.shape[:2]} differ in size")
    found = align(source_gray, target_gray, feature_width, min_inliers=min_inliers)
    share = found.inliers / found.matches if found.matches else 0.0
    if found.inliers < min_inliers:
        return Carried(None, found.inliers, found.matches, None,
                       f"poor alignment: {found.inliers} inliers < {min_inliers}")
    if found.homography is None:
        return Carried(None, found.inliers, found.matches, None,
                       "poor alignment: implausible homography (flip, scale change or extreme perspective)")
    if share < min_inlier_share:
        return Carried(None, found.inliers, found.matches, None,
                       f"poor alignment: {found.inliers} of {found.matches} matches inliers "
                       f"({share:.0%} < {min_inlier_share:.0%})")
    out = warp_label(label, found.homography, target_gray.shape[:2])
    coverage = float(np.count_nonzero(out != IGNORE_INDEX)) / out.size
    return Carried(out, found.inliers, found.matches, found.homography, None, coverage)
