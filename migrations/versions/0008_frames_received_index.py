"""frames: an index on received_at, for retention's batched DELETE of finished rows

Revision ID: 0008
Revises: 0007
Create Date: 2026-12-20 14:10:00
"""

from __future__ import annotations

from collections.abc import Sequence

from alembic import op

revision: str = "0008"
down_revision: str | None = "0007"
branch_labels: str | Sequence[str] | None = None
depends_on: str | Sequence[str] | None = None


def upgrade() -> None:
    # a plain CREATE INDEX: migrations run in one transaction (migrations/env.py), where
    # PostgreSQL's CONCURRENTLY cannot; it holds off frame inserts while it builds
    op.create_index("ix_frames_received", "frames", ["received_at"])


def downgrade() -> None:
    op.drop_index("ix_frames_received", table_name="frames")
