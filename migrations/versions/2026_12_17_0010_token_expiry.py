"""api_tokens.expires_at (tokens expire; NULL only on tokens made before this revision) and
api_tokens.session_id (the browser session a token was made from: the token ends with that session's logout),
audit_events.detail (JSON facts of an event: counts of an aggregated flood of denied attempts, the name a failed
login claimed, what a disable ended). A plain ADD COLUMN: a batch (copy) migration would drop the table's
append-only triggers.

Revision ID: 0010
Revises: 0002
Create Date: 2026-12-17
"""

from __future__ import annotations

import sqlalchemy as sa
from alembic import op

revision = "0010"
down_revision = "0002"
branch_labels = None
depends_on = None


def upgrade() -> None:
    with op.batch_alter_table("api_tokens", schema=None) as batch_op:
        batch_op.add_column(sa.Column("expires_at", sa.DateTime(), nullable=True))
        batch_op.add_column(sa.Column("session_id", sa.Integer(), nullable=True))
        batch_op.create_index("ix_api_tokens_session_id", ["session_id"])
    op.add_column("audit_events", sa.Column("detail", sa.JSON(), nullable=True))


def downgrade() -> None:
    op.drop_column("audit_events", "detail")  # SQLite >= 3.35 drops a column in place
    with op.batch_alter_table("api_tokens", schema=None) as batch_op:
        batch_op.drop_index("ix_api_tokens_session_id")
        batch_op.drop_column("session_id")
        batch_op.drop_column("expires_at")
