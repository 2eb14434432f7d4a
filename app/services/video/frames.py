"""Corrections of video frames. Every sampled frame is a media of kind ``frame`` (app.services.video.runs: its JPEG,
one finished Prediction per run that sampled it), so the viewer, the mask editor and every label endpoint
(versions with lineage, 409 merge, submit, review), the label export and retraining treat it like an uploaded
image, with the same code. A frame media belongs to the video frame (``video_media_id``, ``frame_index``), not
to a run: when the video is reprocessed, a run that samples the same frame again shows the same correction at
its new position, and corrections of frames the new run does not sample stay listed, detached. Its file name
carries the video's media id, the frame index and the time (``<video>_media<ID>_frame<INDEX>_t<SECONDS>s.jpg``),
and so does its name in the label export.

A correction is carried to the neighbouring sampled frames by :func:`propagate` (issue 17): each neighbour's
label is the source label warped by the homography from the source frame to it (estimated directly, not
chained, by :mod:`app.video.propagation`, only where the alignment is good enough), saved as a **draft** over
the neighbour's prediction for the annotator to accept or edit; ``media.video['propagated']`` of the
neighbour says which version was carried from where, so the timeline can mark it until someone edits it.
"""

from __future__ import annotations

import cv2
import numpy as np
from sqlalchemy import exists, select
from sqlalchemy.orm import Session

from app import models
from app.maps.images import read_png
from app.risk.render import encode_png
from app.services import audit, labels
from app.services.errors import Conflict, Invalid
from app.services.media import get as get_media
from app.services.video import runs as video_runs
from app.storage import Storage
from app.video.propagation import MIN_INLIER_SHARE, MIN_INLIERS, carry_label
from app.vocabulary import ACTIVE


def corrections(session: Session, video_media_id: int, run_frames: list[models.Frame]) -> list[dict]:
    """Every labelled frame of the video, sampled in any run: media id, frame index and time, newest label
    version and state, and ``position`` among ``run_frames`` (the shown run's frames) where that run sampled
    the frame, else None (``detached``: a frame only an earlier run sampled; its labels stay)."""
    positions = {f.media_id: f.position for f in run_frames}
    out = []
    for row in session.scalars(select(models.Media).where(
            models.Media.video_media_id == video_media_id, models.Media.kind == video_runs.FRAME_KIND,
            exists().where(models.Label.media_id == models.Media.id)).order_by(models.Media.id)):
        head = labels.head(session, row.id)
        position = positions.get(row.id)
        newest = video_runs.newest_frame(session, row)
        out.append({"position": position, "detached": position is None, "media_id": row.id,
                    "index": row.frame_index, "t_s": newest.t_s if newest else None, "filename": row.filename,
                    "label_version": head.version, "label_status": head.status}
                   | ({"propagated_from": carried} if (carried := propagated_note(row, head)) else {}))
    return out


# --- carrying a correction to the neighbouring frames (issue 17) ---------------------------------------------

MAX_SPAN = 5  # sampled frames before and after; farther frames overlap too little to be worth a draft


def propagated_note(row: models.Media, head: models.Label | None) -> dict | None:
    """Where the frame media's newest label was carried from (source media, label, version, frame index and
    time, inliers, who), or None: no label, or the newest one was saved by hand (an edit of a carried draft
    is a new version, and no longer "carried")."""
    note = (row.video or {}).get("propagated")
    return note if head is not None and note and note.get("version") == head.version else None


def _gray(storage: Storage, sha: str) -> np.ndarray:
    return read_png(storage, "image", sha, cv2.IMREAD_GRAYSCALE, ".jpg")


def _occupied(row: models.Media, head: models.Label | None, actor: str) -> str | None:
    """Why a neighbour's newest label must not be replaced (None: it has none, or it is ``actor``'s own carried
    draft, untouched since). Never replaced: a submitted, accepted or rejected label, anyone else's draft, and
    the actor's own hand-made draft."""
    if head is None:
        return None
    if head.status != "draft":
        return f"already labelled: v{head.version} is {head.status}"
    if head.author != actor:
        return f"already labelled: v{head.version} is {head.author}'s draft"
    if propagated_note(row, head) is None:
        return f"already labelled: v{head.version} is your own draft"
    return None


