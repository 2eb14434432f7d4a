"""Temporal risk memory: a pixel keeps the highest risk seen there over the last few frames.

Each new frame is aligned to the previous one by a homography (ORB features, Lowe ratio test, RANSAC), so
risk seen a moment ago (a person who walked behind a tree, a car that left the frame centre) still counts
where it was on the ground, not where it was in the image. Past maps are kept in their own frame's
coordinates with the chained homography to the current frame, and warped once per update (nearest
neighbour, so levels stay levels); pixels a past map does not cover contribute nothing.

``decay`` is the number of levels a remembered value loses per frame of age (0 = pure maximum; 1 = a level-5
person counts as 4 one frame later, 3 two frames later, ...). ``window`` is how many past frames count.
When two frames cannot be aligned (a cut, motion blur, a featureless scene) the memory is cleared rather
than paste risk in the wrong place.
"""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass

import cv2
import numpy as np

from app.risk.taxonomy import IGNORE_INDEX

FEATURE_WIDTH = 640  # frames wider than this are downscaled for feature matching
MIN_INLIERS = 15


def _orb(n: int):
    return cv2.ORB_create(nfeatures=n, fastThreshold=10)


def _scaled(gray: np.ndarray, max_width: int) -> tuple[np.ndarray, float]:
    h, w = gray.shape[:2]
    if w <= max_width:
        return gray, 1.0
    s = max_width / w
    return cv2.resize(gray, (max_width, max(1, round(h * s))), interpolation=cv2.INTER_AREA), s


def _plausible(h: np.ndarray, width: int, height: int) -> bool:
    """Refuse degenerate fits: flips, strong scale changes, extreme perspective."""
    if not np.all(np.isfinite(h)) or abs(h[2, 2]) < 1e-9:
        return False
    h = h / h[2, 2]
    det = np.linalg.det(h[:2, :2])
    if not 0.25 < det < 4.0:
        return False
    corners = np.array([[0, 0], [width, 0], [width, height], [0, height]], np.float32).reshape(-1, 1, 2)
    warped = cv2.perspectiveTransform(corners, h).reshape(-1, 2)
    return bool(cv2.isContourConvex(warped.astype(np.float32)))


@dataclass
class Alignment:
    homography: np.ndarray | None  # maps previous-frame pixels to current-frame pixels (full resolution)
    inliers: int
    matches: int


def align(prev_gray: np.ndarray, cur_gray: np.ndarray, max_width: int = FEATURE_WIDTH, n_features: int = 2000,
          ratio: float = 0.75, min_inliers: int = MIN_INLIERS, ransac_px: float = 3.0) -> Alignment:
    """Homography from ``prev_gray`` to ``cur_gray`` with its inlier count (``None`` when alignment fails)."""
    a, sa = _scaled(prev_gray, max_width)
    b, sb = _scaled(cur_gray, max_width)
    orb = _orb(n_features)
    ka, da = orb.detectAndCompute(a, None)
    kb, db = orb.detectAndCompute(b, None)
    if da is None or db is None or len(ka) < min_inliers or len(kb) < min_inliers:
        return Alignment(None, 0, 0)
    pairs = cv2.BFMatcher(cv2.NORM_HAMMING).knnMatch(da, db, k=2)
    good = [p[0] for p in pairs if len(p) == 2 and p[0].distance < ratio * p[1].distance]
    if len(good) < min_inliers:
        return Alignment(None, 0, len(good))
    src = np.float32([ka[m.queryIdx].pt for m in good]).reshape(-1, 1, 2)
    dst = np.float32([kb[m.trainIdx].pt for m in good]).reshape(-1, 1, 2)
    h, mask = cv2.findHomography(src, dst, cv2.RANSAC, ransac_px * max(sa, sb))
    inliers = int(mask.sum()) if mask is not None else 0
    if h is None or inliers < min_inliers:
        return Alignment(None, inliers, len(good))
    # back to full resolution: x_cur = Sb^-1 H Sa x_prev
    full = np.diag([1 / sb, 1 / sb, 1.0]) @ h @ np.diag([sa, sa, 1.0])
    full = full / full[2, 2]
    if not _plausible(full, cur_gray.shape[1], cur_gray.shape[0]):
        return Alignment(None, inliers, len(good))
    return Alignment(full, inliers, len(good))


