"""Label versions of a media: save a corrected mask over its parent (409 when the parent is no longer the
newest), list, read, submit and review. Masks are ``mask/<sha>.png`` (SDD ids, 255 = unlabelled)."""

from __future__ import annotations

import cv2
import numpy as np
from sqlalchemy import func, select
from sqlalchemy.exc import IntegrityError
from sqlalchemy.orm import Session

from app import models
from app.imaging import ImageError, image_format
from app.maps.images import read_png
from app.risk.render import encode_png
from app.risk.taxonomy import IGNORE_INDEX, NUM_CLASSES
from app.schemas import LabelPublic
from app.services import audit
from app.services.errors import Conflict, Invalid, NotFound
from app.services.video import runs as video_runs
from app.storage import Storage
from app.vocabulary import JobStatus, LabelStatus


def get(session: Session, label_id: int) -> models.Label:
    row = session.get(models.Label, label_id)
    if row is None:
        raise NotFound(f"label {label_id} not found")
    return row


def for_media(session: Session, media_id: int) -> list[models.Label]:
    return list(session.scalars(select(models.Label).where(models.Label.media_id == media_id)
                                .order_by(models.Label.version)))


def head(session: Session, media_id: int) -> models.Label | None:
    return session.scalars(select(models.Label).where(models.Label.media_id == media_id)
                           .order_by(models.Label.version.desc()).limit(1)).first()


def decode_mask(data: bytes, width: int, height: int) -> np.ndarray:
    """uint8 (H, W) SDD ids from PNG bytes (grey, or RGB/RGBA with equal channels); Invalid otherwise.

    The header is checked first (format and dimensions), so a small file declaring a huge image is refused
    before anything is decoded."""
    try:
        mime, w, h = image_format(data, "mask")
    except ImageError as exc:
        raise Invalid(str(exc) if "Mpx" in str(exc) else "mask: not a PNG image") from None
    if mime != "image/png":
        raise Invalid("mask: not a PNG image")
    if (w, h) != (width, height):
        raise Invalid(f"mask: {w}x{h}, the image is {width}x{height}")
    arr = cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_UNCHANGED)
    if arr is None:
        raise Invalid("mask: not a PNG image")
    if arr.ndim == 3:
        colour = arr[..., :3]
        if not (np.array_equal(colour[..., 0], colour[..., 1]) and np.array_equal(colour[..., 0], colour[..., 2])):
            raise Invalid("mask: must hold class ids (a grey image), not colours")
        arr = colour[..., 0]
    if arr.dtype != np.uint8:
        raise Invalid("mask: must be 8-bit")
    if arr.shape != (height, width):
        raise Invalid(f"mask: {arr.shape[1]}x{arr.shape[0]}, the image is {width}x{height}")
    bad = (arr >= NUM_CLASSES) & (arr != IGNORE_INDEX)
    if bad.any():
        raise Invalid(f"mask: value {int(arr[bad][0])} is not a class id (0..{NUM_CLASSES - 1}) or 255")
    return np.ascontiguousarray(arr)


def read_mask(storage: Storage, sha: str) -> np.ndarray:
    return read_png(storage, "mask", sha)


def _parse_parent(parent: str) -> tuple[str, int]:
    kind, _, ident = parent.partition(":")
    if kind not in ("prediction", "label") or not (ident.isascii() and ident.isdigit()):  # "²".isdigit() too
        raise Invalid("parent: expected 'prediction:ID' or 'label:ID'")
    return kind, int(ident)


class Unchanged(Conflict):
    """A save whose mask is its parent's (no pixel changed): no version is made (issue 38)."""


def _stale(session: Session, latest: models.Label) -> Conflict:
    return Conflict(f"version {latest.version} (by {latest.author}) was saved since; reload it and merge",
                    latest=public(latest))


