"""Robot FK ingest: ``POST /v1/rigs/{rig}/robot-states``, up to 10,000 states a request.

``links`` names links the rig knows (a camera's ``link`` in the config); another name, or one
over 64 characters or with characters a link name has not, is a 422 naming it.
"""

from __future__ import annotations

from typing import Annotated, Any

import numpy as np
from fastapi import APIRouter
from pydantic import BaseModel, ConfigDict, Field

from service.api.auth import role
from service.api.context import Ctx, RigId
from service.api.schemas import EPISODE_ID_PATTERN, RobotTime
from service.errors import BadInput, InvalidPose, NotFound
from service.geometry import T_from_quat_xyzw
from service.geometry.se3 import ORTHONORMAL_TOL

router = APIRouter(prefix="/v1/rigs/{rig}", tags=["ingest"])

MAX_STATES = 10_000
_QUAT_NORM_TOL = 1e-3
#: A link's name as URDFs and robot states spell them (letters, digits, ``_ - . : /``).
LINK_NAME_PATTERN = r"^[A-Za-z0-9_.:/-]{1,64}$"

LinkName = Annotated[str, Field(pattern=LINK_NAME_PATTERN)]


class _In(BaseModel):
    model_config = ConfigDict(extra="forbid", allow_inf_nan=False, strict=True)


class PoseIn(_In):
    """``{"matrix"}`` or ``{"translation", "quaternion_xyzw"}``; checked for the whole batch."""

    matrix: (
        Annotated[
            list[Annotated[list[float], Field(min_length=4, max_length=4)]],
            Field(min_length=4, max_length=4),
        ]
        | None
    ) = None
    translation: Annotated[list[float], Field(min_length=3, max_length=3)] | None = None
    quaternion_xyzw: Annotated[list[float], Field(min_length=4, max_length=4)] | None = None


class RobotStateIn(_In):
    timestamp: RobotTime = Field(description="robot time, float seconds")
    T_base_ee: PoseIn
    episode_id: Annotated[str, Field(pattern=EPISODE_ID_PATTERN)] | None = None
    links: Annotated[dict[LinkName, PoseIn], Field(max_length=32)] | None = None


class RobotStatesIn(_In):
    states: Annotated[list[RobotStateIn], Field(min_length=1, max_length=MAX_STATES)]


def _matrices(poses: list[PoseIn], where: str) -> np.ndarray[Any, np.dtype[np.float64]]:
    """(N, 4, 4) from validated pose bodies; InvalidPose naming the first bad one."""
    T = np.empty((len(poses), 4, 4))
    for i, p in enumerate(poses):
        if p.matrix is not None:
            if p.translation is not None or p.quaternion_xyzw is not None:
                raise InvalidPose(f"{where}[{i}]: give either matrix or translation + quaternion")
            T[i] = p.matrix
        elif p.translation is not None and p.quaternion_xyzw is not None:
            q = np.asarray(p.quaternion_xyzw)
            if abs(float(np.linalg.norm(q)) - 1.0) > _QUAT_NORM_TOL:
                raise InvalidPose(f"{where}[{i}]: quaternion_xyzw must have norm 1 (within 1e-3)")
            T[i] = T_from_quat_xyzw(p.translation, q)
        else:
            raise InvalidPose(
                f"{where}[{i}]: a pose needs matrix (4x4) or translation + quaternion_xyzw"
            )
    R = T[:, :3, :3]
    ortho = np.max(np.abs(np.swapaxes(R, 1, 2) @ R - np.eye(3)), axis=(1, 2))
    bad = np.any(T[:, 3] != [0.0, 0.0, 0.0, 1.0], axis=1)
    bad |= ~(ortho <= ORTHONORMAL_TOL) | (np.linalg.det(R) < 0)
    if np.any(bad):
        i = int(np.argmax(bad))
        raise InvalidPose(
            f"{where}[{i}] is not a rigid motion: the rotation must be orthonormal within 1e-6 "
            "with determinant +1 and the bottom row 0 0 0 1",
            details={"index": i},
        )
    return T


@router.post("/robot-states", status_code=202, **role("ingest"))
def post_robot_states(ctx: Ctx, rig: RigId, body: RobotStatesIn) -> dict[str, Any]:
    """Robot FK poses (``T_base_ee``, optional ``links``) in robot time; up to 10,000."""
    T = _matrices([s.T_base_ee for s in body.states], "states.T_base_ee")
    cfg = ctx.settings.rig(rig)
    known = cfg.links if cfg is not None else None  # None: not configured here, 404 below
    links: list[dict[str, Any] | None] = []
    for i, s in enumerate(body.states):
        if s.links:
            names = list(s.links)
            unknown = sorted(set(names) - known) if known is not None else []
            if unknown and known is not None:
                raise BadInput(
                    f"states[{i}].links: rig {rig!r} has no link {unknown[0]!r}; its links (a "
                    f"camera's link in the config): {', '.join(sorted(known)) or 'none'}",
                    details={"index": i, "unknown": unknown, "links": sorted(known)},
                )
            L = _matrices([s.links[n] for n in names], f"states[{i}].links")
            links.append({n: {"matrix": L[k].tolist()} for k, n in enumerate(names)})
        else:
            links.append(None)
    with ctx.db.write() as uow:
        uow.rigs.require(rig)
        episodes: dict[str, int] = {}
        for eid in {s.episode_id for s in body.states if s.episode_id is not None}:
            ep = uow.frames.episode(rig, eid)
            if ep is None:
                raise NotFound(
                    f"rig {rig!r} has no episode {eid!r}; start it first or leave episode_id out",
                    details={"episode_id": eid},
                )
            episodes[eid] = ep.pk
        rows = [
            {
                "timestamp": s.timestamp,
                "T_base_ee": T[i].tolist(),
                "links": links[i],
                "episode_pk": episodes.get(s.episode_id) if s.episode_id else None,
            }
            for i, s in enumerate(body.states)
        ]
        n = uow.robot_states.add_many(rig, rows)
    from service.daemon.metrics import ROBOT_STATES  # here: the daemon package imports the API

    ROBOT_STATES.labels(rig).inc(n)
    return {"accepted": n}