def estimate_homography(prev_gray: np.ndarray, cur_gray: np.ndarray, **kwargs) -> np.ndarray | None:
    """3x3 homography mapping ``prev_gray`` pixels onto ``cur_gray``, or ``None`` with too few inliers."""
    return align(prev_gray, cur_gray, **kwargs).homography


class RiskMemory:
    """Per-pixel maximum of the current risk and the last ``window`` frames' risk, aligned to the current frame.

    ``update(risk, gray)`` takes the current frame's (H, W) uint8 risk levels and its (H, W) grey image and
    returns the remembered risk; :attr:`last` holds the alignment of the latest update. Ignore pixels (255)
    contribute nothing and stay 255 only where nothing is remembered.
    """

    def __init__(self, window: int = 10, decay: float = 0.0, feature_width: int = FEATURE_WIDTH,
                 min_inliers: int = MIN_INLIERS):
        if window < 0:
            raise ValueError("window must be >= 0")
        if decay < 0:
            raise ValueError("decay must be >= 0")
        self.window, self.decay = int(window), float(decay)
        self.feature_width, self.min_inliers = feature_width, min_inliers
        self.reset()

    def reset(self) -> None:
        self._past: deque[tuple[np.ndarray, np.ndarray, int]] = deque()  # (risk, H to current, age)
        self._prev_gray: np.ndarray | None = None
        self.last: Alignment | None = None
        self.failures = 0

    def settings(self) -> dict:
        return {"window": self.window, "decay": self.decay, "feature_width": self.feature_width,
                "min_inliers": self.min_inliers}

    def update(self, risk: np.ndarray, gray: np.ndarray, homography: np.ndarray | None = None) -> np.ndarray:
        """Remembered risk for this frame. ``homography`` (previous -> current) skips feature matching."""
        if risk.shape != gray.shape[:2]:
            raise ValueError(f"risk {risk.shape} and frame {gray.shape[:2]} differ in size")
        h, w = risk.shape
        if self._prev_gray is not None and self._past:
            if homography is None:
                self.last = align(self._prev_gray, gray, self.feature_width, min_inliers=self.min_inliers)
                homography = self.last.homography
            else:
                self.last = Alignment(np.asarray(homography, np.float64), -1, -1)
            if homography is None:
                self.failures += 1
                self._past.clear()
        else:
            self.last = None
        out = np.where(risk == IGNORE_INDEX, 0, risk).astype(np.uint8)
        remembered_any = np.zeros((h, w), bool)
        kept = deque()
        for past, to_cur, age in self._past:
            to_cur, age = homography @ to_cur, age + 1
            if age > self.window:
                continue
            kept.append((past, to_cur, age))
            loss = int(np.floor(self.decay * age + 1e-9))
            if loss >= int(past.max(initial=0)):
                continue
            warped = cv2.warpPerspective(past, to_cur, (w, h), flags=cv2.INTER_NEAREST,
                                         borderMode=cv2.BORDER_CONSTANT, borderValue=0)
            if loss:
                warped = np.where(warped > loss, warped - loss, 0).astype(np.uint8)
            np.maximum(out, warped, out=out)
            remembered_any |= warped > 0
        ignore = (risk == IGNORE_INDEX) & ~remembered_any
        out[ignore] = IGNORE_INDEX
        if self.window > 0:
            kept.append((np.where(risk == IGNORE_INDEX, 0, risk).astype(np.uint8), np.eye(3), 0))
        self._past = kept
        self._prev_gray = gray
        return out
