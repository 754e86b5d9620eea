"""Issue 14 finding 11: a frame for an episode that has ended is 409 ``episode_closed``.

Before, it was answered 202 and its image kept in the spool, though it would enter no verdict.
Refused while the episode is ``analyzing`` and once analysed, whether it would have been kept or
sampled out, named by ``episode_id`` or by a timestamp inside the ended episode's span, and by a
daemon that did not see the end (restarted: the commit's episode look-up finds it ended). A
frame resent with the ``frame_id`` of one queued before the end still gets its first answer.
On SQLite and PostgreSQL (tests/daemon/ingest_rig.py's rig, 640x480 renders).
"""

from __future__ import annotations

import sys
from pathlib import Path
from typing import Any

from fastapi.testclient import TestClient

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "daemon"))
import ingest_rig as R  # noqa: N812

from service.daemon import Daemon, build

T0 = R.TIME_BASE_S
EP = f"/v1/rigs/{R.RIG}/episodes"


def _post(http: TestClient, meta: dict[str, Any], t_sim: float, seed: int = 0) -> Any:
    return http.post(
        f"/v1/rigs/{R.RIG}/frames",
        headers=R.auth("ingest"),
        **R.multipart(meta, R.fixed_png(t_sim, seed=seed)),
    )


def _spooled(tmp_path: Path) -> int:
    return sum(1 for p in (tmp_path / "spool").rglob("*") if p.is_file())


def _closed(r: Any) -> None:
    assert r.status_code == 409, r.text
    err = r.json()["error"]
    assert err["code"] == "episode_closed", err
    assert err["details"] == {"rig_id": R.RIG, "episode_id": "ep-1"}
    assert "'ep-1'" in err["message"] and "before ending it" in err["message"]


def test_a_frame_for_an_ended_episode_is_refused(db_url: str, tmp_path: Path, clock: Any) -> None:
    settings = R.settings(tmp_path, db_url)
    d: Daemon = build(settings, clock=clock)
    try:
        # no lifespan: the detection pool is not started, so the ended episode stays analyzing
        http = TestClient(d.app, raise_server_exceptions=False)
        r = http.post(
            f"/v1/rigs/{R.RIG}/calibrations?activate=true",
            json=R.calibration_body(),
            headers=R.auth("admin"),
        )
        assert r.status_code == 201, r.text
        r = http.post(EP, json={"episode_id": "ep-1", "started_at": T0}, headers=R.auth("ingest"))
        assert r.status_code == 201, r.text
        for k in range(3):
            meta = {"camera_id": "fixed", "timestamp": T0 + 0.2 * k, "episode_id": "ep-1"}
            r = _post(http, {**meta, "frame_id": f"f-{k}"}, 0.2 * k, seed=k)
            assert r.status_code == 202 and r.json()["status"] == "queued", r.text
        r = http.post(f"{EP}/ep-1/end", json={"ended_at": T0 + 1.0}, headers=R.auth("ingest"))
        assert r.status_code == 202, r.text
        assert r.json()["status"] == "analyzing"
        files = _spooled(tmp_path)
        assert files == 3
        # would be sampled out (0.05 s past the last kept: refused as the end told the
        # pipeline), would be kept (0.4 s past it)
        _closed(
            _post(http, {"camera_id": "fixed", "timestamp": T0 + 0.45, "episode_id": "ep-1"}, 0.45)
        )
        _closed(
            _post(http, {"camera_id": "fixed", "timestamp": T0 + 0.8, "episode_id": "ep-1"}, 0.8)
        )
        # a resent frame queued before the end keeps its first answer
        r = _post(
            http,
            {"camera_id": "fixed", "timestamp": T0, "episode_id": "ep-1", "frame_id": "f-0"},
            0.0,
        )
        assert r.status_code == 202 and r.json() == {"frame_id": "f-0", "status": "queued"}
        # no episode_id, stamped inside the ended episode's span
        _closed(_post(http, {"camera_id": "wrist", "timestamp": T0 + 0.6}, 0.6))
        assert _spooled(tmp_path) == files  # nothing kept of the refused frames
        # once analysed: still refused, with the verdict's status
        with TestClient(d.app, raise_server_exceptions=False) as live:
            assert d.pipeline is not None and d.pipeline.drain(60)
            ep = live.get(f"{EP}/ep-1", headers=R.auth("read")).json()
            assert ep["status"] == "ok", ep
            _closed(
                _post(
                    live, {"camera_id": "fixed", "timestamp": T0 + 0.9, "episode_id": "ep-1"}, 0.9
                )
            )  # cached at its end
            # a recording episode still takes frames
            r = live.post(
                EP, json={"episode_id": "ep-2", "started_at": T0 + 5.0}, headers=R.auth("ingest")
            )
            assert r.status_code == 201, r.text
            r = _post(
                live, {"camera_id": "fixed", "timestamp": T0 + 5.2, "episode_id": "ep-2"}, 5.2
            )
            assert r.status_code == 202 and r.json()["status"] == "queued", r.text
    finally:
        d.close()
    # a daemon that never saw the end (restarted): the commit's look-up refuses and remembers
    d2: Daemon = build(settings, clock=clock)
    try:
        with TestClient(d2.app, raise_server_exceptions=False) as http2:
            files = _spooled(tmp_path)
            _closed(
                _post(
                    http2, {"camera_id": "fixed", "timestamp": T0 + 0.8, "episode_id": "ep-1"}, 0.8
                )
            )
            # then one that the sampler would drop (0.05 s past ep-2's last kept frame) is
            # refused from what that look-up remembered
            _closed(
                _post(
                    http2,
                    {"camera_id": "fixed", "timestamp": T0 + 5.25, "episode_id": "ep-1"},
                    5.25,
                )
            )
            assert _spooled(tmp_path) == files
    finally:
        d2.close()
