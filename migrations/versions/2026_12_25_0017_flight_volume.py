"""a flight's operational volume (flight geography and ground risk buffer): flight.operational_volume (JSON,
nullable; app.services.geo.set_volume): the uploaded polygon as GeoJSON in EPSG:4326, the file name, who
uploaded it and when. Plain ADD COLUMN; flights without one have none.

Revision ID: 0017
Revises: 0016
Create Date: 2026-12-25
"""

from __future__ import annotations

import sqlalchemy as sa
from alembic import op

revision = "0017"
down_revision = "0016"
branch_labels = None
depends_on = None


def upgrade() -> None:
    op.add_column("flight", sa.Column("operational_volume", sa.JSON(), nullable=True))


def downgrade() -> None:
    op.execute("ALTER TABLE flight DROP COLUMN operational_volume")  # not a batch copy: it would cascade to media
