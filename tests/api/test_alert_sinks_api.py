"""Finding 5 of issue 14: GET /v1/alerts/sinks and POST /v1/alerts/sinks/{name}/enable, on
SQLite and PostgreSQL: a sink a 410 disabled stays disabled across a restart with its events
held, is listed so, and once re-enabled delivers the held events in order; the CLI over them."""

from __future__ import annotations

import base64
import json
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import httpx
import pytest
from api_helpers import EXAMPLE, auth
from fastapi.testclient import TestClient
from typer.testing import CliRunner

from service.alerts.delivery import DeliveryWorker
from service.alerts.episode_alerts import record_episode_alerts
from service.alerts.events import Links
from service.alerts.rules import MetricResult
from service.alerts.signing import WebhookSecret
from service.alerts.sinks import WebhookSink
from service.api.app import create_app
from service.cli import alerts_cmd
from service.client import CalwatchClient
from service.config import AlertSinkConfig, Settings, load_settings
from service.daemon.composition import open_database
from service.storage import Database
from service.storage.outbox import outbox_units

SECRET = "whsec_" + base64.b64encode(bytes(range(120, 152))).decode()


class Clock:
    def __init__(self, t: float = 1_765_000_000.0) -> None:
        self.t = t

    def __call__(self) -> float:
        return self.t


def settings_for(db_url: str, tmp_path: Path) -> Settings:
    return load_settings(EXAMPLE, {}).model_copy(
        update={
            "database_url": db_url,
            "spool_dir": str(tmp_path / "spool"),
            "alerts": [
                AlertSinkConfig(kind="webhook", name="ops-hook", url="http://rx/h", secret=SECRET),
                AlertSinkConfig(kind="log"),
            ],
        }
    )


class Receiver:
    def __init__(self, statuses: list[int]) -> None:
        self.statuses = statuses
        self.got: list[tuple[str, str | None]] = []

    def __call__(self, req: httpx.Request) -> httpx.Response:
        status = self.statuses.pop(0) if self.statuses else 200
        if status < 300:
            data = json.loads(req.content)["data"]
            self.got.append((req.headers["webhook-id"].split(".")[1], data["camera_id"]))
        return httpx.Response(status, text="endpoint removed" if status == 410 else "")


def worker(db: Database, rx: Receiver, clock: Clock) -> DeliveryWorker:
    sink = WebhookSink(
        name="ops-hook",
        url="http://rx/h",
        secret=WebhookSecret.parse(SECRET),
        links=Links(base_url="http://cw"),
        client=httpx.Client(transport=httpx.MockTransport(rx)),
        clock=clock,
    )
    return DeliveryWorker(unit_of_work=outbox_units(db), sinks={"ops-hook": sink}, clock=clock)


def flag(db: Database, camera: str) -> None:
    metric = MetricResult(
        camera_id=camera,
        kind="fixed_tag_drift_mm",
        value=3.0,
        unit="mm",
        threshold=2.0,
        flagged=True,
    )
    with db.write() as uow:
        record_episode_alerts(
            uow, rig_id="arm-1", episode_id=f"ep-{camera}", metrics=[metric], now=uow.now()
        )


@pytest.fixture
def api_at(db_url: str, tmp_path: Path) -> Iterator[Any]:
    """``api_at()``: a fresh app (a daemon start) on the same database, and its Database."""
    opened: list[tuple[TestClient, Database]] = []
    clock = Clock()

    def start() -> tuple[TestClient, Database, Clock]:
        settings = settings_for(db_url, tmp_path)
        db = open_database(settings, clock=clock)
        client = TestClient(create_app(settings=settings, db=db), raise_server_exceptions=False)
        client.__enter__()
        opened.append((client, db))
        return client, db, clock

    try:
        yield start
    finally:
        for client, db in opened:
            client.__exit__(None, None, None)
            db.dispose()


def sinks_of(api: TestClient) -> dict[str, dict[str, Any]]:
    r = api.get("/v1/alerts/sinks", headers=auth("read"))
    assert r.status_code == 200, r.text
    return {s["name"]: s for s in r.json()["sinks"]}


