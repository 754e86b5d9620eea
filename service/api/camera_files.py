"""Camera files on the API: one camera or a version in any format out, any of them back in.

Out (:func:`camera_response`): ``json`` (API.md's objects), ``ros``, ``opencv``, ``kalibr``
(every camera given), ``mrcal`` (one camera), each after an optional crop then resize.

In (:class:`ImportRoute`): the import route's body may be what any GET returned for a version,
unchanged: the version object (its read-only keys ignored, poses in both forms checked to agree),
one camera object, the LeRobot columns, or a camera file of any format (ROS, OpenCV YAML/XML,
Kalibr camchain, mrcal, calwatch YAML) in a non-JSON body. The route class rewrites such a body
into the import's JSON before FastAPI validates it; a camera whose file carries no mounting is
marked so that the route keeps that camera's mounting from the active version. Only an admin's
body is parsed (anyone else gets the route's 401 / 403 untouched), and an unreadable file is
reported by :func:`deferred_file_error`, after authentication.
"""

from __future__ import annotations

import json
from collections.abc import Callable, Coroutine, Mapping, Sequence
from typing import Any, Literal

import numpy as np
from fastapi import Request
from fastapi.responses import JSONResponse, Response
from fastapi.routing import APIRoute

from service.api.auth import ROLE_RANK
from service.api.render import camera_json, version_json
from service.calibration.formats import (
    InvalidCalibrationFile,
    dump_camera,
    dump_cameras,
    load_camera_file,
    load_camera_files,
)
from service.calibration.formats._parse import parse
from service.calibration.formats.calwatch import pose_matrix
from service.calibration.formats.mrcal import is_cameramodel
from service.calibration.model import CameraCalibration
from service.calibration.resize import Crop, adjust, parse_crop
from service.errors import BadInput, CalwatchError, NotFound
from service.storage import VersionRecord

CameraFormat = Literal["json", "ros", "opencv", "kalibr", "mrcal"]
_MEDIA = {
    "ros": "application/yaml",
    "opencv": "application/yaml",
    "kalibr": "application/yaml",
    "mrcal": "text/plain; charset=utf-8",
}
_SUFFIX = {
    "ros": ".ros.yaml",
    "opencv": ".opencv.yaml",
    "kalibr": ".kalibr.yaml",
    "mrcal": ".cameramodel",
}
#: Keys of a version that the API gives and an import does not take.
_READ_ONLY = (
    "id",
    "rig_id",
    "created_at",
    "source",
    "status",
    "activated_at",
    "superseded_at",
    "parent_id",
    "validation",
)
#: ``request.scope`` keys the route class leaves for the handler.
PENDING_POSES = "calwatch.import.pose_from_active"
FILE_ERROR = "calwatch.import.file_error"


# ---------------------------------------------------------------------------------------------
# out


def select(
    cams: Sequence[CameraCalibration],
    *,
    camera: str | None,
    width: int | None,
    height: int | None,
    crop: str | None,
) -> list[CameraCalibration]:
    """The cameras asked for, each cropped then resized as asked."""
    if (width is None) != (height is None):
        raise BadInput("give both width and height to rescale, or neither")
    chosen = list(cams)
    if camera is not None:
        chosen = [c for c in cams if c.camera_id == camera]
        if not chosen:
            raise NotFound(
                f"the version has no camera {camera!r}; it has "
                f"{', '.join(c.camera_id for c in cams)}",
                details={"camera_id": camera},
            )
    box: Crop | None = None if crop is None else parse_crop(crop)
    size = None if width is None or height is None else (width, height)
    if (box is not None or size is not None) and len(chosen) > 1:
        raise BadInput(
            "width, height and crop apply to one camera's image; add &camera=ID (one of "
            f"{', '.join(c.camera_id for c in chosen)})"
        )
    return [adjust(c, crop=box, size=size) for c in chosen]


def camera_response(cams: Sequence[CameraCalibration], fmt: CameraFormat) -> Response:
    """``cams`` in ``fmt`` (``json`` of one camera: its object; of several: a list)."""
    if fmt == "json":
        if len(cams) == 1:
            return JSONResponse(camera_json(cams[0]))
        return JSONResponse({"cameras": [camera_json(c) for c in cams]})
    if fmt != "kalibr" and len(cams) != 1:
        raise BadInput(
            f"format={fmt} holds one camera; add &camera=ID (one of "
            f"{', '.join(c.camera_id for c in cams)}), or use format=kalibr for every camera"
        )
    text = dump_cameras(cams, fmt) if fmt == "kalibr" else dump_camera(cams[0], fmt)
    name = (cams[0].camera_id if len(cams) == 1 else "camchain") + _SUFFIX[fmt]
    return Response(
        text,
        media_type=_MEDIA[fmt],
        headers={"Content-Disposition": f'inline; filename="{name}"'},
    )


def version_with(v: VersionRecord, cams: Sequence[CameraCalibration]) -> dict[str, Any]:
    """``version_json`` of ``v`` holding ``cams`` instead of its own cameras."""
    d = version_json(v)
    d["cameras"] = [camera_json(c) for c in cams]
    return d


# ---------------------------------------------------------------------------------------------
# in


def _clean_pose(node: Any, where: str) -> Any:
    """A pose given in both forms (as responses give it) as its matrix, once they agree."""
    if isinstance(node, Mapping) and "matrix" in node and "quaternion_xyzw" in node:
        try:
            return {"matrix": pose_matrix(node, where).tolist()}
        except InvalidCalibrationFile:
            return node  # the import's own validation names what is wrong
    return node


