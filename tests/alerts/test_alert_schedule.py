"""The Standard Webhooks retry schedule with jitter, Retry-After and a one-day limit."""

from __future__ import annotations

import random

import pytest

from service.alerts.schedule import ATTEMPT_OFFSETS_S, RetrySchedule

T0 = 1_765_000_000.0


def test_attempts_follow_the_schedule_within_the_jitter() -> None:
    s = RetrySchedule(jitter_fraction=0.1)
    rng = random.Random(7)
    assert ATTEMPT_OFFSETS_S == (0, 5, 300, 1800, 7200, 18000, 36000, 50400, 72000, 86400)
    for attempts in range(1, len(ATTEMPT_OFFSETS_S)):
        at = s.next_attempt_at(
            created_at=T0, attempts=attempts, now=T0, retry_after_s=None, rng=rng
        )
        assert at is not None
        nominal = T0 + ATTEMPT_OFFSETS_S[attempts]
        gap = ATTEMPT_OFFSETS_S[attempts] - ATTEMPT_OFFSETS_S[attempts - 1]
        assert nominal <= at <= min(nominal + 0.1 * gap, T0 + s.max_age_s)


def test_jitter_spreads_retries() -> None:
    s = RetrySchedule()
    got = {
        s.next_attempt_at(
            created_at=T0, attempts=3, now=T0, retry_after_s=None, rng=random.Random(i)
        )
        for i in range(20)
    }
    assert len(got) == 20


def test_gives_up_after_the_last_attempt() -> None:
    s = RetrySchedule()
    assert (
        s.next_attempt_at(
            created_at=T0, attempts=10, now=T0 + 86400, retry_after_s=None, rng=random.Random(0)
        )
        is None
    )


def test_retry_after_postpones_but_never_advances() -> None:
    s = RetrySchedule(jitter_fraction=0.0)
    rng = random.Random(0)
    now = T0 + 5.0
    # schedule says T0+300; Retry-After 10 s is earlier: the schedule wins
    assert (
        s.next_attempt_at(created_at=T0, attempts=2, now=now, retry_after_s=10.0, rng=rng)
        == T0 + 300
    )
    # Retry-After 1 h is later: it wins
    assert (
        s.next_attempt_at(created_at=T0, attempts=2, now=now, retry_after_s=3600.0, rng=rng)
        == now + 3600
    )
    # Retry-After beyond the day: give up rather than send late
    assert (
        s.next_attempt_at(created_at=T0, attempts=2, now=now, retry_after_s=2 * 86400.0, rng=rng)
        is None
    )


def test_a_late_worker_sends_at_once_not_in_the_past() -> None:
    s = RetrySchedule(jitter_fraction=0.0)
    late = T0 + 1000.0
    assert (
        s.next_attempt_at(
            created_at=T0, attempts=2, now=late, retry_after_s=None, rng=random.Random(0)
        )
        == late
    )


def test_bad_schedules_are_refused() -> None:
    with pytest.raises(ValueError, match="at once"):
        RetrySchedule(offsets_s=(5.0, 10.0))
    with pytest.raises(ValueError, match="increase"):
        RetrySchedule(offsets_s=(0.0, 10.0, 10.0))
    with pytest.raises(ValueError, match="jitter"):
        RetrySchedule(jitter_fraction=1.5)
