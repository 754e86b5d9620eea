"""Build a robot adapter from a rig's ``robot`` settings, given as plain values."""

from __future__ import annotations

import math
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

ADAPTERS = ("sim", "http", "none")
#: fk_accuracy_mm/deg belong to the rig solve (service.recalibration), not to the adapter
_KEYS = {"adapter", "base_url", "timeout_s", "fk_accuracy_mm", "fk_accuracy_deg"}


def make_robot(
    settings: Mapping[str, object],
    *,
    key: str = "robot",
    clock: Clock | None = None,
    transport: httpx.BaseTransport | None = None,
    T_base_ee: ArrayLike | None = None,
    limits: MotionLimits | None = None,
    reach: ReachLimits | None = None,
) -> RobotAdapter | None:
    """``{adapter: sim}`` / ``{adapter: http, base_url: URL}`` -> an adapter; ``none`` -> None.

    ``timeout_s`` (optional, default 120) bounds one whole motion. ``key`` names the settings
    in errors (e.g. ``rigs[0].robot``). ``clock``, ``T_base_ee``, ``limits`` and ``reach``
    shape the simulated robot, ``transport`` the HTTP one. A wrong value raises
    ``InvalidConfig`` naming the key. A rig's config model passes ``model_dump()``.
    """
    extra = sorted(set(settings) - _KEYS)
    if extra:
        raise InvalidConfig(
            f"{key}.{extra[0]}",
            settings[extra[0]],
            f"unknown key (allowed: {', '.join(sorted(_KEYS))})",
        )
    timeout = settings.get("timeout_s", 120.0)
    if (
        isinstance(timeout, bool)
        or not isinstance(timeout, int | float)
        or not (math.isfinite(timeout) and timeout > 0)
    ):
        raise InvalidConfig(f"{key}.timeout_s", timeout, "must be a positive number of seconds")
    adapter = settings.get("adapter", "sim")
    if adapter == "none":
        return None
    if adapter == "sim":
        return SimRobot(
            T_base_ee=T_base_ee,
            clock=clock,
            limits=limits,
            reach=reach,
            move_timeout_s=float(timeout),
        )
    if adapter == "http":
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
        return HttpRobot(base_url, transport=transport, move_timeout_s=float(timeout))
    raise InvalidConfig(f"{key}.adapter", adapter, f"must be one of {', '.join(ADAPTERS)}")
