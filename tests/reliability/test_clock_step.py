"""The robot's clock steps back 2 s, then forward 60 s, in the middle of an episode.

Robot states (100 Hz) and frames (5 Hz, cameras ``fixed-a`` and ``wrist``) carry the robot's
clock, as API.md says. On the real time line the ee moves along ``ingest_rig.ee_pose`` for
``DURATION_S``; the robot clock reads real time until ``STEP_BACK_AT_S``, 2 s less until
``STEP_FORWARD_AT_S``, then 58 s more (2 s back, 60 s forward). Images are rendered at the real
instants, so the frames and states agree with each other up to the clock. What the daemon does
(a real daemon built from the config, in process, with its workers running):

- every request is answered 201/202 (no 500), every state is stored and every frame is
  acknowledged ``queued`` (the sampler starts over when a timestamp goes back) and processed;
- the episode is analysed; the fixed camera's ``fixed_tag_drift_mm`` counts every frame (it
  does not need the clock);
- the wrist camera's metrics are measured (not null), from every frame.

The second test: the 2 s the clock went back are covered twice by robot states (sorted by time
they would interleave two stretches of motion; before this was handled ``temporal_offset_ms``
came out -13.8 ms, flagged, and the wrist's p95 117 mm). The analysis reads the states in
arrival order, finds both steps, leaves out the doubly covered time (its states, and the
frames in it from the robot-dependent monitors) and does not interpolate across the 60 s;
the wrist's metrics name both steps in ``detail.clock_steps``. What is left is the frames
after the forward step (2 s, 10 frames a camera); one of them (tau 4.2 s) is 11 mm off in a
run without any step as well, so with 10 frames the p95 is that frame's, and the median is
what is checked.

On SQLite and PostgreSQL.
"""

from __future__ import annotations

from collections.abc import Iterator
from pathlib import Path
from typing import Any

import cv2
import numpy as np
import pytest
import rel_helpers as rh
from fastapi.testclient import TestClient
from sqlalchemy import create_engine, text

from service.config import load_settings
from service.daemon import Daemon, build
from service.sim import render_frame

DURATION_S = 6.0
STEP_BACK_AT_S = 2.0
STEP_FORWARD_AT_S = 4.0
FRAME_HZ = 5.0
STATE_HZ = 100.0


def robot_clock(tau_s: float) -> float:
    """The robot's timestamp at real time ``tau_s`` since the episode start."""
    if tau_s < STEP_BACK_AT_S:
        return rh.T0 + tau_s
    if tau_s < STEP_FORWARD_AT_S:
        return rh.T0 + tau_s - 2.0
    return rh.T0 + tau_s - 2.0 + 60.0


@pytest.fixture
def daemon(db_url: str, tmp_path: Path) -> Iterator[Daemon]:
    doc = rh.fleet_config(db_url, tmp_path / "spool", sample_hz=FRAME_HZ)
    d = build(load_settings(rh.write_config(tmp_path / "calwatch.yaml", doc), {}))
    try:
        yield d
    finally:
        d.close()


def _png(cam: str, tau_s: float, k: int) -> bytes:
    sc = rh.ingest_rig.scene()
    img = render_frame(sc, cam, rh.ingest_rig.ee_pose(tau_s), tau_s, np.random.default_rng(k))
    ok, buf = cv2.imencode(".png", img)
    assert ok
    return bytes(buf.tobytes())


def _state(tau_s: float) -> dict[str, Any]:
    return {
        "timestamp": robot_clock(tau_s),
        "T_base_ee": {"matrix": rh.ingest_rig.ee_pose(tau_s).tolist()},
        "episode_id": "ep",
    }


