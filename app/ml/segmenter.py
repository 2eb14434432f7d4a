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

In both, the 1/4-resolution logits become full-resolution class ids and confidence without upsampling every
class plane (:func:`upsample_argmax`: the exact ids of the full bilinear upsample, a lower bound of its softmax
confidence), so a 6000x4000 image never materialises its full-resolution logits.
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


@dataclass
class Segmentation:
    class_ids: np.ndarray  # (H, W) uint8, SDD ids
    confidence: np.ndarray  # (H, W) float32, a lower bound of the chosen class's softmax (upsample_argmax)
    timings_ms: dict[str, float] = field(default_factory=dict)
    plan: ScalePlan | None = None
    probs: np.ndarray | None = None  # (C, h, w) float32 class probabilities at the logits' 1/4 resolution
    domain: DomainCheck | None = None


TIE_TOLERANCE = 2.0**-16
"""Margin, relative to the largest logit magnitude, under which two classes count as tied: float32 interpolation
moves a value by a few units in its last place (at most about ``6 * 2**-24`` of the largest magnitude)."""

CELL_CHUNK = 1 << 20
"""Candidate values (output pixels x classes) :func:`upsample_argmax` computes at a time in boundary cells: it
bounds their float64 temporaries to a few tens of MB on any image."""


def upsample_argmax(logits: np.ndarray, width: int, height: int) -> tuple[np.ndarray, np.ndarray]:
    """(C, h, w) logits -> (height, width) uint8 class ids and float32 confidence of the chosen class.

    **Class ids** are those of upsampling every logit plane bilinearly (OpenCV's ``INTER_LINEAR``: half-pixel
    centres as torch's ``align_corners=False``, the border replicated) and taking the first maximum, bit for
    bit, without upsampling every plane. Each output pixel's interpolated logits are a convex combination of
    those of the four corners of its *cell*, the neighbouring low-resolution positions (weights >= 0 summing
    to 1; at the image's border the clamped source repeats a position). If class k is the argmax at all four
    corners with a margin g over every other class j, then at every pixel of the cell
    ``z_k - z_j = sum_i w_i (z_k - z_j)(corner i) >= g > 0``, so k is the pixel's argmax. Float32 rounding
    moves an interpolated value by a few units in its last place; a margin over :data:`TIE_TOLERANCE` of the
    largest logit magnitude keeps k strictly first in float32 too, and as the only maximum the first-maximum
    convention on ties agrees. Such *interior* cells take k from the low-resolution argmax (:func:`_cells`).
    In *boundary* cells (corners that disagree, or a corner whose two best classes come within the margin)
    the classes that can win are interpolated and the first maximum taken, where two come within the margin
    with OpenCV's own arithmetic (:func:`_boundary_cells`). Logits under 3 positions on a side, or larger than
    the output, where OpenCV takes other paths, go through every plane in full (:func:`_every_plane`).

    **Confidence** is a lower bound of the exact softmax probability of the chosen class, never above it but
    for float32 rounding (docs/bench/photo.md measures the difference on SDD val). With M the chosen class's
    interpolated logit (the same bits as the full upsample's maximum), the exact value is ``exp(M - LSE(up(z)))``
    (LSE: log-sum-exp over the classes). LSE is convex, so ``LSE(up(z)) <= up(LSE(z))``: interior cells take
    ``exp(M - up(LSE))`` with the low-resolution LSE upsampled (exact where the corners' logit vectors are
    equal or differ by a constant). Boundary cells sum ``exp(z_c - M)`` of the classes interpolated there and
    bound the others' together the same way (``up`` of their LSE at the corners). Three full-resolution planes
    are made (ids, the confidence and one upsample), not 24 upsampled, exponentiated and summed.
    """
    _, h, w = logits.shape
    logits = np.ascontiguousarray(logits, dtype=np.float32)
    if h < 3 or w < 3 or width < w or height < h:  # OpenCV takes other paths there (the tests check the rest)
        ids, q = _every_plane(logits, width, height)
    else:
        ids, q = _cells(logits, width, height)
    np.minimum(q, 0.0, out=q)  # rounding may leave the bound a hair under M: a probability is at most 1
    return ids, cv2.exp(q, dst=q)


def _up(plane: np.ndarray, width: int, height: int) -> np.ndarray:
    """One plane's bilinear upsample (OpenCV's ``INTER_LINEAR``)."""
    return cv2.resize(plane, (width, height), interpolation=cv2.INTER_LINEAR).reshape(height, width)


