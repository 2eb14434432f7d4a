"""Distillation: a teacher's test-time ensemble as soft targets for a single-pass student.

The teacher is an exported model run as its most accurate (and 12x dearer) setting, e.g. ``--views d8
--policy tile --tile-scale 0.64`` (:class:`app.ml.segmenter.Segmenter`); its class probabilities at the
logits' 1/4 resolution of the scaled image are computed once per training image and cached as compact
uint8 arrays (H/4, W/4, C), ``round(255 * p)``, one ``.npy`` per image stem plus ``teacher.json`` naming
the teacher and its settings (:func:`build_cache`, :func:`load_cache`). A cache built for another teacher
or setting is refused, never silently mixed.

During training the soft map of an image is warped with the same affine map as its crop, straight to the
student's 1/4-resolution logit grid (:func:`soft_warp_matrix`), and :func:`kd_loss` adds the
temperature-scaled KL divergence KL(teacher || student) * T^2 (Hinton et al. 2015) over the pixels the
warp covered.
"""

from __future__ import annotations

import json
import os
from pathlib import Path

import numpy as np

SOFT_SCALE = 255.0
"""A probability p is stored as ``round(SOFT_SCALE * p)`` in a uint8."""
PROB_FLOOR = 1e-4
"""Smallest probability a decoded soft target holds (a stored 0 means p < 1/510)."""
STRIDE = 4
"""The student's logits are at 1/STRIDE of its input."""


def encode_probs(probs: np.ndarray) -> np.ndarray:
    """(C, h, w) float probabilities -> (h, w, C) uint8 (the cache's layout, OpenCV's channel order)."""
    return np.clip(np.rint(probs.transpose(1, 2, 0) * SOFT_SCALE), 0, 255).astype(np.uint8)


def teacher_soft_map(segmenter, image: np.ndarray) -> np.ndarray:
    """The teacher's uint8 soft map (h, w, C) of an RGB image, at its plan's 1/4 logit resolution (uncalibrated:
    the student learns the teacher's own probabilities; a temperature is fitted on the student afterwards)."""
    from app.ml.segmenter import softmax

    plan = segmenter.plan(image.shape[1], image.shape[0])
    return encode_probs(softmax(segmenter.logits(image, plan)))


def teacher_settings(model: str | Path, views: str, policy: str, tile_scale: float) -> dict:
    """What identifies a cache: the teacher's file (name and sha256) and how it was run."""
    from app.ml.model_card import load_card

    card = load_card(model)
    return {"model": Path(model).name, "sha256": card.sha256, "views": views, "policy": policy,
            "tile_scale": tile_scale, "encoding": f"uint8 round({SOFT_SCALE:g} p), (h/4, w/4, C)"}


def _check_settings(cache_dir: Path, settings: dict | None) -> dict:
    meta = cache_dir / "teacher.json"
    if not meta.is_file():
        raise FileNotFoundError(f"{cache_dir}: no teacher.json (not a soft-target cache)")
    stored = json.loads(meta.read_text())
    if settings is not None and stored != settings:
        raise ValueError(f"{cache_dir} holds soft targets of {stored}, not of {settings}")
    return stored


def build_cache(model: str | Path, images_dir: Path, stems: list[str], cache_dir: Path, views: str = "d8",
                policy: str = "tile", tile_scale: float = 0.64, threads: int | None = 1,
                on_progress=None) -> dict:
    """Soft maps of ``stems`` (``images_dir/STEM.jpg``) by the teacher ``model``, written to ``cache_dir``.

    Resumable: stems already cached are skipped; each file is written atomically. Returns the settings."""
    from app.imaging import read_image
    from app.ml.segmenter import Segmenter

    cache_dir.mkdir(parents=True, exist_ok=True)
    settings = teacher_settings(model, views, policy, tile_scale)
    if (cache_dir / "teacher.json").is_file():
        _check_settings(cache_dir, settings)
    else:
        (cache_dir / "teacher.json").write_text(json.dumps(settings, indent=1))
    segmenter = Segmenter.from_path(model, threads=threads, policy=policy, tile_scale=tile_scale, views=views)
    for n, stem in enumerate(stems):
        path = cache_dir / f"{stem}.npy"
        if not path.is_file():
            soft = teacher_soft_map(segmenter, read_image(images_dir / f"{stem}.jpg"))
            tmp = cache_dir / f".{stem}.tmp.npy"
            np.save(tmp, soft)
            os.replace(tmp, path)
        if on_progress is not None:
            on_progress(n + 1, len(stems))
    return settings


