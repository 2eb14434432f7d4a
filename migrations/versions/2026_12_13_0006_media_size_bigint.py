"""media.size_bytes as BIGINT: PostgreSQL's INTEGER stops at 2 GiB, below what a long video may weigh
(SQLite's INTEGER is already 64-bit, so nothing changes there)

Revision ID: 0006
Revises: 0001
Create Date: 2026-12-13
"""

from __future__ import annotations

import sqlalchemy as sa
from alembic import op

revision = "0006"
down_revision = "0001"
branch_labels = None
depends_on = None


def upgrade() -> None:
    if op.get_bind().dialect.name != "sqlite":
        op.alter_column("media", "size_bytes", type_=sa.BigInteger(), existing_type=sa.Integer())


def downgrade() -> None:
    if op.get_bind().dialect.name != "sqlite":
        op.alter_column("media", "size_bytes", type_=sa.Integer(), existing_type=sa.BigInteger())
