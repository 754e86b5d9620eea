"""Validation of a rig calibration on views it was not solved from, each check pass/fail.

- Held-out reprojection: the board corners predicted through the chain (robot pose, camera
  pose, board pose) against their detections, per camera: rms in px, and in mm on the board
  (each detected corner's ray cut with the predicted board plane, against the corner).
- Cross-camera consistency: at every pose where two cameras see the board, the board's pose in
  the base frame from each (camera calibration x PnP) must agree within ``consistency_mm`` /
  ``consistency_deg`` (the seeds' 3 mm / 1 degree). The statistic is the worst pose: every pose
  must agree.
- Robot projection test: over every held-out corner of every camera, the mean projection error
  below ``projection_mean_px`` (3) and the largest below ``projection_max_px`` (8).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from itertools import combinations
from typing import Any

import numpy as np
from numpy.typing import NDArray

from service.calibration.rig import RigSolution, RigView, link_between
from service.geometry import invert, rotation_angle_rad
from service.vision.charuco import board_pose
from service.vision.targets import CharucoSpec

Array = NDArray[np.float64]


@dataclass(frozen=True, slots=True, kw_only=True)
class ValidationThresholds:
    """Pass/fail limits (configurable per rig)."""

    heldout_rms_px: float = 1.0
    heldout_mm: float = 1.0
    consistency_mm: float = 3.0
    consistency_deg: float = 1.0
    projection_mean_px: float = 3.0
    projection_max_px: float = 8.0


@dataclass(frozen=True, slots=True, kw_only=True)
class Check:
    """One measured figure against its limit."""

    name: str
    camera_id: str | None
    value: float
    threshold: float
    unit: str
    passed: bool

    def to_json(self) -> dict[str, Any]:
        return {
            "name": self.name,
            "camera_id": self.camera_id,
            "value": self.value,
            "threshold": self.threshold,
            "unit": self.unit,
            "passed": self.passed,
        }


@dataclass(frozen=True, slots=True, kw_only=True)
class ValidationReport:
    checks: tuple[Check, ...]

    @property
    def passed(self) -> bool:
        return all(c.passed for c in self.checks)

    def failed(self) -> tuple[Check, ...]:
        return tuple(c for c in self.checks if not c.passed)

    def to_json(self) -> dict[str, Any]:
        return {"passed": self.passed, "checks": [c.to_json() for c in self.checks]}


def check(name: str, cam: str | None, value: float, limit: float, unit: str) -> Check:
    """A check that passes when ``value`` is finite and below ``limit``."""
    return Check(
        name=name,
        camera_id=cam,
        value=float(value),
        threshold=float(limit),
        unit=unit,
        passed=bool(np.isfinite(value) and value < limit),
    )


def _link(link: str, T_base_ee: Array) -> Array:
    if link == "same":
        return np.eye(4)
    return T_base_ee if link == "base_ee" else invert(T_base_ee)


def predicted_T_camera_board(sol: RigSolution, view: RigView, T_base_ee: Array) -> Array:
    """(4, 4) the board in the camera through the calibrated chain at that robot pose."""
    cal = sol.cameras[view.camera_id]
    link = link_between(cal.parent, sol.board_parent)
    return invert(cal.T_parent_camera) @ _link(link, T_base_ee) @ sol.T_bparent_board


def view_errors(
    sol: RigSolution, view: RigView, T_base_ee: Array, spec: CharucoSpec
) -> tuple[Array, Array]:
    """Per corner of one view: projection error (N,) px and on-board error (N,) metres."""
    cal = sol.cameras[view.camera_id]
    T_cb = predicted_T_camera_board(sol, view, T_base_ee)
    obj = view.detection.object_points(spec)  # (N, 3)
    p_cam = obj @ T_cb[:3, :3].T + T_cb[:3, 3]
    err_px = np.linalg.norm(cal.intrinsics.project(p_cam) - view.detection.corners_px, axis=1)
    # Each detected corner's ray, cut with the predicted board plane (z = 0 in the board frame).
    rays = np.column_stack([cal.intrinsics.normalize(view.detection.corners_px), np.ones(len(obj))])
    n = T_cb[:3, 2]
    d = float(n @ T_cb[:3, 3])
    s = d / (rays @ n)
    hit = rays * s[:, None]
    err_m = np.linalg.norm(hit - p_cam, axis=1)
    return err_px, err_m


def validate_rig(
    sol: RigSolution,
    T_base_ee: Sequence[Array],
    views: Sequence[RigView],
    spec: CharucoSpec,
    thresholds: ValidationThresholds | None = None,
) -> ValidationReport:
    """Every check on held-out ``views`` (detections not used by the solve)."""
    th = thresholds or ValidationThresholds()
    Ts = [np.asarray(T, dtype=np.float64) for T in T_base_ee]
    checks: list[Check] = []
    all_px: list[Array] = []
    for cid in sol.cameras:
        mine = [v for v in views if v.camera_id == cid]
        if not mine:
            continue
        e_px, e_m = zip(*(view_errors(sol, v, Ts[v.pose], spec) for v in mine), strict=True)
        px = np.concatenate(e_px)
        mm = np.concatenate(e_m) * 1000.0
        all_px.append(px)
        checks.append(
            check(
                "heldout_reprojection_rms",
                cid,
                float(np.sqrt(np.mean(px**2))),
                th.heldout_rms_px,
                "px",
            )
        )
        checks.append(
            check("heldout_reprojection_mm", cid, float(np.mean(mm)), th.heldout_mm, "mm")
        )
    # cross-camera consistency
    by_pose: dict[int, list[RigView]] = {}
    for v in views:
        by_pose.setdefault(v.pose, []).append(v)
    worst: dict[tuple[str, str], tuple[float, float]] = {}
    for pose, vs in by_pose.items():
        boards: dict[str, Array] = {}
        for v in vs:
            cal = sol.cameras[v.camera_id]
            try:
                T_cb = board_pose(v.detection, spec, cal.intrinsics).T_camera_board
            except ValueError:
                continue
            T_base_parent = Ts[pose] if cal.parent == "ee" else np.eye(4)
            boards[v.camera_id] = T_base_parent @ cal.T_parent_camera @ T_cb
        for a, b in combinations(sorted(boards), 2):
            dt = float(np.linalg.norm(boards[a][:3, 3] - boards[b][:3, 3])) * 1000.0
            dr = float(np.degrees(rotation_angle_rad(boards[a][:3, :3], boards[b][:3, :3])))
            old = worst.get((a, b), (0.0, 0.0))
            worst[(a, b)] = (max(old[0], dt), max(old[1], dr))
    for (a, b), (dt, dr) in sorted(worst.items()):
        checks.append(check("consistency_translation", f"{a}/{b}", dt, th.consistency_mm, "mm"))
        checks.append(check("consistency_rotation", f"{a}/{b}", dr, th.consistency_deg, "deg"))
    if all_px:
        px = np.concatenate(all_px)
        checks.append(
            check("robot_projection_mean", None, float(px.mean()), th.projection_mean_px, "px")
        )
        checks.append(
            check("robot_projection_max", None, float(px.max()), th.projection_max_px, "px")
        )
    return ValidationReport(checks=tuple(checks))
