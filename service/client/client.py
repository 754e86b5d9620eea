"""CalwatchClient: the public API for capture workers and recording software (API.md)."""

from __future__ import annotations

import json
import math
import time
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass, field
from types import TracebackType
from typing import Any, Protocol
from urllib.parse import quote

import httpx
import numpy as np
from numpy.typing import ArrayLike

from service.client.errors import UnexpectedResponse, error_from_response
from service.errors import BadInput, QueueFull, Unavailable, UnsupportedMediaType

MAX_STATES_PER_REQUEST = 10_000


class TimedPose(Protocol):
    """Anything with a robot-time timestamp and an end-effector pose (e.g. ``RobotState``)."""

    @property
    def timestamp_s(self) -> float:
        """Robot time (s)."""

    @property
    def T_base_ee(self) -> ArrayLike:
        """(4, 4) end-effector pose in the base frame."""


@dataclass(frozen=True, slots=True, kw_only=True)
class FrameAck:
    """What the daemon did with a frame: ``queued`` (to be analysed) or ``sampled_out``."""

    frame_id: str
    status: str


@dataclass(frozen=True, slots=True, kw_only=True)
class EpisodeStart:
    """The calibration pinned for an episode, and the recording gate's verdict."""

    episode_id: str
    calibration_version: int | None
    calibration: dict[str, Any] | None = field(repr=False)
    gate: dict[str, Any] | None
    created: bool  # False when the same start was repeated (200 instead of 201)


