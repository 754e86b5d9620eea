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

from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

import cv2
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
from service.geometry import T_from_rvec_tvec, invert
from service.recalibration.collector import CollectedFrame
from service.vision.apriltag import detect_tags, expected_corners_px
from service.vision.camera import CameraModel
from service.vision.charuco import (
    MIN_CORNER_FRACTION,
    CharucoDetection,
    detect_charuco,
    drop_reason,
)
from service.vision.targets import CharucoSpec, tag_corners_tag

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
    #: camera -> the end-effector tag's corners in each frame that showed it, (K, 4, 2) px
    ee_tag_px: Mapping[str, Array] = field(default_factory=dict, repr=False)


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


@dataclass(frozen=True, slots=True, kw_only=True)
class EeTag:
    """The end-effector tag: a fallback target for fixed cameras that cannot read the board."""

    tag_id: int
    size_m: float
    T_ee_tag: Array = field(repr=False)  # (4, 4)


def _ee_tag_corners(
    frames: Sequence[CollectedFrame],
    tag: EeTag,
    camera: CameraModel,
    T_base_cam: Array,
    T_base_ee: Array,
) -> Array | None:
    """The ee tag's corners (K, 4, 2) in the frames that show it, searched where FK and the
    current calibration put it first."""
    T_cam_tag = invert(T_base_cam) @ T_base_ee @ tag.T_ee_tag
    if not (T_cam_tag[2, 3] > 0 and T_cam_tag[2, 2] < -0.2):
        return None  # behind the camera, or its printed face turned away (or edge-on)
    px = expected_corners_px(camera, T_cam_tag, tag.size_m)
    if not np.all(np.isfinite(px)):
        return None
    expected = {tag.tag_id: px}
    found: list[Array] = []
    for f in frames:
        dets = detect_tags(
            f.image_gray, camera, size_m={tag.tag_id: tag.size_m}, expected_px=expected
        )
        found.extend(d.corners_px for d in dets)
    return np.stack(found) if found else None


def detect_pose(
    index: int,
    T_base_ee: Array,
    frames: Mapping[str, Sequence[CollectedFrame]],
    spec: CharucoSpec,
    *,
    ee_tag: EeTag | None = None,
    fixed: Mapping[str, CameraCalibration] | None = None,
) -> PoseViews:
    """Detect the board in every camera's frames of one pose, and the ``ee_tag`` in the frames
    of the ``fixed`` cameras (their current calibration says where to look for it first)."""
    views: dict[str, CharucoDetection] = {}
    dropped: dict[str, str] = {}
    tags: dict[str, Array] = {}
    for camera_id, fs in frames.items():
        if ee_tag is not None and fixed is not None and camera_id in fixed and fs:
            cal = fixed[camera_id]
            size = (fs[0].image_gray.shape[1], fs[0].image_gray.shape[0])
            corners = _ee_tag_corners(
                fs, ee_tag, _scaled(cal.intrinsics, size), cal.T_parent_camera, T_base_ee
            )
            if corners is not None:
                tags[camera_id] = corners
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
    return PoseViews(index=index, T_base_ee=T_base_ee, views=views, dropped=dropped, ee_tag_px=tags)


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
    methods: Mapping[str, str]  # camera -> "board" | "ee_tag"
    rms_px: Mapping[str, float]  # camera -> fit rms (px)

    @property
    def passed(self) -> bool:
        return self.report.passed

    def report_json(self) -> dict[str, Any]:
        out = self.report.to_json()
        out["holdout_poses"] = list(self.holdout)
        out["detections"] = dict(self.detections)
        out["dropped"] = {c: {str(i): w for i, w in d.items()} for c, d in self.dropped.items()}
        out["solve"] = {
            "method": dict(self.methods),
            "rms_px": dict(self.rms_px),
            "uncertainty": self.solution.to_json()["uncertainty"],
            "T_base_board": {"matrix": self.solution.T_bparent_board.tolist()},
        }
        return out


def _scaled(model: CameraModel, size: tuple[int, int]) -> CameraModel:
    return model if (model.width, model.height) == size else model.scaled(*size)


MIN_EE_TAG_POSES = 3


def _ee_tag_points(
    Ts: Sequence[Array], tag: EeTag, views: Sequence[tuple[int, Array]]
) -> tuple[Array, Array]:
    """Base-frame corners (M, 3) of the ee tag at each view's robot pose, and their px (M, 2)."""
    P = tag_corners_tag(tag.size_m)  # (4, 3)
    obj, px = [], []
    for pose, corners in views:  # corners (K, 4, 2)
        T = Ts[pose] @ tag.T_ee_tag
        pts = P @ T[:3, :3].T + T[:3, 3]
        for c in corners:
            obj.append(pts)
            px.append(c)
    return np.vstack(obj), np.vstack(px)


