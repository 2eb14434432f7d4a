"""media.assignee: the labeller an image or video frame is assigned to (the annotator's inbox, issue 38); an
analyst or admin sets it (PUT /api/media/{id}/assignee, audited). A plain ADD COLUMN and an index; media made
before it are assigned to nobody.

Revision ID: 0020
Revises: 0019
Create Date: 2026-12-25
"""

from __future__ import annotations

import sqlalchemy as sa
from alembic import op

revision = "0020"
down_revision = "0019"
branch_labels = None
depends_on = None


def upgrade() -> None:
    op.add_column("media", sa.Column("assignee", sa.String(64), nullable=True))
    op.create_index("ix_media_assignee", "media", ["assignee"])


def downgrade() -> None:
    op.drop_index("ix_media_assignee", "media")
    op.execute("ALTER TABLE media DROP COLUMN assignee")
