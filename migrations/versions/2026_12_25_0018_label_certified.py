"""a reviewer may certify a whole label ("every pixel checked"): label.certified (boolean, default false).

An accepted label that is not certified replaces the model's map only where the annotator changed the
prediction; elsewhere the model's probabilities stay under the decision rule (issue 33). Labels accepted before
this revision were accepted as whole maps, so they are certified by this migration.

Revision ID: 0018
Revises: 0017
Create Date: 2026-12-25
"""

from __future__ import annotations

import sqlalchemy as sa
from alembic import op

revision = "0018"
down_revision = "0017"
branch_labels = None
depends_on = None


def upgrade() -> None:
    op.add_column("label", sa.Column("certified", sa.Boolean(), nullable=False, server_default=sa.false()))
    op.execute("UPDATE label SET certified = TRUE WHERE status = 'accepted'")


def downgrade() -> None:
    with op.batch_alter_table("label") as batch:
        batch.drop_column("certified")
