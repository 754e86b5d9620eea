"""A unit of work: one session and the repositories over it. Repositories never commit."""

from __future__ import annotations

from collections.abc import Callable
from datetime import UTC, datetime

from sqlalchemy.orm import Session

from service.storage.repos.calibrations import CalibrationRepository
from service.storage.repos.episodes import EpisodeRepository
from service.storage.repos.gate import GateReader
from service.storage.repos.jobs import JobRepository
from service.storage.repos.rigs import RigRepository


class UnitOfWork:
    """What a request or a job works through; :class:`~service.storage.db.Database` commits it."""

    def __init__(self, session: Session, *, clock: Callable[[], float]) -> None:
        self.session = session
        self.clock = clock
        self.rigs = RigRepository(session)
        self.calibrations = CalibrationRepository(session, self.rigs, clock)
        self.episodes = EpisodeRepository(session, self.rigs, clock)
        self.gate = GateReader(session)
        self.jobs = JobRepository(session, self.rigs, clock)

    def now(self) -> datetime:
        return datetime.fromtimestamp(self.clock(), UTC)
