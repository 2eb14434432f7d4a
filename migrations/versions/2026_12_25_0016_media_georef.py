"""each uploaded image's georeference: media.georef (JSON, nullable; app.geo.footprint.georeference): the
photo's geotags (EXIF GPS, DJI XMP) with their sources, its nadir footprint in EPSG:4326 and in its UTM zone,
the GSD, what is unknown and why. Plain ADD COLUMN; media uploaded before it have none (unknown, said).

Revision ID: 0016
Revises: 0015
Create Date: 2026-12-25
"""

from __future__ import annotations

import sqlalchemy as sa
from alembic import op

revision = "0016"
down_revision = "0015"
branch_labels = None
depends_on = None


def upgrade() -> None:
    op.add_column("media", sa.Column("georef", sa.JSON(), nullable=True))


def downgrade() -> None:
    op.execute("ALTER TABLE media DROP COLUMN georef")  # not a batch copy: that would cascade to media's children
