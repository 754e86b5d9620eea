"""Intrinsics capture design: Cramer-Rao 1-sigma of cx, cy, fx and of the projection over the
full image, for 20 views at 0.2 px corner noise, per lens model (1280x720), from the Jacobian of
the true projections (no rendering, no solve).

Rows compare the old capture (a 12x8-square board, whole in every view at 45-80 % of the image
width, mrcal-style) with the chosen one (``calib_sim.INTRINSICS_SPEC``, 36x20 squares, filling
the image, ``calib_sim.intrinsics_poses``). Measured (seeds 1-2): cx 0.72 -> 0.12 px (pinhole), 0.73 -> 0.11 px
(rational), 0.33 -> 0.05 px (fisheye).
"""

from __future__ import annotations

import sys
from pathlib import Path
from typing import Any

import cv2
import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests" / "calibration"))

from calib_sim import (
    INTRINSICS_SPEC,
    camera_model,
    detectable_corners,
    intrinsics_poses,
    random_X,
)

from service.calibration.intrinsics_projection import PARAM_NAMES
from service.calibration.intrinsics_projection import (
    project_with_jacobian as _project_with_jacobian,
)
from service.vision.camera import CameraModel
from service.vision.targets import CharucoSpec

NOISE_PX = 0.2
SIZE = (1280, 720)
OLD_SPEC = CharucoSpec(
    squares_x=12,
    squares_y=8,
    square_length_m=0.045,
    marker_length_m=0.034,
    dictionary="DICT_4X4_100",
)


def _old_poses(cam: CameraModel, rng: np.random.Generator) -> list[np.ndarray]:
    """The previous capture: whole board at 80/60/45 % of the width, 30-45 degree tilts."""
    from service.geometry import make_T, rvec_to_R

    spec = OLD_SPEC
    w_m, h_m = spec.size_m()
    centre_b = np.array([w_m / 2, h_m / 2, 0.0])
    outline = np.array([[0, 0, 0], [w_m, 0, 0], [w_m, h_m, 0], [0, h_m, 0.0]])
    pts = np.vstack([spec.corners_board(), outline])
    W, H = cam.width, cam.height
    g = np.sqrt(0.5)
    axes = [(0, 1), (0, -1), (1, 0), (-1, 0), (g, g), (g, -g), (-g, g)]
    corners = [(-1, -1), (1, -1), (1, 1), (-1, 1)]
    edges = [(0, -1), (1, 0), (0, 1), (-1, 0)]
    plan = [(0.8, (0.0, 0.0), axes[k - 1] if k else axes[5], 45.0) for k in range(6)]
    plan += [(0.6, a, axes[k % 7], 35.0) for k, a in enumerate([*corners, *edges, (0.0, 0.0)])]
    plan += [(0.45, a, axes[(k + 3) % 7], 30.0) for k, a in enumerate([*corners, (0.0, 0.0)])]
    out = []
    for frac, aim, ax, tilt_deg in plan:
        d = cam.fx * w_m / (frac * W)
        a = np.array(ax) / np.linalg.norm(ax)
        tilt = np.radians(tilt_deg + rng.uniform(-3, 3))
        R_t = rvec_to_R(tilt * np.array([a[0], a[1], 0.0])) @ rvec_to_R(
            [0, 0, np.radians(rng.uniform(-20, 20))]
        )
        for t in np.linspace(1.0, 0.0, 41):
            ray = np.append(
                cam.normalize(np.array([[W / 2 + t * aim[0] * W / 2, H / 2 + t * aim[1] * H / 2]]))[
                    0
                ],
                1.0,
            )
            ray /= np.linalg.norm(ray)
            axis = np.cross([0.0, 0.0, 1.0], ray)
            s = float(np.linalg.norm(axis))
            R = (rvec_to_R(axis / s * np.arcsin(min(s, 1.0))) if s > 1e-12 else np.eye(3)) @ R_t
            T = None
            for dd in d * np.array([1.0, 1.1, 1.2, 1.35, 1.5, 1.7]):
                cand = make_T(R, ray * dd - R @ centre_b)
                px = cam.project(pts @ R.T + cand[:3, 3])
                if np.all(np.isfinite(px)) and np.all(px >= 6) and np.all(px <= [W - 7, H - 7]):
                    T = cand
                    break
            if T is not None:
                out.append(T)
                break
    return out


