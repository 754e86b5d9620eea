"""mrcal ``.cameramodel``: a Python dict literal, as ``mrcal.cameramodel`` reads and writes it.

Keys: ``lensmodel`` (``lens_model`` and ``distortion_model`` in older files), ``intrinsics``
``[fx, fy, cx, cy, distortion...]``, ``imagersize`` ``[width, height]`` and ``extrinsics``:
``rt_cam_ref``, the Rodrigues vector and translation of the reference frame in the camera (it
maps reference points into the camera). Calwatch writes its parent as that reference, so
``extrinsics`` is the rt of ``inv(T_parent_camera)``, and adds a ``calwatch`` key (camera id,
serial, parent, time offset, rms) that mrcal ignores. Lens models: pinhole as
LENSMODEL_OPENCV5, rational as LENSMODEL_OPENCV8; read also LENSMODEL_OPENCV4, LENSMODEL_PINHOLE
and LENSMODEL_OPENCV12 whose thin-prism terms are zero. mrcal has no model for OpenCV's fisheye:
writing one is an error. A file from mrcal itself names no reference frame: its extrinsics are
taken as the pose in ``parent`` (base unless given), and all-zero extrinsics as none.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

import numpy as np

from service.calibration.formats._common import (
    HOLDERS,
    InvalidCalibrationFile,
    UnsupportedByFormat,
    build,
    camera_id,
    fit_dist,
    no_skew,
    num,
    number,
)
from service.calibration.model import CameraCalibration
from service.geometry import R_to_rvec, invert, make_T, rvec_to_R
from service.vision.camera import ModelName

_LENSMODELS: dict[str, tuple[ModelName, int]] = {
    "LENSMODEL_PINHOLE": ("pinhole", 0),
    "LENSMODEL_OPENCV4": ("pinhole", 4),
    "LENSMODEL_OPENCV5": ("pinhole", 5),
    "LENSMODEL_OPENCV8": ("rational", 8),
    "LENSMODEL_OPENCV12": ("rational", 12),
}
_WRITE: dict[str, str] = {"pinhole": "LENSMODEL_OPENCV5", "rational": "LENSMODEL_OPENCV8"}


def is_cameramodel(raw: Mapping[str, Any]) -> bool:
    keys = set(map(str, raw))
    return (
        bool(keys & {"lensmodel", "lens_model", "distortion_model"})
        and {
            "intrinsics",
            "imagersize",
        }
        <= keys
    )


def to_mrcal_cameramodel(cal: CameraCalibration) -> str:
    """The ``.cameramodel`` text of ``cal`` (UnsupportedByFormat for a fisheye or a skew)."""
    m = cal.intrinsics
    no_skew(cal, "mrcal")
    if m.model not in _WRITE:
        raise UnsupportedByFormat(
            f"camera {cal.camera_id}: mrcal has no lens model for OpenCV's {m.model} model; "
            f"formats that hold it: {HOLDERS[m.model]}",
            details={"camera_id": cal.camera_id, "model": m.model, "format": "mrcal"},
        )
    intr = [m.fx, m.fy, m.cx, m.cy, *m.dist.tolist()]
    T_cam_parent = invert(cal.T_parent_camera)
    rt = [*R_to_rvec(T_cam_parent[:3, :3]).tolist(), *T_cam_parent[:3, 3].tolist()]
    if not cal.has_extrinsics:
        rt = [0.0] * 6
    meta = {
        "camera_id": cal.camera_id,
        "serial": cal.serial,
        "parent": cal.parent if cal.has_extrinsics else None,
        "time_offset_s": float(cal.time_offset_s),
        "rms_px": None if cal.rms_px is None else float(cal.rms_px),
    }
    ref = f"{cal.parent} frame" if cal.has_extrinsics else "none: intrinsics only"
    return "\n".join(
        [
            f"# camera {cal.camera_id}, written by calwatch",
            "{",
            f"    'lensmodel':  '{_WRITE[m.model]}',",
            "",
            "    # intrinsics are fx,fy,cx,cy,distortion0,distortion1,....",
            f"    'intrinsics': [ {', '.join(num(x) for x in intr)} ],",
            "",
            f"    # extrinsics are rt_fromref (the reference is the {ref})",
            f"    'extrinsics': [ {', '.join(num(x) for x in rt)} ],",
            "",
            f"    'imagersize': [ {m.width}, {m.height} ],",
            "",
            "    # calwatch's own keys (mrcal ignores them)",
            f"    'calwatch': {meta!r},",
            "}",
            "",
        ]
    )


def _floats(raw: Mapping[str, Any], key: str) -> np.ndarray:
    try:
        a = np.asarray(raw[key], dtype=np.float64).reshape(-1)
    except (KeyError, TypeError, ValueError):
        raise InvalidCalibrationFile(
            f"mrcal .cameramodel: {key!r} must be a list of numbers"
        ) from None
    if not np.all(np.isfinite(a)):
        raise InvalidCalibrationFile(f"mrcal .cameramodel: {key!r} holds a non-finite number")
    return a


def mrcal_from_mapping(
    raw: Mapping[str, Any], *, camera_id_: str | None, parent: str | None
) -> CameraCalibration:
    lens = str(raw.get("lensmodel", raw.get("lens_model", raw.get("distortion_model", ""))))
    lens = lens.replace("DISTORTION_", "LENSMODEL_")
    if lens not in _LENSMODELS:
        raise InvalidCalibrationFile(
            f"mrcal .cameramodel: lens model {lens!r} has no calwatch equivalent; calwatch reads "
            f"{', '.join(_LENSMODELS)}"
        )
    model, n = _LENSMODELS[lens]
    intr = _floats(raw, "intrinsics")
    if intr.size != 4 + n:
        raise InvalidCalibrationFile(
            f"mrcal .cameramodel: {lens} has {4 + n} intrinsics, got {intr.size}"
        )
    size = _floats(raw, "imagersize")
    if size.size != 2 or np.any(size != np.round(size)):
        raise InvalidCalibrationFile("mrcal .cameramodel: 'imagersize' must be [width, height]")
    rt = _floats(raw, "extrinsics") if "extrinsics" in raw else np.zeros(6)
    if rt.size != 6:
        raise InvalidCalibrationFile("mrcal .cameramodel: 'extrinsics' must be 6 numbers (rt)")
    meta_raw = raw.get("calwatch")
    meta: Mapping[str, Any] = meta_raw if isinstance(meta_raw, Mapping) else {}
    if isinstance(meta_raw, Mapping):
        has_pose = meta.get("parent") is not None
        frame = str(meta["parent"]) if has_pose else None
    else:
        has_pose = bool(np.any(rt != 0))
        frame = parent
    K = np.array([[intr[0], 0.0, intr[2]], [0.0, intr[1], intr[3]], [0.0, 0.0, 1.0]])
    dist = fit_dist(model, intr[4:] if n else np.zeros(5), f"mrcal {lens}")
    T_cam_parent = make_T(rvec_to_R(rt[:3]), rt[3:])
    rms = meta.get("rms_px")
    return build(
        camera_id=camera_id(meta.get("camera_id"), camera_id_, "calwatch camera_id"),
        serial=str(meta.get("serial", "") or ""),
        model=model,
        width=int(size[0]),
        height=int(size[1]),
        K=K,
        dist=dist,
        parent=frame,
        T_parent_camera=invert(T_cam_parent) if has_pose else None,
        rms_px=None if rms is None else number(rms, "calwatch.rms_px"),
        time_offset_s=number(meta.get("time_offset_s", 0.0) or 0.0, "calwatch.time_offset_s"),
    )
