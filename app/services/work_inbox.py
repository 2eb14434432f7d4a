"""The annotator's inbox (issue 38): what awaits one labeller, each with the link that opens it.

``rejected``: media whose newest label is the caller's and was rejected, with the reviewer and the comment (the
fix is a new version over it: a rejected label is not submitted again as it was). ``drafts``: media whose newest
label is the caller's unsubmitted draft, those carried to video frames (app.services.video.frames.propagate) marked
with where they came from; :func:`app.services.labels.submit_many` submits them in one batch. ``submitted``: the
caller's labels awaiting a reviewer. ``queue``: images nobody has labelled yet, most uncertain first by the
review priority the flight's review walk uses (app.services.media.review), the first :data:`QUEUE_SIZE`.
"""

from __future__ import annotations

from sqlalchemy import exists, func, select
from sqlalchemy.orm import Session, selectinload

from app import models
from app.services import risk_tables
from app.services.media import latest_prediction
from app.services.media import review as review_priority
from app.services.video import frames
from app.services.video import runs as video_runs
from app.storage import Storage
from app.vocabulary import JobStatus, LabelStatus

QUEUE_SIZE = 10
"""How many unlabelled images the queue offers (the most uncertain first)."""


def _where(session: Session, media: models.Media, flight: models.Flight) -> dict:
    """What every row says of its media: ids, name (a frame: its video and time), flight."""
    facts = video_runs.frame_facts(session, media)
    return {"media_id": media.id, "kind": media.kind, "title": video_runs.frame_title(session, media),
            "filename": media.filename, "flight_id": flight.id, "flight_name": flight.name,
            "frame": {k: facts[k] for k in ("video_media_id", "video_filename", "index", "t_s")} if facts else None}


def _newest_labels(session: Session, author: str):
    """(label, media, flight) of every media whose newest label version is ``author``'s, newest change first."""
    newest = (select(models.Label.media_id, func.max(models.Label.version).label("version"))
              .group_by(models.Label.media_id).subquery())
    return session.execute(
        select(models.Label, models.Media, models.Flight)
        .join(newest, (newest.c.media_id == models.Label.media_id) & (newest.c.version == models.Label.version))
        .join(models.Media, models.Media.id == models.Label.media_id)
        .join(models.Flight, models.Flight.id == models.Media.flight_id)
        .where(models.Label.author == author)
        .order_by(func.coalesce(models.Label.reviewed_at, models.Label.submitted_at, models.Label.created_at).desc(),
                  models.Label.id.desc()))


def _queue(session: Session, storage: Storage) -> list[dict]:
    """Unlabelled images with a finished prediction, highest review priority first (:data:`QUEUE_SIZE`)."""
    table = risk_tables.resolve(session, None)
    rows = session.scalars(select(models.Media).where(
        models.Media.kind == "image", ~exists().where(models.Label.media_id == models.Media.id))
        .order_by(models.Media.id).options(selectinload(models.Media.predictions), selectinload(models.Media.flight)))
    scored = []
    for m in rows:
        pred = latest_prediction(m)
        if pred is None or pred.status != JobStatus.DONE:
            continue
        got = review_priority(storage, m, table)
        if got is not None:
            scored.append((got["score"], m))
    scored.sort(key=lambda p: -p[0])  # stable: ties in upload order
    return [_where(session, m, m.flight) | {"score": score, "url": f"/media/{m.id}?order=uncertainty"}
            for score, m in scored[:QUEUE_SIZE]]


def inbox(session: Session, storage: Storage, username: str) -> dict:
    """The caller's rejected labels, drafts, submitted labels and the uncertainty queue (module docstring)."""
    out: dict[str, list[dict]] = {"rejected": [], "drafts": [], "submitted": []}
    for label, media, flight in _newest_labels(session, username):
        row = _where(session, media, flight) | {"label_id": label.id, "version": label.version,
                                                "changed_share": label.changed_share, "status": label.status}
        if label.status == LabelStatus.REJECTED:
            out["rejected"].append(row | {"reviewer": label.reviewer, "reviewed_at": label.reviewed_at,
                                          "comment": label.review_comment,
                                          "url": f"/media/{media.id}?compare={label.id}"})
        elif label.status == LabelStatus.DRAFT:
            out["drafts"].append(row | {"propagated_from": frames.propagated_note(media, label),
                                        "saved_at": label.created_at, "url": f"/media/{media.id}"})
        elif label.status == LabelStatus.SUBMITTED:
            out["submitted"].append(row | {"submitted_at": label.submitted_at, "url": f"/media/{media.id}"})
    return out | {"queue": _queue(session, storage), "queue_size": QUEUE_SIZE}
