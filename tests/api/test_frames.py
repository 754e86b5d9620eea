"""POST /v1/rigs/{rig}/frames and /robot-states, /drift, /status over the ingest pipeline.

The rig is tests/daemon/ingest_rig.py's (640x480 renders, rig ``bench``).
"""

from __future__ import annotations

import errno
import json
import math
import sys
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import cv2
import numpy as np
import pytest
from fastapi.testclient import TestClient

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "daemon"))
import ingest_rig as R  # noqa: N812

from service.daemon import Daemon, build

T0 = R.TIME_BASE_S


def _daemon(tmp_path: Path, clock: Any, **ingest: Any) -> Daemon:
    return build(R.settings(tmp_path, **ingest), clock=clock)


@pytest.fixture
def daemon(tmp_path: Path, clock: Any) -> Iterator[Daemon]:
    d = _daemon(tmp_path, clock)
    try:
        yield d
    finally:
        d.close()


@pytest.fixture
def http(daemon: Daemon) -> Iterator[TestClient]:
    with TestClient(daemon.app, raise_server_exceptions=False) as c:
        r = c.post(
            f"/v1/rigs/{R.RIG}/calibrations?activate=true",
            json=R.calibration_body(),
            headers=R.auth("admin"),
        )
        assert r.status_code == 201, r.text
        yield c


def post(http: TestClient, meta: dict[str, Any], image: bytes, **kw: Any) -> Any:
    return http.post(
        f"/v1/rigs/{R.RIG}/frames",
        headers=R.auth("ingest"),
        **R.multipart(meta, image, **kw),
    )


def _error(r: Any, status: int, code: str | None = None) -> dict[str, Any]:
    assert r.status_code == status, r.text
    body = r.json()["error"]
    assert body["message"]
    if code is not None:
        assert body["code"] == code
    return dict(body)


def _episode(http: TestClient, eid: str, t0: float, n: int, dt: float = 0.2) -> None:
    """Start ``eid`` at robot time t0, send n fixed-camera frames dt apart, end it."""
    r = http.post(
        f"/v1/rigs/{R.RIG}/episodes",
        json={"episode_id": eid, "started_at": t0},
        headers=R.auth("ingest"),
    )
    assert r.status_code == 201, r.text
    for k in range(n):
        t_sim = t0 - T0 + k * dt
        r = post(
            http,
            {"camera_id": "fixed", "timestamp": t0 + k * dt, "episode_id": eid},
            R.fixed_png(t_sim, seed=k),
        )
        assert r.status_code == 202 and r.json()["status"] == "queued", r.text
    r = http.post(
        f"/v1/rigs/{R.RIG}/episodes/{eid}/end",
        json={"ended_at": t0 + n * dt},
        headers=R.auth("ingest"),
    )
    assert r.status_code == 202, r.text


