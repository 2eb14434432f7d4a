"""api_tokens.parent_id: the token a token was made with (only an admin's token may make one: issue 35); the
child expires no later than its parent and is revoked with it (app.services.accounts). A plain ADD COLUMN and an
index; tokens made before it have none.

Revision ID: 0019
Revises: 0018
Create Date: 2026-12-25
"""

from __future__ import annotations

import sqlalchemy as sa
from alembic import op

revision = "0019"
down_revision = "0018"
branch_labels = None
depends_on = None


def upgrade() -> None:
    op.add_column("api_tokens", sa.Column("parent_id", sa.Integer(), nullable=True))
    op.create_index("ix_api_tokens_parent_id", "api_tokens", ["parent_id"])


def downgrade() -> None:
    op.drop_index("ix_api_tokens_parent_id", "api_tokens")
    op.execute("ALTER TABLE api_tokens DROP COLUMN parent_id")