def save(session: Session, storage: Storage, media: models.Media, *, mask_png: bytes, parent: str,
         author: str) -> models.Label:
    """A new label version over ``parent``, which must be the newest label (or, for the first, a prediction)."""
    kind, ident = _parse_parent(parent)
    latest = head(session, media.id)
    if latest is not None and (kind, ident) != ("label", latest.id):
        raise _stale(session, latest)
    if latest is None:
        pred = session.get(models.Prediction, ident) if kind == "prediction" else None
        if pred is None or pred.media_id != media.id or pred.status != JobStatus.DONE or not pred.mask_sha256:
            raise Invalid(f"parent: {parent} is not a finished prediction of media {media.id}")
    else:
        pred = latest.prediction
    ids = decode_mask(mask_png, media.width, media.height)
    changed = 1.0
    if pred is not None and pred.mask_sha256:
        changed = float(np.count_nonzero(read_mask(storage, pred.mask_sha256) != ids)) / ids.size
    if latest is not None and np.array_equal(read_mask(storage, latest.mask_sha256), ids):
        raise Unchanged(f"nothing to save: no pixel differs from v{latest.version}; no new version was made")
    if latest is None and changed == 0.0:
        raise Unchanged(f"nothing to save: no pixel differs from prediction {pred.id}; no version was made")
    row = models.Label(media_id=media.id, version=(latest.version + 1) if latest else 1,
                       parent_label_id=latest.id if latest else None, prediction_id=pred.id if pred else None,
                       mask_sha256=storage.put("mask", encode_png(ids, compression=6)), author=author,
                       changed_share=changed, labelled_share=float(np.count_nonzero(ids != IGNORE_INDEX)) / ids.size,
                       status=LabelStatus.DRAFT)
    session.add(row)
    try:
        session.flush()
    except IntegrityError:  # another save took this version number between our read and write
        session.rollback()
        raise _stale(session, head(session, media.id)) from None
    audit.record(session, actor=author, action="label.save", object_type="label", object_id=row.id,
                 before=latest.id if latest else f"prediction:{pred.id if pred else None}", after=row.id)
    session.commit()
    return row


def _submit(session: Session, label: models.Label, actor: str, actor_role: str) -> None:
    """Mark a draft submitted (audited, not committed): by its author, or an admin. A rejected label is not
    submitted again as it was: its correction is a new version over it (which :func:`save` refuses unchanged)."""
    if label.status == LabelStatus.REJECTED:
        raise Conflict(f"label {label.id} (v{label.version}) was rejected by {label.reviewer}: save a corrected "
                       "version over it and submit that")
    if label.status != LabelStatus.DRAFT:
        raise Conflict(f"label {label.id} is {label.status}; only a draft can be submitted")
    if actor != label.author and actor_role != "admin":
        raise Conflict(f"label {label.id} is {label.author}'s draft: only its author (or an admin) submits it")
    label.status, label.submitted_at = LabelStatus.SUBMITTED, models.utcnow()
    audit.record(session, actor=actor, action="label.submit", object_type="label", object_id=label.id,
                 before=LabelStatus.DRAFT, after=label.status)


def submit(session: Session, label: models.Label, *, actor: str, actor_role: str) -> models.Label:
    """Submit a draft for review: by its author, or an admin."""
    _submit(session, label, actor, actor_role)
    session.commit()
    return label


def submit_many(session: Session, label_ids: list[int], *, actor: str, actor_role: str) -> list[models.Label]:
    """Submit several drafts in one transaction (the annotator's inbox: the drafts carried to video frames):
    all or none; each must be the newest version of its media."""
    rows = [get(session, i) for i in dict.fromkeys(label_ids)]
    try:
        for row in rows:
            newest = head(session, row.media_id)
            if newest.id != row.id:
                raise Conflict(f"label {row.id} is v{row.version} of media {row.media_id}; v{newest.version} is "
                               "newer: submit the newest version")
            _submit(session, row, actor, actor_role)
    except Conflict:
        session.rollback()
        raise
    session.commit()
    return rows


def review(session: Session, label: models.Label, *, decision: str, comment: str, actor: str,
           certify: bool = False) -> models.Label:
    """Accept or reject a submitted label (by someone other than its author); a rejection needs a comment.
    ``certify`` (accept only): the reviewer checked every pixel, so the whole label becomes the map of record;
    otherwise only the pixels the annotator changed replace the model's (:func:`provenance`)."""
    if label.status != LabelStatus.SUBMITTED:
        raise Conflict(f"label {label.id} is {label.status}; only a submitted label can be reviewed")
    if actor == label.author:
        raise Conflict("a label is reviewed by someone other than its author")
    newest = head(session, label.media_id)
    if newest is not None and newest.id != label.id:
        raise Conflict(f"label {label.id} is version {label.version}; version {newest.version} (label {newest.id}) "
                       "is newer: review the newest version", latest=newest.id)
    if decision == "reject" and not comment:
        raise Invalid("comment: say why the label is rejected")
    if certify and decision != "accept":
        raise Invalid("certify: only an accepted label is certified")
    label.status = LabelStatus.ACCEPTED if decision == "accept" else LabelStatus.REJECTED
    label.certified = certify
    label.reviewer, label.reviewed_at, label.review_comment = actor, models.utcnow(), comment or None
    audit.record(session, actor=actor, action=f"label.{label.status}", object_type="label", object_id=label.id,
                 before=LabelStatus.SUBMITTED, after=label.status,
                 detail={"certified": True} if certify else None)
    session.commit()
    return label


