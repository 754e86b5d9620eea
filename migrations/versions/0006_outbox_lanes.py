"""alert outbox: lanes per (rig, camera, kind), leases, superseded events; sink state for operators

Revision ID: 0006
Revises: 0005
Create Date: 2026-12-20 13:20:00
"""

from __future__ import annotations

import json
from collections.abc import Sequence

import sqlalchemy as sa
from alembic import op

revision: str = "0006"
down_revision: str | None = "0005"
branch_labels: str | Sequence[str] | None = None
depends_on: str | Sequence[str] | None = None


def _lane(payload: object) -> str | None:
    # as service.alerts.ordering.lane_of: "<rig>/<camera or empty>/<kind>"
    if isinstance(payload, str):
        payload = json.loads(payload)
    if not isinstance(payload, dict):
        return None
    a = payload.get("alert") or {}
    return f"{a.get('rig_id')}/{a.get('camera_id') or ''}/{a.get('kind')}"


def upgrade() -> None:
    with op.batch_alter_table("alert_outbox") as batch:
        batch.add_column(sa.Column("lane", sa.String(length=200), nullable=True))
        batch.add_column(sa.Column("lease_until", sa.DateTime(timezone=True), nullable=True))
        batch.add_column(sa.Column("superseded_by", sa.String(length=64), nullable=True))
    with op.batch_alter_table("alert_sinks") as batch:
        batch.add_column(sa.Column("last_error", sa.Text(), nullable=True))
        batch.add_column(sa.Column("last_status", sa.Integer(), nullable=True))
        batch.add_column(sa.Column("last_error_at", sa.DateTime(timezone=True), nullable=True))
        batch.add_column(sa.Column("last_delivered_at", sa.DateTime(timezone=True), nullable=True))
    # the lane of the rows already there, from the event each holds
    bind = op.get_bind()
    outbox = sa.table(
        "alert_outbox",
        sa.column("id", sa.Integer()),
        sa.column("payload", sa.JSON()),
        sa.column("lane", sa.String()),
    )
    rows = bind.execute(sa.select(outbox.c.id, outbox.c.payload)).all()
    for row_id, payload in rows:
        bind.execute(outbox.update().where(outbox.c.id == row_id).values(lane=_lane(payload)))
    op.create_index(
        "ix_alert_outbox_pending", "alert_outbox", ["sink", "delivered_at", "disabled", "lane"]
    )


def downgrade() -> None:
    op.drop_index("ix_alert_outbox_pending", table_name="alert_outbox")
    with op.batch_alter_table("alert_sinks") as batch:
        batch.drop_column("last_delivered_at")
        batch.drop_column("last_error_at")
        batch.drop_column("last_status")
        batch.drop_column("last_error")
    with op.batch_alter_table("alert_outbox") as batch:
        batch.drop_column("superseded_by")
        batch.drop_column("lease_until")
        batch.drop_column("lane")
