"""From the settled frames of every pose to a validated rig solution (compute only, no I/O).

Per pose and camera, each of the ``frames_per_pose`` frames is searched for the board; frames
with fewer than half its corners are dropped (with why), and the corners seen in every kept
frame are averaged (the robot stands still, so this only lowers noise). Poses are split into the
solve set and ``holdout`` evenly spread held-out poses; the rig solve (hand-eye for wrist
cameras, the board's pose in the base for fixed ones, one joint refinement) runs on the first,
validation on the second. Validation adds, per camera, the share of poses with a usable view
(``detections``: too few detections fail the run).
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import NDArray

from service.calibration.model import CameraCalibration
from service.calibration.rig import RigCamera, RigSolution, RigView, solve_rig
from service.calibration.validation import (
    Check,
    ValidationReport,
    ValidationThresholds,
    validate_rig,
)
from service.errors import BadInput, RecalibrationFailed
from service.recalibration.collector import CollectedFrame
from service.vision.camera import CameraModel
from service.vision.charuco import (
    MIN_CORNER_FRACTION,
    CharucoDetection,
    detect_charuco,
    drop_reason,
)
from service.vision.targets import CharucoSpec

Array = NDArray[np.float64]

#: A camera must see the board (half its corners) at this share of the poses.
MIN_DETECTION_FRACTION = 0.5


@dataclass(frozen=True, slots=True, kw_only=True)
class PoseViews:
    """What one pose gave: the robot pose, a view per camera that saw the board, and drops."""

    index: int
    T_base_ee: Array = field(repr=False)  # (4, 4) as the robot reported it
    views: Mapping[str, CharucoDetection] = field(repr=False)
    dropped: Mapping[str, str] = field(default_factory=dict)  # camera -> why no view


def combine_detections(dets: Sequence[CharucoDetection]) -> CharucoDetection:
    """The corners seen in every detection, averaged over them ((N, 2) px)."""
    common = set(dets[0].ids.tolist())
    for d in dets[1:]:
        common &= set(d.ids.tolist())
    ids = np.array(sorted(common), dtype=np.int32)
    px = np.mean(
        np.stack([d.corners_px[np.searchsorted(d.ids, ids)] for d in dets]), axis=0
    ).reshape(-1, 2)
    return CharucoDetection(
        ids=ids,
        corners_px=px,
        n_markers=min(d.n_markers for d in dets),
        image_size=dets[0].image_size,
    )


def detect_pose(
    index: int,
    T_base_ee: Array,
    frames: Mapping[str, Sequence[CollectedFrame]],
    spec: CharucoSpec,
) -> PoseViews:
    """Detect the board in every camera's frames of one pose."""
    views: dict[str, CharucoDetection] = {}
    dropped: dict[str, str] = {}
    for camera_id, fs in frames.items():
        kept: list[CharucoDetection] = []
        reasons: list[str] = []
        for f in fs:
            det = detect_charuco(f.image_gray, spec)
            why = drop_reason(det, spec, MIN_CORNER_FRACTION)
            if why is None:
                kept.append(det)
            else:
                reasons.append(why)
        if kept and kept[0].image_size != kept[-1].image_size:
            dropped[camera_id] = "frames of different sizes in one pose"
            continue
        if kept:
            combined = combine_detections(kept)
            if 2 * combined.n_corners >= spec.n_corners:
                views[camera_id] = combined
                continue
            reasons.append("the board moved between the frames of this pose")
        dropped[camera_id] = reasons[0] if reasons else "no frame"
    return PoseViews(index=index, T_base_ee=T_base_ee, views=views, dropped=dropped)


def holdout_indices(n_poses: int, holdout: int) -> tuple[int, ...]:
    """``holdout`` pose indices spread evenly over ``n_poses`` (never the first two)."""
    if holdout <= 0:
        return ()
    if holdout >= n_poses - 2:
        raise BadInput(
            f"holdout {holdout} leaves fewer than 3 of {n_poses} poses to solve from; lower "
            "recalibration.holdout or add poses"
        )
    step = n_poses / holdout
    return tuple(sorted({min(n_poses - 1, int((k + 0.5) * step) + 1) for k in range(holdout)}))