class CalwatchClient:
    """Typed client of Calwatch's /v1 API.

    ``token`` is sent as ``Authorization: Bearer``. ``transport`` (e.g. ``httpx.MockTransport``)
    or ``client`` controls the I/O. A frame refused with 429 is retried up to
    ``queue_full_retries`` times after the server's ``Retry-After`` (waited with ``sleep``);
    then ``QueueFull`` is raised. Every error is the ``service.errors`` class of the API's
    error code, carrying its message and details.
    """

    def __init__(
        self,
        base_url: str,
        token: str | None,
        transport: httpx.BaseTransport | None = None,
        *,
        client: httpx.Client | None = None,
        timeout_s: float = 10.0,
        queue_full_retries: int = 0,
        sleep: Callable[[float], None] = time.sleep,
    ) -> None:
        self.base_url = base_url.rstrip("/")
        if not self.base_url.endswith("/v1"):
            self.base_url += "/v1"
        self.queue_full_retries = queue_full_retries
        self._sleep = sleep
        headers = {"Authorization": f"Bearer {token}"} if token else {}
        self._owns_client = client is None
        if client is None:
            client = httpx.Client(transport=transport, timeout=timeout_s)
        self._client = client
        self._headers = headers

    # -- ingest -------------------------------------------------------------------------------

    def post_frame(
        self,
        rig: str,
        camera_id: str,
        timestamp: float,
        image_bytes: bytes,
        episode_id: str | None = None,
        frame_id: str | None = None,
    ) -> FrameAck:
        """Send one PNG or JPEG frame, timestamped in robot time (s)."""
        _finite("timestamp", timestamp)
        media_type, ext = _image_type(image_bytes)
        meta: dict[str, Any] = {"camera_id": camera_id, "timestamp": float(timestamp)}
        if episode_id is not None:
            meta["episode_id"] = episode_id
        if frame_id is not None:
            meta["frame_id"] = frame_id
        files = {
            "meta": (None, json.dumps(meta).encode(), "application/json"),
            "image": (f"frame.{ext}", image_bytes, media_type),
        }
        path = f"/rigs/{_seg(rig)}/frames"
        for attempt in range(self.queue_full_retries + 1):
            try:
                body = self._json("POST", path, files=files)
                break
            except QueueFull as e:
                if attempt == self.queue_full_retries:
                    raise
                self._sleep(e.retry_after_s)
        call = f"POST {path}"
        return FrameAck(
            frame_id=str(_field(body, "frame_id", call)), status=str(_field(body, "status", call))
        )

    def post_robot_states(
        self, rig: str, states: Iterable[TimedPose], episode_id: str | None = None
    ) -> int:
        """Send robot FK poses (batched by 10,000); returns how many the daemon accepted.

        A state with a ``links`` mapping (link name -> (4, 4) pose, e.g. a humanoid's head)
        sends it beside ``T_base_ee``.
        """
        batch: list[dict[str, Any]] = []
        accepted = 0
        for s in states:
            _finite("timestamp_s", s.timestamp_s)
            item: dict[str, Any] = {
                "timestamp": float(s.timestamp_s),
                "T_base_ee": {"matrix": np.asarray(s.T_base_ee, dtype=np.float64).tolist()},
            }
            links = getattr(s, "links", None)
            if links:
                item["links"] = {
                    name: {"matrix": np.asarray(T, dtype=np.float64).tolist()}
                    for name, T in links.items()
                }
            if episode_id is not None:
                item["episode_id"] = episode_id
            batch.append(item)
            if len(batch) == MAX_STATES_PER_REQUEST:
                accepted += self._post_states(rig, batch)
                batch = []
        if batch:
            accepted += self._post_states(rig, batch)
        return accepted

    def start_episode(self, rig: str, episode_id: str, started_at: float) -> EpisodeStart:
        """Start an episode: pins the active calibration (repeating it is harmless)."""
        _finite("started_at", started_at)
        response = self._request(
            "POST",
            f"/rigs/{_seg(rig)}/episodes",
            json={"episode_id": episode_id, "started_at": float(started_at)},
        )
        body = _body(response, "POST /episodes")
        version = body.get("calibration_version")
        return EpisodeStart(
            episode_id=str(body.get("episode_id", episode_id)),
            calibration_version=int(version) if version is not None else None,
            calibration=body.get("calibration"),
            gate=body.get("gate"),
            created=response.status_code == 201,
        )

    def end_episode(self, rig: str, episode_id: str, ended_at: float) -> None:
        """End an episode; analysis runs once its frames are processed."""
        _finite("ended_at", ended_at)
        self._request(
            "POST",
            f"/rigs/{_seg(rig)}/episodes/{_seg(episode_id)}/end",
            json={"ended_at": float(ended_at)},
        )

    # -- read ---------------------------------------------------------------------------------

    def episode_calibration(
        self, rig: str, episode_id: str, *, format: str | None = None
    ) -> dict[str, Any]:
        """The version pinned when the episode started (``format="lerobot"``: flat keys)."""
        params = {"format": format} if format else None
        return self._json(
            "GET", f"/rigs/{_seg(rig)}/episodes/{_seg(episode_id)}/calibration", params=params
        )

    def get_episode(self, rig: str, episode_id: str) -> dict[str, Any]:
        """An episode with its status, flags and metrics."""
        return self._json("GET", f"/rigs/{_seg(rig)}/episodes/{_seg(episode_id)}")

    def get_status(self) -> dict[str, Any]:
        """Every rig's health, active version, cameras, alerts and running recalibration."""
        return self._json("GET", "/status")

    def active_calibration(self, rig: str) -> dict[str, Any]:
        """The rig's active calibration version."""
        return self._json("GET", f"/rigs/{_seg(rig)}/calibrations/active")

    def get_gate(self, rig: str) -> dict[str, Any]:
        """Whether recording may start now: ``{"ok", "reasons"}``."""
        return self._json("GET", f"/rigs/{_seg(rig)}/gate")

    # -- admin --------------------------------------------------------------------------------

    def start_recalibration(self, rig: str, reason: str) -> str:
        """Start an automated recalibration run; returns its run id (Conflict while one runs)."""
        path = f"/rigs/{_seg(rig)}/recalibrations"
        body = self._json("POST", path, json={"reason": reason})
        return str(_field(body, "run_id", f"POST {path}"))

    def get_recalibration(self, rig: str, run_id: str) -> dict[str, Any]:
        """A recalibration run: state, progress, result version, validation, error."""
        return self._json("GET", f"/rigs/{_seg(rig)}/recalibrations/{_seg(str(run_id))}")

    def start_validation(self, rig: str, reason: str) -> str:
        """Start a validation-only run of the active version; returns its run id."""
        path = f"/rigs/{_seg(rig)}/validations"
        body = self._json("POST", path, json={"reason": reason})
        return str(_field(body, "run_id", f"POST {path}"))

    def get_validation(self, rig: str, run_id: str) -> dict[str, Any]:
        """A validation run: state, progress, report, error."""
        return self._json("GET", f"/rigs/{_seg(rig)}/validations/{_seg(str(run_id))}")

    def arm(self, rig: str, for_s: float) -> dict[str, Any]:
        """Arm the rig for automatic runs for ``for_s`` seconds (0 disarms); the arm state
        (``armed``, ``armed_until``, ``held``, ``waiting_run``)."""
        _finite("for_s", for_s)
        return self._json("POST", f"/rigs/{_seg(rig)}/recalibrations/arm", json={"for_s": for_s})

    def disarm(self, rig: str) -> dict[str, Any]:
        """Disarm the rig: automatic runs wait again; the arm state."""
        return self._json("DELETE", f"/rigs/{_seg(rig)}/recalibrations/arm")

    def arm_state(self, rig: str) -> dict[str, Any]:
        """Whether automatic runs need an arm, the arm and until when, what holds a run."""
        return self._json("GET", f"/rigs/{_seg(rig)}/recalibrations/arm")

    def alert_sinks(self) -> list[dict[str, Any]]:
        """Every configured alert sink: ``name``, ``kind``, ``state`` (enabled|disabled),
        ``held_events``, ``last_error``, ``disabled_at`` (role read)."""
        path = "/alerts/sinks"
        sinks = _field(self._json("GET", path), "sinks", f"GET {path}")
        if not isinstance(sinks, list):
            raise UnexpectedResponse(f"GET {path} answered sinks that are not a list")
        return sinks

    def enable_alert_sink(self, name: str) -> dict[str, Any]:
        """Re-enable a sink a 410 disabled; its held events go out in order (role admin;
        ``NotFound`` for a sink that is not configured)."""
        return self._json("POST", f"/alerts/sinks/{_seg(name)}/enable")

    # -- lifetime -----------------------------------------------------------------------------

    def close(self) -> None:
        if self._owns_client:
            self._client.close()

    def __enter__(self) -> CalwatchClient:
        return self

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        self.close()

    # -- internals ----------------------------------------------------------------------------

    def _post_states(self, rig: str, batch: Sequence[dict[str, Any]]) -> int:
        body = self._json("POST", f"/rigs/{_seg(rig)}/robot-states", json={"states": list(batch)})
        return int(body.get("accepted", 0))

    def _json(self, method: str, path: str, **kwargs: Any) -> dict[str, Any]:
        return _body(self._request(method, path, **kwargs), f"{method} {path}")

    def _request(self, method: str, path: str, **kwargs: Any) -> httpx.Response:
        call = f"{method} {path}"
        try:
            response = self._client.request(
                method, self.base_url + path, headers=self._headers, **kwargs
            )
        except httpx.TimeoutException:
            raise Unavailable(
                f"Calwatch at {self.base_url} did not answer {call} in time"
            ) from None
        except httpx.TransportError as e:
            raise Unavailable(
                f"cannot reach Calwatch at {self.base_url} for {call} ({e}); "
                "check the URL and that the daemon runs"
            ) from None
        if response.status_code >= 400:
            raise error_from_response(response, call)
        return response


