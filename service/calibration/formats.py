"""Camera calibration files: ROS camera_info YAML, OpenCV FileStorage YAML, calwatch YAML.

All functions work on strings; the caller reads and writes the files.

- ROS: exactly the keys ``camera_calibration_parsers`` writes (image_width, image_height,
  camera_name, camera_matrix, distortion_model, distortion_coefficients, rectification_matrix,
  projection_matrix; each matrix as ``{rows, cols, data}``). A ROS file carries intrinsics only,
  so the reader takes the camera id, serial, parent and pose as arguments. The ROS GUI variant
  (``%YAML:1.0`` with ``!!opencv-matrix``) is read too.
- OpenCV: ``%YAML:1.0`` with ``!!opencv-matrix`` nodes, the keys of OpenCV's calibration samples
  (``camera_matrix``, ``distortion_coefficients``, ``image_width``...). The reader accepts the
  tutorial's capitalised key set (``Camera_Matrix``, ``image_Width``...) as well. The writer adds
  calwatch's own keys (camera_id, serial, parent, T_parent_camera...) so a round trip is exact.
- calwatch: API.md's camera calibration object as YAML.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any, Literal

import cv2
import numpy as np
import yaml

from service.calibration.model import ID_PATTERN, PARENT_BASE, CameraCalibration
from service.errors import BadInput
from service.vision.camera import DIST_LENGTH, ROS_DISTORTION_MODEL, CameraModel, ModelName

FileFormat = Literal["calwatch", "ros", "opencv"]
FORMATS: tuple[FileFormat, ...] = ("calwatch", "ros", "opencv")

_MODEL_FROM_ROS: dict[str, ModelName] = {
    "plumb_bob": "pinhole",
    "rational_polynomial": "rational",
    "equidistant": "fisheye",
}
_MODEL_ALIASES: dict[str, ModelName] = {
    **_MODEL_FROM_ROS,
    "pinhole": "pinhole",
    "rational": "rational",
    "fisheye": "fisheye",
    "radtan": "pinhole",
    "kannala_brandt": "fisheye",
}


class InvalidCalibrationFile(BadInput):
    """A camera calibration file that cannot be read; the message says which key is wrong."""

    code = "invalid_calibration_file"


# ---------------------------------------------------------------------------------------------
# number formatting


def _num(v: float) -> str:
    """A float as YAML text that round-trips exactly and that every YAML reader takes as a float."""
    s = repr(float(v))
    if "e" in s and "." not in s.split("e")[0]:
        mant, exp = s.split("e")
        s = f"{mant}.0e{exp}"
    return s


def _cv_num(v: float) -> str:
    """A float the way OpenCV writes one (17 significant digits, mantissa always with a dot)."""
    return f"{float(v):.16e}"


def _flow(values: np.ndarray, fmt: Any = _num) -> str:
    return "[" + ", ".join(fmt(x) for x in np.asarray(values, dtype=np.float64).reshape(-1)) + "]"


# ---------------------------------------------------------------------------------------------
# ROS camera_info YAML


def _projection(cal: CameraCalibration) -> np.ndarray:
    """(3, 4) projection of the unrectified mono camera: [K | 0] (what ROS writes for a mono camera)."""
    P = np.zeros((3, 4))
    P[:, :3] = cal.intrinsics.K
    return P


def to_ros_yaml(cal: CameraCalibration) -> str:
    """ROS camera_info YAML, key for key what ``camera_calibration_parsers`` writes."""
    m = cal.intrinsics
    d = m.dist
    lines = [
        f"image_width: {m.width}",
        f"image_height: {m.height}",
        f"camera_name: {cal.camera_id}",
        "camera_matrix:",
        "  rows: 3",
        "  cols: 3",
        f"  data: {_flow(m.K)}",
        f"distortion_model: {ROS_DISTORTION_MODEL[m.model]}",
        "distortion_coefficients:",
        "  rows: 1",
        f"  cols: {d.size}",
        f"  data: {_flow(d)}",
        "rectification_matrix:",
        "  rows: 3",
        "  cols: 3",
        f"  data: {_flow(np.eye(3))}",
        "projection_matrix:",
        "  rows: 3",
        "  cols: 4",
        f"  data: {_flow(_projection(cal))}",
    ]
    return "\n".join(lines) + "\n"


def _matrix(d: Mapping[str, Any], key: str, shape: tuple[int, int] | None = None) -> np.ndarray:
    """A ``{rows, cols, data}`` matrix (or an already-converted array) under ``key``."""
    if key not in d:
        raise InvalidCalibrationFile(f"calibration file has no {key!r} key")
    node = d[key]
    try:
        if isinstance(node, np.ndarray):
            arr = node.astype(np.float64)
        elif isinstance(node, Mapping):
            rows, cols = int(node["rows"]), int(node["cols"])
            arr = np.asarray(node["data"], dtype=np.float64).reshape(rows, cols)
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


def _fit_dist(model: ModelName, dist: np.ndarray, source: str) -> np.ndarray:
    """Coefficients padded (trailing zeros) or trimmed (only zeros) to the model's length."""
    n = DIST_LENGTH[model]
    d = np.asarray(dist, dtype=np.float64).reshape(-1)
    if d.size < n:
        if model == "fisheye":
            raise InvalidCalibrationFile(
                f"{source}: a fisheye camera needs 4 distortion coefficients, got {d.size}"
            )
        d = np.concatenate([d, np.zeros(n - d.size)])
    elif d.size > n:
        if np.any(d[n:] != 0):
            raise InvalidCalibrationFile(
                f"{source}: {d.size} distortion coefficients with non-zero terms beyond the "
                f"{n} of the {model} model; calwatch supports pinhole (5), rational (8), fisheye (4)"
            )
        d = d[:n]
    return d


