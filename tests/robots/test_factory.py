"""make_robot: adapters from plain settings, and errors that name the key."""

from __future__ import annotations

import httpx
import pytest

from service.errors import InvalidConfig
from service.robots import HttpRobot, SimClock, SimRobot, make_robot


def test_sim_adapter_with_the_config_models_dump() -> None:
    clock = SimClock(5.0)
    robot = make_robot({"adapter": "sim", "base_url": None, "timeout_s": 30.0}, clock=clock)
    assert isinstance(robot, SimRobot)
    assert robot.move_timeout_s == 30.0
    assert robot.state().timestamp_s == 5.0


def test_http_adapter_uses_the_transport() -> None:
    seen: list[str] = []

    def handler(request: httpx.Request) -> httpx.Response:
        seen.append(str(request.url))
        return httpx.Response(200, json={"stopped": True})

    robot = make_robot(
        {"adapter": "http", "base_url": "http://127.0.0.1:9100/"},
        transport=httpx.MockTransport(handler),
    )
    assert isinstance(robot, HttpRobot)
    assert robot.move_timeout_s == 120.0
    robot.stop()
    assert seen == ["http://127.0.0.1:9100/stop"]


def test_a_rig_without_a_robot_gets_none() -> None:
    assert make_robot({"adapter": "none"}) is None


@pytest.mark.parametrize(
    ("settings", "key", "why"),
    [
        ({"adapter": "ros"}, "rigs[1].robot.adapter", "must be one of sim, http, none"),
        ({"adapter": "http"}, "rigs[1].robot.base_url", "needs the bridge's URL"),
        ({"adapter": "http", "base_url": "127.0.0.1:9100"}, "rigs[1].robot.base_url", "http://"),
        ({"adapter": "sim", "url": "x"}, "rigs[1].robot.url", "unknown key"),
        ({"adapter": "sim", "timeout_s": -1}, "rigs[1].robot.timeout_s", "positive"),
    ],
)
def test_wrong_settings_name_the_key(settings: dict[str, object], key: str, why: str) -> None:
    with pytest.raises(InvalidConfig) as info:
        make_robot(settings, key="rigs[1].robot")
    assert info.value.key == key
    assert why in info.value.why