def record_label(session: Session, media_id: int) -> models.Label | None:
    """The media's map of record: its newest accepted label (None: the model's prediction is the record)."""
    return session.scalars(select(models.Label).where(models.Label.media_id == media_id,
                                                      models.Label.status == LabelStatus.ACCEPTED)
                           .order_by(models.Label.version.desc()).limit(1)).first()


def provenance(label: models.Label | None) -> dict:
    """Where a map of record comes from: the model's prediction, or an accepted label (who corrected it, who
    reviewed it, which version)."""
    if label is None:
        return {"source": "prediction", "summary": "the model's prediction (no accepted correction)"}
    scope = ("every pixel checked by the reviewer" if label.certified else
             f"its {100 * label.changed_share:.1f} % changed pixels; the model under the decision rule elsewhere")
    return {"source": "label", "label_id": label.id, "version": label.version, "author": label.author,
            "reviewer": label.reviewer, "reviewed_at": label.reviewed_at.isoformat() if label.reviewed_at else None,
            "changed_share": label.changed_share, "certified": label.certified,
            "summary": f"accepted correction v{label.version} by {label.author}, reviewed by {label.reviewer}: "
                       f"{scope}"}


def accepted(session: Session, flight_id: int | None = None) -> list[models.Label]:
    """The newest accepted label of each media (of one flight, or all), ordered by media id."""
    q = select(models.Label).where(models.Label.status == LabelStatus.ACCEPTED)
    if flight_id is not None:
        q = q.join(models.Media).where(models.Media.flight_id == flight_id)
    best: dict[int, models.Label] = {}
    for row in session.scalars(q.order_by(models.Label.media_id, models.Label.version)):
        best[row.media_id] = row
    return [best[k] for k in sorted(best)]


def public(row: models.Label) -> LabelPublic:
    return LabelPublic.model_validate(row)


def diff_png(storage: Storage, label: models.Label) -> tuple[bytes, int]:
    """The reviewer's compare layer of a label against the prediction it corrects (issue 18): an RGBA PNG of
    the image's size, transparent where they agree and, where they differ, R = the prediction's class,
    G = the label's class (255 = unlabelled), B = A = 255 (a blue highlight the viewer's readout decodes).
    Also the number of changed pixels (``changed_share`` x pixels; every pixel without a prediction)."""
    after = read_mask(storage, label.mask_sha256)
    pred = label.prediction
    before = (read_mask(storage, pred.mask_sha256) if pred is not None and pred.mask_sha256
              else np.full_like(after, IGNORE_INDEX))
    changed = before != after
    bgra = np.zeros((*after.shape, 4), np.uint8)  # OpenCV's channel order
    bgra[changed, 0], bgra[changed, 1], bgra[changed, 2], bgra[changed, 3] = 255, after[changed], before[changed], 255
    ok, buf = cv2.imencode(".png", bgra, [cv2.IMWRITE_PNG_COMPRESSION, 3, cv2.IMWRITE_PNG_STRATEGY,
                                          cv2.IMWRITE_PNG_STRATEGY_RLE])
    if not ok:
        raise ValueError("PNG encoding failed")
    return buf.tobytes(), int(np.count_nonzero(changed))


def review_inbox(session: Session) -> list[dict]:
    """Every submitted label awaiting review across flights (the newest version of its media, which is the one
    a review may decide), video frames (kind ``frame``) included, newest submission first."""
    newest = (select(models.Label.media_id, func.max(models.Label.version).label("version"))
              .group_by(models.Label.media_id).subquery())
    q = (select(models.Label, models.Media, models.Flight)
         .join(newest, (newest.c.media_id == models.Label.media_id) & (newest.c.version == models.Label.version))
         .join(models.Media, models.Media.id == models.Label.media_id)
         .join(models.Flight, models.Flight.id == models.Media.flight_id)
         .where(models.Label.status == LabelStatus.SUBMITTED)
         .order_by(models.Label.submitted_at.desc(), models.Label.id.desc()))
    items = []
    for label, media, flight in session.execute(q):
        facts = video_runs.frame_facts(session, media)
        frame = {k: facts[k] for k in ("video_media_id", "video_filename", "index", "t_s")} if facts else None
        items.append({"label_id": label.id, "version": label.version, "media_id": media.id, "kind": media.kind,
                      "filename": media.filename, "taken_at": media.taken_at, "frame": frame,
                      "flight_id": flight.id, "flight_name": flight.name, "author": label.author,
                      "submitted_at": label.submitted_at, "changed_share": label.changed_share,
                      "width": media.width, "height": media.height,
                      "url": f"/media/{media.id}?compare={label.id}"})
    return items
