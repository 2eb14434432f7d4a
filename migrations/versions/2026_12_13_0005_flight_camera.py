"""flight camera geometry: flight.sensor_width_mm, flight.focal_length_mm (ground scale for landing zones)

Revision ID: 0005
Revises: 0001
Create Date: 2026-12-13
"""

from __future__ import annotations

import sqlalchemy as sa
from alembic import op

revision = "0005"
down_revision = "0001"
branch_labels = None
depends_on = None


def upgrade() -> None:
    with op.batch_alter_table("flight", schema=None) as batch_op:
        batch_op.add_column(sa.Column("sensor_width_mm", sa.Float(), nullable=True))
        batch_op.add_column(sa.Column("focal_length_mm", sa.Float(), nullable=True))


def downgrade() -> None:
    with op.batch_alter_table("flight", schema=None) as batch_op:
        batch_op.drop_column("focal_length_mm")
        batch_op.drop_column("sensor_width_mm")
