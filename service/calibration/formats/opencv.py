"""OpenCV FileStorage calibration files (YAML or XML, any OpenCV version), read with OpenCV.

Read: the keys of OpenCV's calibration samples and tutorial (``camera_matrix``,
``distortion_coefficients``, ``image_width``, ``image_height``, ``avg_reprojection_error``,
``fisheye_model``), the interactive-calibration app's (``cameraMatrix``, ``dist_coeffs``,
``cameraResolution``), in any capitalisation. Written: ``%YAML:1.0`` with ``!!opencv-matrix``
nodes (which every OpenCV from 2.4 to 5 reads), plus calwatch's own keys (camera_name, serial,
parent, T_parent_camera, time_offset_s) so that a round trip is exact.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

import numpy as np

from service.calibration.formats._common import (
    InvalidCalibrationFile,
    build,
    camera_id,
    fit_dist,
    flow,
    integer,
    matrix,
    norm_keys,
    number,
)
from service.calibration.formats._parse import parse
from service.calibration.formats.models import model_name
from service.calibration.model import CameraCalibration
from service.vision.camera import ModelName

#: cv::CALIB_RATIONAL_MODEL, as the samples store it in ``flags``.
_CALIB_RATIONAL_MODEL = 1 << 14
_K_KEYS = ("cameramatrix", "intrinsicmatrix", "k")
_DIST_KEYS = ("distortioncoefficients", "distcoeffs", "distcoeff", "distortion", "d")


def _cv_num(v: float) -> str:
    """A float the way OpenCV writes one (17 significant digits, mantissa always with a dot)."""
    return f"{float(v):.16e}"


def _cv_matrix(name: str, M: np.ndarray) -> list[str]:
    M = np.atleast_2d(np.asarray(M, dtype=np.float64))
    return [
        f"{name}: !!opencv-matrix",
        f"   rows: {M.shape[0]}",
        f"   cols: {M.shape[1]}",
        "   dt: d",
        f"   data: {flow(M, _cv_num)}",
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
    if cal.has_extrinsics:
        lines += [
            f"parent: {_cv_str(cal.parent)}",
            *_cv_matrix("T_parent_camera", cal.T_parent_camera),
        ]
    lines.append(f"time_offset_s: {_cv_num(cal.time_offset_s)}")
    return "\n".join(lines) + "\n"


def _first(d: Mapping[str, Any], keys: tuple[str, ...], what: str) -> str:
    for k in keys:
        if k in d:
            return k
    raise InvalidCalibrationFile(
        f"OpenCV calibration file has no {what} (looked for "
        f"{', '.join(keys)}, in any capitalisation)"
    )


def _size(d: Mapping[str, Any]) -> tuple[int, int]:
    if "imagewidth" in d or "imageheight" in d:
        return integer(d, "imagewidth"), integer(d, "imageheight")
    for k in ("cameraresolution", "imagesize", "resolution"):
        if k in d:
            wh = np.asarray(d[k], dtype=np.float64).reshape(-1)
            if wh.size == 2 and np.all(wh == np.round(wh)):
                return int(wh[0]), int(wh[1])
            raise InvalidCalibrationFile(f"{k!r} must be [width, height], got {d[k]!r}")
    raise InvalidCalibrationFile(
        "OpenCV calibration file has no image size (image_width and image_height, or "
        "cameraResolution)"
    )


def _model(d: Mapping[str, Any], n_dist: int) -> ModelName:
    if "distortionmodel" in d:
        return model_name(d["distortionmodel"], "OpenCV file")
    if d.get("fisheyemodel") not in (None, 0, "0", "false", False):
        return "fisheye"
    flags = d.get("flags")
    if isinstance(flags, int) and flags & _CALIB_RATIONAL_MODEL:
        return "rational"
    return "rational" if n_dist in (8, 12, 14) else "pinhole"


def opencv_from_mapping(
    raw: Mapping[str, Any],
    *,
    camera_id_: str | None,
    serial: str | None,
    model: ModelName | None,
    parent: str | None,
    T_parent_camera: np.ndarray | None,
) -> CameraCalibration:
    d = norm_keys(raw)
    dist = matrix(d, _first(d, _DIST_KEYS, "distortion coefficients")).reshape(-1)
    model = model or _model(d, dist.size)
    T = T_parent_camera
    if T is None and "tparentcamera" in d:
        T = matrix(d, "tparentcamera", (4, 4))
    width, height = _size(d)
    rms = d.get("avgreprojectionerror")
    name = d.get("cameraname", d.get("cameraid"))
    return build(
        camera_id=camera_id(name, camera_id_),
        serial=serial if serial is not None else str(d.get("serial", "") or ""),
        model=model,
        width=width,
        height=height,
        K=matrix(d, _first(d, _K_KEYS, "camera matrix"), (3, 3)),
        dist=fit_dist(model, dist, "OpenCV file"),
        parent=parent if parent is not None else (str(d["parent"]) if "parent" in d else None),
        T_parent_camera=T,
        rms_px=None if rms is None else number(rms, "avg_reprojection_error"),
        time_offset_s=number(d.get("timeoffsets", 0.0), "time_offset_s"),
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
    """Read an OpenCV FileStorage calibration (YAML or XML; any capitalisation of the keys).

    Without a ``distortion_model`` key, ``fisheye_model: 1`` means fisheye, ``flags`` with
    CALIB_RATIONAL_MODEL or 8/12/14 coefficients mean rational (terms beyond 8 must be zero),
    and 4 or 5 coefficients mean pinhole; pass ``model`` to say otherwise.
    """
    _, raw = parse(text)
    return opencv_from_mapping(
        raw,
        camera_id_=camera_id,
        serial=serial,
        model=model,
        parent=parent,
        T_parent_camera=T_parent_camera,
    )
