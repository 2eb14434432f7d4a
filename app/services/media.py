"""Media views: one media with its latest prediction, job and risk summary; a flight's gallery list.

Media of kind ``frame`` (a sampled video frame, app.services.video.runs) are not uploads: the gallery, prev/next,
flight counts and reports list only :data:`LISTED` media (:func:`uploads`)."""

from __future__ import annotations

from typing import Literal

from sqlalchemy import select
from sqlalchemy.orm import Session, selectinload

from app import models
from app.maps import layers
from app.maps.ground import media_scale
from app.risk.buffers import NONE as NO_BUFFERS
from app.risk.buffers import SafetyBuffers
from app.risk.decision import DecisionRule, default_rule
from app.risk.maps import fold_class_shares
from app.risk.review import balanced_order
from app.risk.tables import RiskTable
from app.risk.taxonomy import PERSON_CLASS_ID
from app.schemas import JobPublic, MediaPublic, PredictionBrief, PredictionPublic, RiskSummary
from app.services import job_kinds
from app.services import labels as label_service
from app.services.errors import NotFound
from app.services.video.runs import FRAME_KIND
from app.storage import Storage
from app.vocabulary import JobStatus, MediaKind

SortKey = Literal["uploaded", "name", "max_level", "person_share", "status", "uncertainty", "high_doubt"]
LISTED = models.Media.kind != FRAME_KIND
"""The media a flight lists: its uploads (images and videos), not the sampled video frames."""


def uploads(session: Session, flight_id: int) -> list[models.Media]:
    """A flight's uploads (:data:`LISTED`), in upload order; its frames are never loaded."""
    return list(session.scalars(select(models.Media).where(models.Media.flight_id == flight_id, LISTED)
                                .order_by(models.Media.id)))


def get(session: Session, media_id: int) -> models.Media:
    media = session.get(models.Media, media_id)
    if media is None:
        raise NotFound(f"media {media_id} not found")
    return media


def latest_prediction(media: models.Media) -> models.Prediction | None:
    return media.predictions[-1] if media.predictions else None


def history(session: Session, media: models.Media) -> list[PredictionBrief]:
    """Every prediction of ``media``, oldest first, each with the versions of the labels that corrected it."""
    corrected: dict[int, list[int]] = {}
    for pred_id, version in session.execute(select(models.Label.prediction_id, models.Label.version)
                                            .where(models.Label.media_id == media.id).order_by(models.Label.version)):
        corrected.setdefault(pred_id, []).append(version)
    return [PredictionBrief.model_validate(p).model_copy(update={"label_versions": corrected.get(p.id, [])})
            for p in media.predictions]


CLASS_SHARES_RULE = "argmax (from the stored class shares)"
VIDEO_RULE = "argmax (a video: the mean class shares of its sampled frames)"
ORTHO_RULE = ("the orthomosaic's run (its risk COG: the default table, the shipped decision rule and the default "
              "safety buffers when it ran)")


def risk_summary(class_shares: list[float], table: RiskTable, rule: str = CLASS_SHARES_RULE) -> RiskSummary:
    """Level shares of a prediction under ``table``, from its stored class shares (no mask needed): argmax."""
    return _summary(table, fold_class_shares(class_shares, table.levels), class_shares[PERSON_CLASS_ID], rule)


def _summary(table: RiskTable, shares: list[float], person_share: float, rule: str,
             rule_name: str | None = None, uncertain: tuple[float, ...] | list[float] | None = None) -> RiskSummary:
    uncertain = list(uncertain) if uncertain is not None else [0.0] * len(shares)
    present = [lv for lv, s in enumerate(shares) if s > 0] + [lv for lv, s in enumerate(uncertain) if s > 0]
    return RiskSummary(table_id=table.id, level_shares=shares, max_level=max(present) if present else None,
                       person_share=person_share, rule=rule, rule_name=rule_name or rule,
                       uncertain_share=sum(uncertain), uncertain_shares=uncertain)


def public(media: models.Media, table: RiskTable, neighbours: tuple[int | None, int | None] = (None, None)
           ) -> MediaPublic:
    out = MediaPublic.model_validate(media)
    pred = latest_prediction(media)
    if pred is not None:
        job = JobPublic.model_validate(pred.job) if pred.job else None
        out.prediction = PredictionPublic.model_validate(pred).model_copy(update={"job": job})
        if pred.status == JobStatus.DONE and pred.class_shares:
            out.risk = risk_summary(pred.class_shares, table)
    out.prev_id, out.next_id = neighbours
    return out


