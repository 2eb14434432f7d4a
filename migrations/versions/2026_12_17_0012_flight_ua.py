"""flight UA figures for the critical area (JARUS Annex F via casex): flight.ua_dimension_m (characteristic
dimension), flight.ua_speed_ms (maximum speed), flight.ua_mass_kg (take-off mass). Plain ADD COLUMN.

Revision ID: 0012
Revises: 0011
Create Date: 2026-12-17
"""

from __future__ import annotations

import sqlalchemy as sa
from alembic import op

revision = "0012"
down_revision = "0011"
branch_labels = None
depends_on = None

COLUMNS = ("ua_dimension_m", "ua_speed_ms", "ua_mass_kg")


def upgrade() -> None:
    for name in COLUMNS:
        op.add_column("flight", sa.Column(name, sa.Float(), nullable=True))


def downgrade() -> None:
    with op.batch_alter_table("flight", schema=None) as batch_op:
        for name in reversed(COLUMNS):
            batch_op.drop_column(name)
