"""From an RGB image to per-pixel class ids and confidence at the image's own resolution.

Size policy for images larger than the model's working size (``input`` in the model card):

- ``auto`` (default): scale-aware (:mod:`app.ml.scale_policy`): with a known ground sampling distance the
  image is scaled so objects appear at training scale and tiled when that exceeds one tile, within a
  budget; without one, ``downscale``. The :class:`~app.ml.scale_policy.ScalePlan` used comes back with
  every :class:`Segmentation`.
- ``downscale``: the image is fitted into the working box (either orientation), padded to a
  multiple of 32, run once; the 1/4-resolution logits are upsampled to the full image.
- ``tile``: the image is first scaled by ``tile_scale`` (1.0 = native pixels), then covered by
  working-size tiles overlapping by ``overlap``; each tile's logits are weighted by a window that
  falls off towards its edges and blended into one 1/4-resolution logit canvas.

Either way every network input can be run in several test-time views (``views``, :mod:`app.ml.views`: flips
and transposes whose logits are averaged); the plan records which.

In both, upsampling + softmax + argmax runs one class plane at a time (:func:`upsample_argmax`), so
a 6000x4000 image never materialises its full-resolution logits.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field, replace
from pathlib import Path

import cv2
import numpy as np

from app.ml.backends import Backend, OnnxBackend
from app.ml.domain import DomainCheck, check_domain
from app.ml.model_card import ModelCard, load_card
from app.ml.processing import normalize, pad_to_stride, resize_image
from app.ml.scale_policy import (
    Budget,
    GsdRange,
    ScalePlan,
    fixed_plan,
    plan_scale,
    scaled_size,
    tile_box,
    tile_starts,
)
from app.ml.views import averaged_logits, view_count

POLICIES = ("auto", "downscale", "tile")
EXP_SAFE = 80.0
"""Logits within +-EXP_SAFE have float32 exponentials whose sum over the classes neither overflows nor vanishes."""


@dataclass
class Segmentation:
    class_ids: np.ndarray  # (H, W) uint8, SDD ids
    confidence: np.ndarray  # (H, W) float32, softmax probability of the chosen class
    timings_ms: dict[str, float] = field(default_factory=dict)
    plan: ScalePlan | None = None
    probs: np.ndarray | None = None  # (C, h, w) float32 class probabilities at the logits' 1/4 resolution
    domain: DomainCheck | None = None


BAND_ROWS = 64
"""Output rows :func:`upsample_argmax` updates at a time: a band of the running maximum, sum, ids and the plane
stays in the CPU's cache across the per-class operations (64 rows of 1500 px: about 1 MB)."""


def upsample_argmax(logits: np.ndarray, width: int, height: int) -> tuple[np.ndarray, np.ndarray]:
    """(C, h, w) logits -> (height, width) uint8 ids and float32 softmax confidence of the chosen class.

    One pass over the classes: each logit plane is bilinearly upsampled once (half-pixel centres, as
    torch's ``align_corners=False``), updating a running maximum and argmax and a running sum of
    ``exp(plane)``; the confidence is ``exp(best) / sum``. That is exact in float32 when every logit lies
    within :data:`EXP_SAFE` of zero (a trained model's do): no exponential overflows or underflows, and a
    sum of positive terms keeps its relative precision. Otherwise a second pass sums ``exp(plane - best)``
    against the per-pixel maximum (the usual stable softmax). Only a few full-resolution planes are alive
    at once (about 4 floats per output pixel, not C), which keeps a 6000x4000 output within a few
    hundred MB. The per-pixel updates of each plane run band by band (:data:`BAND_ROWS`), each band's
    operations one after another while it is in cache: element by element the same operations in the same
    order as on whole planes, so the same bits, with a fraction of the memory traffic.
    """
    c = logits.shape[0]
    planes = [np.ascontiguousarray(logits[k], dtype=np.float32) for k in range(c)]
    direct = max(max(-float(p.min()), float(p.max())) for p in planes) < EXP_SAFE
    bands = [slice(y, min(height, y + BAND_ROWS)) for y in range(0, height, BAND_ROWS)]

    def up(plane: np.ndarray, dst: np.ndarray | None = None) -> np.ndarray:
        return cv2.resize(plane, (width, height), dst=dst, interpolation=cv2.INTER_LINEAR)

    best = up(planes[0])
    total = cv2.exp(best) if direct else None
    ids = np.zeros((height, width), dtype=np.uint8)
    label = np.empty((BAND_ROWS, width), dtype=np.uint8)  # OpenCV's masked copy is several times faster than numpy's
    mask = np.empty_like(label)
    plane = np.empty_like(best)
    for k in range(1, c):
        up(planes[k], plane)
        label.fill(k)
        for band in bands:
            p, b, n = plane[band], best[band], band.stop - band.start
            higher = cv2.compare(p, b, cv2.CMP_GT, dst=mask[:n])
            cv2.copyTo(label[:n], higher, ids[band])
            cv2.copyTo(p, higher, b)  # the running maximum (where equal, it already holds the value)
            if direct:
                cv2.add(total[band], cv2.exp(p, dst=p), dst=total[band])
    if direct:
        return ids, cv2.divide(cv2.exp(best, dst=best), total, dst=best)
    total = np.zeros_like(best)
    for k in range(c):
        up(planes[k], plane)
        cv2.subtract(plane, best, dst=plane)
        cv2.add(total, cv2.exp(plane, dst=plane), dst=total)
    return ids, np.reciprocal(total, out=total)


def softmax(logits: np.ndarray) -> np.ndarray:
    """(C, h, w) logits -> float32 probabilities over axis 0 (shifted by the maximum: stable)."""
    e = np.exp(logits - logits.max(axis=0, keepdims=True), dtype=np.float32)
    return e / e.sum(axis=0, keepdims=True)


