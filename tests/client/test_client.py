"""CalwatchClient against a mock daemon: requests as API.md says, errors from its error JSON."""

from __future__ import annotations

import json
import re
from collections.abc import Callable
from dataclasses import dataclass
from email.message import Message
from email.parser import BytesParser
from email.policy import HTTP
from typing import Any

import cv2
import httpx
import numpy as np
import pytest

from service.client import CalwatchClient, UnexpectedResponse
from service.errors import (
    BadInput,
    InvalidConfig,
    NotFound,
    QueueFull,
    RecordingBlocked,
    Unauthorized,
    Unavailable,
    UnsupportedMediaType,
)
from service.robots import DEFAULT_HOME_T_BASE_EE, RobotState

Handler = Callable[[httpx.Request], httpx.Response]


def png() -> bytes:
    gradient = np.tile(np.arange(64, dtype=np.uint8) * 4, (48, 1))  # (48, 64) gray
    ok, data = cv2.imencode(".png", gradient)
    assert ok
    return data.tobytes()


def jpeg() -> bytes:
    ok, data = cv2.imencode(".jpg", np.full((48, 64, 3), 128, np.uint8))
    assert ok
    return data.tobytes()


class MockDaemon:
    def __init__(self, handler: Handler) -> None:
        self.handler = handler
        self.requests: list[httpx.Request] = []

    def __call__(self, request: httpx.Request) -> httpx.Response:
        self.requests.append(request)
        return self.handler(request)

    def client(self, base: str = "http://calwatch.test:8000", **kwargs: Any) -> CalwatchClient:
        return CalwatchClient(base, "tok-123", transport=httpx.MockTransport(self), **kwargs)


def parts(request: httpx.Request) -> dict[str, Message]:
    head = f"Content-Type: {request.headers['content-type']}\r\n\r\n".encode()
    msg = BytesParser(policy=HTTP).parsebytes(head + request.content)
    return {p.get_param("name", header="content-disposition"): p for p in msg.iter_parts()}


def error(status: int, code: str, message: str, **details: Any) -> Handler:
    body = {"error": {"code": code, "message": message, "details": details}}
    return lambda r: httpx.Response(status, json=body)


@pytest.mark.parametrize(("image", "media_type"), [(png(), "image/png"), (jpeg(), "image/jpeg")])
def test_post_frame_sends_meta_and_image_parts(image: bytes, media_type: str) -> None:
    daemon = MockDaemon(lambda r: httpx.Response(202, json={"frame_id": "f-9", "status": "queued"}))
    ack = daemon.client().post_frame(
        "arm-1", "wrist", 1765000000.25, image, episode_id="ep-1", frame_id="f-9"
    )
    assert (ack.frame_id, ack.status) == ("f-9", "queued")
    request = daemon.requests[0]
    assert request.method == "POST"
    assert str(request.url) == "http://calwatch.test:8000/v1/rigs/arm-1/frames"
    assert request.headers["authorization"] == "Bearer tok-123"
    p = parts(request)
    assert json.loads(p["meta"].get_content()) == {
        "camera_id": "wrist", "timestamp": 1765000000.25, "episode_id": "ep-1", "frame_id": "f-9",
    }  # fmt: skip
    assert p["meta"].get_content_type() == "application/json"
    assert p["image"].get_content_type() == media_type
    assert p["image"].get_payload(decode=True) == image


def test_post_frame_refuses_what_is_not_png_or_jpeg_and_bad_timestamps() -> None:
    daemon = MockDaemon(lambda r: httpx.Response(202, json={}))
    raw = np.zeros((4, 4), np.uint8).tobytes()
    with pytest.raises(UnsupportedMediaType, match="PNG or JPEG"):
        daemon.client().post_frame("arm-1", "wrist", 1.0, raw)
    with pytest.raises(BadInput, match="timestamp must be a finite number"):
        daemon.client().post_frame("arm-1", "wrist", float("nan"), png())
    assert daemon.requests == []