def with_rule_shares(out: MediaPublic, storage: Storage, media: models.Media, table: RiskTable,
                     rule: DecisionRule, buffers: SafetyBuffers = NO_BUFFERS, label: models.Label | None = None
                     ) -> MediaPublic:
    """``out`` with ``risk_rule``: the level shares of the map the viewer shows (the map of record ``label``
    when given, else the prediction; table, decision rule, safety buffers)."""
    pred = latest_prediction(media)
    if out.risk is None or pred is None or not pred.mask_sha256:
        return out
    got = layers.map_shares(storage, media, pred, table, rule, buffers, label)
    out.risk_rule = _summary(table, list(got.level_shares), got.person_share, got.rule, got.rule_name, got.uncertain)
    out.risk_rule.record = label_service.provenance(label)
    scale = media_scale(media)
    out.risk_rule.buffers = buffers.to_dict(scale.metres_per_pixel if scale else None)
    return out


WalkOrder = Literal["uploaded", "uncertainty", "high_doubt", "balanced"]
"""A review walk's order: upload order, the review priority (``review["score"]``) or the doubt about people and
vehicles (``review["high_doubt"]``), highest first, or ``balanced``, the images to correct for retraining: in turn
the highest doubt about people and vehicles and the image that adds most doubt of classes not yet covered
(app/risk/review.py ``balanced_order``; bench/corrections.py's ``balanced`` strategy)."""


def review(storage: Storage, media: models.Media, table: RiskTable, rule: DecisionRule | None = None
           ) -> dict | None:
    """The latest prediction's review priority under ``table`` and ``rule`` (default: the shipped rule):
    app/risk/review.py from the stored probabilities, else the mean uncertainty at neutral weight; None
    without a finished prediction."""
    return layers.review_priority(storage, latest_prediction(media), table,
                                  rule if rule is not None else default_rule())


def _review_key(item: dict | None, key: str = "score") -> float:
    return item[key] if item and item.get(key) is not None else -1.0


def neighbours(session: Session, media: models.Media, order: WalkOrder, storage: Storage, table: RiskTable
               ) -> tuple[int | None, int | None]:
    """Previous and next media ids in the same flight, in upload order or, for a review walk, highest first by
    the :func:`review` priority under ``table`` (``uncertainty``) or by its doubt about people and vehicles
    (``high_doubt``), or in :func:`walk_ids`'s ``balanced`` order; unscored media last, in upload order; none for
    a video frame."""
    if media.kind == FRAME_KIND:
        return None, None
    listed = select(models.Media.id).where(models.Media.flight_id == media.flight_id, LISTED).order_by(models.Media.id)
    if order != "uploaded":  # only a review walk needs the predictions
        rows = list(session.scalars(select(models.Media).where(models.Media.id.in_(listed.scalar_subquery()))
                                    .order_by(models.Media.id).options(selectinload(models.Media.predictions))))
        ids = walk_ids([(m.id, review(storage, m, table)) for m in rows], order)
    else:
        ids = list(session.scalars(listed))
    i = ids.index(media.id)
    return (ids[i - 1] if i > 0 else None), (ids[i + 1] if i + 1 < len(ids) else None)


def walk_ids(scored: list[tuple[int, dict | None]], order: WalkOrder) -> list[int]:
    """The ids of ``(id, review)`` pairs (in upload order) in a review walk's ``order``: by ``review["score"]``
    (``uncertainty``) or ``review["high_doubt"]``, highest first (ties in upload order), or ``balanced``: the
    media whose review holds class doubts in :func:`app.risk.review.balanced_order` of their ``high_doubt``;
    the rest (unscored, or for ``balanced`` scored without probabilities) after them in the same turn."""
    if order == "balanced":
        full = [(i, r) for i, r in scored if r and r.get("class_doubt") and r.get("high_doubt") is not None]
        picked = [full[k][0] for k in balanced_order([r["high_doubt"] for _, r in full],
                                                     [r["class_doubt"] for _, r in full])] if full else []
        taken = set(picked)
        return picked + walk_ids([(i, r) for i, r in scored if i not in taken], "high_doubt")
    key = "score" if order == "uncertainty" else "high_doubt"
    return [i for i, r in sorted(scored, key=lambda p: -_review_key(p[1], key))]  # stable


def _add_label_states(session: Session, flight: models.Flight, items: list[MediaPublic]) -> None:
    newest: dict[int, models.Label] = {}
    for row in session.scalars(select(models.Label).join(models.Media).where(models.Media.flight_id == flight.id)
                               .order_by(models.Label.version)):
        newest[row.media_id] = row
    for m in items:
        if m.id in newest:
            m.label_status, m.label_version = newest[m.id].status, newest[m.id].version


