"""The daemon's one job scheduler: periodic and cron jobs, apart from requests and analysis.

:class:`JobScheduler` is what the rest of the daemon sees. :class:`BackgroundJobScheduler` runs
it on APScheduler 3 (one ``BackgroundScheduler`` per daemon, its own worker threads, UTC): every
job runs one instance at a time and missed runs coalesce into one, so a job that overruns (a
delivery stuck on a slow receiver) delays its next run and never stacks. :class:`ManualScheduler`
is the same contract driven by an injected clock: tests call :meth:`ManualScheduler.run_due`.

Add jobs before :meth:`JobScheduler.start` or after; an id added twice replaces the first job.
"""

from __future__ import annotations

import contextlib
import logging
import math
import time
from collections.abc import Callable
from dataclasses import dataclass
from datetime import UTC, datetime
from typing import Any, Protocol

from apscheduler.executors.pool import ThreadPoolExecutor
from apscheduler.jobstores.base import JobLookupError
from apscheduler.schedulers.background import BackgroundScheduler
from apscheduler.triggers.cron import CronTrigger

from service.errors import InvalidConfig

log = logging.getLogger("calwatch.daemon")

Job = Callable[[], object]


class JobScheduler(Protocol):
    def add_interval(self, job_id: str, func: Job, *, seconds: float) -> None:
        """Run ``func`` every ``seconds`` (first run one period after the start)."""

    def add_cron(self, job_id: str, func: Job, *, cron: str) -> None:
        """Run ``func`` on a 5-field crontab (minute hour day month weekday), in UTC."""

    def job_ids(self) -> list[str]:
        """Ids of the jobs added, sorted."""

    def start(self) -> None:
        """Begin running jobs (a second start does nothing)."""

    def shutdown(self) -> None:
        """Stop scheduling; a job that runs now finishes in its thread (the call does not wait)."""


def cron_trigger(cron: str, *, key: str = "schedule_cron") -> CronTrigger:
    """A UTC trigger for a 5-field crontab; a wrong one names ``key`` and why."""
    if len(cron.split()) != 5:
        raise InvalidConfig(key, cron, "needs 5 fields: minute hour day month weekday")
    try:
        return CronTrigger.from_crontab(cron, timezone=UTC)
    except ValueError as e:
        raise InvalidConfig(key, cron, str(e)) from None


def _check_interval(job_id: str, seconds: float) -> None:
    if not seconds > 0:
        raise ValueError(f"job {job_id}: interval must be positive (got {seconds})")


def _guarded(job_id: str, func: Job) -> Callable[[], None]:
    def run() -> None:
        try:
            func()
        except Exception:  # one bad run must not stop the next
            log.exception("scheduled job %s failed", job_id)

    return run


class BackgroundJobScheduler:
    """APScheduler 3's ``BackgroundScheduler``: jobs in a pool of ``max_workers`` threads."""

    def __init__(self, *, max_workers: int = 4, misfire_grace_s: float = 60.0) -> None:
        # APScheduler logs every run at INFO (a line a second for delivery); keep its warnings
        logging.getLogger("apscheduler.executors").setLevel(logging.WARNING)
        logging.getLogger("apscheduler.scheduler").setLevel(logging.WARNING)
        self._s: Any = BackgroundScheduler(
            timezone=UTC,
            executors={"default": ThreadPoolExecutor(max_workers=max_workers)},
            job_defaults={
                "coalesce": True,
                "max_instances": 1,
                "misfire_grace_time": int(misfire_grace_s),
            },
        )

    def _drop(self, job_id: str) -> None:
        # replace_existing does not see jobs added before start (APScheduler keeps them pending)
        with contextlib.suppress(JobLookupError):
            self._s.remove_job(job_id)

    def add_interval(self, job_id: str, func: Job, *, seconds: float) -> None:
        _check_interval(job_id, seconds)
        self._drop(job_id)
        self._s.add_job(
            _guarded(job_id, func),
            "interval",
            seconds=seconds,
            id=job_id,
            name=job_id,
            max_instances=1,
            coalesce=True,
            replace_existing=True,
        )

    def add_cron(self, job_id: str, func: Job, *, cron: str) -> None:
        trigger = cron_trigger(cron)
        self._drop(job_id)
        self._s.add_job(
            _guarded(job_id, func),
            trigger,
            id=job_id,
            name=job_id,
            max_instances=1,
            coalesce=True,
            replace_existing=True,
        )

    def job_ids(self) -> list[str]:
        return sorted(j.id for j in self._s.get_jobs())

    @property
    def running(self) -> bool:
        return bool(self._s.running)

    def start(self) -> None:
        if not self._s.running:
            self._s.start()

    def shutdown(self) -> None:
        if self._s.running:
            self._s.shutdown(wait=False)


@dataclass(slots=True, kw_only=True)
class _ManualJob:
    func: Callable[[], None]
    next_at: float
    interval_s: float | None = None
    trigger: CronTrigger | None = None

    def following(self, now: float) -> float:
        if self.interval_s is not None:
            # coalesce: however many periods were missed, the next run is the next one on the
            # job's grid after now
            missed = math.floor((now - self.next_at) / self.interval_s) + 1
            return self.next_at + max(1, missed) * self.interval_s
        if self.trigger is None:
            return math.inf
        after = self.trigger.get_next_fire_time(None, datetime.fromtimestamp(now + 1e-3, UTC))
        return math.inf if after is None else after.timestamp()


class ManualScheduler:
    """The scheduler contract on an injected clock (Unix seconds): nothing runs by itself.

    :meth:`run_due` runs, once each, the jobs whose time has come, as a started background
    scheduler would have by ``clock()`` (missed runs coalesced).
    """

    def __init__(self, clock: Callable[[], float]) -> None:
        self.clock = clock
        self._jobs: dict[str, _ManualJob] = {}
        self.running = False

    def add_interval(self, job_id: str, func: Job, *, seconds: float) -> None:
        _check_interval(job_id, seconds)
        self._jobs[job_id] = _ManualJob(
            func=_guarded(job_id, func), next_at=self.clock() + seconds, interval_s=seconds
        )

    def add_cron(self, job_id: str, func: Job, *, cron: str) -> None:
        trigger = cron_trigger(cron)
        job = _ManualJob(func=_guarded(job_id, func), next_at=0.0, trigger=trigger)
        job.next_at = job.following(self.clock())
        self._jobs[job_id] = job

    def job_ids(self) -> list[str]:
        return sorted(self._jobs)

    def next_run_at(self, job_id: str) -> float:
        return self._jobs[job_id].next_at

    def start(self) -> None:
        self.running = True

    def shutdown(self) -> None:
        self.running = False

    def run_due(self) -> list[str]:
        """Run every due job once (in id order); the ids that ran."""
        if not self.running:
            return []
        now = self.clock()
        ran = []
        for job_id in sorted(self._jobs):
            job = self._jobs[job_id]
            if job.next_at <= now:
                job.func()
                job.next_at = job.following(now)
                ran.append(job_id)
        return ran


def default_scheduler(clock: Callable[[], float]) -> JobScheduler:
    """A background scheduler on the wall clock; a :class:`ManualScheduler` on any other clock
    (a test's fake clock: jobs then run only when the test calls ``run_due``)."""
    if clock is time.time:
        return BackgroundJobScheduler()
    return ManualScheduler(clock)
