"""What every camera-file format shares: the error, number text, key lookup, building a camera."""

from __future__ import annotations

import re
from collections.abc import Mapping
from typing import Any, Literal

import numpy as np

from service.calibration.model import ID_PATTERN, PARENT_BASE, CameraCalibration
from service.errors import BadInput
from service.vision.camera import DIST_LENGTH, CameraModel, ModelName

FileFormat = Literal["calwatch", "ros", "opencv", "kalibr", "mrcal"]
FORMATS: tuple[FileFormat, ...] = ("calwatch", "ros", "opencv", "kalibr", "mrcal")

#: Which formats can hold each of calwatch's distortion models (for the error when one cannot).
HOLDERS: dict[str, str] = {
    "pinhole": "calwatch, ros, opencv, mrcal (LENSMODEL_OPENCV5), and kalibr only when k3 is 0",
    "rational": "calwatch, ros, opencv and mrcal (LENSMODEL_OPENCV8)",
    "fisheye": "calwatch, ros, opencv and kalibr (pinhole-equi)",
}


class InvalidCalibrationFile(BadInput):
    """A camera calibration file that cannot be read; the message says which key is wrong."""

    code = "invalid_calibration_file"


class UnsupportedByFormat(BadInput):
    """A camera that a file format cannot hold without losing something (a model, a skew)."""

    code = "unsupported_by_format"


def num(v: float) -> str:
    """A float as YAML text that round-trips exactly and that every YAML reader takes as a float."""
    s = repr(float(v))
    if "e" in s and "." not in s.split("e")[0]:
        mant, exp = s.split("e")
        s = f"{mant}.0e{exp}"
    return s


def flow(values: Any, fmt: Any = num) -> str:
    """A flat ``[a, b, ...]`` of every element of ``values``."""
    return "[" + ", ".join(fmt(x) for x in np.asarray(values, dtype=np.float64).reshape(-1)) + "]"


def norm_key(k: object) -> str:
    """``Camera_Matrix``, ``cameraMatrix`` and ``camera_matrix`` all as ``cameramatrix``."""
    return re.sub(r"[_\s-]", "", str(k)).lower()


def norm_keys(d: Mapping[str, Any]) -> dict[str, Any]:
    return {norm_key(k): v for k, v in d.items()}


def matrix(d: Mapping[str, Any], key: str, shape: tuple[int, int] | None = None) -> np.ndarray:
    """A ``{rows, cols, data}`` matrix, an array or nested lists under ``key``."""
    if key not in d:
        raise InvalidCalibrationFile(f"calibration file has no {key!r} key")
    node = d[key]
    try:
        if isinstance(node, np.ndarray):
            arr = node.astype(np.float64)
        elif isinstance(node, Mapping):
            nk = norm_keys(node)
            rows, cols = int(nk["rows"]), int(nk["cols"])
            arr = np.asarray(nk["data"], dtype=np.float64).reshape(rows, cols)
        else:
            arr = np.asarray(node, dtype=np.float64)
    except (KeyError, TypeError, ValueError) as e:
        raise InvalidCalibrationFile(
            f"{key!r} must be a matrix with rows, cols and rows*cols numbers in data ({e})"
        ) from None
    if shape is not None:
        if arr.size != shape[0] * shape[1]:
            raise InvalidCalibrationFile(
                f"{key!r} must be {shape[0]}x{shape[1]}, got {arr.size} numbers"
            )
        arr = arr.reshape(shape)
    if not np.all(np.isfinite(arr)):
        raise InvalidCalibrationFile(f"{key!r} holds a non-finite number")
    return arr


def integer(d: Mapping[str, Any], key: str) -> int:
    if key not in d:
        raise InvalidCalibrationFile(f"calibration file has no {key!r} key")
    v = d[key]
    try:
        if isinstance(v, bool) or float(v) != int(float(v)):
            raise ValueError
        return int(float(v))
    except (TypeError, ValueError, OverflowError):
        raise InvalidCalibrationFile(f"{key!r} must be an integer, got {v!r}") from None


def number(v: Any, key: str) -> float:
    try:
        x = float(v)
    except (TypeError, ValueError):
        raise InvalidCalibrationFile(f"{key!r} must be a number, got {v!r}") from None
    if not np.isfinite(x):
        raise InvalidCalibrationFile(f"{key!r} must be finite, got {v!r}")
    return x


def fit_dist(model: ModelName, dist: np.ndarray, source: str) -> np.ndarray:
    """Coefficients padded (trailing zeros) or trimmed (only zeros) to the model's length."""
    n = DIST_LENGTH[model]
    d = np.asarray(dist, dtype=np.float64).reshape(-1)
    if d.size < n:
        if model == "fisheye" or d.size < 4:
            raise InvalidCalibrationFile(
                f"{source}: a {model} camera needs {n} distortion coefficients, got {d.size}"
            )
        d = np.concatenate([d, np.zeros(n - d.size)])
    elif d.size > n:
        if np.any(d[n:] != 0):
            raise InvalidCalibrationFile(
                f"{source}: {d.size} distortion coefficients with non-zero terms beyond the "
                f"{n} of the {model} model (thin-prism or tilt terms); calwatch supports "
                "pinhole (5), rational (8) and fisheye (4)"
            )
        d = d[:n]
    return d


def camera_id(candidate: object, given: str | None, what: str = "camera name") -> str:
    if given is not None:
        return given
    cid = str(candidate or "").strip().lower()
    if ID_PATTERN.match(cid):
        return cid
    raise InvalidCalibrationFile(
        f"the file's {what} {candidate!r} is not a valid camera id "
        f"({ID_PATTERN.pattern}); pass the camera id explicitly"
    )


def build(
    *,
    camera_id: str,
    serial: str,
    model: ModelName,
    width: int,
    height: int,
    K: np.ndarray,
    dist: np.ndarray,
    parent: str | None,
    T_parent_camera: np.ndarray | None,
    rms_px: float | None,
    time_offset_s: float,
) -> CameraCalibration:
    """A camera; without a pose (``T_parent_camera`` None) it is intrinsics-only."""
    try:
        intr = CameraModel(model=model, width=width, height=height, K=K, dist=dist)
        return CameraCalibration(
            camera_id=camera_id,
            serial=serial,
            intrinsics=intr,
            parent=parent or PARENT_BASE,
            T_parent_camera=np.eye(4) if T_parent_camera is None else T_parent_camera,
            rms_px=rms_px,
            time_offset_s=time_offset_s,
            has_extrinsics=T_parent_camera is not None,
        )
    except ValueError as e:
        raise InvalidCalibrationFile(f"calibration file: {e}") from None


def no_skew(cal: CameraCalibration, fmt: str) -> None:
    """Kalibr and mrcal have no skew term: refuse rather than drop it."""
    if cal.intrinsics.K[0, 1] != 0:
        raise UnsupportedByFormat(
            f"camera {cal.camera_id}: K has a skew of {float(cal.intrinsics.K[0, 1])!r}, which {fmt} "
            "cannot hold; use calwatch, ros or opencv"
        )
