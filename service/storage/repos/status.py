"""Small reads for /v1/status that belong to no other repository: the running recalibration."""

from __future__ import annotations

from typing import Any

from sqlalchemy import select
from sqlalchemy.orm import Session

from service.storage.tables import RUN_ACTIVE_STATES, RecalibrationRun


class StatusRepository:
    def __init__(self, session: Session) -> None:
        self.s = session

    def running_recalibration(self, rig_id: str) -> dict[str, Any] | None:
        """The rig's unfinished run with its progress (API.md's run fields), or None."""
        run = self.s.scalars(
            select(RecalibrationRun)
            .where(
                RecalibrationRun.rig_id == rig_id,
                RecalibrationRun.state.in_(RUN_ACTIVE_STATES),
            )
            .order_by(RecalibrationRun.id.desc())
            .limit(1)
        ).first()
        if run is None:
            return None
        total = run.poses_total
        return {
            "run_id": str(run.id),
            "state": run.state,
            "trigger": run.trigger,
            "reason": run.reason,
            "progress": {
                "poses_done": run.poses_done,
                "poses_total": total,
                "fraction": (run.poses_done / total) if total else 0.0,
            },
            "started_at": (
                run.started_at.isoformat().replace("+00:00", "Z") if run.started_at else None
            ),
        }