def _camera_in(c: CameraCalibration, pending: list[str]) -> dict[str, Any]:
    d = c.to_json()
    if not c.has_extrinsics:
        d["T_parent_camera"] = {"matrix": np.eye(4).tolist()}
        pending.append(c.camera_id)
    return d


def _from_version(obj: dict[str, Any], pending: list[str]) -> dict[str, Any]:
    out = {k: v for k, v in obj.items() if k not in _READ_ONLY}
    cams = out.get("cameras")
    if isinstance(cams, list):
        fixed = []
        for i, c in enumerate(cams):
            if isinstance(c, Mapping):
                c = dict(c)
                if "T_parent_camera" in c:
                    c["T_parent_camera"] = _clean_pose(c["T_parent_camera"], f"cameras[{i}]")
                elif {"camera_id", "K"} <= set(c):
                    c["T_parent_camera"] = {"matrix": np.eye(4).tolist()}
                    pending.append(str(c["camera_id"]))
            fixed.append(c)
        out["cameras"] = fixed
    refs = out.get("tag_references")
    if isinstance(refs, list):
        out["tag_references"] = [
            {**t, "T_base_tag": _clean_pose(t["T_base_tag"], f"tag_references[{i}]")}
            if isinstance(t, Mapping) and "T_base_tag" in t
            else t
            for i, t in enumerate(refs)
        ]
    return out


def _from_text(text: str, pending: list[str], camera: str | None) -> dict[str, Any]:
    _, raw = parse(text)
    if isinstance(raw.get("cameras"), list):
        return _from_version(dict(raw), pending)
    found = (
        load_camera_files(text) if camera is None else [load_camera_file(text, camera_id=camera)]
    )
    cams = [_camera_in(c, pending) for c in found]
    if is_cameramodel(raw) and "calwatch" not in raw:
        # mrcal's own file names no reference frame: the pose is in the configured parent
        for c in cams:
            c.pop("parent", None)
    return {"cameras": cams}


def import_body(
    raw: bytes, content_type: str, camera: str | None = None
) -> tuple[bytes | None, list[str]]:
    """The import JSON for ``raw`` (None: leave the body to FastAPI) and the cameras whose
    mounting comes from the active version. ``camera`` names a one-camera file's camera (an
    mrcal file names none) or picks one camera of a camchain."""
    pending: list[str] = []
    ctype = content_type.split(";")[0].strip().lower()
    if not raw.strip():
        return None, pending
    if ctype in ("", "application/json") or ctype.endswith("+json"):
        try:
            obj = json.loads(raw)
        except (ValueError, RecursionError):
            return None, pending  # FastAPI answers its malformed_json 400
        if not isinstance(obj, dict):
            return None, pending
        if "cameras" in obj:
            out = _from_version(obj, pending)
        elif {"camera_id", "K"} <= set(obj):
            out = _from_version({"cameras": [obj]}, pending)
        elif any(str(k).startswith("calibration/") for k in obj) or "opencv-matrix" in str(
            raw[:100_000]
        ):
            out = _from_text(raw.decode("utf-8"), pending, camera)
        else:
            return None, pending
        return json.dumps(out).encode(), pending
    try:
        text = raw.decode("utf-8")
    except UnicodeDecodeError:
        raise InvalidCalibrationFile(
            "a camera file must be UTF-8 text (YAML, JSON, XML or an mrcal .cameramodel)"
        ) from None
    return json.dumps(_from_text(text, pending, camera)).encode(), pending


def _is_admin(request: Request) -> bool:
    """Whether the request carries an admin token: only then is its body worth parsing."""
    scheme, _, token = request.headers.get("authorization", "").partition(" ")
    auth = getattr(request.app.state, "authenticator", None)
    if scheme.lower() != "bearer" or not token.strip() or auth is None:
        return False
    who = auth.identify(token.strip())
    return who is not None and ROLE_RANK[who.role] >= ROLE_RANK["admin"]


class ImportRoute(APIRoute):
    """The import route: rewrites a file or a GET's output into the import's JSON first."""

    def get_route_handler(self) -> Callable[[Request], Coroutine[Any, Any, Response]]:
        handler = super().get_route_handler()

        async def route(request: Request) -> Response:
            if not _is_admin(request):
                return await handler(request)  # its auth dependency answers 401 / 403 first
            raw = await request.body()
            try:
                new, pending = import_body(
                    raw,
                    request.headers.get("content-type", ""),
                    request.query_params.get("camera"),
                )
            except CalwatchError as e:
                request.scope[FILE_ERROR] = e
                new, pending = b'{"cameras": []}', []
            if new is None:
                return await handler(request)
            request.scope[PENDING_POSES] = pending
            headers = [
                (k, v)
                for k, v in request.scope["headers"]
                if k not in (b"content-type", b"content-length")
            ]
            scope = {
                **request.scope,
                "headers": [
                    *headers,
                    (b"content-type", b"application/json"),
                    (b"content-length", str(len(new)).encode()),
                ],
            }
            sent = False

            async def receive() -> dict[str, Any]:
                nonlocal sent
                if sent:
                    return {"type": "http.disconnect"}
                sent = True
                return {"type": "http.request", "body": new, "more_body": False}

            return await handler(Request(scope, receive))

        return route


async def deferred_file_error(request: Request) -> None:
    """Raise the file error :class:`ImportRoute` held back until authentication had passed."""
    err = request.scope.get(FILE_ERROR)
    if isinstance(err, CalwatchError):
        raise err


def pending_poses(request: Request) -> list[str]:
    """The cameras whose file carried no mounting (kept from the active version)."""
    got = request.scope.get(PENDING_POSES)
    return [str(x) for x in got] if isinstance(got, list) else []
