"""Safe robot end to end: a drift alert on the simulated wrist rig leaves the robot still until
``calwatch recalibrate --arm`` (the real CLI and client against a live server); then the waiting
run executes to a new version. ``--arm`` bad input exits 2 before anything is sent."""

from __future__ import annotations

from collections.abc import Iterator
from pathlib import Path

import pytest
from live import live_server
from recal_helpers import EXAMPLE
from recal_sim import manager, wrist_sim
from typer.testing import CliRunner

from service.alerts.rules import Alert, AlertKind, Severity
from service.api import create_app
from service.cli import _register
from service.cli import app as cli_app
from service.client import CalwatchClient
from service.config import load_settings
from service.storage import Database


@pytest.fixture
def cli(monkeypatch: pytest.MonkeyPatch) -> Iterator[CliRunner]:
    monkeypatch.setenv("CALWATCH_TOKEN", "dev-admin-token")
    _register()
    yield CliRunner()


def test_a_drift_run_moves_the_robot_only_after_the_cli_arms_the_rig(
    sqlite_db: Database, tmp_path: Path, cli: CliRunner
) -> None:
    db = sqlite_db
    sim = wrist_sim(n_poses=6, holdout=1)
    assert sim.rig.recalibration.require_armed and sim.rig.recalibration.auto_on_drift
    mgr = manager(db, sim)  # runs execute inline (in the arm request here)
    settings = load_settings(EXAMPLE, {}).model_copy(
        update={"rigs": [sim.rig], "spool_dir": str(tmp_path)}
    )
    app = create_app(settings=settings, db=db)
    app.state.recalibrations = mgr
    with db.write() as uow:
        uow.alerts.add(
            Alert(
                id="new", rig_id="arm-1", camera_id="wrist", kind=AlertKind.WRIST_KINEMATIC_DRIFT,
                severity=Severity.WARNING, summary="wrist drifted", started_at=db.clock(),
            )
        )  # fmt: skip
    [run] = mgr.poll()
    assert run.state == "waiting_for_arm"
    assert mgr.poll() == [] and sim.robot.moves_requested == 0
    with live_server(app) as url:
        args = ["recalibrate", "--config", str(EXAMPLE), "--rig", "arm-1", "--url", url]
        r = cli.invoke(cli_app, [*args, "--arm", "3600"])
        assert r.exit_code == 0, r.output
        assert "arm-1 armed for automatic runs until" in r.output
        with db.read() as uow:
            done = uow.recalibrations.get("arm-1", run.id)
        assert done.state == "succeeded", done.error
        assert done.result_version_id is not None
        assert sim.robot.moves_requested >= 6
        r = cli.invoke(cli_app, [*args, "--disarm"])
        assert r.exit_code == 0 and "arm-1 disarmed" in r.output, r.output
        assert mgr.arm_status("arm-1")["armed"] is False
        with CalwatchClient(url, "dev-read-token") as reader:
            state = reader.arm_state("arm-1")
        assert state["armed"] is False and state["held"] == "not_armed"
        assert state["waiting_run"] is None and state["require_armed"] is True
        for bad in (["--arm", "-5"], ["--arm", "nan"], ["--arm", "10", "--disarm"]):
            r = cli.invoke(cli_app, [*args, *bad])
            assert r.exit_code == 2, (bad, r.output)