def _model_name(name: object, source: str) -> ModelName:
    key = str(name).strip().lower()
    if key not in _MODEL_ALIASES:
        raise InvalidCalibrationFile(
            f"{source}: unknown distortion model {name!r}; use plumb_bob, rational_polynomial "
            "or equidistant (ROS), or pinhole, rational, fisheye"
        )
    return _MODEL_ALIASES[key]


def _camera_id(candidate: object, given: str | None) -> str:
    if given is not None:
        return given
    cid = str(candidate or "").strip().lower()
    if ID_PATTERN.match(cid):
        return cid
    raise InvalidCalibrationFile(
        f"the file's camera name {candidate!r} is not a valid camera id "
        f"({ID_PATTERN.pattern}); pass the camera id explicitly"
    )


def _build(
    *,
    camera_id: str,
    serial: str,
    model: ModelName,
    width: int,
    height: int,
    K: np.ndarray,
    dist: np.ndarray,
    parent: str,
    T_parent_camera: np.ndarray | None,
    rms_px: float | None,
    time_offset_s: float,
) -> CameraCalibration:
    try:
        intr = CameraModel(model=model, width=width, height=height, K=K, dist=dist)
        return CameraCalibration(
            camera_id=camera_id,
            serial=serial,
            intrinsics=intr,
            parent=parent,
            T_parent_camera=np.eye(4) if T_parent_camera is None else T_parent_camera,
            rms_px=rms_px,
            time_offset_s=time_offset_s,
        )
    except ValueError as e:
        raise InvalidCalibrationFile(f"calibration file: {e}") from None


def _lower_keys(d: Mapping[str, Any]) -> dict[str, Any]:
    return {str(k).lower(): v for k, v in d.items()}


def _int(d: Mapping[str, Any], key: str) -> int:
    if key not in d:
        raise InvalidCalibrationFile(f"calibration file has no {key!r} key")
    try:
        return int(d[key])
    except (TypeError, ValueError):
        raise InvalidCalibrationFile(f"{key!r} must be an integer, got {d[key]!r}") from None


