"""a sampled video frame is a media (kind 'frame') from the moment it is sampled: media.video_media_id (its
video, ON DELETE CASCADE) and media.frame_index, unique together (uq_media_video_frame; NULLs of uploads do not
collide on either database), instead of the JSON link media.video['video_media_id'/'index'] of a frame opened
for correction. Each run's prediction of a frame is a Prediction of the frame media; the frame table keeps the
run's temporal facts only: frame.media_id (was the video, now video_media_id) is the frame media and
frame.frame_prediction_id that run's prediction of it; its image, size, previews, mask, confidence,
probabilities and class shares move to the media and the prediction.

Data: every existing frame row gets its frame media (the one opened for correction when there is one, else a new
one named like it: ``<video>_media<ID>_frame<INDEX>_t<SECONDS>s.jpg``) and a prediction; an opened media's own
prediction is replaced by the one of the frame it was opened from (its labels re-pointed), and its
media.video keeps only the ``propagated`` note. A second media of one frame (two processes opened it at once)
keeps its video but no frame index: listed as detached, its labels stay. ``files_dir`` (passed by
app.db.upgrade) gives the new media their file size (0 where the file is not found).

SQLite adds the self-referencing column with ALTER TABLE (copying the media table would cascade-delete its
children); the frame table, which nothing references, is copied (batch). Downgrade puts the files back on the
frame rows, the JSON link back on labelled frame media and deletes the unlabelled ones.

Revision ID: 0015
Revises: 0014
Create Date: 2026-12-18
"""

from __future__ import annotations

from pathlib import Path, PurePosixPath

import sqlalchemy as sa
from alembic import context, op

from app.storage import Storage

revision = "0015"
down_revision = "0014"
branch_labels = None
depends_on = ("0003", "0004", "0009")  # label, frame + media.video, prediction.probs_sha256

MEDIA = sa.table("media", *(sa.column(c) for c in (
    "id", "flight_id", "kind", "filename", "mime", "width", "height", "size_bytes", "sha256", "altitude_m",
    "camera", "focal_length_mm", "taken_at", "video_media_id", "frame_index", "created_at")),
    sa.column("preview_sizes", sa.JSON), sa.column("video", sa.JSON))
PREDICTION = sa.table("prediction", *(sa.column(c) for c in (
    "id", "media_id", "status", "model_name", "model_version", "model_sha256", "model_version_id", "mask_sha256",
    "confidence_sha256", "probs_sha256", "created_at", "finished_at")),
    sa.column("class_shares", sa.JSON), sa.column("timings_ms", sa.JSON))
FRAME = sa.table("frame", *(sa.column(c) for c in (
    "id", "video_media_id", "prediction_id", "media_id", "frame_prediction_id", "position", "index", "t_s",
    "width", "height", "image_sha256", "mask_sha256", "confidence_sha256", "probs_sha256", "created_at")),
    sa.column("preview_sizes", sa.JSON), sa.column("class_shares", sa.JSON), sa.column("timings_ms", sa.JSON))
LABEL = sa.table("label", sa.column("id"), sa.column("media_id"), sa.column("prediction_id"))
MOVED = ("width", "height", "image_sha256", "preview_sizes", "mask_sha256", "confidence_sha256", "probs_sha256",
         "class_shares")


def _sqlite() -> bool:
    return op.get_bind().dialect.name == "sqlite"


def _filename(video_filename: str, video_id: int, index: int, t_s: float) -> str:
    """A frame media's name (as app.services.video names it)."""
    return f"{PurePosixPath(video_filename).stem[:40]}_media{video_id}_frame{index:06d}_t{t_s:08.3f}s.jpg"


def _size(storage: Storage | None, sha: str) -> int:
    path = storage.path("image", sha, ".jpg") if storage is not None else None
    return path.stat().st_size if path is not None and path.is_file() else 0