def _every_plane(logits: np.ndarray, width: int, height: int) -> tuple[np.ndarray, np.ndarray]:
    """First argmax and exact log softmax of every plane's full upsample (a small output: under 3 logit positions
    on a side, or at most the logits' size)."""
    up = np.stack([_up(p, width, height) for p in logits])
    best = up.max(axis=0)
    return up.argmax(axis=0).astype(np.uint8), -np.log(np.exp(up - best).sum(axis=0))


def _axis(size: int, cells: int) -> tuple[np.ndarray, np.ndarray]:
    """Along an axis of ``size`` output pixels over ``cells`` logit positions: OpenCV's bilinear source
    position ``(x + 0.5) * cells / size - 0.5`` of each pixel as its cell in the grid padded by one cell on each
    side (cell i lies between positions i - 1 and i, clamped) and the float32 weight of position i (the
    fraction, computed in double as OpenCV does; 0 where the position is clamped)."""
    pos = (np.arange(size) + 0.5) * (1.0 / (size / cells)) - 0.5
    src = np.floor(pos)
    weight = (pos - src).astype(np.float32)
    weight[(src < 0) | (src >= cells - 1)] = 0.0
    return (np.clip(src, -1, cells - 1) + 1).astype(np.intp), weight


def _corners(n: int) -> tuple[np.ndarray, np.ndarray]:
    """The two positions of each of the n + 1 padded cells along an axis of n (the border repeated)."""
    i = np.arange(n + 1)
    return np.maximum(i - 1, 0), np.minimum(i, n - 1)


def _cells(logits: np.ndarray, width: int, height: int) -> tuple[np.ndarray, np.ndarray]:
    """Ids and log confidence (see :func:`upsample_argmax`): interior cells' from the low-resolution argmax and
    log softmax maximum ``z_k - LSE`` upsampled (``up(z_k) - up(LSE)``, without the cancellation of two large
    planes), boundary cells' from :func:`_boundary_cells`."""
    _, h, w = logits.shape
    (cell_y, weight_y), (cell_x, weight_x) = _axis(height, h), _axis(width, w)
    (r0, r1), (c0, c1) = _corners(h), _corners(w)
    top, second = logits[0].copy(), np.full((h, w), -np.inf, np.float32)  # the two best values at each position
    argmax = np.zeros((h, w), np.uint8)
    for k in range(1, len(logits)):  # plane by plane: several times faster than numpy's reductions over axis 0
        plane = logits[k]
        argmax[plane > top] = k
        np.maximum(second, np.minimum(top, plane), out=second)
        np.maximum(top, plane, out=top)
    tolerance = TIE_TOLERANCE * max(-float(logits.min()), float(logits.max()))
    clear = top - second > tolerance  # one class ahead of every other by more than the margin
    cell_ids = argmax[np.ix_(r0, c0)]
    interior = clear[np.ix_(r0, c0)]
    for rows, cols in ((r0, c1), (r1, c0), (r1, c1)):
        interior &= (argmax[np.ix_(rows, cols)] == cell_ids) & clear[np.ix_(rows, cols)]
    rows_of, cols_of = np.bincount(cell_y, minlength=h + 1), np.bincount(cell_x, minlength=w + 1)
    ids = np.repeat(np.repeat(cell_ids, rows_of, axis=0), cols_of, axis=1)
    shifted = logits - top
    q = _up(-np.log(np.exp(shifted, out=shifted).sum(axis=0)), width, height)
    boundary = np.nonzero(~interior & (rows_of > 0)[:, None] & (cols_of > 0)[None, :])
    if boundary[0].size:
        _boundary_cells(logits, boundary, (r0, r1, c0, c1), (rows_of, cols_of), (weight_y, weight_x), tolerance,
                        ids, q)
    return ids, q


