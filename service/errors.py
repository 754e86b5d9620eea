"""The one exception tree of Calwatch.

    CalwatchError                      500 (never raised for bad input)
    ├── BadInput                       422  bad_input
    │   ├── InvalidPose                422  invalid_pose
    │   ├── InvalidConfig              422  invalid_config   (the CLI exits 2)
    │   ├── InvalidImage               422  invalid_image
    │   │   └── ImageSizeMismatch      422  image_size_mismatch (not the camera's size)
    │   ├── UnsupportedMediaType       415  unsupported_media_type
    │   └── PayloadTooLarge            413  payload_too_large
    ├── Unauthorized                   401  unauthorized
    ├── Forbidden                      403  forbidden
    ├── NotFound                       404  not_found
    ├── Conflict                       409  conflict
    │   ├── RecordingBlocked           409  recording_blocked
    │   ├── RunInProgress              409  recalibration_running
    │   └── EpisodeClosed              409  episode_closed     (a frame after its episode ended)
    ├── QueueFull                      429  queue_full         (carries retry_after_s)
    ├── InsufficientStorage            507  insufficient_storage
    ├── Unavailable                    503  unavailable
    ├── RobotError                     503  robot_error        (the robot or its bridge failed)
    │   ├── RobotUnreachable           503  robot_unreachable  (no connection to the bridge)
    │   ├── RobotTimeout               503  robot_timeout      (no answer in time)
    │   ├── RobotRejected              503  robot_rejected     (the bridge refused: 4xx)
    │   ├── RobotFault                 503  robot_fault        (the bridge failed: 5xx)
    │   ├── RobotBadResponse           503  robot_bad_response (not the bridge contract)
    │   ├── PoseUnreachable            503  pose_unreachable   (outside the robot's reach)
    │   └── RobotStopped               503  robot_stopped      (a move ended by stop)
    ├── CalibrationFailed              422  calibration_failed (a result that fails its quality
    │                                                          gate; the CLI exits 1)
    └── RecalibrationFailed            422  recalibration_failed (a run that could not finish;
        └── CameraSilent               422  camera_silent        a camera sent no settled frames)

Each error carries a message that says what is wrong and how to fix it, and optional details;
the API maps it to ``{"error": {"code", "message", "details"}}`` with its status in one handler.
"""

from __future__ import annotations

from typing import Any, ClassVar


class CalwatchError(Exception):
    """Base of every error Calwatch raises on purpose."""

    code: ClassVar[str] = "internal_error"
    http_status: ClassVar[int] = 500

    def __init__(self, message: str, *, details: dict[str, Any] | None = None) -> None:
        super().__init__(message)
        self.message = message
        self.details: dict[str, Any] = details or {}


class BadInput(CalwatchError):
    code = "bad_input"
    http_status = 422


class InvalidPose(BadInput):
    code = "invalid_pose"


class InvalidConfig(BadInput):
    """A configuration value that is wrong: says which key, what value, and why."""

    code = "invalid_config"

    def __init__(self, key: str, value: object, why: str) -> None:
        super().__init__(f"{key}: {why} (got {value!r})", details={"key": key, "why": why})
        self.key = key
        self.value = value
        self.why = why


class InvalidImage(BadInput):
    code = "invalid_image"


class ImageSizeMismatch(InvalidImage):
    """A frame whose size (from its header) is not its camera's configured size."""

    code = "image_size_mismatch"


class UnsupportedMediaType(BadInput):
    code = "unsupported_media_type"
    http_status = 415


class PayloadTooLarge(BadInput):
    code = "payload_too_large"
    http_status = 413


class Unauthorized(CalwatchError):
    code = "unauthorized"
    http_status = 401


class Forbidden(CalwatchError):
    code = "forbidden"
    http_status = 403


class NotFound(CalwatchError):
    code = "not_found"
    http_status = 404


class Conflict(CalwatchError):
    code = "conflict"
    http_status = 409


class RecordingBlocked(Conflict):
    code = "recording_blocked"


class RunInProgress(Conflict):
    code = "recalibration_running"


class EpisodeClosed(Conflict):
    """A frame for an episode that has ended (analysing or analysed): it would enter no
    verdict."""

    code = "episode_closed"


class QueueFull(CalwatchError):
    code = "queue_full"
    http_status = 429

    def __init__(self, message: str, *, retry_after_s: float = 1.0) -> None:
        super().__init__(message, details={"retry_after_s": retry_after_s})
        self.retry_after_s = retry_after_s


class InsufficientStorage(CalwatchError):
    code = "insufficient_storage"
    http_status = 507


class Unavailable(CalwatchError):
    code = "unavailable"
    http_status = 503


class RobotError(CalwatchError):
    """The robot or its bridge failed; the message names the cause and the call."""

    code = "robot_error"
    http_status = 503


class RobotUnreachable(RobotError):
    code = "robot_unreachable"


class RobotTimeout(RobotError):
    code = "robot_timeout"


class RobotRejected(RobotError):
    code = "robot_rejected"


class RobotFault(RobotError):
    code = "robot_fault"


class RobotBadResponse(RobotError):
    code = "robot_bad_response"


class PoseUnreachable(RobotError):
    code = "pose_unreachable"


class RobotStopped(RobotError):
    code = "robot_stopped"


class CalibrationFailed(CalwatchError):
    """A calibration that ran but failed its quality gate."""

    code = "calibration_failed"
    http_status = 422


class RecalibrationFailed(CalwatchError):
    """A recalibration or validation run that could not finish (its run ends failed)."""

    code = "recalibration_failed"
    http_status = 422
