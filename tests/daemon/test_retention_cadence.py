"""Retention runs often enough for its configured period: hourly by default, and within a
tenth of a retention shorter than ten hours (a retention of minutes is then kept to within
a tenth of itself; the soak benchmark's bounded storage depends on it)."""

from __future__ import annotations

import threading
from pathlib import Path
from typing import Any

from fastapi.testclient import TestClient
from ingest_rig import settings

from service.daemon import build


def _passes_after(tmp_path: Path, clock: Any, step_s: float, wait_s: float, **ingest: Any) -> int:
    """Retention passes the running analyser made while the service clock moved ``step_s``
    three times (each followed by a wake-up and a real pause)."""
    d = build(settings(tmp_path, **ingest), clock=clock)
    try:
        assert d.pipeline is not None
        analyzer = d.pipeline.analyzer
        calls: list[float] = []
        real = analyzer.apply_retention
        done = threading.Event()

        def counted() -> dict[str, int]:
            calls.append(clock())
            done.set()
            return real()

        analyzer.apply_retention = counted  # type: ignore[method-assign]
        with TestClient(d.app):
            analyzer.notify(0)
            done.wait(20.0)  # the start-up pass
            for _ in range(3):
                done.clear()
                clock.advance(step_s)
                analyzer.notify(0)
                done.wait(wait_s)
        return len(calls)
    finally:
        d.close()


def test_a_retention_of_a_minute_is_applied_every_six_seconds(tmp_path: Path, clock: Any) -> None:
    minute = 60.0 / 86400.0
    d = build(settings(tmp_path, retention_days=minute, image_retention_days=2 * minute))
    try:
        assert d.pipeline is not None and d.pipeline.analyzer.retention_every_s() == 6.0
    finally:
        d.close()
    # the first pass at start-up, then one per 7 s step of the service clock
    assert _passes_after(tmp_path / "short", clock, 7.0, 20.0, retention_days=minute) == 4


def test_the_default_retention_runs_hourly(tmp_path: Path, clock: Any) -> None:
    assert _passes_after(tmp_path, clock, 7.0, 2.0) == 1  # only the start-up pass