def solve_from_ee_tag(
    model: CameraModel, Ts: Sequence[Array], tag: EeTag, views: Sequence[tuple[int, Array]]
) -> tuple[Array, float]:
    """T_base_camera of a fixed camera from the ee tag seen at several robot poses, and rms px.

    One PnP over every corner of every view (the tag's corners in the base frame through FK
    and ``T_ee_tag``): the poses spread the points over the workspace, which pins the camera
    far better than any single tag pose.
    """
    obj, px = _ee_tag_points(Ts, tag, views)
    norm = model.normalize(px).reshape(-1, 1, 2)
    ok, rvec, tvec = cv2.solvePnP(obj, norm, np.eye(3), None, flags=cv2.SOLVEPNP_SQPNP)
    if not ok:
        raise RecalibrationFailed("the end-effector tag views gave no camera pose (PnP failed)")
    rvec, tvec = cv2.solvePnPRefineLM(obj, norm, np.eye(3), None, rvec, tvec)
    T_cam_base = T_from_rvec_tvec(rvec.reshape(3), tvec.reshape(3))
    err = ee_tag_errors_px(model, invert(T_cam_base), Ts, tag, views)
    return invert(T_cam_base), float(np.sqrt(np.mean(err**2)))


def refine_with_ee_tag(
    model: CameraModel,
    T_base_cam: Array,
    board_obj_base: Array,
    board_px: Array,
    Ts: Sequence[Array],
    tag: EeTag,
    views: Sequence[tuple[int, Array]],
) -> tuple[Array, float]:
    """A fixed camera's pose from the board's corners (in base, (N, 3) / (N, 2) px) together
    with the ee tag's corners at several robot poses; starts from ``T_base_cam``.

    A board 1.2 m away fills a few percent of the image: its pose pins the camera's position
    well but its rotation only to ~0.1 degree, which is millimetres at the board. The tag,
    carried around the workspace, adds the lever arm that pins the rotation.
    """
    t_obj, t_px = _ee_tag_points(Ts, tag, views)
    obj = np.vstack([board_obj_base, t_obj])
    norm = model.normalize(np.vstack([board_px, t_px])).reshape(-1, 1, 2)
    T0 = invert(T_base_cam)
    rvec0, _ = cv2.Rodrigues(T0[:3, :3])
    rvec, tvec = cv2.solvePnPRefineLM(
        obj, norm, np.eye(3), None, rvec0.copy(), T0[:3, 3].reshape(3, 1).copy()
    )
    T_base_cam = invert(T_from_rvec_tvec(rvec.reshape(3), tvec.reshape(3)))
    T = invert(T_base_cam)
    pred = model.project(obj @ T[:3, :3].T + T[:3, 3])
    err = np.linalg.norm(pred - np.vstack([board_px, t_px]), axis=1)
    return T_base_cam, float(np.sqrt(np.mean(err**2)))


def ee_tag_errors_px(
    model: CameraModel,
    T_base_cam: Array,
    Ts: Sequence[Array],
    tag: EeTag,
    views: Sequence[tuple[int, Array]],
) -> Array:
    """(M,) px: each detected ee-tag corner against its projection through FK and the camera."""
    obj, px = _ee_tag_points(Ts, tag, views)
    T = invert(T_base_cam)
    pred = model.project(obj @ T[:3, :3].T + T[:3, 3])
    return np.asarray(np.linalg.norm(pred - px, axis=1), dtype=np.float64)