def upgrade() -> None:
    if _sqlite():
        op.execute("ALTER TABLE media ADD COLUMN video_media_id INTEGER REFERENCES media (id) ON DELETE CASCADE")
    else:
        op.add_column("media", sa.Column("video_media_id", sa.Integer(), nullable=True))
        op.create_foreign_key("fk_media_video_media_id", "media", "media", ["video_media_id"], ["id"],
                              ondelete="CASCADE")
    op.add_column("media", sa.Column("frame_index", sa.Integer(), nullable=True))
    with op.batch_alter_table("frame", schema=None) as batch_op:
        batch_op.drop_index("ix_frame_media_id")
        batch_op.alter_column("media_id", new_column_name="video_media_id", existing_type=sa.Integer(),
                              existing_nullable=False)
    with op.batch_alter_table("frame", schema=None) as batch_op:
        batch_op.add_column(sa.Column("media_id", sa.Integer(), nullable=True))
        batch_op.add_column(sa.Column("frame_prediction_id", sa.Integer(), nullable=True))
    _move_frames()
    with op.batch_alter_table("frame", schema=None) as batch_op:
        for name in MOVED:
            batch_op.drop_column(name)
        batch_op.alter_column("media_id", existing_type=sa.Integer(), nullable=False)
        batch_op.alter_column("frame_prediction_id", existing_type=sa.Integer(), nullable=False)
        batch_op.create_foreign_key("fk_frame_media_id", "media", ["media_id"], ["id"], ondelete="CASCADE")
        batch_op.create_foreign_key("fk_frame_frame_prediction_id", "prediction", ["frame_prediction_id"], ["id"],
                                    ondelete="CASCADE")
        batch_op.create_index("ix_frame_video_media_id", ["video_media_id"], unique=False)
        batch_op.create_index("ix_frame_media_id", ["media_id"], unique=False)
        batch_op.create_index("ix_frame_frame_prediction_id", ["frame_prediction_id"], unique=False)
    op.create_index("uq_media_video_frame", "media", ["video_media_id", "frame_index"], unique=True)


def _move_frames() -> None:
    """The data part of :func:`upgrade` (see the module docstring)."""
    bind = op.get_bind()
    files_dir = context.config.attributes.get("files_dir")
    storage = Storage(Path(files_dir)) if files_dir else None
    by_frame: dict[tuple[int, int], int] = {}  # (video, index) -> frame media
    opened: dict[int, int | None] = {}  # opened frame media -> the frame row it was opened from
    for mid, link in bind.execute(sa.select(MEDIA.c.id, MEDIA.c.video).where(MEDIA.c.kind == "frame")
                                  .order_by(MEDIA.c.id)).all():
        link = link or {}
        key = (link.get("video_media_id"), link.get("index"))
        first = key not in by_frame and None not in key
        if first:
            by_frame[key] = mid
        opened[mid] = link.get("frame_id")
        rest = {"propagated": link["propagated"]} if link.get("propagated") else None
        bind.execute(MEDIA.update().where(MEDIA.c.id == mid).values(
            video_media_id=key[0], frame_index=key[1] if first else None, video=rest))
    old_preds = {mid: list(bind.scalars(sa.select(PREDICTION.c.id).where(PREDICTION.c.media_id == mid)))
                 for mid in opened}
    videos, new_preds = {}, {}  # video id -> its row; frame row -> the prediction made for it
    newest: dict[int, int] = {}  # frame media -> its newest new prediction
    frames = bind.execute(sa.select(FRAME).order_by(FRAME.c.prediction_id, FRAME.c.position)).mappings().all()
    for fr in frames:
        vid = fr["video_media_id"]
        if vid not in videos:
            videos[vid] = bind.execute(sa.select(MEDIA).where(MEDIA.c.id == vid)).mappings().one()
        mid = by_frame.get((vid, fr["index"]))
        if mid is None:
            v = videos[vid]
            mid = bind.execute(MEDIA.insert().values(
                flight_id=v["flight_id"], kind="frame", filename=_filename(v["filename"], vid, fr["index"], fr["t_s"]),
                mime="image/jpeg", width=fr["width"], height=fr["height"],
                size_bytes=_size(storage, fr["image_sha256"]), sha256=fr["image_sha256"],
                preview_sizes=fr["preview_sizes"] or [], altitude_m=v["altitude_m"], camera=v["camera"],
                focal_length_mm=v["focal_length_mm"], taken_at=v["taken_at"], video_media_id=vid,
                frame_index=fr["index"], created_at=fr["created_at"]).returning(MEDIA.c.id)).scalar_one()
            by_frame[(vid, fr["index"])] = mid
        run = bind.execute(sa.select(PREDICTION).where(PREDICTION.c.id == fr["prediction_id"])).mappings().one()
        pid = bind.execute(PREDICTION.insert().values(
            media_id=mid, status="done", model_name=run["model_name"], model_version=run["model_version"],
            model_sha256=run["model_sha256"], model_version_id=run["model_version_id"],
            mask_sha256=fr["mask_sha256"], confidence_sha256=fr["confidence_sha256"],
            probs_sha256=fr["probs_sha256"], class_shares=fr["class_shares"], timings_ms=fr["timings_ms"],
            created_at=fr["created_at"], finished_at=run["finished_at"] or fr["created_at"])
            .returning(PREDICTION.c.id)).scalar_one()
        bind.execute(FRAME.update().where(FRAME.c.id == fr["id"]).values(media_id=mid, frame_prediction_id=pid))
        new_preds[fr["id"]], newest[mid] = (mid, pid), pid
    for mid, frame_id in opened.items():  # its labels' parent: the prediction of the frame it was opened from
        own = new_preds.get(frame_id)
        replacement = own[1] if own is not None and own[0] == mid else newest.get(mid)
        if replacement is None or not old_preds[mid]:
            continue
        bind.execute(LABEL.update().where(LABEL.c.prediction_id.in_(old_preds[mid])).values(prediction_id=replacement))
        bind.execute(PREDICTION.delete().where(PREDICTION.c.id.in_(old_preds[mid])))


