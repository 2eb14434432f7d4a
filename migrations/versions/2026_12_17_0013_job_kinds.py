"""job kinds beyond media: job.media_id and job.prediction_id nullable (a retrain job has neither), job.params
(JSON: a job's options and who asked, e.g. a retrain's epochs and actor), job.result (JSON: what it made, e.g.
a retrain's model version and metrics summary) and ix_job_one_active_retrain (at most one retrain job queued,
running or cancelling). SQLite changes nullability by copying the table (batch): the job table has no
triggers to lose; its indexes and foreign keys are reflected and recreated.

Revision ID: 0013
Revises: 0012
Create Date: 2026-12-17
"""

from __future__ import annotations

import sqlalchemy as sa
from alembic import op

revision = "0013"
down_revision = "0012"
branch_labels = None
depends_on = None

ACTIVE_RETRAIN = "kind = 'retrain' AND status IN ('queued', 'running', 'cancelling')"


def upgrade() -> None:
    with op.batch_alter_table("job", schema=None) as batch_op:
        batch_op.alter_column("media_id", existing_type=sa.Integer(), nullable=True)
        batch_op.alter_column("prediction_id", existing_type=sa.Integer(), nullable=True)
        batch_op.add_column(sa.Column("params", sa.JSON(), nullable=True))
        batch_op.add_column(sa.Column("result", sa.JSON(), nullable=True))
        batch_op.create_index("ix_job_one_active_retrain", ["kind"], unique=True,
                              sqlite_where=sa.text(ACTIVE_RETRAIN), postgresql_where=sa.text(ACTIVE_RETRAIN))


def downgrade() -> None:
    op.execute("DELETE FROM job WHERE media_id IS NULL OR prediction_id IS NULL")  # jobs the old schema cannot hold
    with op.batch_alter_table("job", schema=None) as batch_op:
        batch_op.drop_index("ix_job_one_active_retrain")
        batch_op.drop_column("result")
        batch_op.drop_column("params")
        batch_op.alter_column("prediction_id", existing_type=sa.Integer(), nullable=False)
        batch_op.alter_column("media_id", existing_type=sa.Integer(), nullable=False)
