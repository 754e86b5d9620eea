"""PostgreSQL restarted while a recalibration run moves the robot.

A real ``calwatch serve`` (the example rig, its robot the simulated HTTP bridge
``calwatch sim robot-bridge``) on a private PostgreSQL server (``private_pg.py``) starts a
manual run. While the run is ``moving`` or ``capturing``, the server is stopped and started
again on the same port. What the service does:

- the run ends in a final state (``succeeded``, ``failed`` or ``interrupted``) by itself, with
  no restart of the daemon, and its ``error`` says why when it is not ``succeeded``;
- the active calibration is the one from before, unless the run succeeded and activated its
  result (``result_version``): never anything else; exactly one version is active, and a run
  that did not succeed left no new version;
- a stop was sent to the robot when the run did not succeed;
- the daemon answers 200 again by itself, a new run can start, and no request got a 500.
"""

from __future__ import annotations

import subprocess
import threading
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import httpx
import pytest
import rel_helpers as rh
import yaml
from private_pg import PrivatePostgres
from sqlalchemy import create_engine, text

from service.config import load_settings, nominal_cameras

EXAMPLE = rh.ROOT / "config" / "example.yaml"
OUTAGE_S = 3.0
FINAL = ("succeeded", "failed", "interrupted")


@pytest.fixture
def bridge(tmp_path: Path) -> Iterator[str]:
    port = rh.free_port()
    base = f"http://127.0.0.1:{port}"
    log = (tmp_path / "bridge.log").open("ab")
    proc = subprocess.Popen(
        [str(rh.CALWATCH), "sim", "robot-bridge", "--port", str(port)],
        stdout=log,
        stderr=subprocess.STDOUT,
    )
    try:

        def up() -> bool:
            assert proc.poll() is None, (tmp_path / "bridge.log").read_text()[-2000:]
            try:
                return httpx.get(base + "/state", timeout=1).status_code == 200
            except httpx.HTTPError:
                return False

        rh.wait_for(up, 60.0, "the robot bridge")
        yield base
    finally:
        proc.terminate()
        try:
            proc.wait(10)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait(10)
        log.close()


def _config(tmp_path: Path, db_url: str, bridge: str) -> Path:
    doc: dict[str, Any] = yaml.safe_load(EXAMPLE.read_text())
    doc["database_url"] = db_url
    doc["spool_dir"] = str(tmp_path / "spool")
    rig = doc["rigs"][0]
    rig["robot"] = {"adapter": "http", "base_url": bridge, "timeout_s": 60}
    rig["recalibration"].update({"auto_on_drift": False, "schedule_cron": None})
    return rh.write_config(tmp_path / "calwatch.yaml", doc)


def _stops(bridge: str) -> int:
    return int(httpx.get(bridge + "/sim/log").json()["stops"])


@pytest.mark.slow
@pytest.mark.timeout(240)
def test_postgresql_restarted_mid_run_ends_the_run_and_keeps_the_active_version(
    private_pg: PrivatePostgres, bridge: str, tmp_path: Path
) -> None:
    cfg = _config(tmp_path, private_pg.url, bridge)
    rig = load_settings(EXAMPLE, {}).rigs[0]
    cams = [c.to_json() for c in nominal_cameras(rig)]
    server = rh.Server(cfg, tmp_path / "serve.log")
    try:
        r = server.request(
            "POST", "/v1/rigs/arm-1/calibrations?activate=true", "admin", json={"cameras": cams}
        )
        assert r.status_code == 201, r.text
        before = r.json()["id"]
        stops0 = _stops(bridge)
        r = server.request("POST", "/v1/rigs/arm-1/recalibrations", "admin", json={"reason": "pg"})
        assert r.status_code == 202, r.text
        run_id = r.json()["run_id"]

        def run() -> dict[str, Any]:
            resp = server.request("GET", f"/v1/rigs/arm-1/recalibrations/{run_id}", "read")
            return dict(resp.json()) if resp.status_code == 200 else {"state": None}

        rh.wait_for(lambda: run()["state"] in ("moving", "capturing"), 30.0, "the run to move")
        private_pg.stop("fast")
        down = server.request("GET", f"/v1/rigs/arm-1/recalibrations/{run_id}", "read")
        assert down.status_code == 503 and down.json()["error"]["code"] == "unavailable"
        threading.Event().wait(OUTAGE_S)  # the run meets the outage
        private_pg.start()
        rh.wait_for(
            lambda: server.request("GET", "/v1/status", "read").status_code == 200,
            30.0,
            "the daemon to answer again",
        )
        rh.wait_for(lambda: run()["state"] in FINAL, 150.0, "the run to end by itself")
        done = run()
        active = server.request("GET", "/v1/rigs/arm-1/calibrations/active", "read").json()["id"]
        if done["state"] == "succeeded":
            assert active in (before, done["result_version"]), (active, done)
        else:
            assert done["error"] and done["error"].get("code"), done
            assert active == before, (active, done)
            assert _stops(bridge) > stops0
        # a new run can start once this one has ended
        r = server.request("POST", "/v1/rigs/arm-1/recalibrations", "admin", json={"reason": "2"})
        assert r.status_code == 202, r.text
    finally:
        server.stop()
    eng = create_engine(private_pg.url)
    try:
        with eng.connect() as c:
            versions = dict(c.execute(text("SELECT id, status FROM calibration_versions")).all())
    finally:
        eng.dispose()
    assert [v for v, st in versions.items() if st == "active"] == [active], versions
    if done["state"] != "succeeded":
        assert list(versions) == [before], versions  # no candidate half made by the run
    log = server.tail(1_000_000)
    assert "500 Internal Server Error" not in log, log[-3000:]
    print("run ended", done["state"], done.get("error"))
