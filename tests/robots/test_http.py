"""The http robot adapter against a mock bridge: the contract and every failure sends stop."""

from __future__ import annotations

import json
from collections.abc import Callable
from typing import Any

import httpx
import numpy as np
import pytest

from service.errors import (
    InvalidPose,
    RobotBadResponse,
    RobotError,
    RobotFault,
    RobotRejected,
    RobotTimeout,
    RobotUnreachable,
)
from service.geometry import quat_xyzw_from_T
from service.robots import DEFAULT_HOME_T_BASE_EE, HttpRobot, RobotAdapter

BASE = "http://bridge.test:9100"
HOME = DEFAULT_HOME_T_BASE_EE
TARGET = HOME.copy()
TARGET[:3, 3] += [0.1, -0.05, 0.02]

Handler = Callable[[httpx.Request], httpx.Response]


def state_body(T: np.ndarray, *, t: float = 12.5, moving: bool = False) -> dict[str, Any]:
    return {"timestamp": t, "T_base_ee": {"matrix": T.tolist()}, "moving": moving}


class MockBridge:
    """Records every request; answers /stop with 200 and the rest with ``on_call``."""

    def __init__(self, on_call: Handler, *, stop_fails: bool = False) -> None:
        self.on_call = on_call
        self.stop_fails = stop_fails
        self.calls: list[str] = []
        self.requests: list[httpx.Request] = []

    def __call__(self, request: httpx.Request) -> httpx.Response:
        self.calls.append(f"{request.method} {request.url.path}")
        self.requests.append(request)
        if request.url.path == "/arm/stop":
            if self.stop_fails:
                raise httpx.ConnectError("connection refused", request=request)
            return httpx.Response(200, json={"stopped": True})
        return self.on_call(request)

    def robot(self, **kwargs: Any) -> HttpRobot:
        return HttpRobot(BASE + "/arm/", transport=httpx.MockTransport(self), **kwargs)


def test_state_parses_the_matrix_form() -> None:
    bridge = MockBridge(lambda r: httpx.Response(200, json=state_body(HOME, moving=True)))
    robot: RobotAdapter = bridge.robot()
    state = robot.state()
    assert bridge.calls == ["GET /arm/state"]
    assert state.timestamp_s == 12.5 and state.moving is True
    np.testing.assert_allclose(state.T_base_ee, HOME)


def test_state_accepts_the_quaternion_form() -> None:
    t, q = quat_xyzw_from_T(TARGET)
    body = {
        "timestamp": 3,
        "moving": False,
        "T_base_ee": {"translation": t.tolist(), "quaternion_xyzw": q.tolist()},
    }
    state = MockBridge(lambda r: httpx.Response(200, json=body)).robot().state()
    np.testing.assert_allclose(state.T_base_ee, TARGET, atol=1e-12)


def test_move_posts_the_matrix_and_uses_the_move_timeout() -> None:
    def on_move(request: httpx.Request) -> httpx.Response:
        body = json.loads(request.content)
        return httpx.Response(200, json=state_body(np.asarray(body["T_base_ee"]["matrix"])))

    bridge = MockBridge(on_move)
    state = bridge.robot(move_timeout_s=45.0, connect_timeout_s=1.5).move(TARGET)
    assert bridge.calls == ["POST /arm/move"]
    sent = json.loads(bridge.requests[0].content)
    np.testing.assert_array_equal(sent["T_base_ee"]["matrix"], TARGET)
    timeout = bridge.requests[0].extensions["timeout"]
    assert timeout["read"] == 45.0 and timeout["connect"] == 1.5
    np.testing.assert_allclose(state.T_base_ee, TARGET)
    assert state.moving is False


def raise_(exc: type[httpx.TransportError]) -> Handler:
    def handler(request: httpx.Request) -> httpx.Response:
        raise exc("boom", request=request)

    return handler


def error_json(status: int, code: str, message: str) -> Handler:
    return lambda r: httpx.Response(status, json={"error": {"code": code, "message": message}})


