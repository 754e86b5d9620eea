"""Real ``calwatch serve`` processes, fleet configurations and rendered frames.

Used by the reliability tests and by ``bench/bench_fleet.py`` / ``bench/bench_memory.py``.
A fleet is ``n_rigs`` copies of the small ingest rig of ``tests/daemon/ingest_rig.py`` (640x480,
four 60 mm tags): cameras ``fixed-a`` and ``fixed-b`` (fixed) and ``wrist`` (on the ee).
Tokens are config/example.yaml's development tokens.
"""

from __future__ import annotations

import functools
import json
import os
import signal
import socket
import subprocess
import sys
import threading
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import cv2
import httpx
import numpy as np
import yaml
from sqlalchemy import create_engine, text

ROOT = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(ROOT / "tests" / "daemon"))

import ingest_rig  # noqa: E402

from service.sim import render_frame  # noqa: E402

CALWATCH = Path(sys.executable).with_name("calwatch")
TOKENS = ingest_rig.TOKENS
T0 = ingest_rig.TIME_BASE_S
CAMERAS = (("fixed-a", "fixed"), ("fixed-b", "fixed"), ("wrist", "wrist"))
PG_ADMIN_URL = os.environ.get(
    "CALWATCH_TEST_PG", "postgresql+psycopg://postgres@127.0.0.1:5432/test"
)


def auth(role: str) -> dict[str, str]:
    return {"Authorization": f"Bearer {TOKENS[role]}"}


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def rig_ids(n_rigs: int) -> list[str]:
    return [f"rig-{i:02d}" for i in range(1, n_rigs + 1)]


def fleet_config(
    db_url: str,
    spool_dir: Path,
    *,
    n_rigs: int = 1,
    sample_hz: float = 5.0,
    ingest: dict[str, Any] | None = None,
    extra: dict[str, Any] | None = None,
) -> dict[str, Any]:
    """A configuration document: ``n_rigs`` rigs of three 640x480 cameras each."""
    example = yaml.safe_load((ROOT / "config" / "example.yaml").read_text())
    rigs = [
        {
            "id": rig,
            "robot": {"adapter": "none"},
            "cameras": [
                {"id": cam, "role": role, "width": ingest_rig.WIDTH, "height": ingest_rig.HEIGHT}
                for cam, role in CAMERAS
            ],
            "fixed_tags": {
                "family": "tag36h11",
                "size": ingest_rig.TAG_SIZE_M,
                "ids": list(ingest_rig.TAG_IDS),
            },
            "monitoring": {"sample_hz": sample_hz, "stale_after_s": 30},
        }
        for rig in rig_ids(n_rigs)
    ]
    doc: dict[str, Any] = {
        "database_url": db_url,
        "spool_dir": str(spool_dir),
        "rigs": rigs,
        "auth": example["auth"],
        "ingest": {"min_free_bytes": 0, **(ingest or {})},
    }
    doc.update(extra or {})
    return doc


def write_config(path: Path, doc: dict[str, Any]) -> Path:
    path.write_text(yaml.safe_dump(doc))
    return path


def calibration_body() -> dict[str, Any]:
    """Nominal calibration of the three cameras (the scene's models and mounts)."""
    sc = {c.camera_id: c for c in ingest_rig.scene().cameras}
    cams = [
        ingest_rig.camera_json(sc["fixed" if role == "fixed" else "wrist"], cam)
        for cam, role in CAMERAS
    ]
    return {"cameras": cams}


@functools.cache
def rendered_pngs(n: int = 4, seed: int = 0) -> dict[str, list[bytes]]:
    """``n`` PNG frames per scene camera (``fixed``, ``wrist``), along the ee motion (cached:
    do not mutate the lists)."""
    sc = ingest_rig.scene()
    out: dict[str, list[bytes]] = {"fixed": [], "wrist": []}
    for k in range(n):
        t = 0.2 * k
        for cam in out:
            img = render_frame(sc, cam, ingest_rig.ee_pose(t), t, np.random.default_rng(seed + k))
            ok, buf = cv2.imencode(".png", img)
            assert ok
            out[cam].append(bytes(buf.tobytes()))
    return out


def frame_files(meta: dict[str, Any], png: bytes) -> dict[str, Any]:
    return {
        "meta": (None, json.dumps(meta).encode(), "application/json"),
        "image": ("frame.png", png, "image/png"),
    }