def crlb(
    cam: CameraModel, spec: CharucoSpec, poses: list[np.ndarray], masks: list[np.ndarray]
) -> dict[str, float]:
    """1-sigma of fx, cx, cy (px) and the expected projection rms over a 20 px grid of the full
    image (the rotation the extrinsics absorb projected out), at NOISE_PX per axis."""
    model = cam.model
    obj = spec.corners_board()
    n = len(PARAM_NAMES[model])
    M = len(poses)
    rows = []
    for v, (T, ok) in enumerate(zip(poses, masks, strict=True)):
        rvec = cv2.Rodrigues(T[:3, :3])[0].reshape(3)
        _, Ji, Je = _project_with_jacobian(model, obj[ok], rvec, T[:3, 3], cam.K, cam.dist)  # type: ignore[arg-type]
        b = np.zeros((Ji.shape[0], n + 6 * M))
        b[:, :n] = Ji
        b[:, n + 6 * v : n + 6 * v + 6] = Je
        rows.append(b)
    J = np.vstack(rows)
    sc = np.linalg.norm(J, axis=0)
    Rq = np.linalg.qr(J / sc, mode="r")
    Ri = np.linalg.solve(Rq, np.eye(len(Rq)))
    C = ((Ri @ Ri.T) / np.outer(sc, sc))[:n, :n] * NOISE_PX**2
    us = np.linspace(0, cam.width - 1, 65)
    vs = np.linspace(0, cam.height - 1, 37)
    g = np.array([(u, v) for v in vs for u in us])
    rays = np.column_stack([cam.normalize(g), np.ones(len(g))])
    _, Gi, Ge = _project_with_jacobian(model, rays, np.zeros(3), np.zeros(3), cam.K, cam.dist)  # type: ignore[arg-type]
    Gr = Ge[:, :3]
    A = Gi - Gr @ (np.linalg.pinv(Gr) @ Gi)
    s = np.sqrt(np.diag(C))
    return {
        "fx": float(s[0]),
        "cx": float(s[2]),
        "cy": float(s[3]),
        "projection": float(np.sqrt(np.trace(A @ C @ A.T) / len(g))),
        "corners": float(sum(int(m.sum()) for m in masks)),
    }


def _design(name: str, model: str, seed: int) -> dict[str, float]:
    cam = camera_model(model, SIZE)
    rng = np.random.default_rng([seed, 4])
    random_X(rng)
    if name == "old":
        poses = _old_poses(cam, rng)
        masks = [np.ones(OLD_SPEC.n_corners, dtype=bool)] * len(poses)
        return crlb(cam, OLD_SPEC, poses, masks)
    poses = intrinsics_poses(cam, rng, spec=INTRINSICS_SPEC)
    masks = [detectable_corners(cam, INTRINSICS_SPEC, T) for T in poses]
    return crlb(cam, INTRINSICS_SPEC, poses, masks)


def run(quick: bool = False) -> list[dict[str, Any]]:
    seeds = (1,) if quick else (1, 2)
    rows: list[dict[str, Any]] = []
    for design in ("old", "chosen"):
        for model in ("pinhole", "rational", "fisheye"):
            rs = [_design(design, model, s) for s in seeds]
            for key, unit in (("cx", "px"), ("cy", "px"), ("fx", "px"), ("projection", "px")):
                rows.append(
                    {
                        "benchmark": "intrinsics_design",
                        "metric": f"{design}_{model}_sigma_{key}",
                        "value": round(float(np.sqrt(np.mean([r[key] ** 2 for r in rs]))), 4),
                        "unit": unit,
                        "note": f"20 views, 0.2 px, {int(rs[0]['corners'])} corners, seeds {seeds}",
                    }
                )
    return rows


if __name__ == "__main__":
    for row in run(quick="--quick" in sys.argv):
        print(f"{row['metric']:40s} {row['value']:8.4f} {row['unit']}  {row['note']}")
