"""Build a robot adapter from a rig's ``robot`` settings, given as plain values."""

from __future__ import annotations

from collections.abc import Mapping
from urllib.parse import urlsplit

import httpx
from numpy.typing import ArrayLike

from service.errors import InvalidConfig
from service.robots.clock import Clock
from service.robots.http import HttpRobot
from service.robots.motion import MotionLimits
from service.robots.protocol import RobotAdapter
from service.robots.sim import ReachLimits, SimRobot

ADAPTERS = ("sim", "http")


def make_robot(
    settings: Mapping[str, object],
    *,
    key: str = "robot",
    clock: Clock | None = None,
    transport: httpx.BaseTransport | None = None,
    T_base_ee: ArrayLike | None = None,
    limits: MotionLimits | None = None,
    reach: ReachLimits | None = None,
    move_timeout_s: float = 120.0,
) -> RobotAdapter:
    """``{adapter: sim}`` or ``{adapter: http, base_url: URL}`` -> a robot adapter.

    ``key`` names the settings in errors (e.g. ``rigs[0].robot``). ``clock``, ``T_base_ee``,
    ``limits`` and ``reach`` shape the simulated robot; ``transport`` the HTTP one;
    ``move_timeout_s`` bounds one motion for both. A wrong value raises ``InvalidConfig``
    naming the key.
    """
    adapter = settings.get("adapter")
    if adapter == "sim":
        _no_other_keys(settings, key, {"adapter"})
        return SimRobot(
            T_base_ee=T_base_ee,
            clock=clock,
            limits=limits,
            reach=reach,
            move_timeout_s=move_timeout_s,
        )
    if adapter == "http":
        _no_other_keys(settings, key, {"adapter", "base_url"})
        base_url = settings.get("base_url")
        if not isinstance(base_url, str) or not base_url:
            raise InvalidConfig(
                f"{key}.base_url", base_url, "the http adapter needs the bridge's URL"
            )
        parts = urlsplit(base_url)
        if parts.scheme not in ("http", "https") or not parts.netloc:
            raise InvalidConfig(
                f"{key}.base_url",
                base_url,
                "must be an http:// or https:// URL with a host, e.g. http://127.0.0.1:9100",
            )
        return HttpRobot(base_url, transport=transport, move_timeout_s=move_timeout_s)
    raise InvalidConfig(f"{key}.adapter", adapter, f"must be one of {', '.join(ADAPTERS)}")


def _no_other_keys(settings: Mapping[str, object], key: str, allowed: set[str]) -> None:
    extra = sorted(set(settings) - allowed)
    if extra:
        raise InvalidConfig(
            f"{key}.{extra[0]}",
            settings[extra[0]],
            f"unknown key for the {settings['adapter']} adapter (allowed: {', '.join(sorted(allowed))})",
        )
