"""established tag references: kept beside their (immutable) calibration version

Revision ID: 0003
Revises: 0002
Create Date: 2026-12-13 17:50:00
"""

from __future__ import annotations

from collections.abc import Sequence

import sqlalchemy as sa
from alembic import op
from sqlalchemy.dialects import postgresql

revision: str = '0003'
down_revision: str | None = '0002'
branch_labels: str | Sequence[str] | None = None
depends_on: str | Sequence[str] | None = None

#: JSON on SQLite, JSONB on PostgreSQL (as service.storage.types.Json).
JSON = sa.JSON().with_variant(postgresql.JSONB(), "postgresql")


def upgrade() -> None:
    op.create_table(
        'established_references',
        sa.Column('id', sa.Integer(), autoincrement=True, nullable=False),
        sa.Column('version_id', sa.Integer(), nullable=False),
        sa.Column('rig_id', sa.String(length=64), nullable=False),
        sa.Column('tag_id', sa.Integer(), nullable=False),
        sa.Column('camera_id', sa.String(length=64), nullable=True),
        sa.Column('T_base_tag', JSON, nullable=False),
        sa.Column('n_frames', sa.Integer(), nullable=False),
        sa.Column('episode_pk', sa.Integer(), nullable=True),
        sa.Column('created_at', sa.DateTime(timezone=True), nullable=False),
        sa.ForeignKeyConstraint(
            ['version_id'], ['calibration_versions.id'],
            name=op.f('fk_established_references_version_id_calibration_versions'),
            ondelete='CASCADE',
        ),
        sa.ForeignKeyConstraint(
            ['episode_pk'], ['episodes.pk'],
            name=op.f('fk_established_references_episode_pk_episodes'), ondelete='SET NULL',
        ),
        sa.PrimaryKeyConstraint('id', name=op.f('pk_established_references')),
    )
    op.create_index(
        'uq_established_references_one',
        'established_references',
        ['version_id', 'tag_id', sa.text("coalesce(camera_id, '')")],
        unique=True,
    )


def downgrade() -> None:
    op.drop_index('uq_established_references_one', table_name='established_references')
    op.drop_table('established_references')
