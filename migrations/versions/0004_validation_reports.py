"""validation reports: a validation run's report, kept beside its (immutable) version

Revision ID: 0004
Revises: 0003
Create Date: 2026-12-13 18:00:00
"""

from __future__ import annotations

from collections.abc import Sequence

import sqlalchemy as sa
from alembic import op
from sqlalchemy.dialects import postgresql

revision: str = '0004'
down_revision: str | None = '0003'
branch_labels: str | Sequence[str] | None = None
depends_on: str | Sequence[str] | None = None

#: JSON on SQLite, JSONB on PostgreSQL (as service.storage.types.Json).
JSON = sa.JSON().with_variant(postgresql.JSONB(), "postgresql")


def upgrade() -> None:
    op.create_table(
        'validation_reports',
        sa.Column('id', sa.Integer(), autoincrement=True, nullable=False),
        sa.Column('rig_id', sa.String(length=64), nullable=False),
        sa.Column('version_id', sa.Integer(), nullable=False),
        sa.Column('run_id', sa.Integer(), nullable=True),
        sa.Column('created_at', sa.DateTime(timezone=True), nullable=False),
        sa.Column('passed', sa.Boolean(), nullable=False),
        sa.Column('report', JSON, nullable=False),
        sa.ForeignKeyConstraint(
            ['rig_id'], ['rigs.id'], name=op.f('fk_validation_reports_rig_id_rigs'),
            ondelete='CASCADE',
        ),
        sa.ForeignKeyConstraint(
            ['version_id'], ['calibration_versions.id'],
            name=op.f('fk_validation_reports_version_id_calibration_versions'),
        ),
        sa.ForeignKeyConstraint(
            ['run_id'], ['recalibration_runs.id'],
            name=op.f('fk_validation_reports_run_id_recalibration_runs'),
        ),
        sa.PrimaryKeyConstraint('id', name=op.f('pk_validation_reports')),
    )
    op.create_index(
        'ix_validation_reports_version', 'validation_reports', ['rig_id', 'version_id', 'id']
    )


def downgrade() -> None:
    op.drop_index('ix_validation_reports_version', table_name='validation_reports')
    op.drop_table('validation_reports')