def _body(response: httpx.Response, call: str) -> dict[str, Any]:
    try:
        body = response.json()
    except (json.JSONDecodeError, UnicodeDecodeError):
        raise UnexpectedResponse(
            f"{call} answered a body that is not JSON: {response.text[:120]!r}"
        ) from None
    if not isinstance(body, dict):
        raise UnexpectedResponse(f"{call} answered {type(body).__name__}, not an object")
    return body


def _field(body: dict[str, Any], key: str, call: str) -> Any:
    if key not in body:
        raise UnexpectedResponse(f"{call} answered without {key!r} (keys: {sorted(body)})")
    return body[key]


def _seg(value: str) -> str:
    return quote(value, safe="")


def _finite(name: str, value: float) -> None:
    if isinstance(value, bool) or not isinstance(value, int | float) or not math.isfinite(value):
        raise BadInput(f"{name} must be a finite number of seconds, got {value!r}")


def _image_type(data: bytes) -> tuple[str, str]:
    if data.startswith(b"\x89PNG\r\n\x1a\n"):
        return "image/png", "png"
    if data.startswith(b"\xff\xd8\xff"):
        return "image/jpeg", "jpg"
    raise UnsupportedMediaType(
        "image_bytes must be an encoded PNG or JPEG (e.g. cv2.imencode('.png', img)[1].tobytes())"
    )