def _ros_from_mapping(
    raw: Mapping[str, Any],
    *,
    camera_id: str | None,
    serial: str,
    parent: str,
    T_parent_camera: np.ndarray | None,
) -> CameraCalibration:
    d = _lower_keys(raw)
    dist_model = d.get("distortion_model", "plumb_bob")
    model = _model_name(dist_model, "ROS camera_info")
    dist = _matrix(d, "distortion_coefficients").reshape(-1)
    return _build(
        camera_id=_camera_id(d.get("camera_name"), camera_id),
        serial=serial,
        model=model,
        width=_int(d, "image_width"),
        height=_int(d, "image_height"),
        K=_matrix(d, "camera_matrix", (3, 3)),
        dist=_fit_dist(model, dist, "ROS camera_info"),
        parent=parent,
        T_parent_camera=T_parent_camera,
        rms_px=None,
        time_offset_s=0.0,
    )


def from_ros_yaml(
    text: str,
    *,
    camera_id: str | None = None,
    serial: str = "",
    parent: str = PARENT_BASE,
    T_parent_camera: np.ndarray | None = None,
) -> CameraCalibration:
    """Read a ROS camera_info YAML (plain, or the GUI's ``%YAML:1.0`` variant).

    ``camera_id`` defaults to the file's ``camera_name``; the pose defaults to identity in
    ``parent`` (a ROS file has no extrinsics).
    """
    raw = _parse(text)
    return _ros_from_mapping(
        raw, camera_id=camera_id, serial=serial, parent=parent, T_parent_camera=T_parent_camera
    )


# ---------------------------------------------------------------------------------------------
# OpenCV FileStorage YAML


def _cv_matrix(name: str, M: np.ndarray) -> list[str]:
    M = np.atleast_2d(np.asarray(M, dtype=np.float64))
    return [
        f"{name}: !!opencv-matrix",
        f"   rows: {M.shape[0]}",
        f"   cols: {M.shape[1]}",
        "   dt: d",
        f"   data: {_flow(M, _cv_num)}",
    ]


def _cv_str(s: str) -> str:
    return '"' + s.replace("\\", "\\\\").replace('"', '\\"') + '"'


def to_opencv_yaml(cal: CameraCalibration) -> str:
    """OpenCV FileStorage YAML with the keys of OpenCV's calibration samples, plus calwatch's."""
    m = cal.intrinsics
    lines = [
        "%YAML:1.0",
        "---",
        f"camera_name: {_cv_str(cal.camera_id)}",
        f"serial: {_cv_str(cal.serial)}",
        f"image_width: {m.width}",
        f"image_height: {m.height}",
        f"distortion_model: {_cv_str(m.model)}",
        *_cv_matrix("camera_matrix", m.K),
        *_cv_matrix("distortion_coefficients", m.dist.reshape(1, -1)),
    ]
    if cal.rms_px is not None:
        lines.append(f"avg_reprojection_error: {_cv_num(cal.rms_px)}")
    lines += [
        f"parent: {_cv_str(cal.parent)}",
        *_cv_matrix("T_parent_camera", cal.T_parent_camera),
        f"time_offset_s: {_cv_num(cal.time_offset_s)}",
    ]
    return "\n".join(lines) + "\n"


def _fs_node(node: cv2.FileNode) -> Any:
    """A FileStorage node as plain Python (matrices as float64 arrays)."""
    if node.isMap():
        keys = list(node.keys())
        if {"rows", "cols", "data"} <= set(keys) and "dt" in keys:
            return np.asarray(node.mat(), dtype=np.float64)
        return {k: _fs_node(node.getNode(k)) for k in keys}
    if node.isSeq():
        return [_fs_node(node.at(i)) for i in range(node.size())]
    if node.isInt():
        return int(node.real())
    if node.isReal():
        return float(node.real())
    if node.isString():
        return node.string()
    return None


def _parse_opencv(text: str) -> dict[str, Any]:
    try:
        fs = cv2.FileStorage(text, cv2.FILE_STORAGE_READ | cv2.FILE_STORAGE_MEMORY)
    except cv2.error as e:
        msg = str(e).strip().splitlines()[-1] if str(e).strip() else "parse error"
        raise InvalidCalibrationFile(f"not a readable OpenCV YAML file: {msg}") from None
    try:
        root = fs.root()
        out = _fs_node(root)
    finally:
        fs.release()
    if not isinstance(out, dict):
        raise InvalidCalibrationFile("an OpenCV YAML calibration file must be a mapping of keys")
    return out