def _run(daemon: Daemon, db_url: str) -> tuple[dict[str, Any], int, int]:
    """The episode as described above; (the episode object, states sent, frames per camera)."""
    codes: list[tuple[str, int, str]] = []
    acks: dict[str, str] = {}
    with TestClient(daemon.app, raise_server_exceptions=False) as c:
        r = c.post(
            "/v1/rigs/rig-01/calibrations?activate=true",
            json=rh.calibration_body(),
            headers=rh.auth("admin"),
        )
        assert r.status_code == 201, r.text
        r = c.post(
            "/v1/rigs/rig-01/episodes",
            json={"episode_id": "ep", "started_at": robot_clock(0.0)},
            headers=rh.auth("ingest"),
        )
        assert r.status_code == 201, r.text
        n_states = int(DURATION_S * STATE_HZ) + 1
        taus = [k / STATE_HZ for k in range(n_states)]
        for lo in range(0, n_states, 100):  # one request a second of states
            r = c.post(
                "/v1/rigs/rig-01/robot-states",
                json={"states": [_state(t) for t in taus[lo : lo + 100]]},
                headers=rh.auth("ingest"),
            )
            codes.append(("states", r.status_code, r.text[:200]))
        n_frames = int(DURATION_S * FRAME_HZ)
        for k in range(n_frames):
            tau = k / FRAME_HZ
            for cam_id, role in (("fixed-a", "fixed"), ("wrist", "wrist")):
                meta = {
                    "camera_id": cam_id,
                    "timestamp": robot_clock(tau),
                    "episode_id": "ep",
                    "frame_id": f"{cam_id}-{k}",
                }
                r = c.post(
                    "/v1/rigs/rig-01/frames",
                    files=rh.frame_files(meta, _png(role, tau, k)),
                    headers=rh.auth("ingest"),
                )
                codes.append((meta["frame_id"], r.status_code, r.text[:200]))
                if r.status_code == 202:
                    acks[meta["frame_id"]] = r.json()["status"]
        r = c.post(
            "/v1/rigs/rig-01/episodes/ep/end",
            json={"ended_at": robot_clock(DURATION_S)},
            headers=rh.auth("ingest"),
        )
        codes.append(("end", r.status_code, r.text[:200]))
        assert [x for x in codes if x[1] not in (201, 202)] == []
        assert acks == {f: "queued" for f in acks} and len(acks) == 2 * n_frames, acks

        def analysed() -> bool:
            st = c.get("/v1/rigs/rig-01/episodes/ep", headers=rh.auth("read")).json()["status"]
            return st not in ("recording", "analyzing")

        rh.wait_for(analysed, 120.0, "the episode to be analysed")
        ep = c.get("/v1/rigs/rig-01/episodes/ep", headers=rh.auth("read")).json()

    _check_nothing_lost(db_url, n_states, n_frames)
    return ep, n_states, n_frames


def _check_nothing_lost(db_url: str, n_states: int, n_frames: int) -> None:
    eng = create_engine(db_url)
    try:
        with eng.connect() as conn:
            stored = conn.execute(text("SELECT count(*) FROM robot_states")).scalar_one()
            statuses = dict(
                conn.execute(text("SELECT status, count(*) FROM frames GROUP BY status")).all()
            )
    finally:
        eng.dispose()
    assert stored == n_states
    assert statuses == {"processed": 2 * n_frames}, statuses


@pytest.mark.timeout(180)
def test_a_robot_clock_step_loses_nothing_and_no_request_fails(daemon: Daemon, db_url: str) -> None:
    ep, _, n_frames = _run(daemon, db_url)
    assert ep["status"] in ("ok", "flagged"), ep
    metrics = {(m["camera_id"], m["kind"]): m for m in ep["metrics"]}
    fixed = metrics[("fixed-a", "fixed_tag_drift_mm")]
    assert fixed["n_samples"] == n_frames and fixed["value"] is not None
    assert not fixed["flagged"]
    wrist = metrics[("wrist", "wrist_discrepancy_mm")]
    assert wrist["n_samples"] > 0 and wrist["value"] is not None


@pytest.mark.timeout(180)
def test_a_robot_clock_step_does_not_flag_the_wrist_camera(daemon: Daemon, db_url: str) -> None:
    if db_url.startswith("postgresql"):
        pytest.skip("the analysis does not depend on the database: SQLite shows it")
    ep, _, _ = _run(daemon, db_url)
    metrics = {(m["camera_id"], m["kind"]): m for m in ep["metrics"]}
    wrist = {k: m for (cam, k), m in metrics.items() if cam == "wrist"}
    assert not any(m["flagged"] for m in wrist.values()), wrist
    after = sum(1 for k in range(int(DURATION_S * FRAME_HZ)) if k / FRAME_HZ >= STEP_FORWARD_AT_S)
    d = wrist["wrist_discrepancy_mm"]
    assert d["n_samples"] == after and d["value"] < 2.0, d
    clock = wrist["temporal_offset_ms"]
    assert clock["value"] is not None and abs(clock["value"]) < 1.0, clock
    for m in (d, clock):
        steps = m["detail"]["clock_steps"]
        assert [round(s["step_s"]) for s in steps] == [-2, 60], steps
        assert [s["at"] for s in steps] == pytest.approx([robot_clock(STEP_BACK_AT_S - 0.01)] * 2)
