"""A frame acknowledged ``queued`` survives ``kill -9`` of a real ``calwatch serve`` process.

The server runs in a subprocess with one detection thread; frames of an episode are sent as
fast as four clients can, and the process is killed with SIGKILL right after the last
acknowledgement, while some frames still wait in the queue (the test checks that in the
database the dead process left). After a restart every acknowledged frame is detected and the
episode analysed. Waiting on the real process is bounded polling: there is no clock to inject.
On SQLite and PostgreSQL (``db_url``, tests/conftest.py; PostgreSQL skips when it does not answer).
"""

from __future__ import annotations

import os
import signal
import socket
import subprocess
import sys
import time
from collections.abc import Iterator
from concurrent.futures import ThreadPoolExecutor
from contextlib import contextmanager
from pathlib import Path

import httpx
import numpy as np
import yaml
from ingest_rig import RIG, TIME_BASE_S, auth, calibration_body, fixed_png, multipart, settings
from sqlalchemy import create_engine, text

CALWATCH = Path(sys.executable).parent / "calwatch"
N_FRAMES = 24


def _port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


@contextmanager
def _server(config: Path, port: int, log: Path) -> Iterator[subprocess.Popen[bytes]]:
    with log.open("ab") as out:
        proc = subprocess.Popen(
            [str(CALWATCH), "serve", "--config", str(config), "--port", str(port)],
            stdout=out,
            stderr=subprocess.STDOUT,
            cwd=Path(__file__).resolve().parents[2],
        )
    try:
        deadline = time.monotonic() + 60
        while True:
            try:
                if httpx.get(f"http://127.0.0.1:{port}/readyz", timeout=1).status_code == 200:
                    break
            except httpx.HTTPError:
                pass
            assert proc.poll() is None, log.read_text()
            assert time.monotonic() < deadline, "the server did not become ready"
            time.sleep(0.05)
        yield proc
    finally:
        if proc.poll() is None:
            proc.terminate()
            proc.wait(10)


def _scalars(db_url: str, sql: str) -> list[object]:
    eng = create_engine(db_url)
    try:
        with eng.connect() as c:
            return list(c.execute(text(sql)).scalars())
    finally:
        eng.dispose()


def test_queued_frames_survive_kill_9_and_are_analysed_after_restart(
    tmp_path: Path, db_url: str
) -> None:
    s = settings(tmp_path, db_url, monitoring={"sample_hz": 1000}, workers=1)
    config = tmp_path / "calwatch.yaml"
    config.write_text(yaml.safe_dump(s.model_dump(mode="json")))
    port = _port()
    base = f"http://127.0.0.1:{port}/v1"
    images = [fixed_png(0.0, seed=k) for k in range(4)]
    log = tmp_path / "server.log"
    with _server(config, port, log) as proc:
        with httpx.Client(base_url=base, timeout=30) as c:
            r = c.post(
                f"/rigs/{RIG}/calibrations?activate=true",
                json=calibration_body(),
                headers=auth("admin"),
            )
            assert r.status_code == 201, r.text
            r = c.post(
                f"/rigs/{RIG}/episodes",
                json={"episode_id": "ep-k", "started_at": TIME_BASE_S},
                headers=auth("ingest"),
            )
            assert r.status_code == 201, r.text

        def send(k: int) -> str:
            meta = {
                "camera_id": "fixed",
                "timestamp": TIME_BASE_S + 0.01 * k,
                "episode_id": "ep-k",
                "frame_id": f"k-{k}",
            }
            with httpx.Client(base_url=base, timeout=30) as c:
                r = c.post(
                    f"/rigs/{RIG}/frames", headers=auth("ingest"), **multipart(meta, images[k % 4])
                )
            assert r.status_code == 202, r.text
            assert r.json()["status"] == "queued"
            return str(r.json()["frame_id"])

        with ThreadPoolExecutor(4) as pool:
            acked = list(pool.map(send, range(N_FRAMES)))
        with httpx.Client(base_url=base, timeout=30) as c:
            r = c.post(
                f"/rigs/{RIG}/episodes/ep-k/end",
                json={"ended_at": TIME_BASE_S + 1.0},
                headers=auth("ingest"),
            )
            assert r.status_code == 202
        os.kill(proc.pid, signal.SIGKILL)
        proc.wait(10)

    queued_at_kill = _scalars(db_url, "SELECT count(*) FROM frames WHERE status = 'queued'")[0]
    uids = set(_scalars(db_url, "SELECT frame_uid FROM frames"))
    assert uids == set(acked)  # every acknowledged frame has its row
    assert queued_at_kill > 0, "all frames were processed before the kill; the test proves nothing"

    with _server(config, port, log), httpx.Client(base_url=base, timeout=30) as c:
        deadline = time.monotonic() + 90
        while True:
            ep = c.get(f"/rigs/{RIG}/episodes/ep-k", headers=auth("read")).json()
            if ep["status"] != "analyzing":
                break
            assert time.monotonic() < deadline, f"not analysed after the restart: {ep}"
            time.sleep(0.1)
    assert ep["status"] == "ok", ep
    left = _scalars(db_url, "SELECT count(*) FROM frames WHERE status = 'queued'")[0]
    n_det = _scalars(db_url, "SELECT count(*) FROM detections")[0]
    assert left == 0 and n_det == N_FRAMES
    drift = {m["kind"]: m for m in ep["metrics"]}["fixed_tag_drift_mm"]
    assert drift["n_samples"] == N_FRAMES and np.isfinite(drift["value"])
