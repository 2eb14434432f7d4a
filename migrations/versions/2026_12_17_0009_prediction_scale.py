"""prediction.scale: the scale plan a prediction ran with (ground sampling distance used, working scale, tile
count, whether it was capped or outside the model's validated GSD range; app/ml/scale_policy.py), and
prediction.domain: its validated-domain check (app/ml/domain.py), and prediction.probs_sha256: its class
probabilities at the logits' 1/4 resolution (uint8, compressed .npz), from which the decision rule's risk layers are made

Revision ID: 0009
Revises: 0001
Create Date: 2026-12-17
"""

from __future__ import annotations

import sqlalchemy as sa
from alembic import op

revision = "0009"
down_revision = "0001"
branch_labels = None
depends_on = None


def upgrade() -> None:
    with op.batch_alter_table("prediction", schema=None) as batch_op:
        batch_op.add_column(sa.Column("scale", sa.JSON(), nullable=True))
        batch_op.add_column(sa.Column("domain", sa.JSON(), nullable=True))
        batch_op.add_column(sa.Column("probs_sha256", sa.String(length=64), nullable=True))


def downgrade() -> None:
    with op.batch_alter_table("prediction", schema=None) as batch_op:
        batch_op.drop_column("probs_sha256")
        batch_op.drop_column("domain")
        batch_op.drop_column("scale")
