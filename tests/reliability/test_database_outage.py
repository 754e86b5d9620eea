"""PostgreSQL goes away and comes back: the daemon answers 503 meanwhile and recovers by itself.

A private PostgreSQL server (``private_pg.py``; the machine's shared server is never touched)
backs a real ``calwatch serve``. The server is stopped under the daemon: every request that
needs the database answers 503 ``unavailable`` with API.md's error body (never a 500) and the
process stays up. The server is started again on the same port: without a restart of the
daemon, the next requests succeed (the pool pre-pings and replaces its dead connections), and
everything acknowledged before, during and after is in the database.
"""

from __future__ import annotations

from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import httpx
import pytest
import rel_helpers as rh
from private_pg import PrivatePostgres
from sqlalchemy import create_engine, text

BURST = 16


def _queued(url: str) -> int:
    eng = create_engine(url)
    try:
        with eng.connect() as c:
            return int(
                c.execute(text("SELECT count(*) FROM frames WHERE status = 'queued'")).scalar_one()
            )
    finally:
        eng.dispose()


def _episode(server: rh.Server, eid: str, t: float) -> httpx.Response:
    return server.request(
        "POST", "/v1/rigs/rig-01/episodes", "ingest", json={"episode_id": eid, "started_at": t}
    )


def _frame(server: rh.Server, fid: str, t: float, png: bytes) -> httpx.Response:
    meta = {"camera_id": "fixed-a", "timestamp": t, "frame_id": fid}
    return server.request(
        "POST", "/v1/rigs/rig-01/frames", "ingest", files=rh.frame_files(meta, png)
    )


@pytest.mark.timeout(120)
def test_postgresql_stopped_and_started_gives_503_then_recovers(
    private_pg: PrivatePostgres, tmp_path: Path
) -> None:
    png = rh.rendered_pngs(n=3)["fixed"][0]
    cfg = rh.write_config(
        tmp_path / "calwatch.yaml",
        rh.fleet_config(
            private_pg.url, tmp_path / "spool", sample_hz=1000.0, ingest={"workers": 1}
        ),
    )
    server = rh.Server(cfg, tmp_path / "serve.log")
    try:
        rh.activate_calibration(server)
        assert _episode(server, "before", rh.T0).status_code == 201
        assert _frame(server, "f-before", rh.T0 + 0.1, png).status_code == 202
        # a burst the single detection thread cannot keep up with: frames are still queued
        # (in the daemon's memory and the database) when the server goes away
        with ThreadPoolExecutor(4) as pool:
            codes = list(
                pool.map(
                    lambda k: _frame(server, f"burst-{k}", rh.T0 + 0.2 + 0.2 * k, png).text,
                    range(BURST),
                )
            )
        assert codes == [f'{{"frame_id":"burst-{k}","status":"queued"}}' for k in range(BURST)], (
            codes
        )
        queued_at_stop = _queued(private_pg.url)
        private_pg.stop("fast")
        during = {
            "status": server.request("GET", "/v1/status", "read"),
            "readyz": server.client.get("/readyz"),
            "episode": _episode(server, "during", rh.T0 + 10),
            "frame": _frame(server, "f-during", rh.T0 + 10.5, png),
            "calibrations": server.request("GET", "/v1/rigs/rig-01/calibrations", "read"),
            "states": server.request(
                "POST",
                "/v1/rigs/rig-01/robot-states",
                "ingest",
                json={
                    "states": [
                        {
                            "timestamp": rh.T0 + 11,
                            "T_base_ee": {
                                "translation": [0.5, 0, 0.4],
                                "quaternion_xyzw": [0, 0, 0, 1],
                            },
                        }
                    ]
                },
            ),
        }
        assert server.proc.poll() is None, server.tail()
        for what, resp in during.items():
            assert resp.status_code == 503, (what, resp.status_code, resp.text[:300])
            assert resp.json()["error"]["code"] == "unavailable", (what, resp.text[:300])

        private_pg.start()
        # no restart of the daemon: the first requests after the server is back succeed
        rh.wait_for(
            lambda: server.request("GET", "/v1/status", "read").status_code == 200,
            30.0,
            "the daemon to answer again",
        )
        assert server.client.get("/readyz").status_code == 200
        assert _episode(server, "after", rh.T0 + 20).status_code == 201
        assert _frame(server, "f-after", rh.T0 + 20.5, png).status_code == 202
        assert _frame(server, "f-during", rh.T0 + 10.5, png).status_code == 202  # resent
        # frames acknowledged before the outage are detected without a restart
        rh.wait_for(lambda: _queued(private_pg.url) == 0, 60.0, "the queued frames to be detected")
    finally:
        server.stop()
    eng = create_engine(private_pg.url)
    try:
        with eng.connect() as c:
            eps = sorted(c.execute(text("SELECT episode_id FROM episodes")).scalars())
            fids = sorted(c.execute(text("SELECT frame_uid FROM frames")).scalars())
    finally:
        eng.dispose()
    assert eps == ["after", "before"]
    want = {"f-after", "f-before", "f-during"} | {f"burst-{k}" for k in range(BURST)}
    assert set(fids) == want, (want - set(fids), set(fids) - want)
    assert queued_at_stop > 0  # the outage did catch frames waiting for detection
    assert not [
        line for line in server.tail(200_000).splitlines() if "500 Internal Server Error" in line
    ]