def downgrade() -> None:
    bind = op.get_bind()
    with op.batch_alter_table("frame", schema=None) as batch_op:
        for name, kind in (("width", sa.Integer()), ("height", sa.Integer()), ("image_sha256", sa.String(64)),
                           ("preview_sizes", sa.JSON()), ("mask_sha256", sa.String(64)),
                           ("confidence_sha256", sa.String(64)), ("probs_sha256", sa.String(64)),
                           ("class_shares", sa.JSON())):
            batch_op.add_column(sa.Column(name, kind, nullable=True))
    of_media = "(SELECT {} FROM media WHERE media.id = frame.media_id)"
    of_pred = "(SELECT {} FROM prediction WHERE prediction.id = frame.frame_prediction_id)"
    op.execute("UPDATE frame SET " + ", ".join(
        [f"{c} = {of_media.format(c)}" for c in ("width", "height", "preview_sizes")]
        + [f"image_sha256 = {of_media.format('sha256')}"]
        + [f"{c} = {of_pred.format(c)}" for c in ("mask_sha256", "confidence_sha256", "probs_sha256",
                                                  "class_shares")]))
    labelled = sa.exists().where(LABEL.c.media_id == MEDIA.c.id)
    rows = bind.execute(sa.select(MEDIA.c.id, MEDIA.c.video, MEDIA.c.video_media_id).where(
        MEDIA.c.kind == "frame", labelled)).all()
    for mid, note, vid in rows:  # the JSON link of a frame opened for correction, from its newest frame row
        fr = bind.execute(sa.select(FRAME).where(FRAME.c.media_id == mid).order_by(FRAME.c.id.desc())
                          .limit(1)).mappings().first()
        video_filename = bind.scalar(sa.select(MEDIA.c.filename).where(MEDIA.c.id == vid))
        link = {"video_media_id": vid, "video_filename": video_filename} | ({} if fr is None else {
            "prediction_id": fr["prediction_id"], "frame_id": fr["id"], "position": fr["position"],
            "index": fr["index"], "t_s": fr["t_s"]}) | {k: v for k, v in (note or {}).items() if k == "propagated"}
        bind.execute(MEDIA.update().where(MEDIA.c.id == mid).values(video=link))
    with op.batch_alter_table("frame", schema=None) as batch_op:
        batch_op.drop_index("ix_frame_frame_prediction_id")
        batch_op.drop_index("ix_frame_media_id")
        batch_op.drop_index("ix_frame_video_media_id")
        batch_op.drop_constraint("fk_frame_frame_prediction_id", type_="foreignkey")
        batch_op.drop_constraint("fk_frame_media_id", type_="foreignkey")
        batch_op.drop_column("frame_prediction_id")
        batch_op.drop_column("media_id")
        for name in MOVED:
            if name != "probs_sha256":
                batch_op.alter_column(name, existing_type=sa.JSON() if name in ("preview_sizes", "class_shares")
                                      else sa.String(64) if name.endswith("sha256") else sa.Integer(),
                                      nullable=False)
    with op.batch_alter_table("frame", schema=None) as batch_op:
        batch_op.alter_column("video_media_id", new_column_name="media_id", existing_type=sa.Integer(),
                              existing_nullable=False)
    op.create_index("ix_frame_media_id", "frame", ["media_id"], unique=False)
    op.execute("DELETE FROM media WHERE kind = 'frame' AND NOT EXISTS "
               "(SELECT 1 FROM label WHERE label.media_id = media.id)")
    op.drop_index("uq_media_video_frame", table_name="media")
    if _sqlite():
        op.execute("ALTER TABLE media DROP COLUMN frame_index")
        op.execute("ALTER TABLE media DROP COLUMN video_media_id")
    else:
        op.drop_constraint("fk_media_video_media_id", "media", type_="foreignkey")
        op.drop_column("media", "frame_index")
        op.drop_column("media", "video_media_id")
