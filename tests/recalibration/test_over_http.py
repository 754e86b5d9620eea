"""Runs over the real HTTP robot bridge (``calwatch sim robot-bridge`` in a subprocess), and a
``kill -9`` of a real ``calwatch serve`` mid-run. Waiting on real processes is bounded polling
on the wall clock (there is no clock to inject into another process)."""

from __future__ import annotations

import os
import signal
import socket
import subprocess
import sys
import time
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any

import httpx
import pytest
import yaml
from recal_helpers import EXAMPLE, ROOT, example_rig, seed

from service.config import Settings, nominal_cameras
from service.recalibration.collector import FrameCollectors
from service.recalibration.manager import Recalibrations
from service.robots import HttpRobot
from service.storage import Database

CALWATCH = Path(sys.executable).parent / "calwatch"
READY_S = 60.0


def _port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


@contextmanager
def _process(args: list[str], ready_url: str, log: Path) -> Iterator[subprocess.Popen[bytes]]:
    with log.open("ab") as out:
        proc = subprocess.Popen(args, stdout=out, stderr=subprocess.STDOUT, cwd=ROOT)
    try:
        deadline = time.monotonic() + READY_S
        while True:
            try:
                if httpx.get(ready_url, timeout=1).status_code == 200:
                    break
            except httpx.HTTPError:
                pass
            assert proc.poll() is None, log.read_text()[-3000:]
            assert time.monotonic() < deadline, f"{args[1]} did not become ready"
            time.sleep(0.05)
        yield proc
    finally:
        if proc.poll() is None:
            proc.terminate()
            try:
                proc.wait(10)
            except subprocess.TimeoutExpired:
                proc.kill()
                proc.wait()


@pytest.fixture(scope="module")
def bridge(tmp_path_factory: pytest.TempPathFactory) -> Iterator[str]:
    port = _port()
    base = f"http://127.0.0.1:{port}"
    args = [str(CALWATCH), "sim", "robot-bridge", "--port", str(port)]
    with _process(args, base + "/state", tmp_path_factory.mktemp("bridge") / "bridge.log"):
        yield base


def _stops(base: str) -> int:
    return int(httpx.get(base + "/sim/log").json()["stops"])


def _manager(db: Database, robot: HttpRobot) -> Recalibrations:
    rig = example_rig()
    seed(db, rig)
    with db.write() as uow:
        v = uow.calibrations.create(rig.id, cameras=nominal_cameras(rig))
        uow.calibrations.activate(rig.id, v.id)
    return Recalibrations(
        db=db,
        settings=Settings(rigs=[rig]),
        collectors=FrameCollectors(),
        robots={rig.id: robot},
        spawn=lambda work: work(),
    )


@pytest.mark.parametrize("fault", ["fail", "hang"])
def test_a_bridge_error_or_time_out_fails_the_run_and_sends_stop(
    sqlite_db: Database, bridge: str, fault: str
) -> None:
    with HttpRobot(bridge, move_timeout_s=1.5) as robot:
        mgr = _manager(sqlite_db, robot)
        with sqlite_db.read() as uow:
            before = uow.calibrations.active("arm-1")
        httpx.post(bridge + "/sim/faults", json={"next_move": fault}).raise_for_status()
        stops = _stops(bridge)
        run = mgr.start("arm-1", reason=f"bridge {fault}")
    with sqlite_db.read() as uow:
        done = uow.recalibrations.get("arm-1", run.id)
        after = uow.calibrations.active("arm-1")
    assert done.state == "failed" and done.error is not None
    assert done.error["code"] == {"fail": "robot_fault", "hang": "robot_timeout"}[fault]
    assert _stops(bridge) > stops  # the adapter's stop and the run's
    assert before is not None and after is not None and after.id == before.id


