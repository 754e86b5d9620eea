"""GET /v1/alerts and POST /v1/alerts/{id}/ack on SQLite and PostgreSQL; the activation route
resolves drift alerts in its transaction; the daemon's delivery job sends the outbox."""

from __future__ import annotations

import json
import logging
from collections.abc import Iterator

import pytest
from api_helpers import auth, import_body
from fastapi.testclient import TestClient

from service.alerts.delivery import DELIVERY_JOB_ID
from service.alerts.episode_alerts import record_episode_alerts
from service.alerts.rules import MetricResult
from service.daemon import Daemon
from service.daemon.scheduler import ManualScheduler


@pytest.fixture
def api(daemon_any_db: Daemon) -> Iterator[TestClient]:
    with TestClient(daemon_any_db.app, raise_server_exceptions=False) as c:
        yield c


def flag(daemon: Daemon, episode: str, camera: str = "overhead", value_mm: float = 3.1) -> str:
    with daemon.db.write() as uow:
        (event,) = record_episode_alerts(
            uow,
            rig_id="arm-1",
            episode_id=episode,
            metrics=[
                MetricResult(
                    camera_id=camera,
                    kind="fixed_tag_drift_mm",
                    value=value_mm,
                    unit="mm",
                    threshold=2.0,
                    flagged=True,
                )
            ],
            now=uow.now(),
        )
    return event.alert.id


def test_list_filter_and_resolve_by_activation(daemon_any_db: Daemon, api: TestClient) -> None:
    assert api.get("/v1/alerts", headers=auth("read")).json() == {"alerts": []}
    first = flag(daemon_any_db, "ep-1", "overhead")
    second = flag(daemon_any_db, "ep-2", "side", 5.0)
    r = api.get("/v1/alerts?state=firing&rig=arm-1", headers=auth("read"))
    assert r.status_code == 200
    alerts = r.json()["alerts"]
    assert [a["id"] for a in alerts] == [second, first]  # newest first
    a = alerts[1]
    assert a["kind"] == "fixed_tag_drift" and a["camera_id"] == "overhead"
    assert a["state"] == "firing" and a["severity"] == "warning" and a["value"] == 3.1
    assert a["links"]["episode"] == "http://127.0.0.1:8000/v1/rigs/arm-1/episodes/ep-1"
    assert alerts[0]["severity"] == "critical"  # 5.0 mm: 2.5x the threshold
    assert api.get("/v1/alerts?state=resolved", headers=auth("read")).json()["alerts"] == []

    r = api.post(
        "/v1/rigs/arm-1/calibrations?activate=true", json=import_body(), headers=auth("admin")
    )
    assert r.status_code == 201, r.text
    assert api.get("/v1/alerts?state=firing", headers=auth("read")).json()["alerts"] == []
    resolved = api.get("/v1/alerts?state=resolved&rig=arm-1", headers=auth("read")).json()
    assert sorted(x["id"] for x in resolved["alerts"]) == sorted([first, second])
    assert all(x["resolved_at"] is not None for x in resolved["alerts"])


def test_bad_filters_are_clear(api: TestClient) -> None:
    r = api.get("/v1/alerts?state=open", headers=auth("read"))
    assert r.status_code == 422 and "state" in r.json()["error"]["message"]
    r = api.get("/v1/alerts?rig=nope", headers=auth("read"))
    assert r.status_code == 404 and "nope" in r.json()["error"]["message"]
    r = api.get("/v1/alerts?rig=Not%20An%20Id", headers=auth("read"))
    assert r.status_code == 404


