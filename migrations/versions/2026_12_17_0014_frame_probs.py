"""video frames keep their class probabilities: frame.probs_sha256 (probs/<sha>.npz, as predictions since
0009), so frame risk layers are drawn under the decision rule like images'. Plain ADD COLUMN; frames of
earlier runs have none and stay argmax.

Revision ID: 0014
Revises: 0013
Create Date: 2026-12-17
"""

from __future__ import annotations

import sqlalchemy as sa
from alembic import op

revision = "0014"
down_revision = "0013"
branch_labels = None
depends_on = None


def upgrade() -> None:
    op.add_column("frame", sa.Column("probs_sha256", sa.String(length=64), nullable=True))


def downgrade() -> None:
    with op.batch_alter_table("frame", schema=None) as batch_op:
        batch_op.drop_column("probs_sha256")
