"""The simulated capture worker against the daemon's HTTP API, end to end.

Rig ``bench`` of tests/daemon/ingest_rig.py (640x480): a clean episode establishes the
references, then the fixed camera is bumped 2.5 mm and the next episode is flagged through the
whole HTTP path (frames, robot states, end, analysis, status, drift). The wrist camera rides
along, so its monitors run on the same episodes.
"""

from __future__ import annotations

import sys
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest
from fastapi.testclient import TestClient

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "daemon"))
import ingest_rig as R  # noqa: N812

from service.client import CalwatchClient
from service.daemon import Daemon, build
from service.sim import bump_camera
from service.sim.capture import SimCaptureWorker


@pytest.fixture
def daemon(tmp_path: Path, clock: Any) -> Iterator[Daemon]:
    d = build(R.settings(tmp_path), clock=clock)
    try:
        yield d
    finally:
        d.close()


def test_a_bumped_fixed_camera_is_flagged_through_the_http_path(daemon: Daemon) -> None:
    with TestClient(daemon.app, raise_server_exceptions=False) as http:
        r = http.post(
            f"/v1/rigs/{R.RIG}/calibrations?activate=true",
            json=R.calibration_body(),
            headers=R.auth("admin"),
        )
        assert r.status_code == 201
        client = CalwatchClient(str(http.base_url), R.TOKENS["ingest"], client=http)
        reader = CalwatchClient(str(http.base_url), R.TOKENS["read"], client=http)

        clean = SimCaptureWorker(
            client, R.RIG, R.scene(), R.ee_pose, rate_hz=10.0, time_base_s=R.TIME_BASE_S
        )
        rep = clean.record_episode("ep-clean", 0.0, 2.0)
        # 10 Hz sent, 5 Hz taken: every other frame is sampled out, by timestamp
        assert rep.frames_sent == 42 and rep.queued == 22 and rep.sampled_out == 20
        assert rep.states_accepted == 250 and rep.calibration_version == 1
        assert daemon.pipeline is not None and daemon.pipeline.drain(60)
        ep = reader.get_episode(R.RIG, "ep-clean")
        assert ep["status"] == "ok", ep

        # 2.5 mm sideways, between the episodes
        bumped = R.scene((bump_camera("fixed", 5.0, [0.0025, 0.0, 0.0], [0.0, 0.0, 0.0]),))
        worker = SimCaptureWorker(
            client, R.RIG, bumped, R.ee_pose, rate_hz=5.0, time_base_s=R.TIME_BASE_S, seed=1
        )
        worker.record_episode("ep-bumped", 10.0, 2.0)
        assert daemon.pipeline.drain(60)
        ep = reader.get_episode(R.RIG, "ep-bumped")
        status = reader.get_status()
        drift = http.get(
            f"/v1/rigs/{R.RIG}/drift?camera=fixed&kind=fixed_tag_drift_mm",
            headers=R.auth("read"),
        ).json()["points"]

    assert ep["status"] == "flagged" and ep["flagged"], ep
    m = {(x["camera_id"], x["kind"]): x for x in ep["metrics"]}
    fixed = m[("fixed", "fixed_tag_drift_mm")]
    assert fixed["flagged"] and fixed["value"] == pytest.approx(2.5, abs=0.3)
    assert m[("fixed", "camera_shift_mm")]["value"] == pytest.approx(2.5, abs=0.3)
    # the wrist camera did not move: its discrepancy stays well under 3 mm
    wrist = m[("wrist", "wrist_discrepancy_mm")]
    assert not wrist["flagged"] and wrist["value"] < 1.5
    assert [p["flagged"] for p in drift] == [False, True]
    rig = status["rigs"][0]
    cams = {c["camera_id"]: c for c in rig["cameras"]}
    assert cams["fixed"]["health"] == "error" and rig["health"] == "error"
    assert cams["wrist"]["health"] in ("ok", "warn")
    assert any(a["kind"] == "fixed_tag_drift" and a["camera_id"] == "fixed" for a in rig["alerts"])


def test_the_worker_paces_frames_at_its_rate_with_an_injected_clock(daemon: Daemon) -> None:
    now = [0.0]
    slept: list[float] = []

    def sleep(s: float) -> None:
        slept.append(s)
        now[0] += s

    with TestClient(daemon.app, raise_server_exceptions=False) as http:
        client = CalwatchClient(str(http.base_url), R.TOKENS["ingest"], client=http)
        w = SimCaptureWorker(
            client,
            R.RIG,
            R.scene(),
            R.ee_pose,
            cameras=["fixed"],
            rate_hz=4.0,
            realtime=True,
            sleep=sleep,
            monotonic=lambda: now[0],
            time_base_s=R.TIME_BASE_S,
        )
        rep = w.record_episode("ep-paced", 0.0, 1.0)
    assert rep.frames_sent == 5
    assert slept == pytest.approx([0.25, 0.25, 0.25, 0.25])
