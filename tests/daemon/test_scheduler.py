"""The daemon's job scheduler: the manual one on an injected clock, and APScheduler's settings."""

from __future__ import annotations

import time
from datetime import UTC, datetime

import pytest

from service.daemon.scheduler import (
    BackgroundJobScheduler,
    ManualScheduler,
    cron_trigger,
    default_scheduler,
)
from service.errors import InvalidConfig

T0 = datetime(2026, 12, 13, 5, 59, 0, tzinfo=UTC).timestamp()


class Clock:
    def __init__(self, t: float = T0) -> None:
        self.t = t

    def __call__(self) -> float:
        return self.t


def test_interval_jobs_coalesce_missed_runs_into_one() -> None:
    clock = Clock()
    s = ManualScheduler(clock)
    runs: list[float] = []
    s.add_interval("deliver", lambda: runs.append(clock()), seconds=1.0)
    s.start()
    assert s.run_due() == []  # first run one period after it was added
    clock.t += 1.0
    assert s.run_due() == ["deliver"]
    clock.t += 10.5  # ten periods missed (a run overran): one run, then back on the grid
    assert s.run_due() == ["deliver"] and s.run_due() == []
    assert s.next_run_at("deliver") == pytest.approx(T0 + 12.0)
    assert runs == [T0 + 1.0, T0 + 11.5]


def test_cron_jobs_run_at_their_utc_time_and_a_failing_job_does_not_stop_others() -> None:
    clock = Clock()
    s = ManualScheduler(clock)
    ran: list[str] = []

    def boom() -> None:
        raise RuntimeError("a bad run")

    s.add_cron("recalibrate", lambda: ran.append("cron"), cron="0 6 * * *")
    s.add_cron("a-broken-job", boom, cron="0 6 * * *")
    s.start()
    assert s.next_run_at("recalibrate") == T0 + 60.0
    clock.t = T0 + 60.0
    assert s.run_due() == ["a-broken-job", "recalibrate"]
    assert ran == ["cron"]
    assert s.next_run_at("recalibrate") == T0 + 60.0 + 86_400.0
    s.shutdown()
    clock.t += 86_400.0
    assert s.run_due() == []  # a stopped scheduler runs nothing


def test_a_wrong_cron_names_the_key() -> None:
    with pytest.raises(InvalidConfig, match="schedule_cron"):
        cron_trigger("0 25 * * *")
    with pytest.raises(InvalidConfig, match="5 fields"):
        cron_trigger("@daily")


def test_background_scheduler_one_instance_coalescing_utc() -> None:
    s = BackgroundJobScheduler()
    s.add_interval("deliver", lambda: None, seconds=1.0)
    s.add_interval("deliver", lambda: None, seconds=2.0)  # same id: replaced
    s.add_cron("recalibrate", lambda: None, cron="0 6 * * *")
    assert s.job_ids() == ["deliver", "recalibrate"]
    for job in s._s.get_jobs():
        assert job.max_instances == 1 and job.coalesce is True and job.name == job.id
    assert str(s._s.timezone) == "UTC"
    assert not s.running
    s.start()
    try:
        assert s.running
    finally:
        s.shutdown()
    assert not s.running


def test_the_default_follows_the_clock() -> None:
    assert isinstance(default_scheduler(time.time), BackgroundJobScheduler)
    assert isinstance(default_scheduler(Clock()), ManualScheduler)
