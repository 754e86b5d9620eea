"""Our Alertmanager body against a real Alertmanager (Debian's prometheus-alertmanager), if present."""

from __future__ import annotations

import shutil
import socket
import subprocess
import threading
import time
from collections.abc import Iterator
from pathlib import Path

import httpx
import pytest
from alert_fakes import FakeClock

from service.alerts.events import Links
from service.alerts.rules import Alert, AlertKind, Severity
from service.alerts.sinks import AlertmanagerSink, OutcomeKind

BINARY = shutil.which("prometheus-alertmanager") or shutil.which("alertmanager")
pytestmark = pytest.mark.skipif(BINARY is None, reason="prometheus-alertmanager is not installed")

CONFIG = 'route:\n  receiver: "null"\nreceivers:\n  - name: "null"\n'


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


@pytest.fixture(scope="module")
def alertmanager(tmp_path_factory: pytest.TempPathFactory) -> Iterator[str]:
    assert BINARY is not None
    d: Path = tmp_path_factory.mktemp("am")
    (d / "am.yml").write_text(CONFIG)
    port = free_port()
    proc = subprocess.Popen(
        [
            BINARY,
            f"--config.file={d / 'am.yml'}",
            f"--storage.path={d / 'data'}",
            f"--web.listen-address=127.0.0.1:{port}",
            "--cluster.listen-address=",
        ],
        stdout=subprocess.DEVNULL,
        stderr=subprocess.PIPE,
        text=True,
    )
    listening = threading.Event()

    def watch() -> None:
        assert proc.stderr is not None
        for line in proc.stderr:
            if 'msg="Listening on"' in line:
                listening.set()

    threading.Thread(target=watch, daemon=True).start()
    try:
        if not listening.wait(timeout=15.0):
            pytest.fail("alertmanager did not start listening within 15 s")
        yield f"http://127.0.0.1:{port}"
    finally:
        proc.terminate()
        proc.wait(timeout=10)


def test_a_real_alertmanager_accepts_our_alerts(alertmanager: str) -> None:
    assert "versionInfo" in httpx.Client().get(f"{alertmanager}/api/v2/status").json()
    clock = FakeClock(time.time())  # the real server judges endsAt against its own wall clock
    sink = AlertmanagerSink(
        name="am",
        url=alertmanager,
        links=Links(base_url="http://calwatch:8080"),
        client=httpx.Client(timeout=5.0),
        clock=clock,
    )
    firing = Alert(
        id="a1",
        rig_id="arm-1",
        camera_id="overhead",
        kind=AlertKind.FIXED_TAG_DRIFT,
        severity=Severity.CRITICAL,
        summary="overhead drift 4.1 mm",
        started_at=clock() - 60,
        value=4.1,
        threshold=2.0,
        unit="mm",
        episode_id="ep-1",
    )
    notice = Alert(
        id="a2",
        rig_id="arm-1",
        camera_id=None,
        kind=AlertKind.RECALIBRATION_SUCCEEDED,
        severity=Severity.INFO,
        summary="recalibrated",
        started_at=clock(),
        resolved_at=clock(),
    )
    out = sink.resend([firing], [notice])
    assert out.kind is OutcomeKind.DELIVERED, out.detail
    got = httpx.Client().get(f"{alertmanager}/api/v2/alerts").json()
    labels = sorted((a["labels"]["alertname"], a["labels"].get("camera")) for a in got)
    assert ("CalwatchFixedTagDrift", "overhead") in labels
    drift = next(a for a in got if a["labels"]["alertname"] == "CalwatchFixedTagDrift")
    assert drift["annotations"]["summary"] == "overhead drift 4.1 mm"
    assert drift["generatorURL"] == "http://calwatch:8080/v1/rigs/arm-1/episodes/ep-1"
    # and it refuses what its schema refuses, so the acceptance above means something
    bad = httpx.Client().post(f"{alertmanager}/api/v2/alerts", json=[{"annotations": {"a": "b"}}])
    assert bad.status_code in (400, 422)  # go-swagger's validation answers 422
