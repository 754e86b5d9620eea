"""Calwatch's own files: API.md's camera calibration object as YAML or JSON.

One camera (``camera_id``, ``width``, ``height``, ``model``, ``K``, ``dist``; ``serial``,
``rms_px``, ``parent``, ``T_parent_camera`` and ``time_offset_s`` optional: without a pose the
camera is intrinsics-only, as hand-eye and stereo take it). Also read: a whole version as the API
gives it (``cameras: [...]``, extra keys ignored) and the LeRobot flat columns
(``calibration/<camera>/K`` ...), so whatever a GET returns can be read back.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

import numpy as np
import yaml

from service.calibration.formats._common import (
    InvalidCalibrationFile,
    build,
    fit_dist,
    integer,
    number,
)
from service.calibration.formats._parse import parse
from service.calibration.formats.models import model_name
from service.calibration.model import ID_PATTERN, CameraCalibration
from service.geometry import GeometryError, T_from_quat_xyzw, validate_T

#: How far the two forms of one pose (matrix and quaternion) may disagree.
_POSE_FORMS_TOL = 1e-6


def to_calwatch_yaml(cal: CameraCalibration, extra: Mapping[str, Any] | None = None) -> str:
    """API.md's camera calibration object as YAML; ``extra`` keys (e.g. a result summary) follow."""
    doc: dict[str, Any] = cal.to_json()
    if extra:
        for k, v in extra.items():
            if k in doc:
                raise ValueError(f"extra key {k!r} would overwrite a calibration key")
            doc[k] = v
    return yaml.safe_dump(doc, sort_keys=False, default_flow_style=None, width=100)


def pose_matrix(node: Any, where: str) -> np.ndarray:
    """``{matrix}``, ``{translation, quaternion_xyzw}`` or both (they must agree) -> (4, 4)."""
    try:
        if isinstance(node, Mapping):
            M = None if node.get("matrix") is None else validate_T(node["matrix"])
            if node.get("translation") is not None or node.get("quaternion_xyzw") is not None:
                t, q = node.get("translation"), node.get("quaternion_xyzw")
                if t is None or q is None:
                    raise GeometryError("translation and quaternion_xyzw go together")
                Q = T_from_quat_xyzw(t, q)
                if M is None:
                    return Q
                if float(np.max(np.abs(M - Q))) > _POSE_FORMS_TOL:
                    raise GeometryError(
                        "its matrix and its translation + quaternion_xyzw describe different poses"
                    )
            if M is not None:
                return M
            raise GeometryError("give {matrix: 4x4} or {translation, quaternion_xyzw}")
        return validate_T(node)
    except (GeometryError, TypeError, ValueError) as e:
        raise InvalidCalibrationFile(f"{where}: {e}") from None


def calwatch_from_mapping(
    raw: Mapping[str, Any], camera_id: str | None, where: str = "calwatch file"
) -> CameraCalibration:
    d = dict(raw)
    if camera_id is not None:
        d["camera_id"] = camera_id
    for key in ("camera_id", "width", "height", "model", "K", "dist"):
        if key not in d:
            raise InvalidCalibrationFile(f"{where} has no {key!r} key")
    model = model_name(d["model"], where)
    try:
        K = np.asarray(d["K"], dtype=np.float64).reshape(3, 3)
        dist = np.asarray(d["dist"], dtype=np.float64).reshape(-1)
    except (TypeError, ValueError) as e:
        raise InvalidCalibrationFile(f"{where}: K must be 3x3 numbers, dist a list ({e})") from None
    pose = d.get("T_parent_camera")
    T = None if pose is None else pose_matrix(pose, f"{where}: T_parent_camera")
    parent = d.get("parent")
    if parent is not None and not ID_PATTERN.match(str(parent)):
        raise InvalidCalibrationFile(f"{where}: parent {parent!r} must match {ID_PATTERN.pattern}")
    if parent is not None and T is None:
        raise InvalidCalibrationFile(
            f"{where}: parent {parent!r} without T_parent_camera; give both or neither"
        )
    rms = d.get("rms_px")
    return build(
        camera_id=str(d["camera_id"]),
        serial=str(d.get("serial", "") or ""),
        model=model,
        width=integer(d, "width"),
        height=integer(d, "height"),
        K=K,
        dist=fit_dist(model, dist, where),
        parent=None if parent is None else str(parent),
        T_parent_camera=T,
        rms_px=None if rms is None else number(rms, "rms_px"),
        time_offset_s=number(d.get("time_offset_s", 0.0) or 0.0, "time_offset_s"),
    )


def version_from_mapping(raw: Mapping[str, Any]) -> list[CameraCalibration]:
    """The cameras of a version as the API gives it (``{"cameras": [...], ...}``)."""
    cams = raw.get("cameras")
    if not isinstance(cams, list) or not cams:
        raise InvalidCalibrationFile("'cameras' must be a non-empty list of camera objects")
    out = []
    for i, c in enumerate(cams):
        if not isinstance(c, Mapping):
            raise InvalidCalibrationFile(f"cameras[{i}] must be a camera object")
        out.append(calwatch_from_mapping(c, None, f"cameras[{i}]"))
    return out


LEROBOT_PREFIX = "calibration/"


def lerobot_from_mapping(raw: Mapping[str, Any]) -> list[CameraCalibration]:
    """The cameras of ``?format=lerobot``'s flat columns (serial and rms are not in them)."""
    per: dict[str, dict[str, Any]] = {}
    for k, v in raw.items():
        parts = str(k).split("/")
        if len(parts) == 3 and parts[0] == "calibration":
            per.setdefault(parts[1], {})[parts[2]] = v
    out = []
    for cam, cols in per.items():
        d: dict[str, Any] = {
            "camera_id": cam,
            **{k: cols.get(k) for k in ("width", "height", "model", "time_offset_s")},
        }
        try:
            d["K"] = np.asarray(cols.get("K"), dtype=np.float64).reshape(3, 3).tolist()
        except (TypeError, ValueError):
            raise InvalidCalibrationFile(f"calibration/{cam}/K must be 9 numbers") from None
        d["dist"] = cols.get("dist")
        poses = [k for k in cols if k.startswith("T_") and k.endswith("_camera")]
        if len(poses) > 1:
            raise InvalidCalibrationFile(f"camera {cam} has more than one pose: {poses}")
        if poses:
            try:
                M = np.asarray(cols[poses[0]], dtype=np.float64).reshape(4, 4)
            except (TypeError, ValueError):
                raise InvalidCalibrationFile(
                    f"calibration/{cam}/{poses[0]} must be 16 numbers"
                ) from None
            d["parent"] = poses[0][2 : -len("_camera")]
            d["T_parent_camera"] = {"matrix": M.tolist()}
        out.append(calwatch_from_mapping(d, None, f"calibration/{cam}"))
    if not out:
        raise InvalidCalibrationFile("no calibration/<camera>/... columns")
    return out


def from_calwatch_yaml(text: str, *, camera_id: str | None = None) -> CameraCalibration:
    """Read a calwatch camera calibration YAML or JSON (extra keys are ignored)."""
    return calwatch_from_mapping(parse(text)[1], camera_id)
