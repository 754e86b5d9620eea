"""A spool file truncated on disk before its frame is detected: that frame ends ``failed``.

A real ``calwatch serve`` (one detection thread) acknowledges an episode of frames from two
fixed cameras and its end, and is killed with SIGKILL while frames still wait for detection.
With the daemon down, two waiting images of camera ``fixed-a`` are cut short on disk (a disk
error, an operator's mistake). After a restart on the same database and spool:

- the two truncated frames end ``failed`` with a reason in ``frames.error``;
- every other acknowledged frame is ``processed`` (nothing else lost);
- the episode is analysed: its ``fixed_tag_drift_mm`` metric for ``fixed-a`` counts only the
  frames that were processed, and ``fixed-b``'s counts all of its frames;
- no 500 in the server's log.

On SQLite and PostgreSQL (``db_url``, tests/conftest.py).
"""

from __future__ import annotations

from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import pytest
import rel_helpers as rh

PER_CAMERA = 8
CUT = 2


@pytest.mark.timeout(150)
def test_a_truncated_spool_file_fails_its_frame_and_the_rest_is_analysed(
    db_url: str, tmp_path: Path
) -> None:
    pngs = rh.rendered_pngs(n=3)["fixed"]
    spool = tmp_path / "spool"
    cfg = rh.write_config(
        tmp_path / "calwatch.yaml",
        rh.fleet_config(db_url, spool, sample_hz=1000.0, ingest={"workers": 1}),
    )
    server = rh.Server(cfg, tmp_path / "serve.log")
    try:
        rh.start_episode(server, "ep")

        def send(k: int) -> str:
            cam = ("fixed-a", "fixed-b")[k % 2]
            meta = {
                "camera_id": cam,
                "timestamp": rh.T0 + 0.1 * k,
                "frame_id": f"f{k}",
                "episode_id": "ep",
            }
            resp = rh.post_frame(server, meta, pngs[k % len(pngs)])
            assert resp.status_code == 202 and resp.json()["status"] == "queued", resp.text
            return f"f{k}"

        with ThreadPoolExecutor(4) as pool:
            acked = set(pool.map(send, range(2 * PER_CAMERA)))
        r = server.request(
            "POST",
            "/v1/rigs/rig-01/episodes/ep/end",
            "ingest",
            json={"ended_at": rh.T0 + 0.1 * 2 * PER_CAMERA},
        )
        assert r.status_code == 202, r.text
        server.kill9()
    finally:
        server.stop()

    waiting = rh.rows(
        db_url,
        "SELECT frame_uid, spool_path FROM frames WHERE status = 'queued' "
        "AND camera_id = 'fixed-a' ORDER BY id DESC",
    )
    assert len(waiting) >= CUT, f"only {len(waiting)} fixed-a frames left waiting: no test"
    cut = {uid for uid, _ in waiting[:CUT]}
    for _, path in waiting[:CUT]:
        f = spool / path
        f.write_bytes(f.read_bytes()[: f.stat().st_size // 3])

    server = rh.Server(cfg, tmp_path / "serve.log")
    try:
        rh.wait_for(
            lambda: (
                server.request("GET", "/v1/rigs/rig-01/episodes/ep", "read").json()["status"]
                not in ("recording", "analyzing")
            ),
            90.0,
            "the episode to be analysed after the restart",
        )
        ep = server.request("GET", "/v1/rigs/rig-01/episodes/ep", "read").json()
    finally:
        server.stop()

    frames = {
        u: (s, e) for u, s, e in rh.rows(db_url, "SELECT frame_uid, status, error FROM frames")
    }
    assert set(frames) == acked  # every acknowledged frame still has its row
    assert {u for u, (s, _) in frames.items() if s == "failed"} == cut
    assert all(frames[u][1] for u in cut), {u: frames[u] for u in cut}  # a reason is kept
    assert {u for u, (s, _) in frames.items() if s != "processed"} == cut
    assert ep["status"] == "ok", ep
    drift = {m["camera_id"]: m for m in ep["metrics"] if m["kind"] == "fixed_tag_drift_mm"}
    assert drift["fixed-a"]["n_samples"] == PER_CAMERA - CUT, drift["fixed-a"]
    assert drift["fixed-b"]["n_samples"] == PER_CAMERA, drift["fixed-b"]
    log = server.tail(500_000)
    assert "500 Internal Server Error" not in log and "Traceback" not in log, log[-3000:]
