"""Model versions: the registry of ONNX models (shipped/configured file, or made by retraining), exactly
one active; activating one swaps the model the worker runs, and every prediction links the version it used."""

from __future__ import annotations

from pathlib import Path

from sqlalchemy import select, update
from sqlalchemy.orm import Session

from app import models
from app.ml.model_card import ModelCard, ModelCardError, load_card
from app.ml.shipped import shipped_models
from app.services import audit
from app.services.errors import Conflict, NotFound
from app.services.predictions import ModelHandle


def list_all(session: Session) -> list[models.ModelVersion]:
    return list(session.scalars(select(models.ModelVersion).order_by(models.ModelVersion.id)))


def get(session: Session, version_id: int) -> models.ModelVersion:
    row = session.get(models.ModelVersion, version_id)
    if row is None:
        raise NotFound(f"model version {version_id} not found")
    return row


def active(session: Session) -> models.ModelVersion | None:
    return session.scalars(select(models.ModelVersion).where(models.ModelVersion.is_active.is_(True))).first()


def by_sha(session: Session, sha256: str) -> models.ModelVersion | None:
    return session.scalars(select(models.ModelVersion).where(models.ModelVersion.sha256 == sha256)).first()


def register(session: Session, card: ModelCard, path: Path, *, source: str = "file", parent_id: int | None = None,
             metrics: dict | None = None, actor: str = "system") -> models.ModelVersion:
    """Add a version for the model at ``path`` (idempotent by sha256); committed, not activated."""
    row = by_sha(session, card.sha256)
    if row is not None:
        return row
    row = models.ModelVersion(name=card.name, version=card.version, sha256=card.sha256,
                              architecture=card.architecture, path=str(Path(path).resolve()), parent_id=parent_id,
                              source=source, metrics=metrics, is_active=False, created_by=actor)
    session.add(row)
    session.flush()
    session.execute(update(models.Prediction)  # link earlier predictions made by this model (by its sha256)
                    .where(models.Prediction.model_sha256 == card.sha256, models.Prediction.model_version_id.is_(None))
                    .values(model_version_id=row.id))
    audit.record(session, actor=actor, action="model.register", object_type="model_version", object_id=row.id,
                 after=card.sha256[:12])
    session.commit()
    return row


def _load(handle: ModelHandle, row: models.ModelVersion, threads: int | None) -> None:
    from app.ml.segmenter import Segmenter

    seg = Segmenter.from_path(row.path, threads=threads, views=handle.views)
    if seg.card.sha256 != row.sha256:
        raise Conflict(f"{row.path} is not model version {row.id} any more (sha256 differs)")
    handle.segmenter, handle.status = seg, f"{seg.card.name} {seg.card.version} ({seg.card.sha256[:12]})"


def activate(session: Session, handle: ModelHandle, version_id: int, *, actor: str,
             threads: int | None = None) -> models.ModelVersion:
    """Make ``version_id`` the model new predictions use (loads it first: a broken file changes nothing)."""
    row = get(session, version_id)
    if not Path(row.path).is_file():
        raise Conflict(f"model file {row.path} of version {row.id} is missing")
    _load(handle, row, threads)
    before = active(session)
    if before is not None and before.id != row.id:
        before.is_active = False
        session.flush()
    row.is_active = True
    audit.record(session, actor=actor, action="model.activate", object_type="model_version", object_id=row.id,
                 before=before.id if before else None, after=row.id)
    session.commit()
    return row


def sync(session: Session, handle: ModelHandle, threads: int | None = None) -> None:
    """At start-up: run the active version if there is one (and its file is there); else register the
    configured model and make it active. When the configured model is a shipped one, every shipped version
    is registered too (not activated), so an older shipped model can be chosen again."""
    seg, shipped = handle.segmenter, shipped_models()
    if seg is not None and seg.model_path is not None and seg.model_path.resolve() in shipped:
        for path in shipped:
            register(session, load_card(path, verify=False), path, source="shipped")
    current = active(session)
    if current is not None and Path(current.path).is_file():
        if handle.segmenter is None or handle.segmenter.card.sha256 != current.sha256:
            try:
                _load(handle, current, threads)
            except Exception as exc:  # keep the configured model; the registry says which one is active
                handle.status += f" (active version {current.id} failed to load: {exc})"
        return
    if seg is None or seg.model_path is None:
        return
    row = register(session, seg.card, seg.model_path)
    if current is None:
        row.is_active = True
        session.commit()


def card_of(row: models.ModelVersion) -> ModelCard:
    return load_card(row.path, verify=False)


CARD_FIGURES = ("class_miou", "risk_miou", "person_iou", "high_risk_called_safe", "people_called_safe", "images",
                "images_per_s")
"""The figures of a card's validation the Models page puts side by side (higher is better for the IoUs, lower for
the two 'called safe' shares)."""


def card_figures(row: models.ModelVersion) -> dict:
    """What version ``row``'s card says it scored on its validation set (:data:`CARD_FIGURES`, None where the card
    has no such figure), on which CPU, and ``error`` when its card cannot be read (issue 38: the Models page)."""
    try:
        extra = card_of(row).extra
    except (ModelCardError, OSError, ValueError) as exc:
        return dict.fromkeys(CARD_FIGURES) | {"cpu": None, "error": str(exc)}
    mt = extra.get("metrics") or {}
    cpu = mt.get("cpu") or {}
    return {"class_miou": (mt.get("classes") or {}).get("miou"), "risk_miou": (mt.get("risk") or {}).get("miou"),
            **{k: mt.get(k) for k in CARD_FIGURES[2:]},
            "cpu": " ".join(str(cpu[k]) for k in ("model", "int8_path") if cpu.get(k)) or None, "error": None}
