"""robot states: when each was received, so retention goes by wall clock, not robot time

Revision ID: 0005
Revises: 0004
Create Date: 2026-12-13 21:45:00
"""

from __future__ import annotations

from collections.abc import Sequence
from datetime import UTC, datetime

import sqlalchemy as sa
from alembic import op

revision: str = '0005'
down_revision: str | None = '0004'
branch_labels: str | Sequence[str] | None = None
depends_on: str | Sequence[str] | None = None


def upgrade() -> None:
    op.add_column(
        'robot_states', sa.Column('received_at', sa.DateTime(timezone=True), nullable=True)
    )
    # states already stored count as received now: retention keeps them its full span
    now = datetime.now(UTC)
    if op.get_bind().dialect.name == 'sqlite':
        now = now.replace(tzinfo=None)  # naive UTC, as service.storage.types.UTCDateTime stores it
    states = sa.table('robot_states', sa.column('received_at', sa.DateTime(timezone=True)))
    op.execute(states.update().values(received_at=now))
    op.create_index('ix_robot_states_received', 'robot_states', ['received_at'])


def downgrade() -> None:
    op.drop_index('ix_robot_states_received', table_name='robot_states')
    with op.batch_alter_table('robot_states') as batch:
        batch.drop_column('received_at')
