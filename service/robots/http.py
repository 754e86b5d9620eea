"""The ``http`` robot adapter: API.md's robot bridge (GET /state, POST /move, POST /stop).

Every failure (no connection, a time-out, a 4xx or 5xx, a body that breaks the contract) raises
a ``RobotError`` naming the call and the cause, after sending ``POST /stop`` so the arm does not
keep going on its own. The error's details say whether that stop got through.
"""

from __future__ import annotations

import json
import math
from types import TracebackType
from typing import Any

import httpx
from numpy.typing import ArrayLike

from service.errors import (
    InvalidPose,
    RobotBadResponse,
    RobotError,
    RobotFault,
    RobotRejected,
    RobotTimeout,
    RobotUnreachable,
)
from service.geometry import GeometryError, validate_T
from service.robots.poses import parse_pose
from service.robots.protocol import RobotState


class HttpRobot:
    """A robot behind an HTTP bridge at ``base_url``.

    ``move_timeout_s`` bounds one whole motion (the bridge answers /move when it is done), so
    it must exceed the longest move; ``state_timeout_s`` and ``stop_timeout_s`` bound the quick
    calls and ``connect_timeout_s`` the connection. Give ``client`` (not closed here) or
    ``transport`` (e.g. ``httpx.MockTransport``) to control the I/O.
    """

    def __init__(
        self,
        base_url: str,
        *,
        client: httpx.Client | None = None,
        transport: httpx.BaseTransport | None = None,
        connect_timeout_s: float = 2.0,
        state_timeout_s: float = 5.0,
        move_timeout_s: float = 120.0,
        stop_timeout_s: float = 5.0,
    ) -> None:
        for name, value in (
            ("connect_timeout_s", connect_timeout_s),
            ("state_timeout_s", state_timeout_s),
            ("move_timeout_s", move_timeout_s),
            ("stop_timeout_s", stop_timeout_s),
        ):
            if not (math.isfinite(value) and value > 0):
                raise ValueError(f"{name} must be a positive number of seconds, got {value!r}")
        self.base_url = base_url.rstrip("/")
        self.connect_timeout_s = connect_timeout_s
        self.state_timeout_s = state_timeout_s
        self.move_timeout_s = move_timeout_s
        self.stop_timeout_s = stop_timeout_s
        self._owns_client = client is None
        self._client = client if client is not None else httpx.Client(transport=transport)

    # -- the protocol -------------------------------------------------------------------------

    def state(self) -> RobotState:
        try:
            response = self._send("GET", "/state", self.state_timeout_s)
            return self._parse_state(response, "GET /state")
        except RobotError as e:
            raise self._after_stop(e) from e

    def move(self, T_base_ee: ArrayLike) -> RobotState:
        try:
            target = validate_T(T_base_ee)
        except GeometryError as e:
            raise InvalidPose(f"move target: {e}") from None
        body = {"T_base_ee": {"matrix": target.tolist()}}
        try:
            response = self._send("POST", "/move", self.move_timeout_s, body)
            state = self._parse_state(response, "POST /move")
            if state.moving:
                raise RobotBadResponse(
                    f"the robot bridge at {self.base_url} answered POST /move while the robot "
                    "is still moving; the contract is to answer once the motion is done"
                )
            return state
        except RobotError as e:
            raise self._after_stop(e) from e

    def stop(self) -> None:
        self._send("POST", "/stop", self.stop_timeout_s, {})

    # -- lifetime -----------------------------------------------------------------------------

    def close(self) -> None:
        """Close the HTTP client if this adapter created it."""
        if self._owns_client:
            self._client.close()

    def __enter__(self) -> HttpRobot:
        return self

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        self.close()

    # -- internals ----------------------------------------------------------------------------

    def _send(
        self, method: str, path: str, timeout_s: float, body: dict[str, Any] | None = None
    ) -> httpx.Response:
        call = f"{method} {path}"
        url = self.base_url + path
        timeout = httpx.Timeout(timeout_s, connect=min(self.connect_timeout_s, timeout_s))
        try:
            response = self._client.request(method, url, json=body, timeout=timeout)
        except httpx.TimeoutException:
            raise RobotTimeout(
                f"the robot bridge at {self.base_url} did not answer {call} within {timeout_s:g} s",
                details={"call": call, "timeout_s": timeout_s},
            ) from None
        except httpx.TransportError as e:
            raise RobotUnreachable(
                f"cannot reach the robot bridge at {self.base_url} for {call} ({e}); "
                "check that the bridge runs and robot.base_url is right",
                details={"call": call},
            ) from None
        if response.status_code >= 400:
            cls: type[RobotError] = RobotRejected if response.status_code < 500 else RobotFault
            what = "refused" if response.status_code < 500 else "failed"
            raise cls(
                f"the robot bridge at {self.base_url} {what} {call} with HTTP "
                f"{response.status_code}: {_error_text(response)}",
                details={"call": call, "status": response.status_code},
            )
        return response

    def _parse_state(self, response: httpx.Response, call: str) -> RobotState:
        prefix = f"the robot bridge at {self.base_url} answered {call} with"
        try:
            body = response.json()
        except (json.JSONDecodeError, UnicodeDecodeError):
            raise RobotBadResponse(
                f"{prefix} a body that is not JSON: {response.text[:120]!r}",
                details={"call": call},
            ) from None
        if not isinstance(body, dict):
            raise RobotBadResponse(f"{prefix} {type(body).__name__}, not an object")
        missing = [k for k in ("timestamp", "T_base_ee", "moving") if k not in body]
        if missing:
            raise RobotBadResponse(
                f"{prefix} a state without {', '.join(missing)}", details={"call": call}
            )
        timestamp = body["timestamp"]
        if (
            isinstance(timestamp, bool)
            or not isinstance(timestamp, int | float)
            or not math.isfinite(timestamp)
        ):
            raise RobotBadResponse(
                f"{prefix} timestamp {timestamp!r}; it must be a finite number of seconds",
                details={"call": call},
            )
        if not isinstance(body["moving"], bool):
            raise RobotBadResponse(
                f"{prefix} moving {body['moving']!r}; it must be true or false",
                details={"call": call},
            )
        try:
            T = parse_pose(body["T_base_ee"], where="T_base_ee")
        except InvalidPose as e:
            raise RobotBadResponse(f"{prefix} an invalid pose: {e.message}") from None
        return RobotState(timestamp_s=float(timestamp), T_base_ee=T, moving=body["moving"])

    def _after_stop(self, error: RobotError) -> RobotError:
        """Send stop after ``error``; return the error again, saying whether stop got through."""
        details = dict(error.details)
        try:
            self.stop()
        except RobotError as stop_error:
            details.update(stop_sent=False, stop_error=stop_error.message)
            note = f"; sending stop also failed: {stop_error.message}"
        else:
            details["stop_sent"] = True
            note = "; stop was sent"
        return type(error)(error.message + note, details=details)


def _error_text(response: httpx.Response) -> str:
    """The bridge's own explanation: API.md's error JSON if it sent one, else its text."""
    try:
        body = response.json()
    except (json.JSONDecodeError, UnicodeDecodeError):
        return response.text[:200] or response.reason_phrase
    if isinstance(body, dict) and isinstance(body.get("error"), dict):
        err = body["error"]
        return f"{err.get('message', '')} ({err.get('code', 'no code')})"
    return json.dumps(body)[:200]


__all__ = ["HttpRobot"]
