"""Retention deletes finished ``frames`` rows (issue 14, acceptance 5: the soak's database grew
without bound, one row per sampled frame kept for ever), in batches, and never a row that is
still queued, still holds an image, or whose episode is not analysed; a resend by frame_id
within the retention window still answers as its first copy did. On SQLite and PostgreSQL
(``db_url``, tests/conftest.py); the frames are the simulator's rendered images."""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path
from typing import Any

import cv2
import numpy as np
from fastapi.testclient import TestClient
from ingest_rig import RIG, TIME_BASE_S, auth, calibration_body, ee_pose, multipart, scene
from ingest_rig import settings as rig_settings
from sqlalchemy import func, select

from service.daemon import Daemon, build
from service.sim import render_frame
from service.storage.tables import Detection, Frame

T0 = TIME_BASE_S
DAY_S = 86400.0
Retention = Callable[..., dict[str, int]]


def _daemon(tmp_path: Path, db_url: str, clock: Any) -> tuple[Daemon, Retention]:
    """The daemon, and its retention pass; the analyser's own passes (woken by the clock's
    jumps) are switched off, so the test's passes are the only ones and their counts exact."""
    s = rig_settings(tmp_path, db_url, retention_days=5, image_retention_days=2)
    d = build(s, clock=clock)
    assert d.pipeline is not None
    analyzer = d.pipeline.analyzer
    retention = analyzer.apply_retention
    analyzer.apply_retention = lambda **_: {}  # type: ignore[method-assign]
    return d, retention


def _png(t_sim: float, seed: int) -> bytes:
    img = render_frame(scene(), "fixed", ee_pose(t_sim), t_sim, np.random.default_rng(seed))
    ok, buf = cv2.imencode(".png", img)
    assert ok
    return bytes(buf.tobytes())


def _post(http: TestClient, path: str, body: dict[str, Any], role: str, code: int) -> None:
    r = http.post(f"/v1/rigs/{RIG}{path}", json=body, headers=auth(role))
    assert r.status_code == code, r.text


def _frame(http: TestClient, t: float, data: bytes, eid: str, fid: str) -> str:
    meta = {"camera_id": "fixed", "timestamp": t, "episode_id": eid, "frame_id": fid}
    r = http.post(f"/v1/rigs/{RIG}/frames", headers=auth("ingest"), **multipart(meta, data))
    assert r.status_code == 202, r.text
    return str(r.json()["status"])


def _episode(http: TestClient, eid: str, t0: float, n: int, end: bool = True) -> list[str]:
    _post(http, "/episodes", {"episode_id": eid, "started_at": t0}, "ingest", 201)
    fids = [f"{eid}:fixed:{k}" for k in range(n)]
    for k, fid in enumerate(fids):
        t = t0 - T0 + 0.2 * k
        assert _frame(http, T0 + t, _png(t, k), eid, fid) == "queued"
    if end:
        _post(http, f"/episodes/{eid}/end", {"ended_at": t0 + 0.2 * n}, "ingest", 202)
    return fids


def _rows(d: Daemon) -> dict[str, str]:
    with d.db.read() as uow:
        return {u: s for u, s in uow.session.execute(select(Frame.frame_uid, Frame.status))}


def _n_detections(d: Daemon) -> int:
    with d.db.read() as uow:
        return int(uow.session.scalar(select(func.count()).select_from(Detection)) or 0)


def test_finished_frame_rows_go_after_the_retention_and_resends_answer_as_before(
    tmp_path: Path, db_url: str, clock: Any
) -> None:
    d, retention = _daemon(tmp_path, db_url, clock)
    try:
        with TestClient(d.app, raise_server_exceptions=False) as http:
            assert d.pipeline is not None
            _post(http, "/calibrations?activate=true", calibration_body(), "admin", 201)
            old = _episode(http, "ep-old", T0, 4)
            assert d.pipeline.drain(60)
            before = http.get(f"/v1/rigs/{RIG}/episodes/ep-old", headers=auth("read")).json()
            assert before["status"] == "ok", before
            assert set(_rows(d).values()) == {"processed"} and _n_detections(d) == 4

            # within the retention window nothing goes, and a resend answers as its first copy
            clock.advance(4 * DAY_S)
            recording = _episode(http, "ep-open", T0 + 100.0, 2, end=False)
            assert d.pipeline.drain(60)
            out = retention(frame_batch=1)
            assert out["frames"] == 0 and out["detections"] == 0
            assert _frame(http, T0 + 0.2, _png(0.2, 1), "ep-old", old[1]) == "queued"
            assert len(_rows(d)) == 6

            # past it: ep-old's rows go, one a batch (each camera's newest row is kept, and
            # ep-open is still recording), its detections with them; ep-open's stay
            clock.advance(2 * DAY_S)
            out = retention(frame_batch=1)
            assert out["detections"] == 4 and out["frames"] == 4, out
            assert sorted(_rows(d)) == sorted(recording)
            assert retention(frame_batch=1)["frames"] == 0

            # the episode reads as it did: its numbers come from metrics, not frame rows
            after = http.get(f"/v1/rigs/{RIG}/episodes/ep-old", headers=auth("read")).json()
            assert after["status"] == before["status"]
            assert after["metrics"] == before["metrics"]

            # ep-open, once analysed, is retained like any other, except the camera's newest
            # row (its last frame, and the sampler's state)
            _post(http, "/episodes/ep-open/end", {"ended_at": T0 + 101.0}, "ingest", 202)
            assert d.pipeline.drain(60)
            clock.advance(6 * DAY_S)
            out = retention()
            assert out["frames"] == 1, out
            assert list(_rows(d)) == [recording[-1]]
    finally:
        d.close()


def test_queued_frames_are_never_deleted(tmp_path: Path, db_url: str, clock: Any) -> None:
    d, retention = _daemon(tmp_path, db_url, clock)
    try:
        http = TestClient(d.app, raise_server_exceptions=False)  # no lifespan: none detected
        _post(http, "/calibrations?activate=true", calibration_body(), "admin", 201)
        fids = _episode(http, "ep-q", T0, 3)
        clock.advance(30 * DAY_S)
        assert d.pipeline is not None
        assert retention(frame_batch=1)["frames"] == 0
        assert _rows(d) == {f: "queued" for f in fids}
    finally:
        d.close()