def test_queue_full_waits_retry_after_then_retries() -> None:
    answers = [
        httpx.Response(429, headers={"Retry-After": "2.5"},
                       json={"error": {"code": "queue_full", "message": "queue full, retry"}}),
        httpx.Response(202, json={"frame_id": "f-1", "status": "sampled_out"}),
    ]  # fmt: skip
    daemon = MockDaemon(lambda r: answers.pop(0))
    waits: list[float] = []
    ack = daemon.client(queue_full_retries=1, sleep=waits.append).post_frame(
        "arm-1", "wrist", 2.0, png()
    )
    assert ack.status == "sampled_out" and waits == [2.5] and len(daemon.requests) == 2
    daemon = MockDaemon(
        lambda r: httpx.Response(
            429, headers={"Retry-After": "3"},
            json={"error": {"code": "queue_full", "message": "queue full"}},
        )
    )  # fmt: skip
    with pytest.raises(QueueFull) as info:
        daemon.client().post_frame("arm-1", "wrist", 2.0, png())
    assert info.value.retry_after_s == 3.0 and info.value.details["status"] == 429


@dataclass(frozen=True)
class Pose:
    timestamp_s: float
    T_base_ee: np.ndarray


def test_robot_states_are_batched_by_ten_thousand() -> None:
    sizes: list[int] = []

    def handler(request: httpx.Request) -> httpx.Response:
        states = json.loads(request.content)["states"]
        sizes.append(len(states))
        return httpx.Response(202, json={"accepted": len(states)})

    daemon = MockDaemon(handler)
    T = DEFAULT_HOME_T_BASE_EE
    # One real RobotState; the rest are light stand-ins (the protocol is two attributes).
    states: list[Any] = [RobotState(timestamp_s=10.0, T_base_ee=T, moving=True)]
    states += [Pose(10.0 + i * 0.002, T) for i in range(1, 10_001)]
    assert daemon.client().post_robot_states("arm-1", states, episode_id="ep-1") == 10_001
    assert sizes == [10_000, 1]
    first = json.loads(daemon.requests[0].content)["states"][0]
    assert first == {"timestamp": 10.0, "T_base_ee": {"matrix": T.tolist()}, "episode_id": "ep-1"}
    assert daemon.requests[0].url.path == "/v1/rigs/arm-1/robot-states"


def test_episode_start_end_and_pinned_calibration() -> None:
    version = {"id": 7, "rig_id": "arm-1", "status": "active", "cameras": []}

    def handler(request: httpx.Request) -> httpx.Response:
        path = request.url.path
        if path == "/v1/rigs/arm-1/episodes":
            assert json.loads(request.content) == {"episode_id": "ep:1", "started_at": 100.0}
            status = 201 if len(daemon.requests) == 1 else 200
            return httpx.Response(status, json={
                "episode_id": "ep:1", "calibration_version": 7, "calibration": version,
                "gate": {"ok": True, "reasons": []}})  # fmt: skip
        if path == "/v1/rigs/arm-1/episodes/ep:1/end":
            assert json.loads(request.content) == {"ended_at": 160.5}
            return httpx.Response(202, json={"episode_id": "ep:1", "status": "analyzing"})
        if path == "/v1/rigs/arm-1/episodes/ep:1/calibration":
            if request.url.params.get("format") == "lerobot":
                return httpx.Response(200, json={"calibration/version": 7})
            return httpx.Response(200, json=version)
        return httpx.Response(404, json={"error": {"code": "not_found", "message": path}})

    daemon = MockDaemon(handler)
    with daemon.client("http://calwatch.test:8000/v1/") as cw:
        started = cw.start_episode("arm-1", "ep:1", 100.0)
        assert started.created and started.calibration_version == 7
        assert started.calibration == version and started.gate == {"ok": True, "reasons": []}
        assert cw.start_episode("arm-1", "ep:1", 100.0).created is False
        cw.end_episode("arm-1", "ep:1", 160.5)
        assert cw.episode_calibration("arm-1", "ep:1") == version
        assert cw.episode_calibration("arm-1", "ep:1", format="lerobot") == {
            "calibration/version": 7
        }
        with pytest.raises(NotFound):
            cw.get_episode("arm-1", "ep:1")