def _boundary_cells(logits: np.ndarray, cells: tuple[np.ndarray, np.ndarray], corners: tuple[np.ndarray, ...],
                    counts: tuple[np.ndarray, np.ndarray], weights: tuple[np.ndarray, np.ndarray],
                    tolerance: float, ids: np.ndarray, q: np.ndarray) -> None:
    """Write the exact first argmax of the upsample and the log confidence at the pixels of the boundary
    ``cells`` (padded-grid rows, columns) into ``ids`` and ``q``.

    A class can win in a cell only if its largest corner value reaches the best smallest corner value less the
    tolerance; only those candidates are interpolated, as a block of the cell's output rows x columns per
    class, in class order, so a running maximum keeps the first maximum. OpenCV's float bilinear resize is a
    horizontal pass over the source rows, then a vertical one, each a fused multiply-add ``v0 + t * (v1 - v0)``
    rounded once to float32 with ``t`` the weight of :func:`_axis` (tests/ml/test_upsample_argmax.py checks
    it). Plain float32 arithmetic (two roundings) comes within a few units in the last place of those values,
    far inside the tolerance: where its best class leads the next by more than the tolerance, that class is
    OpenCV's only maximum too; cells with a pixel closer than that are interpolated again with :func:`_fma32`,
    OpenCV's arithmetic to the bit. The confidence's denominator is the candidates' ``sum exp(z_c - M)`` and,
    for the other classes, ``exp(up(LSE_rest) - M)``: a bound (LSE is convex), bilinear in the corners'
    log-sum-exp of those classes."""
    r0, r1, c0, c1 = corners
    rows_of, cols_of = counts
    weight_y, weight_x = weights
    ci, cj = cells
    at = np.stack([logits[:, rows[ci], cols[cj]] for rows in (r0, r1) for cols in (c0, c1)])  # (4, C, cells)
    candidate = at.max(axis=0) >= at.min(axis=0).max(axis=0) - tolerance  # (C, cells)
    rest = np.where(candidate, -np.inf, at)
    rest_top = np.maximum(rest.max(axis=1, keepdims=True), -1e30)  # -1e30: no other class, so no term
    rest_sum = np.exp(rest - rest_top).sum(axis=1, keepdims=True)
    rest_lse = (rest_top + np.log(np.maximum(rest_sum, 1e-30)))[:, 0]  # (4, cells); about -1e30 if none
    cell_of, klass = np.nonzero(candidate.T)  # by cell, then class
    first = np.searchsorted(cell_of, np.arange(len(ci) + 1))
    rows_n, cols_n = int(rows_of.max()), int(cols_of.max())
    rows_in = np.minimum(np.arange(rows_n), rows_of[ci][:, None] - 1) + (np.cumsum(rows_of) - rows_of)[ci][:, None]
    cols_in = np.minimum(np.arange(cols_n), cols_of[cj][:, None] - 1) + (np.cumsum(cols_of) - cols_of)[cj][:, None]
    ty, tx = weight_y[rows_in][:, :, None], weight_x[cols_in][:, None, :]  # (cells, rows, 1), (cells, 1, cols)
    sources = np.stack([r0[ci], r1[ci]]), np.stack([c0[cj], c1[cj]])  # (2, cells): each cell's rows, columns

    def interpolate(cc: np.ndarray, exact: bool) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """Cells ``cc``' candidates (``first`` to ``first`` of the next): their interpolated logits (pairs, rows,
        cols) ordered by rank in the cell then cell, the pairs' cells (positions in ``cc``) and classes, and
        the slices of each rank."""
        pairs = np.concatenate([np.arange(first[n], first[n + 1]) for n in cc]) if exact else \
            np.arange(first[cc[0]], first[cc[-1] + 1])
        cell = np.searchsorted(cc, cell_of[pairs])
        rank = pairs - first[cell_of[pairs]]
        order = np.lexsort((cell, rank))
        pairs, cell, rank = pairs[order], cell[order], rank[order]
        k, n = klass[pairs], cc[cell]
        left = logits[k, sources[0][:, n], sources[1][0, n]]  # (2, pairs): on the cell's two source rows
        right = logits[k, sources[0][:, n], sources[1][1, n]]
        lerp = _fma32 if exact else _lerp32
        across = lerp(tx[n], (right - left)[:, :, None, None], left[:, :, None, None])  # horizontal pass
        values = lerp(ty[n], across[1] - across[0], across[0])  # vertical pass: (pairs, rows, cols)
        return values, cell, k, np.searchsorted(rank, np.arange(rank[-1] + 2))

    def first_max(values: np.ndarray, cell: np.ndarray, k: np.ndarray, ranks: np.ndarray, n: int) -> tuple:
        """Per cell and pixel: the first class reaching the maximum, the maximum and the next best value."""
        peak, second = values[:n].copy(), np.full((n, rows_n, cols_n), -np.inf, np.float32)  # rank 0: every cell
        winner = np.empty(peak.shape, np.uint8)
        winner[:] = k[:n, None, None]
        for i in range(1, len(ranks) - 1):  # each cell's next candidate in class order: a strictly higher one wins
            sl = slice(ranks[i], ranks[i + 1])
            v, klass_v = values[sl], k[sl, None, None].astype(np.uint8)
            if ranks[i + 1] - ranks[i] == n:  # every cell has this rank: whole arrays, no gathers
                np.maximum(second, np.minimum(peak, v), out=second)
                np.copyto(winner, klass_v, where=v > peak)
                np.maximum(peak, v, out=peak)
                continue
            at_cell = cell[sl]
            held = peak[at_cell]
            second[at_cell] = np.maximum(second[at_cell], np.minimum(held, v))
            winner[at_cell] = np.where(v > held, klass_v, winner[at_cell])
            peak[at_cell] = np.maximum(held, v)
        return winner, peak, second

    per_chunk, start = max(1, CELL_CHUNK // (rows_n * cols_n)), 0
    while start < len(ci):  # cells [start, stop) hold at most per_chunk candidates (one cell at least)
        stop = min(len(ci), max(start + 1, int(np.searchsorted(first, first[start] + per_chunk, "right")) - 1))
        cc = np.arange(start, stop)
        values, cell, k, ranks = interpolate(cc, exact=False)
        winner, peak, second = first_max(values, cell, k, ranks, len(cc))
        close = np.nonzero((peak - second <= tolerance).any(axis=(1, 2)))[0]
        if close.size:  # OpenCV's bits decide there
            winner[close] = first_max(*interpolate(cc[close], exact=True), len(close))[0]
        total = np.zeros_like(peak)
        for i in range(len(ranks) - 1):  # the candidates' sum of exp(z_c - M)
            sl, whole = slice(ranks[i], ranks[i + 1]), ranks[i + 1] - ranks[i] == len(cc)
            part = values[sl]
            part -= peak if whole else peak[cell[sl]]
            np.exp(part, out=part)
            if whole:
                total += part
            else:
                total[cell[sl]] += part
        a = rest_lse[:, cc][:, :, None, None]
        upper = a[0] + tx[cc] * (a[1] - a[0])
        bound = upper + ty[cc] * (a[2] + tx[cc] * (a[3] - a[2]) - upper)
        bound -= peak
        total += np.exp(bound, out=bound)
        ys, xs = rows_in[cc][:, :, None], cols_in[cc][:, None, :]
        ids[ys, xs] = winner
        q[ys, xs] = -np.log(total)
        start = stop


def _lerp32(t: np.ndarray, d: np.ndarray, v: np.ndarray) -> np.ndarray:
    """float32 ``v + t * d`` with two roundings (within a unit in the last place of :func:`_fma32`'s)."""
    out = np.multiply(t, d)
    out += v
    return out


def _fma32(t: np.ndarray, d: np.ndarray, v: np.ndarray) -> np.ndarray:
    """float32 ``t * d + v`` rounded once, as a fused multiply-add does (float32 inputs in the normal range).

    The product of two float32 is exact in float64; rounding the float64 sum to float32 then gives the single
    rounding except where that sum lies exactly halfway between two float32 (its 29 low significand bits a
    one and 28 zeros) while it was itself inexact: those few take the neighbour on the side of the sum's
    rounding error (Knuth's two-sum)."""
    s = np.multiply(t.astype(np.float64), d.astype(np.float64))
    s += v.astype(np.float64)
    r = s.astype(np.float32)
    bits = s.view(np.uint64)
    np.bitwise_and(bits, np.uint64(0x1FFFFFFF), out=bits)
    halfway = np.nonzero(bits == np.uint64(0x10000000))
    if halfway[0].size:
        ts, ds, vs = (np.broadcast_to(a, s.shape)[halfway].astype(np.float64) for a in (t, d, v))
        ps = ts * ds
        ss = ps + vs
        back = ss - ps
        error = (ps - (ss - back)) + (vs - back)
        rs = r[halfway]
        toward = np.where((error > 0) & (rs < ss), np.inf, np.where((error < 0) & (rs > ss), -np.inf, rs))
        r[halfway] = np.nextafter(rs, toward.astype(np.float32))
    return r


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