def propagate(session: Session, storage: Storage, frame_media_id: int, *, span: int = 2, actor: str) -> dict:
    """Carry the newest label of a frame media to up to ``span`` sampled frames before and after it in the
    video's latest (finished) analysis run, as draft label versions by ``actor``.

    Each neighbour is registered to the source frame directly (no chaining: a bad frame in between does not
    cut off the frames beyond it, and errors do not add up); one whose alignment is poor (see
    :mod:`app.video.propagation`: fewer than ``MIN_INLIERS`` inliers, too small an inlier share, an
    implausible homography) or whose newest label is someone's work (:func:`_occupied`) is skipped with the
    reason. A saved draft's parent is the neighbour's prediction, or its newest label when that is the actor's
    own untouched carried draft (a re-carry after the source was edited). Each save is one transaction with
    its audit rows (``label.propagate`` with the source and the alignment, and ``label.save``).

    Returns ``source``, ``span``, the thresholds and ``neighbours``: per neighbour its position, video frame
    index, time, frame id, ``status`` ``saved`` or ``skipped``, ``reason``, media and label ids, version, and
    the alignment facts (inliers, matches, coverage: the share of the neighbour the carried label covers).
    """
    source = get_media(session, frame_media_id)
    if source.kind != video_runs.FRAME_KIND:
        raise Invalid(f"media {source.id} is {'a video' if source.kind == 'video' else 'an image'}, not a video "
                      "frame")
    if not 1 <= span <= MAX_SPAN:
        raise Invalid(f"span: {span} is not between 1 and {MAX_SPAN} sampled frames")
    head = labels.head(session, source.id)
    if head is None:
        raise Conflict(f"media {source.id} has no label to carry: save a correction of the frame first")
    video_id = source.video_media_id
    found = video_runs.latest_run(session, video_runs.get_video(session, video_id))
    if found is None:
        raise Conflict(f"video {video_id} has no analysis run")
    run = found[0]
    if run.status in ACTIVE:
        raise Conflict(f"the analysis of video {video_id} is {run.status}; carry corrections once it is done")
    run_frames = video_runs.frames(session, run.id)
    at = next((k for k, f in enumerate(run_frames) if f.media_id == source.id), None)
    if at is None:
        raise Conflict(f"the latest analysis of video {video_id} does not sample frame {source.frame_index}: it "
                       "has no neighbours to carry to")
    label = labels.read_mask(storage, head.mask_sha256)
    source_gray = _gray(storage, source.sha256)
    origin = {"media_id": source.id, "label_id": head.id, "version": head.version, "index": source.frame_index,
              "t_s": run_frames[at].t_s, "position": run_frames[at].position}
    out = []
    for frame in run_frames[max(0, at - span):at] + run_frames[at + 1:at + 1 + span]:
        out.append(_carry_to(session, storage, frame, label, source_gray, origin, actor))
    return {"source": origin, "span": span, "min_inliers": MIN_INLIERS, "min_inlier_share": MIN_INLIER_SHARE,
            "neighbours": out}


def _carry_to(session: Session, storage: Storage, frame: models.Frame, label: np.ndarray,
              source_gray: np.ndarray, origin: dict, actor: str) -> dict:
    """One neighbour of :func:`propagate`: skipped with the reason, or saved (its own transaction)."""
    row = frame.media
    result = {"position": frame.position, "index": frame.index, "t_s": frame.t_s, "frame_id": frame.id,
              "status": "skipped", "reason": None, "media_id": row.id, "label_id": None, "label_version": None,
              "inliers": None, "matches": None, "coverage": None}
    busy = _occupied(row, labels.head(session, row.id), actor)
    if busy:
        return result | {"reason": busy}
    carried = carry_label(label, source_gray, _gray(storage, row.sha256))
    result |= carried.facts()
    if carried.label is None:
        return result | {"reason": carried.reason}
    newest = labels.head(session, row.id)
    if _occupied(row, newest, actor):  # saved by someone while we aligned
        return result | {"reason": _occupied(row, newest, actor)}
    parent = f"label:{newest.id}" if newest else f"prediction:{frame.frame_prediction_id}"
    version = newest.version + 1 if newest else 1
    note = {"version": version, "from_media_id": origin["media_id"], "from_label_id": origin["label_id"],
            "from_version": origin["version"], "from_index": origin["index"], "from_t_s": origin["t_s"],
            "inliers": carried.inliers, "by": actor}
    row.video = {**(row.video or {}), "propagated": note}
    audit.record(session, actor=actor, action="label.propagate", object_type="media", object_id=row.id,
                 before=f"label {origin['label_id']} of media {origin['media_id']}", after=f"v{version} draft",
                 detail={"parent": parent, **carried.facts()})
    try:
        saved = labels.save(session, storage, row, mask_png=encode_png(carried.label, compression=6),
                            parent=parent, author=actor)
    except labels.Unchanged as exc:  # carried again, the same label: the draft there stands
        session.rollback()
        return result | {"reason": exc.detail}
    except Conflict as exc:  # a save between our read and write: theirs stands
        session.rollback()
        return result | {"reason": f"already labelled: {exc.detail}"}
    return result | {"status": "saved", "label_id": saved.id, "label_version": saved.version}