def domain_state(m: MediaPublic) -> str:
    """``inside``, ``outside`` or ``unchecked`` (no finished prediction, or nothing to check it against)."""
    check = m.prediction.domain if m.prediction else None
    if not check or check.get("in_domain") is None:
        return "unchecked"
    return "inside" if check["in_domain"] else "outside"


def _gallery_risk(out: MediaPublic, storage: Storage | None, media: models.Media, table: RiskTable,
                  rule: DecisionRule, record: models.Label | None) -> None:
    """``out.risk`` as the gallery shows it: the map of record's shares (an accepted label), else the
    prediction's under ``rule`` from its stored probabilities (cached, at their resolution), else argmax from
    the class shares; ``risk.rule`` says which (layers.summary_shares), ``risk.record`` whose map."""
    pred = latest_prediction(media)
    if out.risk is None or pred is None:
        return
    if media.kind == "video":
        out.risk.rule = out.risk.rule_name = VIDEO_RULE
        return
    if media.kind == MediaKind.ORTHO:  # no whole-image map: the shares its ortho job counted on its risk COG
        result = (pred.job.result if pred.job else None) or {}
        if "level_shares" in result:
            out.risk = _summary(table, [result["level_shares"][str(lv)] for lv in range(len(out.risk.level_shares))],
                                out.risk.person_share, ORTHO_RULE)
            out.risk.max_level = result["max_level"]
        return
    if storage is None:  # a caller without the stored files: argmax from the class shares (public's)
        return
    got = layers.summary_shares(storage, pred, table, rule, record)
    out.risk = _summary(table, list(got.level_shares), got.person_share, got.rule, got.rule_name, got.uncertain)
    out.risk.record = label_service.provenance(record if got.from_label else None)


def gallery(session: Session, flight: models.Flight, table: RiskTable, sort: SortKey = "uploaded",
            descending: bool = False, status: str | None = None, min_level: int | None = None,
            label_status: str | None = None, domain: str | None = None, name: str | None = None,
            storage: Storage | None = None, rule: DecisionRule | None = None) -> list[MediaPublic]:
    """A flight's media, filtered by prediction status / max level present / newest label's review state
    (``label_status``: draft, submitted, accepted, rejected, or 'none') / validated-domain check of the latest
    prediction (``domain``: inside, outside, unchecked) / file name containing ``name`` (any case), sorted by
    ``sort``. Level shares, max level and person share (``risk``; its filter and sorts) are the map of record's
    (an accepted label), else under the decision ``rule`` (default: the shipped rule) from the stored
    probabilities, else argmax (``risk.rule`` says which); without ``storage``, argmax from the class shares."""
    rule = rule if rule is not None else default_rule()
    rows = session.scalars(
        select(models.Media).where(models.Media.flight_id == flight.id, LISTED).order_by(models.Media.id)
        .options(selectinload(models.Media.predictions).selectinload(models.Prediction.job))
    )
    media = [m for m in rows if not name or name.casefold() in m.filename.casefold()]
    records = {lab.media_id: lab for lab in label_service.accepted(session, flight.id)}
    items = []
    for m in media:
        items.append(public(m, table))
        _gallery_risk(items[-1], storage, m, table, rule, records.get(m.id))
        if storage is not None:
            items[-1].review = review(storage, m, table, rule)
    _add_label_states(session, flight, items)
    if any(m.prediction and m.prediction.job and m.prediction.job.status == JobStatus.QUEUED for m in items):
        positions = job_kinds.queue_positions(session)
        for m in items:
            if m.prediction and m.prediction.job and m.prediction.job.status == JobStatus.QUEUED:
                m.prediction.job.queue_position = positions.get(m.prediction.job.id)
    if label_status:
        items = [m for m in items if (m.label_status or "none") == label_status]
    if status:
        items = [m for m in items if m.prediction and m.prediction.status == status]
    if domain:
        items = [m for m in items if domain_state(m) == domain]
    if min_level is not None:
        items = [m for m in items if m.risk and m.risk.max_level is not None and m.risk.max_level >= min_level]
    keys = {
        "uploaded": lambda m: m.id,
        "name": lambda m: m.filename.lower(),
        "max_level": lambda m: -1 if not m.risk or m.risk.max_level is None else m.risk.max_level,
        "person_share": lambda m: m.risk.person_share if m.risk else -1.0,
        "status": lambda m: m.prediction.status if m.prediction else "",
        # the review priority (uncertainty weighted towards level 4-5 and rule-flipped pixels; needs ``storage``);
        # unscored last when descending
        "uncertainty": lambda m: _review_key(m.review),
        # the doubt about ground that may hold people or vehicles, whatever the map says (ReviewScore.high_doubt)
        "high_doubt": lambda m: _review_key(m.review, "high_doubt"),
    }
    return sorted(items, key=keys[sort], reverse=descending)