def test_a_410_disabled_sink_is_listed_held_across_a_restart_and_re_enabled(api_at: Any) -> None:
    api, db, clock = api_at()
    assert sinks_of(api)["ops-hook"] == {
        "name": "ops-hook",
        "kind": "webhook",
        "state": "enabled",
        "held_events": 0,
        "disabled_at": None,
        "disabled_reason": None,
        "last_error": None,
        "last_delivered_at": None,
    }
    flag(db, "overhead")
    rx = Receiver([410])
    assert worker(db, rx, clock).run_once().disabled_sinks == ["ops-hook"]
    listed = sinks_of(api)
    hook = listed["ops-hook"]
    assert hook["state"] == "disabled" and hook["held_events"] == 1
    assert hook["disabled_at"] == pytest.approx(clock())
    assert (
        hook["last_error"]["status"] == 410 and "endpoint removed" in hook["last_error"]["message"]
    )
    assert listed["log"]["state"] == "enabled" and listed["log"]["kind"] == "log"
    assert "url" not in hook  # a Slack webhook URL is a credential: never listed

    # a restart: a new app and database objects on the same URL; nothing held in memory
    api2, db2, _ = api_at()
    clock.t += 3600.0
    flag(db2, "side")  # a new event while disabled: held too
    rx2 = Receiver([])
    w2 = worker(db2, rx2, clock)
    assert w2.run_once().delivered == [] and rx2.got == []
    hook = sinks_of(api2)["ops-hook"]
    assert hook["state"] == "disabled" and hook["held_events"] == 2

    assert api2.post("/v1/alerts/sinks/ops-hook/enable").status_code == 401
    assert api2.post("/v1/alerts/sinks/ops-hook/enable", headers=auth("read")).status_code == 403
    r = api2.post("/v1/alerts/sinks/nope/enable", headers=auth("admin"))
    assert r.status_code == 404 and r.json()["error"]["code"] == "not_found"
    assert "ops-hook" in r.json()["error"]["message"] or "GET /v1/alerts/sinks" in r.text
    r = api2.post("/v1/alerts/sinks/ops-hook/enable", headers=auth("admin"))
    assert r.status_code == 200, r.text
    assert r.json()["was_disabled"] is True and r.json()["state"] == "enabled"
    assert r.json()["held_events"] == 2

    assert len(w2.run_once().delivered) == 2
    assert rx2.got == [("firing", "overhead"), ("firing", "side")]  # held ones, oldest first
    hook = sinks_of(api2)["ops-hook"]
    assert hook["held_events"] == 0 and hook["last_delivered_at"] == pytest.approx(clock())
    again = api2.post("/v1/alerts/sinks/ops-hook/enable", headers=auth("admin")).json()
    assert again["was_disabled"] is False


def test_the_cli_lists_and_enables_through_the_api(
    api_at: Any, monkeypatch: pytest.MonkeyPatch
) -> None:
    api, db, clock = api_at()
    flag(db, "overhead")
    worker(db, Receiver([410]), clock).run_once()
    tokens = {"read": "dev-read-token", "admin": "dev-admin-token"}

    def client(url: str, role: str) -> CalwatchClient:
        return CalwatchClient("http://testserver", tokens[role], client=api)

    monkeypatch.setattr(alerts_cmd, "_client", client)
    runner = CliRunner()
    out = runner.invoke(alerts_cmd.app, ["sinks"])
    assert out.exit_code == 1, out.output  # a sink is disabled
    assert "ops-hook (webhook): disabled, 1 held" in out.output and "HTTP 410" in out.output
    out = runner.invoke(alerts_cmd.app, ["enable", "nope"])
    assert out.exit_code == 2 and "no alert sink 'nope'" in out.output
    out = runner.invoke(alerts_cmd.app, ["enable", "ops-hook"])
    assert out.exit_code == 0 and "ops-hook re-enabled; 1 held events" in out.output
    out = runner.invoke(alerts_cmd.app, ["sinks", "--json"])
    assert out.exit_code == 0
    assert {s["name"]: s["state"] for s in json.loads(out.output)["sinks"]} == {
        "ops-hook": "enabled",
        "log": "enabled",
    }
