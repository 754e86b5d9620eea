"""Kalibr ``camchain.yaml``: ``cam0 .. camN`` as Kalibr's ``CameraChainParameters`` writes them.

Per camera: ``camera_model`` (``pinhole`` only here), ``intrinsics`` ``[fu, fv, pu, pv]``,
``distortion_model`` ``radtan`` (k1 k2 p1 p2) / ``equidistant`` (k1..k4, OpenCV's fisheye) /
``none``, ``distortion_coeffs``, ``resolution`` ``[width, height]``, ``rostopic`` and, from ``cam1`` on, ``T_cn_cnm1``: the pose of the previous camera in this one
(it maps points of cam(N-1) into camN). On reading, camN's parent is cam(N-1) with
``T_parent_camera = inv(T_cn_cnm1)``; ``cam0`` has no pose in the file (intrinsics-only).
A single camera written inline (``camera_model`` at the top level) is read too.

Written: the cameras ordered so that cameras mounted rigidly to each other (same base, ee or link
frame, through camera parents) follow each other, with ``T_cn_cnm1`` between them; a camera on
another frame than its predecessor gets no ``T_cn_cnm1`` (no rigid transform exists), and
``cam_overlaps`` is left out (calwatch does not know which views overlap). Each camera
also carries a ``calwatch`` block (camera id, serial, parent, T_parent_camera, time offset, rms)
that Kalibr ignores and that makes calwatch's round trip exact; where both are present the reader
checks that they agree. What Kalibr cannot hold is an error, never a silent loss: the rational
model, a pinhole k3, a skew.
"""

from __future__ import annotations

import re
from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np
import yaml

from service.calibration.formats._common import (
    HOLDERS,
    InvalidCalibrationFile,
    UnsupportedByFormat,
    build,
    fit_dist,
    no_skew,
    num,
    number,
)
from service.calibration.formats.calwatch import pose_matrix
from service.calibration.model import ID_PATTERN, CameraCalibration
from service.geometry import GeometryError, invert, validate_T
from service.vision.camera import ModelName

_CAM_KEY = re.compile(r"^cam(\d+)$")
_DIST: dict[str, tuple[ModelName, int]] = {
    "radtan": ("pinhole", 4),
    "equidistant": ("fisheye", 4),
    "none": ("pinhole", 0),
}
_CHAIN_TOL = 1e-6


def is_camchain(raw: Mapping[str, Any]) -> bool:
    """A camchain (``cam0: {camera_model ...}``) or one inline Kalibr camera."""
    if "camera_model" in raw and "resolution" in raw:
        return True
    cams = [v for k, v in raw.items() if _CAM_KEY.match(str(k))]
    return bool(cams) and all(isinstance(v, Mapping) and "intrinsics" in v for v in cams)


# ---------------------------------------------------------------------------------------------
# reading


def _topic_id(topic: object) -> str | None:
    """``/cam0/image_raw`` -> ``cam0``; ``/camera/left/image_raw`` -> ``camera_left``."""
    parts = [p for p in str(topic or "").strip("/").split("/") if p]
    while parts and re.match(r"^image(_raw|_rect|_mono|_color)*$|^compressed$", parts[-1]):
        parts.pop()
    cid = re.sub(r"[^a-z0-9_-]", "_", "_".join(parts).lower()).strip("_-")
    return cid[:64] if cid and ID_PATTERN.match(cid[:64]) else None


def _floats(d: Mapping[str, Any], key: str, where: str) -> np.ndarray:
    if key not in d:
        raise InvalidCalibrationFile(f"{where} has no {key!r} key")
    try:
        a = np.asarray(d[key], dtype=np.float64).reshape(-1)
    except (TypeError, ValueError):
        raise InvalidCalibrationFile(f"{where}.{key} must be a list of numbers") from None
    if not np.all(np.isfinite(a)):
        raise InvalidCalibrationFile(f"{where}.{key} holds a non-finite number")
    return a