FAILURES: list[tuple[str, Handler, type[RobotError], str]] = [
    ("timeout", raise_(httpx.ReadTimeout), RobotTimeout, "did not answer POST /move within 2 s"),
    ("connect", raise_(httpx.ConnectError), RobotUnreachable, "cannot reach the robot bridge"),
    (
        "4xx",
        error_json(422, "pose_unreachable", "beyond its reach"),
        RobotRejected,
        "refused POST /move with HTTP 422: beyond its reach (pose_unreachable)",
    ),
    (
        "5xx",
        error_json(500, "robot_fault", "servo fault"),
        RobotFault,
        "failed POST /move with HTTP 500: servo fault (robot_fault)",
    ),
    (
        "5xx-text",
        lambda r: httpx.Response(502, text="Bad Gateway"),
        RobotFault,
        "HTTP 502: Bad Gateway",
    ),
    (
        "bad-json",
        lambda r: httpx.Response(200, text="<html>ok</html>"),
        RobotBadResponse,
        "a body that is not JSON",
    ),
    (
        "not-object",
        lambda r: httpx.Response(200, json=[1, 2]),
        RobotBadResponse,
        "list, not an object",
    ),
    (
        "missing",
        lambda r: httpx.Response(200, json={"timestamp": 1.0}),
        RobotBadResponse,
        "a state without T_base_ee, moving",
    ),
    (
        "timestamp",
        lambda r: httpx.Response(200, json={**state_body(TARGET), "timestamp": "now"}),
        RobotBadResponse,
        "timestamp 'now'",
    ),
    (
        "moving",
        lambda r: httpx.Response(200, json={**state_body(TARGET), "moving": "no"}),
        RobotBadResponse,
        "moving 'no'",
    ),
    (
        "still-moving",
        lambda r: httpx.Response(200, json=state_body(TARGET, moving=True)),
        RobotBadResponse,
        "while the robot is still moving",
    ),
    (
        "not-orthonormal",
        lambda r: httpx.Response(200, json=state_body(np.diag([1.0, 1.0, 1.01, 1.0]))),
        RobotBadResponse,
        "an invalid pose: T_base_ee: the rotation part is not orthonormal",
    ),
    (
        "bottom-row",
        lambda r: httpx.Response(200, json=state_body(np.vstack([np.eye(4)[:3], [0, 0, 1, 1]]))),
        RobotBadResponse,
        "bottom row must be",
    ),
    (
        "quaternion-norm",
        lambda r: httpx.Response(
            200,
            json={
                "timestamp": 1.0,
                "moving": False,
                "T_base_ee": {"translation": [0, 0, 0], "quaternion_xyzw": [0, 0, 0, 2]},
            },
        ),
        RobotBadResponse,
        "unit norm",
    ),
    (
        "pose-shape",
        lambda r: httpx.Response(
            200, json={"timestamp": 1.0, "moving": False, "T_base_ee": {"matrix": [[1, 0], [0, 1]]}}
        ),
        RobotBadResponse,
        "4x4",
    ),
]


@pytest.mark.parametrize(
    ("name", "handler", "error", "message"), FAILURES, ids=[f[0] for f in FAILURES]
)
def test_every_move_failure_raises_and_sends_stop(
    name: str, handler: Handler, error: type[RobotError], message: str
) -> None:
    bridge = MockBridge(handler)
    with pytest.raises(error) as info:
        bridge.robot(move_timeout_s=2.0).move(TARGET)
    assert bridge.calls == ["POST /arm/move", "POST /arm/stop"]
    assert message in info.value.message
    assert info.value.message.endswith("; stop was sent")
    assert info.value.details["stop_sent"] is True
    assert type(info.value) is error


def test_a_state_failure_also_sends_stop() -> None:
    bridge = MockBridge(error_json(503, "unavailable", "e-stop pressed"))
    with pytest.raises(RobotFault, match="failed GET /state with HTTP 503: e-stop pressed"):
        bridge.robot().state()
    assert bridge.calls == ["GET /arm/state", "POST /arm/stop"]


def test_when_stop_fails_too_the_error_says_so() -> None:
    bridge = MockBridge(raise_(httpx.ReadTimeout), stop_fails=True)
    with pytest.raises(RobotTimeout) as info:
        bridge.robot().move(TARGET)
    assert bridge.calls == ["POST /arm/move", "POST /arm/stop"]
    assert info.value.details["stop_sent"] is False
    assert "sending stop also failed: cannot reach the robot bridge" in info.value.message


def test_stop_posts_and_raises_on_failure() -> None:
    bridge = MockBridge(error_json(500, "x", "y"))
    bridge.robot().stop()
    assert bridge.calls == ["POST /arm/stop"]
    bridge.stop_fails = True
    with pytest.raises(RobotUnreachable, match="POST /stop"):
        bridge.robot().stop()


def test_an_invalid_target_is_refused_before_anything_is_sent() -> None:
    bridge = MockBridge(lambda r: httpx.Response(200, json=state_body(HOME)))
    bad = TARGET.copy()
    bad[2, 3] = float("nan")
    with pytest.raises(InvalidPose, match="finite"):
        bridge.robot().move(bad)
    assert bridge.calls == []


def test_a_given_client_is_used_and_left_open() -> None:
    bridge = MockBridge(lambda r: httpx.Response(200, json=state_body(HOME)))
    client = httpx.Client(transport=httpx.MockTransport(bridge))
    with HttpRobot(BASE + "/arm", client=client) as robot:
        robot.state()
    assert not client.is_closed
    client.close()
    with pytest.raises(ValueError, match="move_timeout_s"):
        HttpRobot(BASE, move_timeout_s=0.0)
