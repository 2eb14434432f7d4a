"""The annotator's inbox (issue 38): what awaits one labeller, each with the link that opens it.

``rejected``: media whose newest label is the caller's and was rejected, with the reviewer and the comment (the
fix is a new version over it: a rejected label is not submitted again as it was). ``drafts``: media whose newest
label is the caller's unsubmitted draft, those carried to video frames (app.services.video.frames.propagate) marked
with where they came from; :func:`app.services.labels.submit_many` submits them in one batch. ``submitted``: the
caller's labels awaiting a reviewer. ``assigned``: images and video frames an analyst assigned to the caller
(:func:`assign`, ``media.assignee``) that no submitted or accepted label covers yet. ``queue``: images nobody
has labelled yet or been assigned, most uncertain first by the review priority the flight's review walk uses
(app.services.media.review), the first :data:`QUEUE_SIZE` (ranked among :data:`CANDIDATES`).
"""

from __future__ import annotations

from sqlalchemy import exists, func, select
from sqlalchemy.orm import Session, selectinload

from app import models, policy
from app.services import audit, risk_tables
from app.services.errors import Invalid
from app.services.media import latest_prediction
from app.services.media import review as review_priority
from app.services.video import frames
from app.services.video import runs as video_runs
from app.storage import Storage
from app.vocabulary import JobStatus, LabelStatus

QUEUE_SIZE = 10
"""How many unlabelled images the queue offers (the most uncertain first)."""
CANDIDATES = 50
"""How many unlabelled images, those of highest mean uncertainty (the domain check's score, stored with the
prediction), are ranked by the review priority (which reads each one's stored probabilities): the inbox's
cost stays bounded however many images the installation holds."""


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
    """Unlabelled images nobody is assigned, with a finished prediction, highest review priority first
    (:data:`QUEUE_SIZE`), among the :data:`CANDIDATES` of highest stored mean uncertainty."""
    table = risk_tables.resolve(session)
    rows = session.scalars(select(models.Media).where(
        models.Media.kind == "image", models.Media.assignee.is_(None),
        ~exists().where(models.Label.media_id == models.Media.id))
        .order_by(models.Media.id).options(selectinload(models.Media.predictions), selectinload(models.Media.flight)))
    done = [m for m in rows if (pred := latest_prediction(m)) is not None and pred.status == JobStatus.DONE]
    done.sort(key=lambda m: -((latest_prediction(m).domain or {}).get("score") or 0.0))  # stable
    scored = []
    for m in done[:CANDIDATES]:
        got = review_priority(storage, m, table)
        if got is not None:
            scored.append((got["score"], m))
    scored.sort(key=lambda p: -p[0])  # stable: ties in upload order
    return [_where(session, m, m.flight) | {"score": score, "url": f"/media/{m.id}?order=uncertainty"}
            for score, m in scored[:QUEUE_SIZE]]


def assign(session: Session, media: models.Media, username: str | None, *, actor: str) -> models.Media:
    """Assign an image or video frame to a labeller (an active admin, analyst or annotator), or to nobody
    (``None``); audited as ``media.assign``."""
    if media.kind == "video":
        raise Invalid(f"media {media.id} is a video: assign its sampled frames, or the images")
    if username is not None:
        user = session.scalars(select(models.User).where(models.User.username == username)).first()
        if user is None or user.disabled or user.role not in policy.LABELLERS:
            raise Invalid(f"username: {username!r} is not an active user who labels (admin, analyst, annotator)")
    before, media.assignee = media.assignee, username
    audit.record(session, actor=actor, action="media.assign", object_type="media", object_id=media.id,
                 before=before, after=username)
    session.commit()
    return media


def _assigned(session: Session, username: str) -> list[dict]:
    """The media assigned to ``username`` whose newest label (anyone's) is neither submitted nor accepted."""
    newest = (select(models.Label.media_id, func.max(models.Label.version).label("version"))
              .group_by(models.Label.media_id).subquery())
    done = exists().where(models.Label.media_id == models.Media.id, newest.c.media_id == models.Label.media_id,
                          newest.c.version == models.Label.version,
                          models.Label.status.in_((LabelStatus.SUBMITTED, LabelStatus.ACCEPTED)))
    rows = session.scalars(select(models.Media).where(models.Media.assignee == username, ~done)
                           .order_by(models.Media.id).options(selectinload(models.Media.flight)))
    return [_where(session, m, m.flight) | {"url": f"/media/{m.id}"} for m in rows]


def inbox(session: Session, storage: Storage, username: str) -> dict:
    """The caller's rejected labels, drafts, submitted labels, assigned media and the uncertainty queue (module
    docstring)."""
    out: dict[str, list[dict]] = {"rejected": [], "drafts": [], "submitted": []}
    out["assigned"] = _assigned(session, username)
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
