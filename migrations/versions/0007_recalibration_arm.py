"""recalibration runs: the waiting_for_arm state; rig_arms, until when an operator armed a rig

Revision ID: 0007
Revises: 0006
Create Date: 2026-12-20 13:30:00
"""

from __future__ import annotations

from collections.abc import Sequence

import sqlalchemy as sa
from alembic import op

revision: str = "0007"
down_revision: str | None = "0006"
branch_labels: str | Sequence[str] | None = None
depends_on: str | Sequence[str] | None = None

_OLD_STATES = (
    "queued",
    "moving",
    "capturing",
    "solving",
    "validating",
    "succeeded",
    "failed",
    "interrupted",
)
_NEW_STATES = ("waiting_for_arm", *_OLD_STATES)
_OLD_ACTIVE = ("queued", "moving", "capturing", "solving", "validating")
_NEW_ACTIVE = ("waiting_for_arm", *_OLD_ACTIVE)


def _in(states: Sequence[str]) -> str:
    return "state IN (" + ", ".join(f"'{s}'" for s in states) + ")"


def _states(states: Sequence[str], active: Sequence[str]) -> None:
    with op.batch_alter_table("recalibration_runs", schema=None) as batch_op:
        batch_op.drop_index("uq_recalibration_runs_one_running")
        batch_op.drop_constraint(op.f("ck_recalibration_runs_state"), type_="check")
        batch_op.create_check_constraint(op.f("ck_recalibration_runs_state"), _in(states))
    with op.batch_alter_table("recalibration_runs", schema=None) as batch_op:
        batch_op.create_index(
            "uq_recalibration_runs_one_running",
            ["rig_id"],
            unique=True,
            sqlite_where=sa.text(_in(active)),
            postgresql_where=sa.text(_in(active)),
        )


def upgrade() -> None:
    _states(_NEW_STATES, _NEW_ACTIVE)
    op.create_table(
        "rig_arms",
        sa.Column("rig_id", sa.String(length=64), nullable=False),
        sa.Column("armed_at", sa.DateTime(timezone=True), nullable=False),
        sa.Column("armed_until", sa.DateTime(timezone=True), nullable=False),
        sa.Column("armed_by", sa.String(length=200), nullable=True),
        sa.ForeignKeyConstraint(
            ["rig_id"], ["rigs.id"], name=op.f("fk_rig_arms_rig_id_rigs"), ondelete="CASCADE"
        ),
        sa.PrimaryKeyConstraint("rig_id", name=op.f("pk_rig_arms")),
    )


def downgrade() -> None:
    op.drop_table("rig_arms")
    runs = sa.table(
        "recalibration_runs",
        sa.column("state", sa.String()),
        sa.column("finished_at", sa.DateTime(timezone=True)),
    )
    # a waiting run never moved the robot: it ends as interrupted, as a restart would leave it
    op.execute(
        runs.update()
        .where(runs.c.state == "waiting_for_arm")
        .values(state="interrupted", finished_at=sa.func.current_timestamp())
    )
    _states(_OLD_STATES, _OLD_ACTIVE)