def _parse(text: str) -> dict[str, Any]:
    """Any of the three formats to a mapping: OpenCV's parser for ``%YAML:1.0``, PyYAML otherwise."""
    if text.lstrip().startswith("%YAML:"):
        return _parse_opencv(text)
    try:
        out = yaml.safe_load(text)
    except yaml.YAMLError as e:
        first = str(e).strip().splitlines()[0] if str(e).strip() else "parse error"
        raise InvalidCalibrationFile(f"not valid YAML: {first}") from None
    if not isinstance(out, dict):
        raise InvalidCalibrationFile("a calibration file must be a YAML mapping of keys")
    return out


def _opencv_from_mapping(
    raw: Mapping[str, Any],
    *,
    camera_id: str | None,
    serial: str | None,
    model: ModelName | None,
    parent: str | None,
    T_parent_camera: np.ndarray | None,
) -> CameraCalibration:
    d = _lower_keys(raw)
    dist = _matrix(d, "distortion_coefficients").reshape(-1)
    if model is None:
        if "distortion_model" in d:
            model = _model_name(d["distortion_model"], "OpenCV YAML")
        elif dist.size in (8, 12, 14):
            model = "rational"
        else:
            model = "pinhole"
    rms = d.get("avg_reprojection_error")
    T = T_parent_camera
    if T is None and "t_parent_camera" in d:
        T = _matrix(d, "t_parent_camera", (4, 4))
    return _build(
        camera_id=_camera_id(d.get("camera_name", d.get("camera_id")), camera_id),
        serial=serial if serial is not None else str(d.get("serial", "")),
        model=model,
        width=_int(d, "image_width"),
        height=_int(d, "image_height"),
        K=_matrix(d, "camera_matrix", (3, 3)),
        dist=_fit_dist(model, dist, "OpenCV YAML"),
        parent=parent if parent is not None else str(d.get("parent", PARENT_BASE)),
        T_parent_camera=T,
        rms_px=None if rms is None else float(rms),
        time_offset_s=float(d.get("time_offset_s", 0.0)),
    )


def from_opencv_yaml(
    text: str,
    *,
    camera_id: str | None = None,
    serial: str | None = None,
    model: ModelName | None = None,
    parent: str | None = None,
    T_parent_camera: np.ndarray | None = None,
) -> CameraCalibration:
    """Read an OpenCV FileStorage YAML calibration (lower-case or capitalised keys).

    Without a ``distortion_model`` key, 5 (or 4) coefficients mean pinhole and 8/12/14 mean
    rational (terms beyond 8 must be zero); pass ``model="fisheye"`` for a fisheye file.
    """
    raw = _parse(text)
    return _opencv_from_mapping(
        raw,
        camera_id=camera_id,
        serial=serial,
        model=model,
        parent=parent,
        T_parent_camera=T_parent_camera,
    )


# ---------------------------------------------------------------------------------------------
# calwatch YAML


def to_calwatch_yaml(cal: CameraCalibration, extra: Mapping[str, Any] | None = None) -> str:
    """API.md's camera calibration object as YAML; ``extra`` keys (e.g. a result summary) follow."""
    doc: dict[str, Any] = cal.to_json()
    if extra:
        for k, v in extra.items():
            if k in doc:
                raise ValueError(f"extra key {k!r} would overwrite a calibration key")
            doc[k] = v
    return yaml.safe_dump(doc, sort_keys=False, default_flow_style=None, width=100)