class Server:
    """``calwatch serve --config CONFIG`` in a subprocess, up once ``/healthz`` answers."""

    def __init__(
        self,
        config: Path,
        log: Path,
        *,
        startup_timeout_s: float = 90.0,
        command: list[str] | None = None,
    ) -> None:
        """``command``: another daemon command line, which takes ``--port P`` at its end."""
        self.port = free_port()
        self.url = f"http://127.0.0.1:{self.port}"
        self.log_path = log
        self._log = log.open("ab")
        argv = command or [str(CALWATCH), "serve", "--config", str(config)]
        self.proc = subprocess.Popen(
            [*argv, "--port", str(self.port)],
            stdout=self._log,
            stderr=subprocess.STDOUT,
        )
        self.client = httpx.Client(base_url=self.url, timeout=30.0, trust_env=False)
        deadline = time.monotonic() + startup_timeout_s
        while True:
            if self.proc.poll() is not None:
                raise RuntimeError(f"calwatch serve exited: {self.tail()}")
            try:
                if self.client.get("/healthz", timeout=1.0).status_code == 200:
                    return
            except httpx.HTTPError:
                pass
            if time.monotonic() > deadline:
                self.stop()
                raise RuntimeError(f"calwatch serve did not come up: {self.tail()}")
            threading.Event().wait(0.1)

    def tail(self, n: int = 3000) -> str:
        if not self._log.closed:
            self._log.flush()
        return self.log_path.read_text(errors="replace")[-n:]

    def request(self, method: str, path: str, role: str, **kw: Any) -> httpx.Response:
        return self.client.request(method, path, headers=auth(role), **kw)

    def kill9(self) -> None:
        os.kill(self.proc.pid, signal.SIGKILL)
        self.proc.wait(timeout=30)
        self.client.close()
        self._log.close()

    def stop(self) -> None:
        if self.proc.poll() is None:
            self.proc.terminate()
            try:
                self.proc.wait(timeout=30)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait(timeout=10)
        self.client.close()
        if not self._log.closed:
            self._log.close()


def wait_for(predicate: Callable[[], bool], timeout_s: float, what: str) -> None:
    """Poll ``predicate`` (a real server's state) until true; fail after ``timeout_s``."""
    deadline = time.monotonic() + timeout_s
    while not predicate():
        if time.monotonic() > deadline:
            raise AssertionError(f"timed out after {timeout_s} s waiting for {what}")
        threading.Event().wait(0.1)


def with_retry(
    send: Callable[[], httpx.Response], *, max_wait_s: float = 60.0
) -> tuple[httpx.Response, int]:
    """``send()`` again while it answers 429 (after its Retry-After); (final answer, retries)."""
    deadline = time.monotonic() + max_wait_s
    retries = 0
    while True:
        r = send()
        if r.status_code != 429 or time.monotonic() > deadline:
            return r, retries
        retries += 1
        threading.Event().wait(min(float(r.headers.get("retry-after", "1")), 2.0))


def post_frame(server: Server, meta: dict[str, Any], png: bytes) -> httpx.Response:
    """POST one frame to rig-01 (``with_retry``: again while it answers 429); the final answer."""
    r, _ = with_retry(
        lambda: server.request(
            "POST", "/v1/rigs/rig-01/frames", "ingest", files=frame_files(meta, png)
        )
    )
    return r


def activate_calibration(server: Server) -> None:
    """Store ``calibration_body()`` on rig-01 and make it the active calibration."""
    r = server.request(
        "POST", "/v1/rigs/rig-01/calibrations?activate=true", "admin", json=calibration_body()
    )
    assert r.status_code == 201, r.text


def start_episode(server: Server, episode_id: str, started_at: float = T0) -> None:
    """Activate ``calibration_body()`` on rig-01 and open episode ``episode_id`` there."""
    activate_calibration(server)
    r = server.request(
        "POST",
        "/v1/rigs/rig-01/episodes",
        "ingest",
        json={"episode_id": episode_id, "started_at": started_at},
    )
    assert r.status_code == 201, r.text


def rows(db_url: str, sql: str) -> list[tuple[Any, ...]]:
    """The rows ``sql`` selects from the database at ``db_url``, as tuples."""
    eng = create_engine(db_url)
    try:
        with eng.connect() as c:
            return [tuple(r) for r in c.execute(text(sql)).all()]
    finally:
        eng.dispose()


def pg_available() -> bool:
    try:
        import psycopg

        with psycopg.connect(
            PG_ADMIN_URL.replace("postgresql+psycopg://", "postgresql://"), connect_timeout=2
        ):
            return True
    except Exception:
        return False


def create_pg_database(prefix: str = "calwatch_rel") -> str:
    """A new database on the main PostgreSQL server; its SQLAlchemy URL."""
    import uuid

    import psycopg

    name = f"{prefix}_{os.getpid()}_{uuid.uuid4().hex[:8]}"
    conninfo = PG_ADMIN_URL.replace("postgresql+psycopg://", "postgresql://")
    with psycopg.connect(conninfo, autocommit=True) as admin:
        admin.execute(f'CREATE DATABASE "{name}"')
    base, _, _ = PG_ADMIN_URL.rpartition("/")
    return f"{base}/{name}"


def drop_pg_database(url: str) -> None:
    import psycopg

    name = url.rpartition("/")[2].split("?")[0]
    conninfo = PG_ADMIN_URL.replace("postgresql+psycopg://", "postgresql://")
    with psycopg.connect(conninfo, autocommit=True) as admin:
        admin.execute(f'DROP DATABASE IF EXISTS "{name}" WITH (FORCE)')
