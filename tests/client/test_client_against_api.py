"""CalwatchClient against the real API app (the example rig on SQLite): the contract both use."""

from __future__ import annotations

from collections.abc import Iterator
from pathlib import Path

import cv2
import numpy as np
import pytest
from fastapi.testclient import TestClient

from service.client import CalwatchClient
from service.config import load_settings, nominal_cameras, nominal_tag_references
from service.daemon import Daemon, build
from service.errors import Conflict, Forbidden, NotFound, Unauthorized
from service.robots import RobotState
from service.sim import render_frame, tabletop

EXAMPLE = Path(__file__).resolve().parents[2] / "config" / "example.yaml"
# The development tokens whose SHA-256 config/example.yaml holds.
READ, INGEST, ADMIN = "dev-read-token", "dev-ingest-token", "dev-admin-token"
T0 = 1_765_000_000.0


@pytest.fixture
def daemon(tmp_path: Path) -> Iterator[Daemon]:
    settings = load_settings(EXAMPLE, {}).model_copy(
        update={"database_url": f"sqlite:///{tmp_path}/c.db", "spool_dir": str(tmp_path / "spool")}
    )
    d = build(settings, clock=lambda: T0)
    try:
        yield d
    finally:
        d.close()


@pytest.fixture
def http(daemon: Daemon) -> Iterator[TestClient]:
    with TestClient(daemon.app, raise_server_exceptions=False) as c:
        yield c


def client(http: TestClient, token: str | None) -> CalwatchClient:
    return CalwatchClient(str(http.base_url), token, client=http)


def import_active(daemon: Daemon, http: TestClient) -> int:
    rig = daemon.settings.rigs[0]
    body = {
        "cameras": [{**c.to_json(), "rms_px": 0.2} for c in nominal_cameras(rig)],
        "tag_references": [t.to_json() for t in nominal_tag_references(rig)],
    }
    r = http.post(
        f"/v1/rigs/{rig.id}/calibrations?activate=true",
        json=body,
        headers={"Authorization": f"Bearer {ADMIN}"},
    )
    assert r.status_code == 201, r.text
    return int(r.json()["id"])


def test_an_episode_round_trip_pins_the_active_version(daemon: Daemon, http: TestClient) -> None:
    rig = daemon.settings.rigs[0].id
    version_id = import_active(daemon, http)
    cw = client(http, INGEST)
    started = cw.start_episode(rig, "ep-1", T0)
    assert started.created is True
    assert started.calibration_version == version_id
    assert started.calibration is not None and started.calibration["id"] == version_id
    again = cw.start_episode(rig, "ep-1", T0)
    assert again.created is False and again.calibration_version == version_id
    with pytest.raises(Conflict):
        cw.start_episode(rig, "ep-1", T0 + 5.0)
    cw.end_episode(rig, "ep-1", T0 + 60.0)
    assert cw.episode_calibration(rig, "ep-1")["id"] == version_id
    assert cw.get_episode(rig, "ep-1")["episode_id"] == "ep-1"
    assert cw.active_calibration(rig)["id"] == version_id
    status = client(http, READ).get_status()
    mine = next(r for r in status["rigs"] if r["rig_id"] == rig)
    assert mine["active_version"] == version_id


def test_api_errors_arrive_as_the_service_errors(daemon: Daemon, http: TestClient) -> None:
    rig = daemon.settings.rigs[0].id
    with pytest.raises(Unauthorized):
        client(http, None).get_status()
    with pytest.raises(Unauthorized):
        client(http, "not-a-token").get_status()
    with pytest.raises(Forbidden):
        client(http, READ).start_episode(rig, "ep-2", T0)
    with pytest.raises(NotFound):
        client(http, READ).get_episode(rig, "never-started")
    with pytest.raises(NotFound):
        client(http, READ).active_calibration("no-such-rig")


def test_frames_and_robot_states_are_accepted(daemon: Daemon, http: TestClient) -> None:
    rig = daemon.settings.rigs[0].id
    import_active(daemon, http)
    sc = tabletop(seed=3, duration_s=2.0)  # the example config's arm-1
    T_base_ee = sc.trajectory.pose(0.5)
    image = render_frame(sc.scene, "wrist", T_base_ee, 0.5, np.random.default_rng(3))
    ok, png = cv2.imencode(".png", image)
    assert ok
    cw = client(http, INGEST)
    cw.start_episode(rig, "ep-frames", T0)
    ack = cw.post_frame(
        rig, "wrist", T0 + 0.5, png.tobytes(), episode_id="ep-frames", frame_id="f-1"
    )
    assert ack.frame_id == "f-1" and ack.status in ("queued", "sampled_out")
    again = cw.post_frame(
        rig, "wrist", T0 + 0.5, png.tobytes(), episode_id="ep-frames", frame_id="f-1"
    )
    assert again.frame_id == "f-1"
    states = [
        RobotState(timestamp_s=T0 + t, T_base_ee=sc.trajectory.pose(t), moving=True)
        for t in np.arange(0.0, 1.0, 0.01)
    ]
    assert cw.post_robot_states(rig, states, episode_id="ep-frames") == len(states)
    with pytest.raises(NotFound):
        cw.post_frame(rig, "no-such-camera", T0 + 0.6, png.tobytes())
