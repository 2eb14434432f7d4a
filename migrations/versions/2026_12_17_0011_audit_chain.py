"""audit hash chain: audit_events.prev_sha256 and sha256 (each event's hash covers its content and the previous
event's hash; NULL on events from before this revision) and audit_chain, the one row holding the chain's head,
locked by every writer so that concurrent events chain in order (app/services/audit.py). Plain ADD COLUMN: a
batch (copy) migration would drop the append-only triggers.

Revision ID: 0011
Revises: 0010
Create Date: 2026-12-17
"""

from __future__ import annotations

import sqlalchemy as sa
from alembic import op

revision = "0011"
down_revision = "0010"
branch_labels = None
depends_on = None


def upgrade() -> None:
    op.add_column("audit_events", sa.Column("prev_sha256", sa.String(length=64), nullable=True))
    op.add_column("audit_events", sa.Column("sha256", sa.String(length=64), nullable=True))
    chain = op.create_table(
        "audit_chain",
        sa.Column("id", sa.Integer(), nullable=False),
        sa.Column("head_id", sa.Integer(), nullable=True),
        sa.Column("head_sha256", sa.String(length=64), nullable=True),
        sa.PrimaryKeyConstraint("id"),
    )
    op.bulk_insert(chain, [{"id": 1, "head_id": None, "head_sha256": None}])


def downgrade() -> None:
    op.drop_table("audit_chain")
    op.drop_column("audit_events", "sha256")
    op.drop_column("audit_events", "prev_sha256")
