"""video: media.video (probe info), video_run (sampling/memory options of a run), frame (sampled frames)

Revision ID: 0004
Revises: 0001
Create Date: 2026-12-13
"""

from __future__ import annotations

import sqlalchemy as sa
from alembic import op

revision = "0004"
down_revision = "0001"
branch_labels = None
depends_on = None


def upgrade() -> None:
    with op.batch_alter_table("media", schema=None) as batch_op:
        batch_op.add_column(sa.Column("video", sa.JSON(), nullable=True))

    op.create_table(
        "video_run",
        sa.Column("prediction_id", sa.Integer(), nullable=False),
        sa.Column("media_id", sa.Integer(), nullable=False),
        sa.Column("risk_table_id", sa.Integer(), nullable=False),
        sa.Column("rate_fps", sa.Float(), nullable=True),
        sa.Column("start_s", sa.Float(), nullable=True),
        sa.Column("end_s", sa.Float(), nullable=True),
        sa.Column("window", sa.Integer(), nullable=False),
        sa.Column("decay", sa.Float(), nullable=False),
        sa.Column("total_frames", sa.Integer(), nullable=True),
        sa.Column("summary", sa.JSON(), nullable=True),
        sa.ForeignKeyConstraint(["media_id"], ["media.id"], ondelete="CASCADE"),
        sa.ForeignKeyConstraint(["prediction_id"], ["prediction.id"], ondelete="CASCADE"),
        sa.ForeignKeyConstraint(["risk_table_id"], ["risk_table.id"]),
        sa.PrimaryKeyConstraint("prediction_id"),
    )
    with op.batch_alter_table("video_run", schema=None) as batch_op:
        batch_op.create_index(batch_op.f("ix_video_run_media_id"), ["media_id"], unique=False)

    op.create_table(
        "frame",
        sa.Column("id", sa.Integer(), nullable=False),
        sa.Column("media_id", sa.Integer(), nullable=False),
        sa.Column("prediction_id", sa.Integer(), nullable=False),
        sa.Column("position", sa.Integer(), nullable=False),
        sa.Column("index", sa.Integer(), nullable=False),
        sa.Column("t_s", sa.Float(), nullable=False),
        sa.Column("width", sa.Integer(), nullable=False),
        sa.Column("height", sa.Integer(), nullable=False),
        sa.Column("image_sha256", sa.String(length=64), nullable=False),
        sa.Column("preview_sizes", sa.JSON(), nullable=False),
        sa.Column("mask_sha256", sa.String(length=64), nullable=False),
        sa.Column("confidence_sha256", sa.String(length=64), nullable=False),
        sa.Column("remembered_sha256", sa.String(length=64), nullable=True),
        sa.Column("class_shares", sa.JSON(), nullable=False),
        sa.Column("raw_shares", sa.JSON(), nullable=False),
        sa.Column("raw_max", sa.Integer(), nullable=False),
        sa.Column("remembered_shares", sa.JSON(), nullable=True),
        sa.Column("remembered_max", sa.Integer(), nullable=True),
        sa.Column("aligned", sa.Boolean(), nullable=True),
        sa.Column("inliers", sa.Integer(), nullable=True),
        sa.Column("timings_ms", sa.JSON(), nullable=True),
        sa.Column("created_at", sa.DateTime(), nullable=False),
        sa.ForeignKeyConstraint(["media_id"], ["media.id"], ondelete="CASCADE"),
        sa.ForeignKeyConstraint(["prediction_id"], ["prediction.id"], ondelete="CASCADE"),
        sa.PrimaryKeyConstraint("id"),
        sa.UniqueConstraint("prediction_id", "position"),
    )
    with op.batch_alter_table("frame", schema=None) as batch_op:
        batch_op.create_index(batch_op.f("ix_frame_media_id"), ["media_id"], unique=False)
        batch_op.create_index(batch_op.f("ix_frame_prediction_id"), ["prediction_id"], unique=False)


def downgrade() -> None:
    with op.batch_alter_table("frame", schema=None) as batch_op:
        batch_op.drop_index(batch_op.f("ix_frame_prediction_id"))
        batch_op.drop_index(batch_op.f("ix_frame_media_id"))
    op.drop_table("frame")
    with op.batch_alter_table("video_run", schema=None) as batch_op:
        batch_op.drop_index(batch_op.f("ix_video_run_media_id"))
    op.drop_table("video_run")
    with op.batch_alter_table("media", schema=None) as batch_op:
        batch_op.drop_column("video")
