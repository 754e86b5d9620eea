"""The recording gate: drift alerts, uncalibrated cameras, old versions, enforcement (both DBs)."""

from __future__ import annotations

from collections.abc import Iterator
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

import pytest
from api_helpers import EXAMPLE, auth, import_body
from fastapi.testclient import TestClient

from service.config import GateConfig, Settings, load_settings
from service.daemon import Daemon, build
from service.storage.tables import Alert

RIG = "arm-1"


def _settings(db_url: str, tmp_path: Path, *, enforce: bool) -> Settings:
    s = load_settings(EXAMPLE, {})
    rig = s.rigs[0].model_copy(
        update={"gate": GateConfig(max_calibration_age_h=24, enforce=enforce)}
    )
    return s.model_copy(
        update={"database_url": db_url, "spool_dir": str(tmp_path / "spool"), "rigs": [rig]}
    )


@pytest.fixture(params=[False, True], ids=["advisory", "enforced"])
def gated(
    request: pytest.FixtureRequest, db_url: str, tmp_path: Path, clock: Any
) -> Iterator[Daemon]:
    """The example rig with a 24 h age limit, advisory and enforced."""
    d = build(_settings(db_url, tmp_path, enforce=request.param), clock=clock)
    try:
        yield d
    finally:
        d.close()


@pytest.fixture
def advisory(db_url: str, tmp_path: Path, clock: Any) -> Iterator[Daemon]:
    """The same, advisory only (for what enforcement does not change)."""
    d = build(_settings(db_url, tmp_path, enforce=False), clock=clock)
    try:
        yield d
    finally:
        d.close()


def _activate(c: TestClient, body: dict[str, Any] | None = None) -> int:
    r = c.post(
        f"/v1/rigs/{RIG}/calibrations?activate=true",
        json=body or import_body(),
        headers=auth("admin"),
    )
    assert r.status_code == 201, r.text
    return int(r.json()["id"])


def _fire(d: Daemon, kind: str, camera_id: str | None) -> None:
    with d.db.write() as uow:
        uow.session.add(
            Alert(
                rig_id=RIG,
                camera_id=camera_id,
                kind=kind,
                state="firing",
                severity="warning",
                summary=f"{kind} on {camera_id}",
                started_at=datetime.fromtimestamp(d.db.clock(), UTC),
                detail={},
            )
        )


def _gate(c: TestClient) -> dict[str, Any]:
    r = c.get(f"/v1/rigs/{RIG}/gate", headers=auth("read"))
    assert r.status_code == 200, r.text
    return dict(r.json())


def _codes(g: dict[str, Any]) -> list[str]:
    return [x["code"] for x in g["reasons"]]


def test_gate_open_with_a_fresh_complete_calibration(advisory: Daemon) -> None:
    with TestClient(advisory.app) as c:
        v = _activate(c)
        g = _gate(c)
        assert g["ok"] is True and g["reasons"] == []
        assert g["calibration_version"] == v and g["calibration_age_h"] == 0.0
        r = c.post(
            f"/v1/rigs/{RIG}/episodes",
            json={"episode_id": "ep-1", "started_at": 1.0},
            headers=auth("ingest"),
        )
        assert r.status_code == 201
        assert r.json()["gate"] == {"ok": True, "reasons": []}


def test_no_active_version_closes_the_gate(gated: Daemon) -> None:
    enforce = gated.settings.rigs[0].gate.enforce
    with TestClient(gated.app) as c:
        g = _gate(c)
        assert g["ok"] is False and _codes(g) == ["no_active_calibration"]
        r = c.post(
            f"/v1/rigs/{RIG}/episodes",
            json={"episode_id": "ep-1", "started_at": 1.0},
            headers=auth("ingest"),
        )
        if enforce:
            assert r.status_code == 409
            assert r.json()["error"]["code"] == "recording_blocked"
            assert "no active calibration" in r.json()["error"]["message"]
            # nothing was recorded
            assert c.get(f"/v1/rigs/{RIG}/episodes/ep-1", headers=auth("read")).status_code == 404
        else:
            assert r.status_code == 201
            assert r.json()["gate"]["ok"] is False
            assert _codes(r.json()["gate"]) == ["no_active_calibration"]


def test_drift_alert_closes_the_gate_and_a_stale_camera_does_not(gated: Daemon) -> None:
    enforce = gated.settings.rigs[0].gate.enforce
    with TestClient(gated.app) as c:
        _activate(c)
        _fire(gated, "camera_stale", "side")
        assert _gate(c)["ok"] is True
        c.post(
            f"/v1/rigs/{RIG}/episodes",
            json={"episode_id": "before", "started_at": 1.0},
            headers=auth("ingest"),
        )
        _fire(gated, "fixed_tag_drift", "overhead")
        g = _gate(c)
        assert g["ok"] is False and _codes(g) == ["drift_alert"]
        assert g["reasons"][0]["camera_id"] == "overhead"
        r = c.post(
            f"/v1/rigs/{RIG}/episodes",
            json={"episode_id": "ep-2", "started_at": 2.0},
            headers=auth("ingest"),
        )
        assert r.status_code == (409 if enforce else 201)
        # a repeated start of an episode begun while the gate was open answers as it did then
        again = c.post(
            f"/v1/rigs/{RIG}/episodes",
            json={"episode_id": "before", "started_at": 1.0},
            headers=auth("ingest"),
        )
        assert again.status_code == 200
        assert again.json()["gate"] == {"ok": True, "reasons": []}


def test_uncalibrated_camera_and_old_version(advisory: Daemon) -> None:
    gated = advisory
    with TestClient(gated.app) as c:
        body = import_body()
        body["cameras"] = [x for x in body["cameras"] if x["camera_id"] != "side"]
        body["tag_references"] = []
        _activate(c, body)
        g = _gate(c)
        assert _codes(g) == ["camera_uncalibrated"] and g["reasons"][0]["camera_id"] == "side"
        _activate(c)
        assert _gate(c)["ok"] is True
        gated.db.clock.advance(23.9 * 3600)  # type: ignore[attr-defined]
        assert _gate(c)["ok"] is True
        gated.db.clock.advance(0.2 * 3600)  # type: ignore[attr-defined]
        g = _gate(c)
        assert _codes(g) == ["calibration_too_old"]
        assert g["calibration_age_h"] == pytest.approx(24.1)


def test_gate_needs_read_and_a_known_rig(client: TestClient) -> None:
    assert client.get(f"/v1/rigs/{RIG}/gate").status_code == 401
    r = client.get("/v1/rigs/nope/gate", headers=auth("read"))
    assert r.status_code == 404 and r.json()["error"]["code"] == "not_found"
