"""A small rig for the ingest tests: one fixed and one wrist camera at 640x480, four 60 mm tags.

The scene is rendered by service.sim; the configuration (rig ``bench``) and the calibration
import body describe its nominal cameras, with no tag references, so the first analysed
episode establishes them. Tokens are config/example.yaml's development tokens.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import cv2
import numpy as np
from numpy.typing import NDArray

from service.config import Settings, load_settings
from service.geometry import make_T, rvec_to_R
from service.sim import look_at, render_frame
from service.sim.perturb import Perturbation
from service.sim.scene import Scene, SimCamera, SimTag
from service.vision.camera import CameraModel

Array = NDArray[np.float64]

EXAMPLE = Path(__file__).resolve().parents[2] / "config" / "example.yaml"
TOKENS = {"read": "dev-read-token", "ingest": "dev-ingest-token", "admin": "dev-admin-token"}
RIG = "bench"
WIDTH, HEIGHT = 640, 480
TAG_SIZE_M = 0.06
TAG_IDS = (0, 1, 2, 3)
TAG_CENTRE = np.array([0.55, 0.0, 0.0])
T_BASE_FIXED = look_at([0.55, -0.6, 0.55], TAG_CENTRE)
T_EE_WRIST = make_T(rvec_to_R([0.0, 0.0, 0.3]), [0.05, 0.0, 0.03])
R_BASE_EE_DOWN = rvec_to_R([np.pi, 0.0, 0.0])
#: Robot time of simulated time 0 (Unix-like seconds, as robots stamp).
TIME_BASE_S = 1_765_000_000.0


def auth(role: str) -> dict[str, str]:
    return {"Authorization": f"Bearer {TOKENS[role]}"}


def _pinhole(fx: float, k1: float) -> CameraModel:
    K = np.array([[fx, 0, (WIDTH - 1) / 2], [0, fx, (HEIGHT - 1) / 2], [0, 0, 1.0]])
    return CameraModel(
        model="pinhole", width=WIDTH, height=HEIGHT, K=K, dist=np.array([k1, 0, 0, 0, 0.0])
    )


FIXED_MODEL = _pinhole(700.0, 0.01)
WRIST_MODEL = _pinhole(520.0, -0.03)


def tags() -> tuple[SimTag, ...]:
    return tuple(
        SimTag(
            tag_id=i,
            size_m=TAG_SIZE_M,
            parent="base",
            T_parent_tag=make_T(
                np.eye(3),
                TAG_CENTRE + np.array([0.1 * (i % 2 * 2 - 1), 0.1 * (i // 2 * 2 - 1), 0.0]),
            ),
        )
        for i in TAG_IDS
    )


def scene(perturbations: tuple[Perturbation, ...] = ()) -> Scene:
    return Scene(
        cameras=(
            SimCamera(
                camera_id="fixed", model=FIXED_MODEL, parent="base", T_parent_camera=T_BASE_FIXED
            ),
            SimCamera(
                camera_id="wrist", model=WRIST_MODEL, parent="ee", T_parent_camera=T_EE_WRIST
            ),
        ),
        tags=tags(),
        perturbations=perturbations,
        table_z_m=None,
    )


def ee_pose(t_s: float) -> Array:
    """The ee pointing down 0.45 m over the tags, on a 6 cm circle at 0.3 m/s, slowly yawing."""
    radius, speed = 0.06, 0.3
    w = speed / radius
    T = np.eye(4)
    T[:3, :3] = rvec_to_R([0, 0, 0.15 * np.sin(0.7 * t_s)]) @ R_BASE_EE_DOWN
    T[:3, 3] = TAG_CENTRE + np.array(
        [radius * np.cos(w * t_s) - 0.05, radius * np.sin(w * t_s), 0.45]
    )
    return T


def settings(
    tmp_path: Path,
    db_url: str | None = None,
    *,
    monitoring: dict[str, Any] | None = None,
    **ingest: Any,
) -> Settings:
    """Rig ``bench`` on ``db_url`` (default: SQLite in ``tmp_path``); ``monitoring`` and
    ``ingest`` override those sections."""
    example = load_settings(EXAMPLE, {})
    doc: dict[str, Any] = {
        "database_url": db_url or f"sqlite:///{tmp_path}/calwatch.db",
        "spool_dir": str(tmp_path / "spool"),
        "rigs": [
            {
                "id": RIG,
                "robot": {"adapter": "none"},
                "cameras": [
                    {"id": "fixed", "role": "fixed", "width": WIDTH, "height": HEIGHT},
                    {"id": "wrist", "role": "wrist", "width": WIDTH, "height": HEIGHT},
                ],
                "fixed_tags": {"family": "tag36h11", "size": TAG_SIZE_M, "ids": list(TAG_IDS)},
                "monitoring": {"sample_hz": 5, "stale_after_s": 5, **(monitoring or {})},
            }
        ],
        "auth": example.auth.model_dump(),
        "ingest": {"min_free_bytes": 0, **ingest},
    }
    return Settings.model_validate(doc)


def camera_json(c: SimCamera, camera_id: str | None = None) -> dict[str, Any]:
    """A scene camera as an import body's camera (under ``camera_id``, default its own)."""
    return {
        "camera_id": camera_id or c.camera_id,
        "width": c.model.width,
        "height": c.model.height,
        "model": c.model.model,
        "K": c.model.K.tolist(),
        "dist": c.model.dist.tolist(),
        "rms_px": 0.2,
        "parent": c.parent,
        "T_parent_camera": {"matrix": c.T_parent_camera.tolist()},
    }


def calibration_body() -> dict[str, Any]:
    """The nominal cameras of :func:`scene` as an import body (no tag references)."""
    return {"cameras": [camera_json(c) for c in scene().cameras]}


def fixed_png(t_s: float = 0.0, seed: int = 0, sc: Scene | None = None) -> bytes:
    img = render_frame(sc or scene(), "fixed", ee_pose(t_s), t_s, np.random.default_rng(seed))
    ok, buf = cv2.imencode(".png", img)
    assert ok
    return bytes(buf.tobytes())


def multipart(meta: dict[str, Any], image: bytes, ctype: str = "image/png") -> dict[str, Any]:
    import json

    return {
        "files": {
            "meta": (None, json.dumps(meta).encode(), "application/json"),
            "image": ("frame", image, ctype),
        }
    }