def _one(d: Mapping[str, Any], where: str) -> tuple[ModelName, int, int, np.ndarray, np.ndarray]:
    cam_model = str(d.get("camera_model", "pinhole"))
    dist_model = str(d.get("distortion_model", "none"))
    if cam_model != "pinhole" or dist_model not in _DIST:
        raise InvalidCalibrationFile(
            f"{where}: Kalibr's {cam_model}-{dist_model} model has no calwatch equivalent; "
            "calwatch reads pinhole-radtan (pinhole), pinhole-equidistant (fisheye) and "
            "pinhole-none"
        )
    model, n = _DIST[dist_model]
    intr = _floats(d, "intrinsics", where)
    if intr.size != 4:
        raise InvalidCalibrationFile(
            f"{where}.intrinsics must be [fu, fv, pu, pv], got {intr.size} numbers"
        )
    coeffs = _floats(d, "distortion_coeffs", where) if n else np.zeros(0)
    if coeffs.size != n:
        raise InvalidCalibrationFile(
            f"{where}: distortion model {dist_model!r} needs {n} coefficients, got {coeffs.size}"
        )
    res = _floats(d, "resolution", where)
    if res.size != 2 or np.any(res != np.round(res)):
        raise InvalidCalibrationFile(f"{where}.resolution must be [width, height]")
    K = np.array([[intr[0], 0.0, intr[2]], [0.0, intr[1], intr[3]], [0.0, 0.0, 1.0]])
    dist = fit_dist(model, coeffs if n else np.zeros(5), where)
    return model, int(res[0]), int(res[1]), K, dist


def kalibr_from_mapping(raw: Mapping[str, Any]) -> list[CameraCalibration]:
    """Every camera of a camchain, in chain order; camN's parent is cam(N-1)."""
    if "camera_model" in raw and "resolution" in raw:
        items: list[tuple[int, Mapping[str, Any]]] = [(0, raw)]
    else:
        items = sorted(
            (int(m.group(1)), v)
            for k, v in raw.items()
            if (m := _CAM_KEY.match(str(k))) and isinstance(v, Mapping)
        )
    idx = [i for i, _ in items]
    if idx != list(range(len(items))):
        raise InvalidCalibrationFile(f"a camchain numbers its cameras cam0, cam1, ...; got {idx}")
    out: list[CameraCalibration] = []
    ids: list[str] = []
    for i, d in items:
        where = f"cam{i}"
        model, w, h, K, dist = _one(d, where)
        meta = d.get("calwatch") if isinstance(d.get("calwatch"), Mapping) else {}
        assert isinstance(meta, Mapping)
        cid = str(meta.get("camera_id") or _topic_id(d.get("rostopic")) or where)
        if cid in ids or not ID_PATTERN.match(cid):
            cid = where
        chain = None
        if i > 0 and d.get("T_cn_cnm1") is not None:
            try:
                chain = invert(validate_T(d["T_cn_cnm1"]))  # T_cnm1_cn
            except (GeometryError, ValueError, TypeError) as e:
                raise InvalidCalibrationFile(f"{where}.T_cn_cnm1: {e}") from None
        parent: str | None = None
        T: np.ndarray | None = None
        if meta.get("T_parent_camera") is not None:
            T = pose_matrix(meta["T_parent_camera"], f"{where}.calwatch.T_parent_camera")
            parent = str(meta.get("parent") or "base")
            if (
                chain is not None
                and parent == ids[-1]
                and float(np.max(np.abs(chain - T))) > _CHAIN_TOL
            ):
                raise InvalidCalibrationFile(
                    f"{where}: T_cn_cnm1 and the calwatch block's T_parent_camera disagree; "
                    "remove the calwatch block to use Kalibr's chain"
                )
        elif chain is not None:
            parent, T = ids[-1], chain
        rms = meta.get("rms_px")
        cal = build(
            camera_id=cid,
            serial=str(meta.get("serial", "") or ""),
            model=model,
            width=w,
            height=h,
            K=K,
            dist=dist,
            parent=parent,
            T_parent_camera=T,
            rms_px=None if rms is None else number(rms, f"{where}.calwatch.rms_px"),
            time_offset_s=number(
                meta.get("time_offset_s", 0.0) or 0.0, f"{where}.calwatch.time_offset_s"
            ),
        )
        out.append(cal)
        ids.append(cid)
    if not out:
        raise InvalidCalibrationFile("the camchain holds no cameras (cam0, cam1, ...)")
    return out


# ---------------------------------------------------------------------------------------------
# writing


