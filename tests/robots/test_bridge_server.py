"""The real robot bridge (``calwatch sim robot-bridge``) in a subprocess, over a real socket."""

from __future__ import annotations

import contextlib
import socket
import subprocess
import sys
import tempfile
import time
from collections.abc import Iterator
from pathlib import Path

import httpx
import numpy as np
import pytest

from service.errors import RobotFault, RobotRejected, RobotTimeout
from service.geometry import quat_xyzw_from_T
from service.robots import DEFAULT_HOME_T_BASE_EE, HttpRobot

ROOT = Path(__file__).resolve().parents[2]
HOME = DEFAULT_HOME_T_BASE_EE
READY_TIMEOUT_S = 20.0


def free_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def target(dx_m: float = 0.0, dy_m: float = 0.0) -> np.ndarray:
    T = HOME.copy()
    T[:3, 3] += [dx_m, dy_m, 0.0]
    return T


@pytest.fixture(scope="module")
def bridge() -> Iterator[str]:
    """A bridge whose 2nd move fails (the CLI flag), 20x faster than real time, 1.2 m reach."""
    port = free_port()
    with tempfile.TemporaryFile() as err:
        proc = subprocess.Popen(
            [sys.executable, "-m", "service.cli", "sim", "robot-bridge", "--port", str(port),
             "--fail-on-move", "2", "--time-scale", "20", "--max-reach", "1.2"],
            cwd=ROOT, stdout=subprocess.DEVNULL, stderr=err,
        )  # fmt: skip
        base = f"http://127.0.0.1:{port}"
        try:
            deadline = time.monotonic() + READY_TIMEOUT_S
            while True:
                try:
                    httpx.get(base + "/state", timeout=1.0).raise_for_status()
                    break
                except httpx.TransportError:
                    pass
                # Wait a little for readiness, noticing at once if the server died.
                with contextlib.suppress(subprocess.TimeoutExpired):
                    proc.wait(timeout=0.05)
                if proc.returncode is not None or time.monotonic() > deadline:
                    err.seek(0)
                    pytest.fail(f"robot bridge did not start: {err.read().decode()[-2000:]}")
            yield base
        finally:
            proc.terminate()
            try:
                proc.wait(timeout=5)
            except subprocess.TimeoutExpired:
                proc.kill()
                proc.wait()


def stops(base: str) -> int:
    return int(httpx.get(base + "/sim/log").json()["stops"])


def test_state_move_stop_over_a_real_socket(bridge: str) -> None:
    with HttpRobot(bridge, move_timeout_s=10.0) as robot:
        before = robot.state()
        assert before.moving is False
        np.testing.assert_allclose(before.T_base_ee, HOME, atol=1e-12)
        # Move 1: 0.1 m takes 0.89 s of robot time (triangular profile at 0.5 m/s^2).
        done = robot.move(target(dx_m=0.1))
        assert done.moving is False
        np.testing.assert_allclose(done.T_base_ee, target(dx_m=0.1), atol=1e-12)
        assert done.timestamp_s - before.timestamp_s >= 2 * np.sqrt(0.1 / 0.5) - 1e-6
        n_stops = stops(bridge)
        robot.stop()
        assert stops(bridge) == n_stops + 1


def test_injected_faults_fail_the_move_and_stop_is_sent(bridge: str) -> None:
    with HttpRobot(bridge, move_timeout_s=0.5) as robot:
        robot.state()
        moves = httpx.get(bridge + "/sim/log").json()["moves_requested"]
        if moves < 2:  # the CLI's --fail-on-move 2 has not fired yet (test run alone)
            for _ in range(1 - moves):
                robot.move(target(dy_m=0.01))
            n = stops(bridge)
            with pytest.raises(RobotFault, match="HTTP 500: simulated robot fault on move 2"):
                robot.move(target(dy_m=0.02))
            assert stops(bridge) == n + 1
        # Through the fault endpoint: the next move fails with 500 ...
        httpx.post(bridge + "/sim/faults", json={"next_move": "fail"}).raise_for_status()
        n = stops(bridge)
        with pytest.raises(RobotFault, match="HTTP 500") as info:
            robot.move(target(dy_m=0.03))
        assert info.value.details["stop_sent"] is True
        assert stops(bridge) == n + 1
        # ... or hangs past the client's time-out; the stop releases the arm where it was.
        httpx.post(bridge + "/sim/faults", json={"next_move": "hang"}).raise_for_status()
        before = robot.state()
        with pytest.raises(RobotTimeout, match=r"did not answer POST /move within 0\.5 s"):
            robot.move(target(dy_m=0.04))
        assert stops(bridge) == n + 2
        after = robot.state()
        assert after.moving is False
        np.testing.assert_allclose(after.T_base_ee, before.T_base_ee, atol=1e-12)


def test_an_unreachable_pose_is_a_4xx_and_stop_is_sent(bridge: str) -> None:
    with HttpRobot(bridge, move_timeout_s=5.0) as robot:
        n = stops(bridge)
        with pytest.raises(RobotRejected, match=r"HTTP 422: move .* beyond its reach of 1\.200 m"):
            robot.move(target(dx_m=1.0))
        assert stops(bridge) == n + 1


def test_the_bridge_speaks_the_contract_and_refuses_bad_input(bridge: str) -> None:
    t, q = quat_xyzw_from_T(target(dx_m=-0.05))
    pose = {"translation": t.tolist(), "quaternion_xyzw": q.tolist()}
    body = httpx.post(bridge + "/move", json={"T_base_ee": pose}, timeout=10).json()
    assert set(body) == {"timestamp", "T_base_ee", "moving"}
    assert set(body["T_base_ee"]) == {"matrix", "translation", "quaternion_xyzw"}
    np.testing.assert_allclose(body["T_base_ee"]["matrix"], target(dx_m=-0.05), atol=1e-12)
    bad = np.eye(4)
    bad[0, 1] = 0.1
    for payload, code, words in [
        ({"T_base_ee": {"matrix": bad.tolist()}}, "invalid_pose", "not orthonormal"),
        (
            {"T_base_ee": {"translation": [0, 0, 0], "quaternion_xyzw": [0, 0, 0.5, 0.5]}},
            "invalid_pose",
            "unit norm",
        ),
        ({"pose": {}}, "bad_input", "T_base_ee"),
    ]:
        r = httpx.post(bridge + "/move", json=payload)
        assert r.status_code == 422
        assert r.json()["error"]["code"] == code
        assert words in r.json()["error"]["message"]
    r = httpx.post(bridge + "/move", content=b"{not json")
    assert r.status_code == 422 and "must be JSON" in r.json()["error"]["message"]


def test_cli_refuses_a_port_in_use() -> None:
    from typer.testing import CliRunner

    from service.cli import _register, app

    _register()
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        s.listen(1)
        port = s.getsockname()[1]
        result = CliRunner().invoke(app, ["sim", "robot-bridge", "--port", str(port)])
    assert result.exit_code == 2
    assert f"cannot listen on 127.0.0.1:{port}" in result.output
    assert result.exception is None or isinstance(result.exception, SystemExit)
