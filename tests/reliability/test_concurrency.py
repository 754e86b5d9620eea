"""8 writers and 8 readers at once through the real HTTP API of ``calwatch serve``.

On SQLite and on PostgreSQL. Writers start and end episodes, post robot-state batches, post
rendered frames (unique ``frame_id``), and import-and-activate calibrations; readers read the
status, episodes, history, drift and alerts all along. A 429 is retried after its Retry-After
(what the client library does); any other non-2xx answer, a 5xx above all, fails the test. At
the end every acknowledged write is counted in the database: nothing lost, nothing doubled.
"""

from __future__ import annotations

import threading
import time
from pathlib import Path
from typing import Any

import httpx
import numpy as np
import pytest
import rel_helpers as rh
from sqlalchemy import create_engine, text

N_WRITERS = 8
N_READERS = 8
ROUNDS = 2  # per writer: each round = 1 episode (start, frames, states, end) + 1 import
FRAMES_PER_ROUND = 2
STATES_PER_BATCH = 50
RIGS = rh.rig_ids(2)
#: Robot time of the test's data: now, since retention deletes robot states and detections
#: whose robot timestamp is older than ``ingest.retention_days`` (rh.T0 is a year back).
T_BASE = float(int(time.time()))


def _states(t0: float, n: int) -> dict[str, Any]:
    T = np.eye(4)
    T[:3, 3] = [0.5, 0.0, 0.45]
    return {
        "states": [
            {"timestamp": t0 + 0.01 * k, "T_base_ee": {"matrix": T.tolist()}} for k in range(n)
        ]
    }


def _count(db_url: str, sql: str) -> int:
    eng = create_engine(db_url)
    try:
        with eng.connect() as c:
            return int(c.execute(text(sql)).scalar_one())
    finally:
        eng.dispose()


@pytest.mark.timeout(120)
def test_8_writers_and_8_readers_see_no_error_and_lose_nothing(db_url: str, tmp_path: Path) -> None:
    pngs = rh.rendered_pngs(n=3)
    cfg = rh.write_config(
        tmp_path / "calwatch.yaml",
        rh.fleet_config(db_url, tmp_path / "spool", n_rigs=len(RIGS), sample_hz=1000.0),
    )
    server = rh.Server(cfg, tmp_path / "serve.log")
    failures: list[str] = []
    acked = {"episodes": 0, "imports": 0, "states": 0, "frames": 0}
    retried = [0]
    lock = threading.Lock()
    done = threading.Event()
    body = rh.calibration_body()

    def check(r: httpx.Response, want: int, what: str) -> bool:
        if r.status_code != want:
            with lock:
                failures.append(f"{what}: {r.status_code} {r.text[:200]}")
            return False
        return True

    def writer(w: int) -> None:
        rig = RIGS[w % len(RIGS)]
        with httpx.Client(base_url=server.url, timeout=60.0, trust_env=False) as c:

            def send(method: str, path: str, role: str, **kw: Any) -> httpx.Response:
                r, n = rh.with_retry(lambda: c.request(method, path, headers=rh.auth(role), **kw))
                with lock:
                    retried[0] += n
                return r

            for k in range(ROUNDS):
                t0 = T_BASE + 1000.0 * w + 100.0 * k
                eid = f"w{w}-ep{k}"
                r = send(
                    "POST",
                    f"/v1/rigs/{rig}/episodes",
                    "ingest",
                    json={"episode_id": eid, "started_at": t0},
                )
                if check(r, 201, f"start {eid}"):
                    with lock:
                        acked["episodes"] += 1
                r = send(
                    "POST",
                    f"/v1/rigs/{rig}/robot-states",
                    "ingest",
                    json=_states(t0, STATES_PER_BATCH),
                )
                if check(r, 202, f"states {eid}"):
                    with lock:
                        acked["states"] += STATES_PER_BATCH
                for f in range(FRAMES_PER_ROUND):
                    cam, role = rh.CAMERAS[f % 2]
                    meta = {
                        "camera_id": cam,
                        "timestamp": t0 + 0.2 * f,
                        "episode_id": eid,
                        "frame_id": f"{eid}-f{f}",
                    }
                    png = pngs["fixed" if role == "fixed" else "wrist"][f % 2]
                    r = send(
                        "POST",
                        f"/v1/rigs/{rig}/frames",
                        "ingest",
                        files=rh.frame_files(meta, png),
                    )
                    if check(r, 202, f"frame {eid}-f{f}") and r.json()["status"] == "queued":
                        with lock:
                            acked["frames"] += 1
                r = send(
                    "POST",
                    f"/v1/rigs/{rig}/episodes/{eid}/end",
                    "ingest",
                    json={"ended_at": t0 + 1.0},
                )
                check(r, 202, f"end {eid}")
                r = send("POST", f"/v1/rigs/{rig}/calibrations?activate=true", "admin", json=body)
                if check(r, 201, f"import w{w} {k}"):
                    with lock:
                        acked["imports"] += 1

    def reader(i: int) -> None:
        rig = RIGS[i % len(RIGS)]
        paths = [
            "/v1/status",
            f"/v1/rigs/{rig}/episodes?limit=50",
            f"/v1/rigs/{rig}/calibrations",
            f"/v1/rigs/{rig}/calibrations/active",
            f"/v1/rigs/{rig}/drift?camera=fixed-a",
            "/v1/alerts",
        ]
        n = 0
        with httpx.Client(base_url=server.url, timeout=60.0, trust_env=False) as c:
            while not done.is_set():
                p = paths[n % len(paths)]
                r = c.get(p, headers=rh.auth("read"))
                # before the first import a rig has no active version: 404 is the contract
                if not (r.status_code == 404 and p.endswith("/active")):
                    check(r, 200, f"GET {p}")
                n += 1

    try:
        writers = [threading.Thread(target=writer, args=(w,)) for w in range(N_WRITERS)]
        readers = [threading.Thread(target=reader, args=(i,)) for i in range(N_READERS)]
        for t in readers + writers:
            t.start()
        for t in writers:
            t.join(100)
        done.set()
        for t in readers:
            t.join(30)
        assert failures == [], failures[:10]
        assert not any(t.is_alive() for t in writers + readers)
    finally:
        server.stop()
    n_rounds = N_WRITERS * ROUNDS
    assert acked == {
        "episodes": n_rounds,
        "imports": n_rounds,
        "states": n_rounds * STATES_PER_BATCH,
        "frames": n_rounds * FRAMES_PER_ROUND,
    }
    assert _count(db_url, "SELECT count(*) FROM episodes") == acked["episodes"]
    assert _count(db_url, "SELECT count(*) FROM calibration_versions") == acked["imports"]
    assert _count(db_url, "SELECT count(*) FROM activations") == acked["imports"]
    assert _count(db_url, "SELECT count(*) FROM robot_states") == acked["states"]
    assert _count(db_url, "SELECT count(*) FROM frames") == acked["frames"]
    assert _count(db_url, "SELECT count(*) FROM episodes WHERE ended_at IS NOT NULL") == n_rounds