def _window(h: int, w: int) -> np.ndarray:
    """(h, w) blending weights: 1 in the middle, linear ramps to a small floor at the tile's edges."""
    def ramp(n: int) -> np.ndarray:
        d = np.minimum(np.arange(n) + 0.5, n - np.arange(n) - 0.5) / (n / 4)
        return np.clip(d, 0.05, 1.0).astype(np.float32)
    return ramp(h)[:, None] * ramp(w)[None, :]


class Segmenter:
    """Runs a model (through a backend) on whole images with a documented size policy."""

    def __init__(self, backend: Backend, card: ModelCard, policy: str = "auto", tile_scale: float = 1.0,
                 overlap: float = 0.25, model_path: Path | None = None, budget: Budget = Budget(),
                 views: str = "none"):
        if policy not in POLICIES:
            raise ValueError(f"unknown size policy {policy!r}; choose one of {', '.join(POLICIES)}")
        view_count(views)  # refuses an unknown name now rather than at the first image
        self.backend, self.card, self.policy, self.views = backend, card, policy, views
        self.tile_scale, self.overlap, self.model_path, self.budget = tile_scale, overlap, model_path, budget
        self.num_classes = len(card.classes)
        self.gsd_range = GsdRange.from_card_extra(card.extra)
        # temperature scaling fitted on val (groundrisk calibrate); 1.0 for an uncalibrated card
        self.temperature = float(card.extra.get("calibration", {}).get("temperature", 1.0))

    @classmethod
    def from_path(cls, onnx_path: str | Path, threads: int | None = None, backend: str = "onnxruntime",
                  **kwargs) -> Segmenter:
        """Load ``onnx_path`` and its card (sha256 checked) with the named backend."""
        card = load_card(onnx_path)
        if backend == "onnxruntime":
            be: Backend = OnnxBackend(onnx_path, threads)
        elif backend == "torch":
            from app.ml.backends import TorchBackend

            be = TorchBackend(onnx_path, card.architecture, len(card.classes), threads)
        else:
            raise ValueError(f"unknown backend {backend!r} (onnxruntime or torch)")
        return cls(be, card, model_path=Path(onnx_path), **kwargs)

    def _forward(self, image: np.ndarray, views: str) -> np.ndarray:
        """(h, w, 3) uint8 -> (C, ceil32(h)/4, ceil32(w)/4) logits (mean over ``views``) cropped to (h/4, w/4)."""
        chw, (h, w) = pad_to_stride(normalize(image, self.card.mean_array, self.card.std_array))
        logits = averaged_logits(self.backend.run, chw, views)
        return logits[:, : -(-h // 4), : -(-w // 4)]

    def plan(self, width: int, height: int, gsd_m: float | None = None, gsd_source: str | None = None) -> ScalePlan:
        """How an image of (width, height) with ground scale ``gsd_m`` (m/px, or None) is run."""
        iw, ih = self.card.input_width, self.card.input_height
        if self.policy == "auto":
            plan = plan_scale(width, height, iw, ih, gsd_m, gsd_source, self.gsd_range, self.overlap, self.budget)
        else:
            plan = fixed_plan(width, height, iw, ih, self.policy, self.tile_scale, self.overlap)
        return replace(plan, views=self.views)

    def logits(self, image: np.ndarray, plan: ScalePlan | None = None) -> np.ndarray:
        """1/4-resolution logits of the whole (plan-resized) image: (C, h', w')."""
        height, width = image.shape[:2]
        plan = plan or self.plan(width, height)
        w, h = scaled_size(width, height, plan.working_scale)
        if plan.policy == "downscale":
            return self._forward(resize_image(image, w, h), plan.views)
        scaled = resize_image(image, w, h)
        tw, th = tile_box(w, h, self.card.input_width, self.card.input_height)
        lh, lw = -(-h // 4), -(-w // 4)
        acc = np.zeros((self.num_classes, lh, lw), dtype=np.float32)
        weight = np.zeros((lh, lw), dtype=np.float32)
        for y in tile_starts(h, th, self.overlap):
            for x in tile_starts(w, tw, self.overlap):
                out = self._forward(scaled[y : y + th, x : x + tw], plan.views)  # (C, th/4, tw/4)
                win = _window(*out.shape[1:])
                ys, xs = y // 4, x // 4
                oh, ow = min(out.shape[1], lh - ys), min(out.shape[2], lw - xs)
                acc[:, ys : ys + oh, xs : xs + ow] += out[:, :oh, :ow] * win[:oh, :ow]
                weight[ys : ys + oh, xs : xs + ow] += win[:oh, :ow]
        return acc / np.maximum(weight, 1e-6)

    def predict(self, image: np.ndarray, plan: ScalePlan | None = None) -> Segmentation:
        """Class ids and confidence for an (H, W, 3) uint8 RGB image, at (H, W), run as ``plan`` says
        (default: :meth:`plan` without a ground scale)."""
        if image.ndim != 3 or image.shape[2] != 3 or image.dtype != np.uint8:
            raise ValueError(f"expected an (H, W, 3) uint8 RGB image, got {image.shape} {image.dtype}")
        plan = plan or self.plan(image.shape[1], image.shape[0])
        t0 = time.perf_counter()
        logits = self.logits(image, plan)
        if self.temperature != 1.0:
            logits = logits / np.float32(self.temperature)
        t1 = time.perf_counter()
        ids, conf = upsample_argmax(logits, image.shape[1], image.shape[0])
        probs = softmax(logits)
        t2 = time.perf_counter()
        return Segmentation(ids, conf, {"inference": (t1 - t0) * 1e3, "postprocess": (t2 - t1) * 1e3}, plan, probs,
                            check_domain(probs, plan, self.card.extra.get("domain")))