def solve_and_validate(
    current: Sequence[CameraCalibration],
    poses: Sequence[PoseViews],
    spec: CharucoSpec,
    *,
    holdout: int,
    thresholds: ValidationThresholds | None = None,
    ee_tag: EeTag | None = None,
    fk_accuracy: tuple[float, float] = (0.1, 0.01),
) -> RigOutcome:
    """Solve the rig from the non-held-out poses and validate it on the held-out ones.

    ``current``: the active version's cameras (their intrinsics are kept; only the mountings
    are solved). Frames of another size than a camera's calibration use its intrinsics scaled
    to that size. A fixed camera that sees the board at fewer than half the poses but the
    ``ee_tag`` at 3 or more is solved from the tag instead (``method: ee_tag`` in the report).
    ``fk_accuracy``: the robot's FK accuracy (mm, degrees; 1 sigma per axis) the solve models.
    Raises ``RecalibrationFailed`` when the solve itself cannot run.
    """
    th = thresholds or ValidationThresholds()
    n = len(poses)
    held = holdout_indices(n, holdout)
    sizes: dict[str, tuple[int, int]] = {}
    for p in poses:
        for cid, det in p.views.items():
            sizes.setdefault(cid, det.image_size)
    models = {
        c.camera_id: _scaled(
            c.intrinsics, sizes.get(c.camera_id, (c.intrinsics.width, c.intrinsics.height))
        )
        for c in current
    }
    Ts = [p.T_base_ee for p in poses]
    counts = {c.camera_id: sum(c.camera_id in p.views for p in poses) for c in current}
    tag_counts = {c.camera_id: sum(c.camera_id in p.ee_tag_px for p in poses) for c in current}
    dropped = {
        c.camera_id: {p.index: p.dropped[c.camera_id] for p in poses if c.camera_id in p.dropped}
        for c in current
    }
    by_tag = {
        c.camera_id
        for c in current
        if ee_tag is not None
        and c.parent == "base"
        and counts[c.camera_id] < MIN_DETECTION_FRACTION * n
        and sum(c.camera_id in p.ee_tag_px for p in poses if p.index not in held)
        >= MIN_EE_TAG_POSES
    }
    by_board = [c for c in current if c.camera_id not in by_tag]
    blind = [c.camera_id for c in by_board if counts[c.camera_id] == 0]
    if blind:
        first = {cid: next(iter(dropped[cid].values()), "no frame") for cid in blind}
        why = "; ".join(f"{c}: {w}" for c, w in first.items())
        raise RecalibrationFailed(
            f"camera {', '.join(blind)} never saw the board ({why}); check that the board is "
            "in view of every camera from the configured poses",
            details={"cameras": blind, "detections": counts, "ee_tag_views": tag_counts},
        )
    board_ids = {c.camera_id for c in by_board}

    def board_views(keep: Callable[[int], bool]) -> list[RigView]:
        return [
            RigView(camera_id=cid, pose=p.index, detection=det)
            for p in poses
            if keep(p.index)
            for cid, det in p.views.items()
            if cid in board_ids
        ]

    solve_views = board_views(lambda i: i not in held)
    held_views = board_views(lambda i: i in held)
    rig_cams = [
        RigCamera(
            camera_id=c.camera_id,
            intrinsics=models[c.camera_id],
            parent="ee" if c.parent == "ee" else "base",
            serial=c.serial,
        )
        for c in by_board
    ]
    try:
        sol = solve_rig(
            rig_cams,
            Ts,
            solve_views,
            spec,
            board_parent="base",
            robot_sigma_mm=fk_accuracy[0],
            robot_sigma_deg=fk_accuracy[1],
        )
    except BadInput as e:
        raise RecalibrationFailed(
            f"the rig solve could not run: {e.message}", details={"detections": counts}
        ) from None
    report = validate_rig(sol, Ts, held_views, spec, th)
    checks = list(report.checks)
    mounts = {cid: cal.T_parent_camera for cid, cal in sol.cameras.items()}
    rms = dict(sol.rms_px)
    methods = {cid: "board" for cid in board_ids}
    for c in by_board:
        cid = c.camera_id
        fit = [
            (p.index, p.ee_tag_px[cid]) for p in poses if cid in p.ee_tag_px and p.index not in held
        ]
        if c.parent != "base" or ee_tag is None or len(fit) < MIN_EE_TAG_POSES:
            continue
        mine = [v for v in solve_views if v.camera_id == cid]
        T_bb = sol.T_bparent_board
        b_obj = (
            np.vstack([v.detection.object_points(spec) for v in mine]) @ T_bb[:3, :3].T
            + T_bb[:3, 3]
        )
        b_px = np.vstack([v.detection.corners_px for v in mine])
        mounts[cid], rms[cid] = refine_with_ee_tag(
            models[cid], mounts[cid], b_obj, b_px, Ts, ee_tag, fit
        )
        methods[cid] = "board+ee_tag"
    for cid in sorted(by_tag):
        assert ee_tag is not None
        fit = [
            (p.index, p.ee_tag_px[cid]) for p in poses if cid in p.ee_tag_px and p.index not in held
        ]
        check = [
            (p.index, p.ee_tag_px[cid]) for p in poses if cid in p.ee_tag_px and p.index in held
        ]
        mounts[cid], rms[cid] = solve_from_ee_tag(models[cid], Ts, ee_tag, fit)
        methods[cid] = "ee_tag"
        if check:
            err = ee_tag_errors_px(models[cid], mounts[cid], Ts, ee_tag, check)
            value = float(np.sqrt(np.mean(err**2)))
            checks.append(
                Check(
                    name="heldout_ee_tag_rms",
                    camera_id=cid,
                    value=value,
                    threshold=th.heldout_rms_px,
                    unit="px",
                    passed=bool(value < th.heldout_rms_px),
                )
            )
        elif held:
            checks.append(
                Check(
                    name="heldout_views", camera_id=cid, value=0.0, threshold=1.0,
                    unit="views", passed=False,
                )
            )  # fmt: skip
    for cid in sorted(board_ids):
        share = counts[cid] / n if n else 0.0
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
                    name="heldout_views", camera_id=cid, value=0.0, threshold=1.0,
                    unit="views", passed=False,
                )
            )  # fmt: skip
    cams = tuple(
        CameraCalibration(
            camera_id=c.camera_id,
            serial=c.serial,
            intrinsics=c.intrinsics,
            parent=c.parent,
            T_parent_camera=mounts[c.camera_id],
            rms_px=rms.get(c.camera_id),
            time_offset_s=c.time_offset_s,
        )
        for c in current
    )
    return RigOutcome(
        cameras=cams,
        solution=sol,
        report=ValidationReport(checks=tuple(checks)),
        holdout=held,
        detections=counts,
        dropped=dropped,
        methods=methods,
        rms_px=rms,
    )