def test_bad_input_is_refused_clearly_and_the_pipeline_keeps_analysing(
    daemon: Daemon, http: TestClient
) -> None:
    png = R.fixed_png()
    meta = {"camera_id": "fixed", "timestamp": T0}
    # corrupt image bytes: a PNG header whose data is garbage
    corrupt = png[:40] + bytes(np.random.default_rng(0).integers(0, 256, 4000, dtype=np.uint8))
    _error(post(http, meta, corrupt), 422, "invalid_image")
    _error(post(http, meta, b"GIF89a" + b"\0" * 100, ctype="image/gif"), 415)
    r = http.post(
        f"/v1/rigs/{R.RIG}/frames",
        headers={**R.auth("ingest"), "Content-Type": "application/json"},
        content=b"{}",
    )
    _error(r, 415, "unsupported_media_type")
    nan_meta = json.dumps({"camera_id": "fixed", "timestamp": math.nan}).encode()
    assert b"NaN" in nan_meta
    r = http.post(
        f"/v1/rigs/{R.RIG}/frames",
        headers=R.auth("ingest"),
        files={"meta": (None, nan_meta, "application/json"), "image": ("f.png", png, "image/png")},
    )
    assert "timestamp" in _error(r, 422, "bad_input")["message"]
    _error(post(http, {"camera_id": "nope", "timestamp": T0}, png), 404, "not_found")
    _error(post(http, {"timestamp": T0}, png), 422)
    _error(post(http, {"camera_id": "fixed", "timestamp": T0, "episode_id": "never"}, png), 404)
    r = http.post(
        f"/v1/rigs/{R.RIG}/frames",
        headers=R.auth("ingest"),
        files={"meta": (None, b"{not json", "application/json"), "image": ("f", png, "image/png")},
    )
    _error(r, 422)
    # a 60 MB body: refused from its Content-Length, and while streaming without one
    big = b"\0" * (60 * 1024 * 1024)
    _error(post(http, meta, big), 413, "payload_too_large")

    def chunks() -> Iterator[bytes]:
        boundary = b"--xyz\r\n"
        yield boundary + b'Content-Disposition: form-data; name="image"; filename="f"\r\n\r\n'
        for _ in range(60):
            yield b"\0" * (1024 * 1024)

    r = http.post(
        f"/v1/rigs/{R.RIG}/frames",
        headers={**R.auth("ingest"), "Content-Type": "multipart/form-data; boundary=xyz"},
        content=chunks(),
    )
    _error(r, 413, "payload_too_large")
    # a body cut off before its closing boundary, and a boundary longer than the parser takes
    whole = (
        b'--xyz\r\nContent-Disposition: form-data; name="meta"\r\n\r\n' + json.dumps(meta).encode()
    )
    whole += b'\r\n--xyz\r\nContent-Disposition: form-data; name="image"; filename="f"\r\n'
    whole += b"Content-Type: image/png\r\n\r\n" + png + b"\r\n--xyz--\r\n"
    for body, boundary in ((whole[: len(whole) // 2], "xyz"), (whole, "b" * 300)):
        r = http.post(
            f"/v1/rigs/{R.RIG}/frames",
            headers={
                **R.auth("ingest"),
                "Content-Type": f"multipart/form-data; boundary={boundary}",
            },
            content=body,
        )
        _error(r, 422, "bad_input")
    r = http.post(
        f"/v1/rigs/{R.RIG}/frames",
        headers={**R.auth("ingest"), "Content-Type": "multipart/form-data; boundary=xyz"},
        content=whole,
    )
    assert r.status_code == 202, r.text  # the same body whole is taken
    # an image side over the limit, found in the header (a 9000 px wide PNG)
    wide = cv2.imencode(".png", np.zeros((8, 9000), np.uint8))[1].tobytes()
    _error(post(http, meta, wide), 413)
    # nothing above was a 500, and analysis still runs
    _episode(http, "ep-after-bad", T0 + 100.0, 4)
    assert daemon.pipeline is not None and daemon.pipeline.drain(60)
    ep = http.get(f"/v1/rigs/{R.RIG}/episodes/ep-after-bad", headers=R.auth("read")).json()
    assert ep["status"] == "ok", ep
    drift = {m["kind"]: m for m in ep["metrics"] if m["camera_id"] == "fixed"}
    assert drift["fixed_tag_drift_mm"]["value"] == pytest.approx(0.0, abs=1e-9)
    assert drift["fixed_tag_drift_mm"]["detail"]["reference_established"] is True


def test_frame_id_is_idempotent_and_sampling_goes_by_timestamps(
    daemon: Daemon, http: TestClient
) -> None:
    png = R.fixed_png()
    a = post(http, {"camera_id": "fixed", "timestamp": T0, "frame_id": "f-1"}, png).json()
    again = post(http, {"camera_id": "fixed", "timestamp": T0, "frame_id": "f-1"}, png).json()
    assert a == again == {"frame_id": "f-1", "status": "queued"}
    # sample_hz 5: 0.1 s later is sampled out, 0.2 s later is taken, whatever the arrival order
    assert post(http, {"camera_id": "fixed", "timestamp": T0 + 0.1}, png).json()["status"] == (
        "sampled_out"
    )
    assert post(http, {"camera_id": "fixed", "timestamp": T0 + 0.4}, png).json()["status"] == (
        "queued"
    )
    assert post(http, {"camera_id": "fixed", "timestamp": T0 + 0.3}, png).json()["status"] == (
        "sampled_out"
    )
    # each camera samples on its own
    assert post(http, {"camera_id": "wrist", "timestamp": T0 + 0.3}, png).json()["status"] == (
        "queued"
    )


def test_a_resent_frame_gets_its_first_answer_even_with_the_queue_full(
    tmp_path: Path, clock: Any
) -> None:
    """A capture worker resending its backlog after a timeout: frames already queued are
    answered ``queued`` again (not 429, not a second row), also after the robot clock went
    back; a sampled-out frame resent at once is sampled out again."""
    d = _daemon(tmp_path, clock, queue_size=3)
    try:
        http = TestClient(d.app, raise_server_exceptions=False)  # no lifespan: the queue fills
        png = R.fixed_png()

        def send(t: float, fid: str) -> str:
            r = post(http, {"camera_id": "fixed", "timestamp": T0 + t, "frame_id": fid}, png)
            assert r.status_code in (202, 429), r.text
            return str(r.json()["status"]) if r.status_code == 202 else "429"

        assert send(0.0, "a") == "queued"
        assert send(0.1, "a-skip") == "sampled_out"
        assert send(0.1, "a-skip") == "sampled_out"  # resent before time moved on
        assert send(1.0, "b") == "queued"
        assert send(-50.0, "c") == "queued"  # the robot clock went back: sampling starts over
        assert send(2.0, "full") == "429"  # three queued: the queue is full
        assert [send(0.0, "a"), send(1.0, "b"), send(-50.0, "c")] == ["queued"] * 3
        assert d.pipeline is not None and d.pipeline.pending == 3
        with d.db.read() as uow:
            assert len(uow.frames.queued()) == 3
    finally:
        d.close()


def test_a_full_queue_answers_429_with_retry_after(tmp_path: Path, clock: Any) -> None:
    d = _daemon(tmp_path, clock, queue_size=1)
    try:
        http = TestClient(d.app, raise_server_exceptions=False)  # no lifespan: no workers run
        png = R.fixed_png()
        assert post(http, {"camera_id": "fixed", "timestamp": T0}, png).json()["status"] == (
            "queued"
        )
        r = post(http, {"camera_id": "fixed", "timestamp": T0 + 1.0, "frame_id": "late"}, png)
        _error(r, 429, "queue_full")
        assert int(r.headers["Retry-After"]) >= 1
        # refused, so not sampled: the same frame is queued once the queue has room
        assert d.pipeline is not None
        d.pipeline.start()
        assert d.pipeline.drain(60)
        r = post(http, {"camera_id": "fixed", "timestamp": T0 + 1.0, "frame_id": "late"}, png)
        assert r.json()["status"] == "queued"
    finally:
        d.close()


def test_a_full_disk_answers_507_and_loses_nothing_acknowledged(
    daemon: Daemon, http: TestClient, monkeypatch: pytest.MonkeyPatch
) -> None:
    assert daemon.pipeline is not None
    spool = daemon.pipeline.spool
    r = http.post(
        f"/v1/rigs/{R.RIG}/episodes",
        json={"episode_id": "ep-full", "started_at": T0 + 10},
        headers=R.auth("ingest"),
    )
    assert r.status_code == 201
    png = R.fixed_png()
    meta = {"camera_id": "fixed", "episode_id": "ep-full"}
    assert post(http, {**meta, "timestamp": T0 + 10.0}, png).json()["status"] == "queued"

    real_fsync = __import__("os").fsync

    def enospc(fd: int) -> None:
        raise OSError(errno.ENOSPC, "No space left on device")

    monkeypatch.setattr("service.storage.spool.os.fsync", enospc)
    body = _error(post(http, {**meta, "timestamp": T0 + 10.2}, png), 507, "insufficient_storage")
    assert "disk" in body["message"]
    monkeypatch.setattr("service.storage.spool.os.fsync", real_fsync)
    # the configured minimum free space
    monkeypatch.setattr(spool, "min_free_bytes", 10**18)
    _error(post(http, {**meta, "timestamp": T0 + 10.4}, png), 507, "insufficient_storage")
    monkeypatch.setattr(spool, "min_free_bytes", 0)
    assert not [p for p in spool.root.rglob("*") if p.name.startswith(".tmp-")]
    # the refused frames were not sampled: resent, they are taken
    assert post(http, {**meta, "timestamp": T0 + 10.2}, png).json()["status"] == "queued"
    http.post(
        f"/v1/rigs/{R.RIG}/episodes/ep-full/end",
        json={"ended_at": T0 + 11},
        headers=R.auth("ingest"),
    )
    assert daemon.pipeline.drain(60)
    with daemon.db.read() as uow:
        ep = uow.frames.episode(R.RIG, "ep-full")
        assert ep is not None
        dets = uow.detections.of_episode(ep.pk)
    assert [round(d.timestamp - T0, 1) for d in dets] == [10.0, 10.2]
    assert all(len(d.data["tags"]) == 4 for d in dets)


def test_robot_states_are_validated_and_stored(daemon: Daemon, http: TestClient) -> None:
    url = f"/v1/rigs/{R.RIG}/robot-states"
    T = R.ee_pose(0.0)
    states = [
        {"timestamp": T0 + 0.01 * k, "T_base_ee": {"matrix": R.ee_pose(0.01 * k).tolist()}}
        for k in range(10_000)
    ]
    states[1] = {
        "timestamp": T0 + 0.01,
        "T_base_ee": {"translation": [0.5, 0, 0.4], "quaternion_xyzw": [1.0, 0, 0, 0]},
    }
    r = http.post(url, json={"states": states}, headers=R.auth("ingest"))
    assert r.status_code == 202 and r.json() == {"accepted": 10_000}, r.text
    with daemon.db.read() as uow:
        t, got = uow.robot_states.between(R.RIG, T0 - 1, T0 + 1000)
    assert t.size == 10_000 and np.allclose(got[0], T)
    _error(http.post(url, json={"states": states + states[:1]}, headers=R.auth("ingest")), 422)
    bad = np.eye(4)
    bad[0, 0] = 1.1
    r = http.post(
        url,
        json={"states": [{"timestamp": T0, "T_base_ee": {"matrix": bad.tolist()}}]},
        headers=R.auth("ingest"),
    )
    assert "rigid" in _error(r, 422, "invalid_pose")["message"]
    r = http.post(
        url,
        json={"states": [{"timestamp": "soon", "T_base_ee": {"matrix": T.tolist()}}]},
        headers=R.auth("ingest"),
    )
    _error(r, 422)
    r = http.post(
        url,
        json={
            "states": [{"timestamp": T0, "T_base_ee": {"matrix": T.tolist()}, "episode_id": "x"}]
        },
        headers=R.auth("ingest"),
    )
    _error(r, 404)
    r = http.post(url, json={"states": states[:1]}, headers=R.auth("read"))
    _error(r, 403)


def test_drift_series_and_status_health(daemon: Daemon, http: TestClient, clock: Any) -> None:
    _episode(http, "ep-1", T0, 4)
    assert daemon.pipeline is not None and daemon.pipeline.drain(60)
    r = http.get(
        f"/v1/rigs/{R.RIG}/drift?camera=fixed&kind=fixed_tag_drift_mm", headers=R.auth("read")
    )
    assert r.status_code == 200
    points = r.json()["points"]
    assert [p["episode_id"] for p in points] == ["ep-1"]
    assert points[0]["unit"] == "mm" and points[0]["threshold"] == 2.0
    assert http.get(f"/v1/rigs/{R.RIG}/drift?since=nan", headers=R.auth("read")).status_code == 422
    assert http.get("/v1/rigs/nope/drift", headers=R.auth("read")).status_code == 404

    status = http.get("/v1/status", headers=R.auth("read")).json()["rigs"][0]
    cams = {c["camera_id"]: c for c in status["cameras"]}
    assert cams["fixed"]["health"] == "ok" and cams["fixed"]["last_frame_at"] is not None
    assert {m["kind"] for m in cams["fixed"]["metrics"]} >= {"fixed_tag_drift_mm"}
    assert status["active_version"] == 1 and status["alerts"] == []
    assert status["recalibration"] is None
    # an episode records; the fixed camera sends a frame, the wrist none: after 5 s both stale
    http.post(
        f"/v1/rigs/{R.RIG}/episodes",
        json={"episode_id": "ep-2", "started_at": T0 + 50},
        headers=R.auth("ingest"),
    )
    post(http, {"camera_id": "fixed", "timestamp": T0 + 50}, R.fixed_png())
    clock.advance(3.0)
    cams = {
        c["camera_id"]: c
        for c in http.get("/v1/status", headers=R.auth("read")).json()["rigs"][0]["cameras"]
    }
    assert cams["fixed"]["health"] == "ok" and cams["wrist"]["health"] != "stale"
    clock.advance(3.0)
    rig = http.get("/v1/status", headers=R.auth("read")).json()["rigs"][0]
    assert {c["health"] for c in rig["cameras"]} == {"stale"} and rig["health"] == "stale"
    # the analyzer's periodic check fires camera_stale for both, and resolves it on a frame
    assert daemon.pipeline is not None
    assert sorted(daemon.pipeline.analyzer.check_staleness()) == ["bench/fixed", "bench/wrist"]
    rig = http.get("/v1/status", headers=R.auth("read")).json()["rigs"][0]
    assert sorted((a["camera_id"], a["kind"]) for a in rig["alerts"]) == [
        ("fixed", "camera_stale"),
        ("wrist", "camera_stale"),
    ]
    post(http, {"camera_id": "fixed", "timestamp": T0 + 56}, R.fixed_png())
    assert daemon.pipeline.analyzer.check_staleness() == ["bench/wrist"]
    rig = http.get("/v1/status", headers=R.auth("read")).json()["rigs"][0]
    assert [a["camera_id"] for a in rig["alerts"]] == ["wrist"]