def _calwatch_from_mapping(raw: Mapping[str, Any], camera_id: str | None) -> CameraCalibration:
    d = dict(raw)
    if camera_id is not None:
        d["camera_id"] = camera_id
    for key in ("camera_id", "width", "height", "model", "K", "dist", "T_parent_camera"):
        if key not in d:
            raise InvalidCalibrationFile(f"calwatch calibration file has no {key!r} key")
    pose = d["T_parent_camera"]
    if not isinstance(pose, Mapping) or "matrix" not in pose:
        raise InvalidCalibrationFile("T_parent_camera must be {matrix: [[...4 rows of 4...]]}")
    model = _model_name(d["model"], "calwatch YAML")
    try:
        K = np.asarray(d["K"], dtype=np.float64).reshape(3, 3)
        dist = np.asarray(d["dist"], dtype=np.float64).reshape(-1)
        T = np.asarray(pose["matrix"], dtype=np.float64).reshape(4, 4)
    except (TypeError, ValueError) as e:
        raise InvalidCalibrationFile(f"calwatch calibration file: {e}") from None
    return _build(
        camera_id=str(d["camera_id"]),
        serial=str(d.get("serial", "") or ""),
        model=model,
        width=_int(d, "width"),
        height=_int(d, "height"),
        K=K,
        dist=_fit_dist(model, dist, "calwatch YAML"),
        parent=str(d.get("parent", PARENT_BASE)),
        T_parent_camera=T,
        rms_px=None if d.get("rms_px") is None else float(d["rms_px"]),
        time_offset_s=float(d.get("time_offset_s", 0.0) or 0.0),
    )


def from_calwatch_yaml(text: str, *, camera_id: str | None = None) -> CameraCalibration:
    """Read a calwatch camera calibration YAML (extra keys are ignored)."""
    return _calwatch_from_mapping(_parse(text), camera_id)


# ---------------------------------------------------------------------------------------------
# auto-detection


def detect_format(text: str) -> FileFormat:
    """Which of the three formats ``text`` is, from its keys."""
    return _detect(_parse(text))


def _detect(raw: Mapping[str, Any]) -> FileFormat:
    keys = {str(k).lower() for k in raw}
    if {"camera_id", "k", "dist"} <= keys or ("k" in keys and "t_parent_camera" in keys):
        return "calwatch"
    if "projection_matrix" in keys or "rectification_matrix" in keys:
        return "ros"
    if "camera_matrix" in keys:
        return "opencv"
    raise InvalidCalibrationFile(
        "not a camera calibration file: expected calwatch keys (camera_id, K, dist), ROS "
        "camera_info keys (camera_matrix, projection_matrix) or OpenCV keys (camera_matrix, "
        "distortion_coefficients)"
    )


def load_camera_file(
    text: str, *, camera_id: str | None = None, serial: str | None = None
) -> CameraCalibration:
    """Read any of the three formats, detected from the keys present."""
    raw = _parse(text)
    fmt = _detect(raw)
    if fmt == "calwatch":
        cal = _calwatch_from_mapping(raw, camera_id)
        if serial is not None:
            cal = _build(
                camera_id=cal.camera_id,
                serial=serial,
                model=cal.intrinsics.model,
                width=cal.intrinsics.width,
                height=cal.intrinsics.height,
                K=cal.intrinsics.K,
                dist=cal.intrinsics.dist,
                parent=cal.parent,
                T_parent_camera=cal.T_parent_camera,
                rms_px=cal.rms_px,
                time_offset_s=cal.time_offset_s,
            )
        return cal
    if fmt == "ros":
        return _ros_from_mapping(
            raw, camera_id=camera_id, serial=serial or "", parent=PARENT_BASE, T_parent_camera=None
        )
    return _opencv_from_mapping(
        raw, camera_id=camera_id, serial=serial, model=None, parent=None, T_parent_camera=None
    )


def dump_camera(cal: CameraCalibration, fmt: FileFormat) -> str:
    """``cal`` in one of the three formats."""
    if fmt == "ros":
        return to_ros_yaml(cal)
    if fmt == "opencv":
        return to_opencv_yaml(cal)
    if fmt == "calwatch":
        return to_calwatch_yaml(cal)
    raise ValueError(f"format must be one of {FORMATS}, got {fmt!r}")
