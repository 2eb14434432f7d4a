"""SDD training data: loading a split into memory, rare-class-favouring crop sampling and augmentation.

Augmentation follows the paper (brightness/contrast, rotations, flips, random crops) plus a random
scale; one affine warp per sample maps the output crop straight from the full-resolution image, so
rotation, scale, flip and crop cost a single resample. Labels are warped with nearest neighbour and
areas outside the image become 255 (ignored by the loss).

Altitude augmentation (``mosaic_prob``): a sample is drawn from a k x k mosaic of training images each
shrunk by k (k = 2..``mosaic_max_k``, area-averaged like inference resizing), which is the same ground
seen from k times higher; with the random scale this covers down to ``scale_range[0] / mosaic_max_k``
of SDD's own scale. :func:`mosaic` is shared with ``bench/altitude.py``. Hard negatives for people
(``negative_prob``): that share of the mosaic crops is centred on a pixel of a class that, seen from 2-4x
higher, a people head mistakes for people (tree, bald-tree, roof, vegetation: ``negative_classes``).

Distillation (``soft``, :mod:`app.training.distill`): each image may come with a teacher's uint8 soft map
(h, w, C) at a reduced resolution; a sample then also holds that map mosaicked like the image and warped with
the crop's own affine map onto the student's 1/4-resolution logit grid (zeros where the crop leaves the image).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

from app.ml.processing import fit_scale
from app.risk.taxonomy import IGNORE_INDEX, NUM_CLASSES
from app.training.distill import STRIDE, soft_warp_matrix

HARD_NEGATIVES = (8, 9, 19, 20)
"""vegetation, roof, tree, bald-tree: what the people head paints as people from high above (issue 34)."""


def read_split(root: Path, split_file: Path) -> list[str]:
    """Image stems listed in a split file (one per line, blank lines skipped)."""
    return [s.strip() for s in split_file.read_text().splitlines() if s.strip()]


def load_pairs(root: Path, stems: list[str]) -> tuple[list[np.ndarray], list[np.ndarray]]:
    """RGB images and id labels for ``stems`` from ``root/images/*.jpg`` and ``root/labels/*.png``."""
    images, labels = [], []
    for stem in stems:
        img = cv2.imread(str(root / "images" / f"{stem}.jpg"), cv2.IMREAD_COLOR)
        lab = cv2.imread(str(root / "labels" / f"{stem}.png"), cv2.IMREAD_UNCHANGED)
        if img is None or lab is None:
            raise FileNotFoundError(f"missing or unreadable image/label for {stem} under {root}")
        if lab.shape != img.shape[:2]:
            raise ValueError(f"{stem}: label {lab.shape} does not match image {img.shape[:2]}")
        images.append(cv2.cvtColor(img, cv2.COLOR_BGR2RGB))
        labels.append(lab)
    return images, labels


def mosaic(images: list[np.ndarray], labels: list[np.ndarray], k: int) -> tuple[np.ndarray, np.ndarray]:
    """k x k mosaic of ``k * k`` same-size (image, label) pairs, each shrunk by k, row by row.

    Images are area-averaged (as :func:`app.ml.processing.resize_image` shrinks), labels take the
    nearest id; the result has the first image's size rounded down to a multiple of k.
    """
    if len(images) != k * k or len(labels) != k * k:
        raise ValueError(f"a {k}x{k} mosaic needs {k * k} pairs, got {len(images)}")
    return _grid(images, k, cv2.INTER_AREA), _grid(labels, k, cv2.INTER_NEAREST)


def _resize(a: np.ndarray, size: tuple[int, int], interpolation: int) -> np.ndarray:
    """cv2.resize for any number of channels (its area filter takes at most 4 at a time)."""
    if a.ndim == 2 or a.shape[2] <= 4:
        return cv2.resize(a, size, interpolation=interpolation)
    return np.concatenate([cv2.resize(a[..., c:c + 4], size, interpolation=interpolation)
                           for c in range(0, a.shape[2], 4)], axis=2)


def _grid(arrays: list[np.ndarray], k: int, interpolation: int) -> np.ndarray:
    """k x k same-size arrays, each shrunk by k, row by row (the first one's size rounded down to k)."""
    h, w = arrays[0].shape[:2]
    ch, cw = h // k, w // k
    return np.concatenate([np.concatenate([_resize(arrays[i], (cw, ch), interpolation)
                                           for i in range(r * k, (r + 1) * k)], axis=1) for r in range(k)])


def class_frequencies(labels: list[np.ndarray]) -> np.ndarray:
    """Pixel share of each class over a set of labels (ignore pixels excluded)."""
    counts = np.zeros(NUM_CLASSES, dtype=np.int64)
    for lab in labels:
        counts += np.bincount(lab.ravel(), minlength=256)[:NUM_CLASSES]
    return counts / max(counts.sum(), 1)


def class_weights(freq: np.ndarray, power: float = 0.5, clip: tuple[float, float] = (0.2, 10.0)) -> np.ndarray:
    """Loss weights ``(median_freq / freq) ** power``, clipped; absent classes get the upper clip."""
    present = freq[freq > 0]
    med = np.median(present) if present.size else 1.0
    w = np.where(freq > 0, (med / np.maximum(freq, 1e-12)) ** power, clip[1])
    return np.clip(w, *clip).astype(np.float32)


@dataclass
class AugmentConfig:
    crop: int = 384
    # each image is first fitted into the working box (either orientation), as inference without a ground
    # scale fits it (app.ml.processing.fit_scale), so an upload of any size trains at the scale it is predicted
    working_box: tuple[int, int] = (768, 512)
    scale_range: tuple[float, float] = (0.7, 1.4)
    rare_prob: float = 0.6  # share of crops centred on a pixel of a rarity-sampled class
    free_rotation_prob: float = 0.3  # else a multiple of 90 degrees
    brightness: float = 25.0
    contrast: tuple[float, float] = (0.75, 1.25)
    mosaic_prob: float = 0.0  # share of samples drawn from a k x k mosaic (altitude augmentation)
    mosaic_max_k: int = 4
    negative_prob: float = 0.0  # share of mosaic samples centred on a hard-negative class (hard negatives)
    negative_classes: tuple[int, ...] = HARD_NEGATIVES


def crop_matrix(cx: float, cy: float, angle: float, scale: float, crop: int, rng: np.random.Generator) -> np.ndarray:
    """The affine map (2x3) taking source pixel (cx, cy) to the centre of a ``crop`` x ``crop`` output, rotated by
    ``angle`` degrees and scaled by ``scale``, with a horizontal flip folded in half the time (drawn from ``rng``)."""
    m = cv2.getRotationMatrix2D((cx, cy), angle, scale)
    m[:, 2] += (crop / 2 - cx, crop / 2 - cy)
    if rng.random() < 0.5:
        m[0] = -m[0]
        m[0, 2] += crop
    return m


def jitter_colour(image: np.ndarray, rng: np.random.Generator, contrast: tuple[float, float],
                  brightness: float) -> np.ndarray:
    """``image`` (uint8 or float) with a random contrast about its mean and a random brightness shift, as uint8."""
    c = rng.uniform(*contrast)
    b = rng.uniform(-brightness, brightness)
    mean = image.mean()
    return np.clip((image.astype(np.float32) - mean) * c + mean + b, 0, 255).astype(np.uint8)


class _Batches:
    """``batch(n)``: ``n`` of a sampler's ``sample()`` stacked into an image and a label array."""

    def sample(self) -> tuple[np.ndarray, np.ndarray]:
        raise NotImplementedError

    def batch(self, n: int) -> tuple[np.ndarray, ...]:
        samples = [self.sample() for _ in range(n)]
        return tuple(np.stack(part) for part in zip(*samples))


class CropSampler(_Batches):
    """Draws augmented (image, label) crops; rare classes are favoured via ``rare_prob``. ``rng``: a generator to
    draw from instead of one seeded with ``seed`` (the sampler's own candidate points are still from ``seed``).
    With ``soft`` (one teacher soft map per image) a sample is (image, label, soft crop)."""

    def __init__(self, images: list[np.ndarray], labels: list[np.ndarray], cfg: AugmentConfig, seed: int = 0,
                 rng: np.random.Generator | None = None, soft: list[np.ndarray] | None = None):
        if soft is not None and len(soft) != len(images):
            raise ValueError(f"{len(soft)} soft maps for {len(images)} images")
        self.images, self.labels, self.cfg, self.soft = images, labels, cfg, soft
        self.rng = rng if rng is not None else np.random.default_rng(seed)
        freq = class_frequencies(labels)
        # per class: (image index, y, x) candidates, at most 64 per image, for centred crops
        self.points: dict[int, np.ndarray] = {}
        rng = np.random.default_rng(seed + 1)
        for c in range(1, NUM_CLASSES):
            pts = []
            for i, lab in enumerate(labels):
                ys, xs = np.nonzero(lab[::4, ::4] == c)
                if ys.size:
                    pick = rng.choice(ys.size, size=min(64, ys.size), replace=False)
                    pts.append(np.stack([np.full(pick.size, i), ys[pick] * 4, xs[pick] * 4], axis=1))
            if pts:
                self.points[c] = np.concatenate(pts)
        cls = np.array(sorted(self.points), dtype=np.intp)  # empty for labels of class 0 only: no rare crops
        p = freq[cls] ** -0.5
        self.rare_classes, self.rare_p = cls, p / p.sum() if cls.size else p

    def _centre(self) -> tuple[int, float, float]:
        if self.rare_classes.size and self.rng.random() < self.cfg.rare_prob:
            c = self.rng.choice(self.rare_classes, p=self.rare_p)
            i, y, x = self.points[c][self.rng.integers(len(self.points[c]))]
            return int(i), float(y), float(x)
        i = int(self.rng.integers(len(self.images)))
        h, w = self.labels[i].shape
        return i, float(self.rng.uniform(0, h)), float(self.rng.uniform(0, w))

    def _negative_centre(self) -> tuple[int, float, float] | None:
        """A pixel of a hard-negative class (each present class equally likely), or None if none is present."""
        present = [c for c in self.cfg.negative_classes if c in self.points]
        if not present:
            return None
        pts = self.points[present[int(self.rng.integers(len(present)))]]
        i, y, x = pts[self.rng.integers(len(pts))]
        return int(i), float(y), float(x)

    def _mosaic_around(self, i: int, cy: float, cx: float):
        """A k x k mosaic holding image ``i`` in a random cell (image, label, soft map or None), and where
        (cy, cx) of image ``i`` lands."""
        rng, shape = self.rng, self.labels[i].shape
        k = int(rng.integers(2, self.cfg.mosaic_max_k + 1))
        same = [j for j in range(len(self.images)) if self.labels[j].shape == shape]
        picks = [int(j) for j in rng.choice(same, size=k * k)]
        cell = int(rng.integers(k * k))
        picks[cell] = i
        img, lab = mosaic([self.images[j] for j in picks], [self.labels[j] for j in picks], k)
        soft = _grid([self.soft[j] for j in picks], k, cv2.INTER_AREA) if self.soft is not None else None
        ch, cw = shape[0] // k, shape[1] // k
        return img, lab, soft, (cell // k) * ch + cy * ch / shape[0], (cell % k) * cw + cx * cw / shape[1]

    def sample(self) -> tuple[np.ndarray, ...]:
        cfg, rng = self.cfg, self.rng
        i, cy, cx = self._centre()
        img, lab = self.images[i], self.labels[i]
        soft = self.soft[i] if self.soft is not None else None
        if cfg.mosaic_prob and rng.random() < cfg.mosaic_prob:
            if cfg.negative_prob and rng.random() < cfg.negative_prob:
                i, cy, cx = self._negative_centre() or (i, cy, cx)
            img, lab, soft, cy, cx = self._mosaic_around(i, cy, cx)
        h, w = lab.shape  # a mosaic keeps image i's shape (its content shrunk by k)
        s = fit_scale(w, h, *cfg.working_box) * rng.uniform(*cfg.scale_range)
        half_src = cfg.crop / 2 / s
        # keep the crop inside the image where it fits (centres near edges slide inwards)
        cx = float(np.clip(cx, min(half_src, w / 2), max(w - half_src, w / 2)))
        cy = float(np.clip(cy, min(half_src, h / 2), max(h - half_src, h / 2)))
        angle = rng.uniform(0, 360) if rng.random() < cfg.free_rotation_prob else 90.0 * rng.integers(4)
        m = crop_matrix(cx, cy, angle, s, cfg.crop, rng)
        size = (cfg.crop, cfg.crop)
        out = cv2.warpAffine(img, m, size, flags=cv2.INTER_LINEAR, borderMode=cv2.BORDER_REFLECT_101)
        out_lab = cv2.warpAffine(lab, m, size, flags=cv2.INTER_NEAREST, borderValue=IGNORE_INDEX)
        out = jitter_colour(out, rng, cfg.contrast, cfg.brightness)
        if soft is None:
            return out, out_lab
        cells = cfg.crop // STRIDE
        out_soft = cv2.warpAffine(soft, soft_warp_matrix(m, lab.shape, soft.shape[:2]), (cells, cells),
                                  flags=cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT, borderValue=0)
        return out, out_lab, out_soft


class MixedSampler(_Batches):
    """Crops from two sets of images in a fixed proportion: each from the ``extra`` images with probability
    ``extra_share``, else from the ``base`` images, each set with its own rare-class centring. A fine-tune's
    replay (``TrainConfig.base_per_epoch``): its corrections keep their share of the batches however many base
    images the rest is drawn from. One generator, ``rng``, drives both, so a checkpoint of its state resumes
    the whole stream."""

    def __init__(self, base: tuple[list[np.ndarray], list[np.ndarray]],
                 extra: tuple[list[np.ndarray], list[np.ndarray]], extra_share: float, cfg: AugmentConfig,
                 seed: int = 0):
        if not 0.0 <= extra_share <= 1.0 or (extra_share < 1 and not base[0]) or (extra_share > 0 and not extra[0]):
            raise ValueError(f"extra_share {extra_share} with {len(base[0])} base and {len(extra[0])} extra images")
        self.rng, self.extra_share = np.random.default_rng(seed), extra_share
        self.base = CropSampler(*base, cfg, seed=seed, rng=self.rng) if base[0] else None
        self.extra = CropSampler(*extra, cfg, seed=seed, rng=self.rng) if extra[0] else None

    def sample(self) -> tuple[np.ndarray, ...]:
        extra = self.extra_share >= 1 or (self.extra_share > 0 and self.rng.random() < self.extra_share)
        return (self.extra if extra else self.base).sample()

