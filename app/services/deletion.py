"""Deleting a media (with its predictions, jobs, labels, video runs and sampled frames) or a whole flight,
audited, in one transaction; refused while a job of it runs (cancel or let it finish first).

Stored files are content-addressed and may be shared, so they are not removed here: once no row names them,
the start-up sweep (``app.services.stored_files``) removes them after its grace period.
"""

from __future__ import annotations

from sqlalchemy import delete, func, select
from sqlalchemy.orm import Session

from app import models
from app.services import audit
from app.services.errors import Conflict
from app.vocabulary import JobStatus


def _frames_of(session: Session, video: models.Media) -> list[int]:
    """Ids of the frame media sampled from a video (the database also cascades its deletion to them)."""
    return list(session.scalars(select(models.Media.id).where(models.Media.video_media_id == video.id)
                                .order_by(models.Media.id)))


def _refuse_if_running(session: Session, media_ids: list[int], what: str) -> None:
    running = session.scalar(select(func.count()).select_from(models.Job).where(
        models.Job.media_id.in_(media_ids), models.Job.status.in_((JobStatus.RUNNING, JobStatus.CANCELLING)))) or 0
    if running:
        raise Conflict(f"{what} has {running} running job(s): cancel them or let them finish, then delete")


def delete_media(session: Session, media: models.Media, *, actor: str) -> dict:
    """Delete ``media`` (and, for a video, its frames' media); returns what went."""
    ids = [media.id, *(_frames_of(session, media) if media.kind == "video" else [])]
    _refuse_if_running(session, ids, f"media {media.id}")
    labels = session.scalar(select(func.count()).select_from(models.Label).where(models.Label.media_id.in_(ids)))
    gone = {"media_ids": ids, "labels": int(labels or 0), "filename": media.filename}
    audit.record(session, actor=actor, action="media.delete", object_type="media", object_id=media.id,
                 before=media.sha256, detail=gone)
    session.execute(delete(models.Media).where(models.Media.id.in_(ids)))
    session.commit()
    return gone


def delete_flight(session: Session, flight: models.Flight, *, actor: str) -> dict:
    """Delete ``flight`` with all its media; returns what went."""
    ids = list(session.scalars(select(models.Media.id).where(models.Media.flight_id == flight.id)))
    _refuse_if_running(session, ids, f"flight {flight.id}")
    gone = {"name": flight.name, "media": len(ids)}
    audit.record(session, actor=actor, action="flight.delete", object_type="flight", object_id=flight.id,
                 before=flight.name, detail=gone)
    session.execute(delete(models.Media).where(models.Media.id.in_(ids)))
    session.execute(delete(models.Flight).where(models.Flight.id == flight.id))
    session.commit()
    return gone
