"""Clocks the robot adapters (and whatever waits on a robot) take instead of ``time``.

A ``SimClock`` makes simulated motion and settle waits instant and deterministic: waiting
advances it. ``WallClock`` is the real one; ``ScaledClock`` runs faster than real time (a demo
bridge whose robot moves at realistic speeds but finishes ten times sooner).
"""

from __future__ import annotations

import threading
import time
from typing import Protocol


class Clock(Protocol):
    """A source of time in seconds (the robot's time base) that can also wait."""

    def now(self) -> float:
        """Current time (s)."""

    def sleep(self, duration_s: float) -> None:
        """Let ``duration_s`` pass."""

    def wait(self, event: threading.Event, timeout_s: float) -> bool:
        """Wait until ``event`` is set or ``timeout_s`` has passed; True if it was set."""


class WallClock:
    """Unix time, and real waits."""

    def now(self) -> float:
        return time.time()

    def sleep(self, duration_s: float) -> None:
        if duration_s > 0:
            time.sleep(duration_s)

    def wait(self, event: threading.Event, timeout_s: float) -> bool:
        return event.wait(max(0.0, timeout_s))


class ScaledClock:
    """Wall time running ``scale`` times faster, from ``start_s`` (default: unix time now)."""

    def __init__(self, scale: float, *, start_s: float | None = None) -> None:
        if not scale > 0:
            raise ValueError(f"a clock's time scale must be positive, got {scale!r}")
        self.scale = float(scale)
        self._wall0 = time.monotonic()
        self._start_s = time.time() if start_s is None else float(start_s)

    def now(self) -> float:
        return self._start_s + (time.monotonic() - self._wall0) * self.scale

    def sleep(self, duration_s: float) -> None:
        if duration_s > 0:
            time.sleep(duration_s / self.scale)

    def wait(self, event: threading.Event, timeout_s: float) -> bool:
        return event.wait(max(0.0, timeout_s) / self.scale)


class SimClock:
    """Simulated time: it moves only when someone sleeps, waits or advances it."""

    def __init__(self, start_s: float = 0.0) -> None:
        self._now_s = float(start_s)
        self._lock = threading.Lock()

    def now(self) -> float:
        with self._lock:
            return self._now_s

    def advance(self, duration_s: float) -> None:
        """Move time forward by ``duration_s`` (>= 0)."""
        if duration_s < 0:
            raise ValueError(f"simulated time cannot go back (advance by {duration_s!r} s)")
        with self._lock:
            self._now_s += duration_s

    def sleep(self, duration_s: float) -> None:
        if duration_s > 0:
            self.advance(duration_s)

    def wait(self, event: threading.Event, timeout_s: float) -> bool:
        if event.is_set():
            return True
        self.sleep(timeout_s)
        return event.is_set()
