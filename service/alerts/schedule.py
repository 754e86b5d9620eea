"""The Standard Webhooks retry schedule, read as times after an event was written.

Attempts go out at once, then 5 s, 5 min, 30 min, 2 h, 5 h, 10 h, 14 h, 20 h and 24 h after the
event was written (API.md: "until it succeeds or a day has passed"), each later one moved by a
jitter of up to ``jitter_fraction`` of the gap before it so that a fleet of daemons does not retry
in step. A receiver's ``Retry-After`` postpones the next attempt, never advances it. Once the
last slot has failed, or the next attempt would come after ``max_age_s``, delivery gives up.
"""

from __future__ import annotations

import math
import random
from dataclasses import dataclass

#: offsets (s) from the event's creation of attempts 1..10
ATTEMPT_OFFSETS_S: tuple[float, ...] = (
    0.0,
    5.0,
    5 * 60.0,
    30 * 60.0,
    2 * 3600.0,
    5 * 3600.0,
    10 * 3600.0,
    14 * 3600.0,
    20 * 3600.0,
    24 * 3600.0,
)


@dataclass(frozen=True, slots=True, kw_only=True)
class RetrySchedule:
    offsets_s: tuple[float, ...] = ATTEMPT_OFFSETS_S
    jitter_fraction: float = 0.1
    #: no attempt is made later than this after the event was written
    max_age_s: float = 24 * 3600.0 + 15 * 60.0

    def __post_init__(self) -> None:
        if not self.offsets_s or self.offsets_s[0] != 0.0:
            raise ValueError("the first attempt goes out at once (offset 0)")
        if any(b <= a for a, b in zip(self.offsets_s, self.offsets_s[1:], strict=False)):
            raise ValueError("attempt offsets must increase")
        if not 0.0 <= self.jitter_fraction < 1.0:
            raise ValueError(f"jitter_fraction must be in [0, 1) (got {self.jitter_fraction})")
        if self.max_age_s < self.offsets_s[-1]:
            raise ValueError("max_age_s must cover the last attempt")

    @property
    def max_attempts(self) -> int:
        return len(self.offsets_s)

    def next_attempt_at(
        self,
        *,
        created_at: float,
        attempts: int,
        now: float,
        retry_after_s: float | None,
        rng: random.Random,
    ) -> float | None:
        """When to try again after ``attempts`` failed attempts; None: give up.

        ``retry_after_s``: the receiver's ``Retry-After`` (seconds from ``now``), if any.
        """
        if attempts >= self.max_attempts:
            return None
        gap = self.offsets_s[attempts] - self.offsets_s[attempts - 1] if attempts > 0 else 0.0
        deadline = created_at + self.max_age_s
        jitter = rng.uniform(0.0, self.jitter_fraction * gap)
        at = max(min(created_at + self.offsets_s[attempts] + jitter, deadline), now)
        if retry_after_s is not None and math.isfinite(retry_after_s) and retry_after_s > 0:
            at = max(at, now + retry_after_s)
        if at > deadline:
            return None
        return at
