"""Robot FK samples: bulk inserts of up to 10,000, reads by time span, retention."""

from __future__ import annotations

import json
from collections.abc import Callable, Sequence
from datetime import UTC, datetime
from typing import Any

import numpy as np
from numpy.typing import NDArray
from sqlalchemy import Text, cast, delete, insert, select
from sqlalchemy.orm import Session

from service.storage.tables import RobotState

Array = NDArray[np.float64]


class RobotStateRepository:
    def __init__(self, session: Session, clock: Callable[[], float]) -> None:
        self.s = session
        self.clock = clock

    def add_many(self, rig_id: str, rows: Sequence[dict[str, Any]]) -> int:
        """``rows``: ``{"timestamp", "T_base_ee" (4x4 list), "links", "episode_pk"}`` each;
        stamped with when they were received."""
        if not rows:
            return 0
        now = datetime.fromtimestamp(self.clock(), UTC)
        self.s.execute(
            insert(RobotState), [{"rig_id": rig_id, "received_at": now, **r} for r in rows]
        )
        return len(rows)

    def between(
        self, rig_id: str, t0_s: float, t1_s: float, *, arrival_order: bool = False
    ) -> tuple[Array, Array]:
        """``(times_s (N,), T_base_ee (N, 4, 4))`` of the rig within ``[t0_s, t1_s]``, by time,
        or with ``arrival_order`` in the order they were received (their autoincrement id:
        where the robot's clock went back, the timestamps then go back too)."""
        order = (RobotState.id,) if arrival_order else (RobotState.timestamp, RobotState.id)
        # the poses come back as JSON text and are parsed in one call (one per row costs ~10x)
        rows = self.s.execute(
            select(RobotState.timestamp, cast(RobotState.T_base_ee, Text))
            .where(
                RobotState.rig_id == rig_id,
                RobotState.timestamp >= t0_s,
                RobotState.timestamp <= t1_s,
            )
            .order_by(*order)
        ).all()
        if not rows:
            return np.zeros(0), np.zeros((0, 4, 4))
        t = np.array([r[0] for r in rows], dtype=np.float64)
        poses = json.loads("[" + ",".join(r[1] for r in rows) + "]")
        T = np.array(poses, dtype=np.float64).reshape(-1, 4, 4)
        return t, T

    def nearest(self, rig_id: str, t_s: float, max_gap_s: float) -> Array | None:
        """The pose nearest ``t_s`` within ``max_gap_s`` (4, 4), or None."""
        t, T = self.between(rig_id, t_s - max_gap_s, t_s + max_gap_s)
        if t.size == 0:
            return None
        return np.asarray(T[int(np.argmin(np.abs(t - t_s)))])

    def delete_received_before(self, before: datetime) -> int:
        """Retention: states received before ``before`` (wall clock, like detections), so it
        holds whatever the robot clock's epoch is, across robot reboots too."""
        res = self.s.execute(delete(RobotState).where(RobotState.received_at < before))
        return int(getattr(res, "rowcount", 0) or 0)