def test_ack_needs_admin_and_keeps_the_first(daemon_any_db: Daemon, api: TestClient) -> None:
    alert_id = flag(daemon_any_db, "ep-1")
    assert api.post(f"/v1/alerts/{alert_id}/ack", headers=auth("read")).status_code == 403
    assert api.post(f"/v1/alerts/{alert_id}/ack").status_code == 401
    r = api.post(f"/v1/alerts/{alert_id}/ack", headers=auth("admin"))
    assert r.status_code == 200, r.text
    body = r.json()
    assert body["acked_by"] == "admin" and body["acked_at"] is not None
    assert body["state"] == "firing"  # an ack changes no state
    again = api.post(f"/v1/alerts/{alert_id}/ack", headers=auth("admin")).json()
    assert again["acked_at"] == body["acked_at"]
    r = api.post("/v1/alerts/999999/ack", headers=auth("admin"))
    assert r.status_code == 404 and r.json()["error"]["code"] == "not_found"
    assert api.post("/v1/alerts/0/ack", headers=auth("admin")).status_code == 422


def test_the_delivery_job_sends_the_outbox_through_the_configured_log_sink(
    daemon_any_db: Daemon, api: TestClient, caplog: pytest.LogCaptureFixture
) -> None:
    sched = daemon_any_db.scheduler
    assert isinstance(sched, ManualScheduler)  # an injected clock: jobs run when told
    assert sched.running  # started with the app
    assert DELIVERY_JOB_ID in sched.job_ids()
    alert_id = flag(daemon_any_db, "ep-9")
    with daemon_any_db.db.read() as uow:
        assert uow.outbox.pending_count() == 1  # config/example.yaml: one sink, "log"
    clock = daemon_any_db.db.clock
    assert sched.run_due() == []  # not due before its period
    clock.advance(1.0)  # type: ignore[attr-defined]
    with caplog.at_level(logging.INFO, logger="calwatch.alerts"):
        assert sched.run_due() == [DELIVERY_JOB_ID]
    lines = [json.loads(r.getMessage()) for r in caplog.records if r.name == "calwatch.alerts"]
    (line,) = [x for x in lines if "event_id" in x]
    assert line["event_id"] == f"{alert_id}.firing"
    assert line["type"] == "calwatch.alert.firing" and line["data"]["camera_id"] == "overhead"
    with daemon_any_db.db.read() as uow:
        assert uow.outbox.pending_count() == 0


def test_camera_stale_while_an_episode_records(daemon_any_db: Daemon, api: TestClient) -> None:
    """``monitoring.stale_after_s`` is 10 s (the default): cameras silent longer than that while
    an episode records fire ``camera_stale``; a camera that sends again resolves it."""
    sched = daemon_any_db.scheduler
    assert isinstance(sched, ManualScheduler)
    clock = daemon_any_db.db.clock
    r = api.post(
        "/v1/rigs/arm-1/episodes",
        json={"episode_id": "ep-s", "started_at": clock()},
        headers=auth("ingest"),
    )
    assert r.status_code == 201, r.text

    def frame(camera: str, uid: str) -> None:
        with daemon_any_db.db.write() as uow:
            uow.frames.add(
                rig_id="arm-1",
                camera_id=camera,
                frame_uid=uid,
                episode_pk=None,
                timestamp=clock(),
                status="processed",
                spool_path=None,
                media_type=None,
                received_at=uow.now(),
            )

    clock.advance(6.0)  # type: ignore[attr-defined]
    frame("wrist", "w1")
    clock.advance(5.0)  # type: ignore[attr-defined]
    sched.run_due()
    firing = api.get("/v1/alerts?state=firing", headers=auth("read")).json()["alerts"]
    assert sorted(a["camera_id"] for a in firing if a["kind"] == "camera_stale") == [
        "overhead",
        "side",
    ]
    frame("overhead", "o1")
    clock.advance(4.0)  # type: ignore[attr-defined]
    sched.run_due()
    firing = api.get("/v1/alerts?state=firing", headers=auth("read")).json()["alerts"]
    assert [a["camera_id"] for a in firing if a["kind"] == "camera_stale"] == ["side"]
    resolved = api.get("/v1/alerts?state=resolved", headers=auth("read")).json()["alerts"]
    assert [(a["camera_id"], a["kind"]) for a in resolved] == [("overhead", "camera_stale")]
