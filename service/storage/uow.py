"""A unit of work: one session and the repositories over it. Repositories never commit."""

from __future__ import annotations

from collections.abc import Callable
from datetime import UTC, datetime

from sqlalchemy.orm import Session

from service.alerts.episode_alerts import record_version_activated
from service.alerts.policy import AlertPolicy
from service.storage.outbox import OutboxRepository
from service.storage.records import VersionRecord
from service.storage.repos.alerts import AlertRepository
from service.storage.repos.calibrations import CalibrationRepository
from service.storage.repos.detections import DetectionRepository
from service.storage.repos.episodes import EpisodeRepository
from service.storage.repos.frames import FrameRepository
from service.storage.repos.jobs import JobRepository
from service.storage.repos.metrics import MetricRepository
from service.storage.repos.observability import ObservabilityReader
from service.storage.repos.recalibrations import RecalibrationRepository
from service.storage.repos.rigs import RigRepository
from service.storage.repos.robot_states import RobotStateRepository
from service.storage.repos.status import StatusRepository


class UnitOfWork:
    """What a request or a job works through; :class:`~service.storage.db.Database` commits it."""

    def __init__(
        self,
        session: Session,
        *,
        clock: Callable[[], float],
        alerting: AlertPolicy | None = None,
    ) -> None:
        self.session = session
        self.clock = clock
        self.rigs = RigRepository(session)
        self.calibrations = CalibrationRepository(
            session, self.rigs, clock, on_activated=self._version_activated
        )
        self.episodes = EpisodeRepository(session, self.rigs, clock)
        self.recalibrations = RecalibrationRepository(session, self.rigs, clock)
        self.jobs = JobRepository(session, self.rigs, clock)
        self.frames = FrameRepository(session)
        self.detections = DetectionRepository(session)
        self.robot_states = RobotStateRepository(session, clock)
        self.metrics = MetricRepository(session)
        self.status = StatusRepository(session)
        self.observability = ObservabilityReader(session)
        #: sinks and rule settings of the alerts this unit of work records
        self.alerting = alerting or AlertPolicy()
        self.alerts = AlertRepository(session)
        self.outbox = OutboxRepository(session)

    def now(self) -> datetime:
        return datetime.fromtimestamp(self.clock(), UTC)

    def _version_activated(self, version: VersionRecord) -> None:
        # an activation resolves the rig's drift alerts in its own transaction
        record_version_activated(
            self,
            rig_id=version.rig_id,
            version_id=version.id,
            cameras=[c.camera_id for c in version.cameras],
            now=version.activated_at or self.now(),
        )
