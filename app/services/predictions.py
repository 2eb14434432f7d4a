"""Running a prediction job: decode the stored image, segment it, store mask + confidence, record provenance."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np
from sqlalchemy import select
from sqlalchemy.orm import Session

from app import models
from app.config import Settings
from app.maps.ground import media_scale
from app.maps.images import media_rgb
from app.maps.layers import encode_probs
from app.ml.model_card import ModelCardError
from app.ml.segmenter import Segmentation, Segmenter
from app.ml.shipped import ModelNotInstalled, resolve_model
from app.prediction import plan_for
from app.risk.maps import class_shares
from app.risk.render import encode_png, quantize_confidence
from app.services import jobs
from app.storage import Storage


@dataclass
class ModelHandle:
    """The loaded segmenter, or the reason there is none (shown by /healthz and on failed jobs)."""

    segmenter: Segmenter | None
    status: str
    views: str = "none"  # test-time views every model this handle loads runs with (Settings.views)

    @classmethod
    def load(cls, settings: Settings) -> ModelHandle:
        try:
            path: Path = resolve_model(settings.model)
            seg = Segmenter.from_path(path, threads=settings.threads, views=settings.views)
        except (ModelNotInstalled, ModelCardError, OSError) as exc:
            return cls(None, f"no model installed: {exc}", settings.views)
        except Exception as exc:  # onnxruntime refuses a corrupt file with its own error types
            return cls(None, f"no model installed: {path} could not be loaded ({exc})", settings.views)
        return cls(seg, f"{seg.card.name} {seg.card.version} ({seg.card.sha256[:12]})", settings.views)


@dataclass(frozen=True)
class StoredOutputs:
    """What a prediction stores of a segmentation: the class-id and confidence PNGs, the probabilities' npz."""

    mask_png: bytes
    confidence_png: bytes
    probs_npz: bytes
    class_shares: list[float]


def encode_outputs(out: Segmentation) -> StoredOutputs:
    """The stored forms of ``out`` (bench/inference.py times a photo from its bytes to these)."""
    return StoredOutputs(encode_png(out.class_ids.astype(np.uint8), compression=6),
                         encode_png(quantize_confidence(out.confidence), 6), encode_probs(out.probs),
                         class_shares(out.class_ids))


def run(session: Session, storage: Storage, model: ModelHandle, job: models.Job) -> None:
    """Do ``job`` (already claimed); raise on failure, the worker records the error."""
    if model.segmenter is None:
        raise RuntimeError(model.status)
    seg, media, pred = model.segmenter, job.media, job.prediction
    jobs.progress(session, job, 0.05, "decoding image")
    rgb = media_rgb(storage, media)
    plan = plan_for(seg, rgb.shape[1], rgb.shape[0], media_scale(media))
    jobs.progress(session, job, 0.15, f"segmenting ({plan.tiles} tile{'s' if plan.tiles > 1 else ''})")
    out = seg.predict(rgb, plan)
    jobs.progress(session, job, 0.85, "saving masks")
    files = encode_outputs(out)
    pred.mask_sha256 = storage.put("mask", files.mask_png)
    pred.confidence_sha256 = storage.put("confidence", files.confidence_png)
    pred.probs_sha256 = storage.put("probs", files.probs_npz)
    pred.class_shares = files.class_shares
    pred.timings_ms = {k: round(v, 1) for k, v in out.timings_ms.items()}
    pred.scale = plan.to_dict()
    pred.domain = out.domain.to_dict() if out.domain else None
    pred.model_name, pred.model_version, pred.model_sha256 = seg.card.name, seg.card.version, seg.card.sha256
    pred.model_version_id = session.scalar(select(models.ModelVersion.id)  # the registry row (issue 6)
                                           .where(models.ModelVersion.sha256 == seg.card.sha256))
    jobs.finish(session, job)