def load_cache(cache_dir: str | Path, stems: list[str], settings: dict | None = None,
               missing_ok: bool = False) -> tuple[dict, list[np.ndarray | None]]:
    """The cache's teacher settings and the soft maps of ``stems`` in order; refuses a cache of other
    ``settings`` (None: any teacher) and a missing stem, which with ``missing_ok`` (a cache still being built
    beside the training run) is None instead."""
    cache_dir = Path(cache_dir)
    stored = _check_settings(cache_dir, settings)
    missing = [s for s in stems if not (cache_dir / f"{s}.npy").is_file()]
    if missing and not missing_ok:
        raise FileNotFoundError(f"{cache_dir}: no soft targets for {len(missing)} images, e.g. {missing[0]}")
    return stored, [None if s in missing else np.load(cache_dir / f"{s}.npy") for s in stems]


def soft_warp_matrix(m: np.ndarray, image_shape: tuple[int, int], soft_shape: tuple[int, int]) -> np.ndarray:
    """The 2x3 affine map from soft-map pixels to the student's 1/4-resolution crop grid, given ``m``, the
    crop's map from image pixels to crop pixels (OpenCV's convention: integer coordinates at pixel centres).

    Soft pixel s covers image pixels [s, s + 1) / r (r = soft size / image size per axis), centre
    ``(s + 0.5) / r - 0.5``; logit cell q covers crop pixels [STRIDE q, STRIDE (q + 1)), centre
    ``STRIDE q + (STRIDE - 1) / 2``."""
    ry, rx = soft_shape[0] / image_shape[0], soft_shape[1] / image_shape[1]
    to_image = np.array([[1 / rx, 0, 0.5 / rx - 0.5], [0, 1 / ry, 0.5 / ry - 0.5], [0, 0, 1]])
    to_cell = np.array([[1 / STRIDE, 0, -(STRIDE - 1) / 2 / STRIDE], [0, 1 / STRIDE, -(STRIDE - 1) / 2 / STRIDE],
                        [0, 0, 1]])
    return (to_cell @ np.vstack([m, [0, 0, 1]]) @ to_image)[:2]


def kd_loss(student_logits, soft, temperature: float = 1.0):
    """Mean over covered pixels of KL(teacher || student) at ``temperature``, times T^2.

    ``student_logits``: (B, C, h, w) torch logits; ``soft``: (B, h, w, C) uint8 torch tensor of teacher
    probabilities (a warped cache entry: pixels outside the source image are all zero and left out). The
    teacher's probabilities are floored at :data:`PROB_FLOOR`, renormalised and sharpened or softened as
    ``p ** (1 / T)`` (the softmax of its log-probabilities at T)."""
    import torch

    q = soft.permute(0, 3, 1, 2).float()
    total = q.sum(1, keepdim=True)
    covered = (total[:, 0] >= SOFT_SCALE / 2).float()
    if not covered.any():
        return student_logits.sum() * 0
    log_t = torch.log(torch.clamp(q / total.clamp_min(1.0), min=PROB_FLOOR)) / temperature
    log_t = log_t - torch.logsumexp(log_t, 1, keepdim=True)
    log_s = torch.log_softmax(student_logits.float() / temperature, 1)
    kl = (log_t.exp() * (log_t - log_s)).sum(1)
    return (kl * covered).sum() / covered.sum() * temperature ** 2


def main(argv: list[str] | None = None) -> int:
    """``python -m app.training.distill MODEL --data SDD --split train.txt --out runs/soft/v4-d8``."""
    import argparse
    import sys

    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("model")
    p.add_argument("--data", default="../shared/data/sdd")
    p.add_argument("--split", default="train.txt")
    p.add_argument("--out", required=True)
    p.add_argument("--views", default="d8")
    p.add_argument("--policy", default="tile")
    p.add_argument("--tile-scale", type=float, default=0.64)
    p.add_argument("--threads", type=int, default=1)
    a = p.parse_args(argv)
    data = Path(a.data)
    stems = [s for s in (data / a.split).read_text().split() if s]

    def report(done: int, total: int) -> None:
        print(f"{done}/{total}", file=sys.stderr, flush=True)

    settings = build_cache(a.model, data / "images", stems, Path(a.out), a.views, a.policy, a.tile_scale,
                           a.threads, report)
    print(json.dumps({"images": len(stems), **settings}))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
