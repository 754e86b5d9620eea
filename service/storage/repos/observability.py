"""Aggregate reads for /metrics and the status page: counts by state, newest frame times."""

from __future__ import annotations

from sqlalchemy import func, select
from sqlalchemy.orm import Session

from service.storage.tables import Alert, Episode, Frame, RecalibrationRun


class ObservabilityReader:
    def __init__(self, session: Session) -> None:
        self.s = session

    def episode_counts(self) -> dict[tuple[str, str], int]:
        """(rig, status) -> number of episodes."""
        rows = self.s.execute(
            select(Episode.rig_id, Episode.status, func.count()).group_by(
                Episode.rig_id, Episode.status
            )
        ).all()
        return {(r, s): int(n) for r, s, n in rows}

    def firing_counts(self) -> dict[tuple[str, str, str], int]:
        """(rig, kind, severity) -> alerts firing now."""
        rows = self.s.execute(
            select(Alert.rig_id, Alert.kind, Alert.severity, func.count())
            .where(Alert.state == "firing")
            .group_by(Alert.rig_id, Alert.kind, Alert.severity)
        ).all()
        return {(r, k, s): int(n) for r, k, s, n in rows}

    def run_counts(self) -> dict[tuple[str, str], int]:
        """(rig, state) -> recalibration runs."""
        rows = self.s.execute(
            select(RecalibrationRun.rig_id, RecalibrationRun.state, func.count()).group_by(
                RecalibrationRun.rig_id, RecalibrationRun.state
            )
        ).all()
        return {(r, s): int(n) for r, s, n in rows}

    def last_frame_times(self, rig_id: str | None = None) -> dict[tuple[str, str], float]:
        """(rig, camera) -> robot time of the newest acknowledged frame."""
        q = select(Frame.rig_id, Frame.camera_id, func.max(Frame.timestamp)).group_by(
            Frame.rig_id, Frame.camera_id
        )
        if rig_id is not None:
            q = q.where(Frame.rig_id == rig_id)
        return {(r, c): float(t) for r, c, t in self.s.execute(q).all() if t is not None}

    def last_frame_received(self, rig_id: str) -> dict[str, float]:
        """camera -> when (Unix time, service clock) its newest frame was received."""
        rows = self.s.execute(
            select(Frame.camera_id, func.max(Frame.received_at))
            .where(Frame.rig_id == rig_id)
            .group_by(Frame.camera_id)
        ).all()
        return {c: t.timestamp() for c, t in rows if t is not None}