def _kalibr_distortion(cal: CameraCalibration) -> tuple[str, list[float]]:
    no_skew(cal, "Kalibr")
    m = cal.intrinsics
    d = m.dist
    if m.model == "fisheye":
        return "equidistant", [float(x) for x in d]
    if m.model == "pinhole" and d[4] == 0:
        return "radtan", [float(x) for x in d[:4]]
    what = f"k3 = {float(d[4])!r}" if m.model == "pinhole" else "k3..k6"
    raise UnsupportedByFormat(
        f"camera {cal.camera_id}: its {m.model} model ({what}) cannot be written as a Kalibr "
        f"camchain (pinhole-radtan holds k1 k2 p1 p2, pinhole-equi the fisheye); formats that "
        f"hold it: {HOLDERS[m.model]}",
        details={"camera_id": cal.camera_id, "model": m.model, "format": "kalibr"},
    )


def _roots(cals: Sequence[CameraCalibration]) -> dict[str, tuple[str | None, np.ndarray]]:
    """Each camera's root frame (base, ee, a link; None without a pose) and T_root_camera."""
    by_id = {c.camera_id: c for c in cals}
    out: dict[str, tuple[str | None, np.ndarray]] = {}

    def root(cid: str, seen: tuple[str, ...]) -> tuple[str | None, np.ndarray]:
        if cid in out:
            return out[cid]
        c = by_id[cid]
        if not c.has_extrinsics:
            r: tuple[str | None, np.ndarray] = (None, np.eye(4))
        elif c.parent in by_id and c.parent not in seen:
            pr, T = root(c.parent, (*seen, cid))
            r = (pr, T @ c.T_parent_camera) if pr is not None else (None, np.eye(4))
        else:
            r = (c.parent, c.T_parent_camera)
        out[cid] = r
        return r

    for c in cals:
        root(c.camera_id, ())
    return out


def _order(cals: Sequence[CameraCalibration]) -> list[CameraCalibration]:
    """Cameras of one rigid group together (first appearance), parents before children."""
    roots = _roots(cals)
    groups: dict[str, list[CameraCalibration]] = {}
    for c in cals:
        r = roots[c.camera_id][0]
        groups.setdefault(f"frame:{r}" if r is not None else f"alone:{c.camera_id}", []).append(c)
    out: list[CameraCalibration] = []
    for members in groups.values():
        pending = list(members)
        while pending:
            waiting = {m.camera_id for m in pending}
            ready = next(
                (c for c in pending if not c.has_extrinsics or c.parent not in waiting),
                pending[0],  # a cycle of parents: keep the given order
            )
            out.append(ready)
            pending.remove(ready)
    return out


def _rows(M: np.ndarray, indent: str) -> list[str]:
    return [f"{indent}- [{', '.join(num(x) for x in row)}]" for row in M]


def to_kalibr_yaml(cals: Sequence[CameraCalibration]) -> str:
    """A camchain of ``cals`` (see the module docstring); UnsupportedByFormat if one cannot fit."""
    if not cals:
        raise ValueError("a camchain needs at least one camera")
    dists = {c.camera_id: _kalibr_distortion(c) for c in cals}
    roots = _roots(cals)
    ordered = _order(cals)
    lines: list[str] = []
    for n, c in enumerate(ordered):
        m = c.intrinsics
        dist_model, coeffs = dists[c.camera_id]
        lines.append(f"cam{n}:")
        if n > 0:
            r_prev, T_root_prev = roots[ordered[n - 1].camera_id]
            r_this, T_root_this = roots[c.camera_id]
            if r_this is not None and r_this == r_prev:
                lines += ["  T_cn_cnm1:", *_rows(invert(T_root_this) @ T_root_prev, "  ")]
        lines += [
            "  camera_model: pinhole",
            f"  distortion_coeffs: [{', '.join(num(x) for x in coeffs)}]",
            f"  distortion_model: {dist_model}",
            f"  intrinsics: [{', '.join(num(x) for x in (m.fx, m.fy, m.cx, m.cy))}]",
            f"  resolution: [{m.width}, {m.height}]",
            f"  rostopic: /{c.camera_id}/image_raw",
        ]
        meta: dict[str, Any] = {"camera_id": c.camera_id, "serial": c.serial}
        if c.has_extrinsics:
            meta["parent"] = c.parent
            meta["T_parent_camera"] = {"matrix": c.T_parent_camera.tolist()}
        meta["time_offset_s"] = c.time_offset_s
        meta["rms_px"] = c.rms_px
        block = yaml.safe_dump(
            {"calwatch": meta}, sort_keys=False, default_flow_style=None, width=100
        )
        lines += ["  " + ln for ln in block.rstrip("\n").splitlines()]
    return "\n".join(lines) + "\n"