def _config(tmp_path: Path, bridge: str) -> Path:
    doc: dict[str, Any] = yaml.safe_load(EXAMPLE.read_text())
    doc["database_url"] = f"sqlite:///{tmp_path}/calwatch.db"
    doc["spool_dir"] = str(tmp_path / "spool")
    rig = doc["rigs"][0]
    rig["robot"] = {"adapter": "http", "base_url": bridge, "timeout_s": 60}
    rig["recalibration"].update({"auto_on_drift": False, "schedule_cron": None})
    path = tmp_path / "calwatch.yaml"
    path.write_text(yaml.safe_dump(doc))
    return path


ADMIN = {"Authorization": "Bearer dev-admin-token"}


def test_kill_9_mid_run_leaves_it_interrupted_with_stop_sent(tmp_path: Path, bridge: str) -> None:
    config = _config(tmp_path, bridge)
    port = _port()
    base = f"http://127.0.0.1:{port}"
    serve = [str(CALWATCH), "serve", "--config", str(config), "--port", str(port)]
    cams = [c.to_json() for c in nominal_cameras(example_rig())]
    log = tmp_path / "server.log"
    with _process(serve, base + "/readyz", log) as proc, httpx.Client(base_url=base + "/v1") as c:
        r = c.post("/rigs/arm-1/calibrations?activate=true", json={"cameras": cams}, headers=ADMIN)
        assert r.status_code == 201, r.text
        active = r.json()["id"]
        r = c.post("/rigs/arm-1/recalibrations", json={"reason": "kill test"}, headers=ADMIN)
        assert r.status_code == 202, r.text
        run_id = r.json()["run_id"]
        assert c.post("/rigs/arm-1/recalibrations", json={}, headers=ADMIN).status_code == 409
        deadline = time.monotonic() + 30
        while c.get(f"/rigs/arm-1/recalibrations/{run_id}", headers=ADMIN).json()["state"] not in (
            "moving",
            "capturing",
        ):
            assert time.monotonic() < deadline
            time.sleep(0.02)
        os.kill(proc.pid, signal.SIGKILL)
        proc.wait(10)
    stops = _stops(bridge)
    with _process(serve, base + "/readyz", log), httpx.Client(base_url=base + "/v1") as c:
        run = c.get(f"/rigs/arm-1/recalibrations/{run_id}", headers=ADMIN).json()
        assert run["state"] == "interrupted", run
        assert run["error"]["code"] == "interrupted" and run["error"]["stop_sent"] is True
        assert _stops(bridge) == stops + 1
        assert c.get("/rigs/arm-1/calibrations/active", headers=ADMIN).json()["id"] == active
        # a new run can start: through the CLI, which follows it to its end. No capture worker
        # sends frames here, so it fails naming the silent cameras (exit 1).
        cli = subprocess.run(
            [str(CALWATCH), "recalibrate", "--config", str(config), "--rig", "arm-1", "--watch",
             "--url", base],
            env={**os.environ, "CALWATCH_TOKEN": "dev-admin-token"},
            capture_output=True, text=True, timeout=120, cwd=ROOT,
        )  # fmt: skip
        assert cli.returncode == 1, cli.stdout + cli.stderr
        assert "failed" in cli.stdout and "wrist" in cli.stdout, cli.stdout
        runs = c.get("/rigs/arm-1/recalibrations", headers=ADMIN).json()["recalibrations"]
        assert [r["state"] for r in runs] == ["failed", "interrupted"]
        assert runs[0]["error"]["code"] == "camera_silent"
        assert c.get("/rigs/arm-1/calibrations/active", headers=ADMIN).json()["id"] == active


def test_the_cli_refuses_a_rig_the_config_does_not_have(tmp_path: Path) -> None:
    cli = subprocess.run(
        [str(CALWATCH), "recalibrate", "--config", str(EXAMPLE), "--rig", "arm-9"],
        env={**os.environ, "CALWATCH_TOKEN": "x"},
        capture_output=True, text=True, timeout=60, cwd=ROOT,
    )  # fmt: skip
    assert cli.returncode == 2
    assert "arm-9" in cli.stderr + cli.stdout and "arm-1" in cli.stderr + cli.stdout