def test_status_and_active_calibration_paths() -> None:
    daemon = MockDaemon(lambda r: httpx.Response(200, json={"path": r.url.path}))
    cw = daemon.client()
    assert cw.get_status() == {"path": "/v1/status"}
    assert cw.active_calibration("arm-1") == {"path": "/v1/rigs/arm-1/calibrations/active"}
    assert cw.get_gate("arm-1") == {"path": "/v1/rigs/arm-1/gate"}


@pytest.mark.parametrize(
    ("handler", "error_type", "message"),
    [
        (error(401, "unauthorized", "missing bearer token"), Unauthorized, "missing bearer token"),
        (error(409, "recording_blocked", "drift alert firing", reasons=["fixed_tag_drift"]),
         RecordingBlocked, "drift alert firing"),
        (error(422, "invalid_config", "board.square_length: looks like millimetres",
               key="board.square_length", why="looks like millimetres"),
         InvalidConfig, "looks like millimetres"),
        (error(418, "teapot", "short and stout"), UnexpectedResponse, "short and stout (teapot)"),
        (lambda r: httpx.Response(502, text="<html>Bad Gateway</html>"), UnexpectedResponse,
         "without the API's error JSON"),
        (lambda r: httpx.Response(200, text="ok"), UnexpectedResponse, "not JSON"),
    ],
)  # fmt: skip
def test_errors_come_from_the_api_error_json(
    handler: Handler, error_type: type[Exception], message: str
) -> None:
    with pytest.raises(error_type, match=re.escape(message)) as info:
        MockDaemon(handler).client().get_status()
    assert type(info.value) is error_type
    if isinstance(info.value, RecordingBlocked):
        assert info.value.details["reasons"] == ["fixed_tag_drift"]
    if isinstance(info.value, InvalidConfig):
        assert info.value.key == "board.square_length"


def test_an_unreachable_daemon_is_unavailable() -> None:
    def refuse(request: httpx.Request) -> httpx.Response:
        raise httpx.ConnectError("connection refused", request=request)

    with pytest.raises(
        Unavailable, match=r"cannot reach Calwatch at http://calwatch\.test:8000/v1"
    ):
        MockDaemon(refuse).client().get_status()


def test_link_poses_are_sent_beside_the_end_effector() -> None:
    @dataclass(frozen=True)
    class HeadState:
        timestamp_s: float
        T_base_ee: np.ndarray
        links: dict[str, np.ndarray]

    daemon = MockDaemon(lambda r: httpx.Response(202, json={"accepted": 1}))
    assert (
        daemon.client().post_robot_states(
            "head-1", [HeadState(5.0, DEFAULT_HOME_T_BASE_EE, {"head": np.eye(4)})]
        )
        == 1
    )
    sent = json.loads(daemon.requests[0].content)["states"][0]
    assert sent["links"] == {"head": {"matrix": np.eye(4).tolist()}}
    assert "episode_id" not in sent


def test_recalibration_start_and_poll() -> None:
    def handler(request: httpx.Request) -> httpx.Response:
        if request.method == "POST":
            assert json.loads(request.content) == {"reason": "bumped overhead"}
            return httpx.Response(202, json={"run_id": 12})
        return httpx.Response(200, json={"run_id": 12, "state": "moving",
                                         "progress": {"poses_done": 3, "poses_total": 20}})  # fmt: skip

    daemon = MockDaemon(handler)
    cw = daemon.client()
    run_id = cw.start_recalibration("arm-1", "bumped overhead")
    assert run_id == "12"
    assert cw.get_recalibration("arm-1", run_id)["state"] == "moving"
    assert [r.url.path for r in daemon.requests] == [
        "/v1/rigs/arm-1/recalibrations", "/v1/rigs/arm-1/recalibrations/12",
    ]  # fmt: skip


def test_an_answer_missing_its_fields_is_unexpected() -> None:
    daemon = MockDaemon(lambda r: httpx.Response(202, json={"status": "queued"}))
    with pytest.raises(UnexpectedResponse, match="without 'frame_id'"):
        daemon.client().post_frame("arm-1", "wrist", 1.0, png())