@dataclass(frozen=True, slots=True, kw_only=True)
class RigOutcome:
    """The solve and its validation: new camera calibrations and the report (JSON-ready)."""

    cameras: tuple[CameraCalibration, ...]
    solution: RigSolution
    report: ValidationReport
    holdout: tuple[int, ...]
    detections: Mapping[str, int]  # camera -> poses with a usable view
    dropped: Mapping[str, Mapping[int, str]]  # camera -> pose index -> why

    @property
    def passed(self) -> bool:
        return self.report.passed

    def report_json(self) -> dict[str, Any]:
        out = self.report.to_json()
        out["holdout_poses"] = list(self.holdout)
        out["detections"] = dict(self.detections)
        out["dropped"] = {c: {str(i): w for i, w in d.items()} for c, d in self.dropped.items()}
        out["solve"] = {
            "rms_px": dict(self.solution.rms_px),
            "uncertainty": self.solution.to_json()["uncertainty"],
            "T_base_board": {"matrix": self.solution.T_bparent_board.tolist()},
        }
        return out


def _scaled(model: CameraModel, size: tuple[int, int]) -> CameraModel:
    return model if (model.width, model.height) == size else model.scaled(*size)


def solve_and_validate(
    current: Sequence[CameraCalibration],
    poses: Sequence[PoseViews],
    spec: CharucoSpec,
    *,
    holdout: int,
    thresholds: ValidationThresholds | None = None,
) -> RigOutcome:
    """Solve the rig from the non-held-out poses and validate it on the held-out ones.

    ``current``: the active version's cameras (their intrinsics are kept; only the mountings
    are solved). Frames of another size than a camera's calibration use its intrinsics scaled
    to that size. Raises ``RecalibrationFailed`` when the solve itself cannot run.
    """
    n = len(poses)
    held = holdout_indices(n, holdout)
    by_id = {c.camera_id: c for c in current}
    sizes: dict[str, tuple[int, int]] = {}
    for p in poses:
        for cid, det in p.views.items():
            sizes.setdefault(cid, det.image_size)
    rig_cams = [
        RigCamera(
            camera_id=c.camera_id,
            intrinsics=_scaled(
                c.intrinsics, sizes.get(c.camera_id, (c.intrinsics.width, c.intrinsics.height))
            ),
            parent="ee" if c.parent == "ee" else "base",
            serial=c.serial,
        )
        for c in current
    ]
    Ts = [p.T_base_ee for p in poses]
    solve_views = [
        RigView(camera_id=cid, pose=p.index, detection=det)
        for p in poses
        if p.index not in held
        for cid, det in p.views.items()
        if cid in by_id
    ]
    held_views = [
        RigView(camera_id=cid, pose=p.index, detection=det)
        for p in poses
        if p.index in held
        for cid, det in p.views.items()
        if cid in by_id
    ]
    counts = {c.camera_id: sum(c.camera_id in p.views for p in poses) for c in current}
    dropped = {
        c.camera_id: {p.index: p.dropped[c.camera_id] for p in poses if c.camera_id in p.dropped}
        for c in current
    }
    blind = [cid for cid, k in counts.items() if k == 0]
    if blind:
        first = {cid: next(iter(dropped[cid].values()), "no frame") for cid in blind}
        raise RecalibrationFailed(
            f"camera {', '.join(blind)} never saw the board ({'; '.join(f'{c}: {w}' for c, w in first.items())}); "
            "check that the board is in view of every camera from the configured poses",
            details={"cameras": blind, "detections": counts},
        )
    try:
        sol = solve_rig(rig_cams, Ts, solve_views, spec, board_parent="base")
    except BadInput as e:
        raise RecalibrationFailed(
            f"the rig solve could not run: {e.message}", details={"detections": counts}
        ) from None
    report = validate_rig(sol, Ts, held_views, spec, thresholds)
    checks = list(report.checks)
    for cid, k in counts.items():
        share = k / n if n else 0.0
        checks.append(
            Check(
                name="detections",
                camera_id=cid,
                value=share,
                threshold=MIN_DETECTION_FRACTION,
                unit="fraction",
                passed=share >= MIN_DETECTION_FRACTION,
            )
        )
        if held and not any(v.camera_id == cid for v in held_views):
            checks.append(
                Check(
                    name="heldout_views",
                    camera_id=cid,
                    value=0.0,
                    threshold=1.0,
                    unit="views",
                    passed=False,
                )
            )
    report = ValidationReport(checks=tuple(checks))
    cams = tuple(
        CameraCalibration(
            camera_id=c.camera_id,
            serial=c.serial,
            intrinsics=c.intrinsics,
            parent=c.parent,
            T_parent_camera=sol.cameras[c.camera_id].T_parent_camera,
            rms_px=sol.rms_px.get(c.camera_id),
            time_offset_s=c.time_offset_s,
        )
        for c in current
    )
    return RigOutcome(
        cameras=cams,
        solution=sol,
        report=report,
        holdout=held,
        detections=counts,
        dropped=dropped,
    )
