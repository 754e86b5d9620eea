"""Offline intrinsics: images in, a job out; its result is a candidate version with a report."""

from __future__ import annotations

import uuid
from typing import Annotated

import cv2
import numpy as np
from fastapi import APIRouter, Path, Request
from fastapi.concurrency import run_in_threadpool
from fastapi.responses import JSONResponse
from starlette.datastructures import UploadFile

from service.api.auth import role
from service.api.context import Ctx, RigId
from service.api.jobs import IntrinsicsJobs
from service.config import CameraConfig, Settings
from service.errors import (
    BadInput,
    InvalidImage,
    NotFound,
    PayloadTooLarge,
    UnsupportedMediaType,
)

router = APIRouter(prefix="/v1/rigs/{rig}/cameras/{cam}", tags=["intrinsics"])

#: More images than this in one job is a mistake (a calibration wants 10 to 50 views).
MAX_IMAGES = 300


@router.post("/intrinsics", status_code=202, **role("admin"))
async def submit_intrinsics(
    ctx: Ctx,
    rig: RigId,
    cam: Annotated[str, Path(description="camera id")],
    request: Request,
) -> JSONResponse:
    """Queue a ChArUco intrinsics solve over the images (multipart parts ``images[]``).

    Answers 202 with the job; ``GET /v1/jobs/{id}`` follows it. The images must show the rig's
    configured board and have the camera's resolution, or the same aspect ratio (a binned
    stream: the result is rescaled to the configured resolution).
    """
    jobs: IntrinsicsJobs = request.app.state.jobs
    cam_cfg = _camera(ctx.settings, rig, cam)
    ctype = request.headers.get("content-type", "")
    if not ctype.startswith("multipart/form-data"):
        raise UnsupportedMediaType(
            f"send multipart/form-data with one part images[] per image, not {ctype or 'no type'}"
        )
    limit = ctx.settings.ingest.max_body_bytes
    form = await request.form(max_files=MAX_IMAGES + 1, max_fields=16, max_part_size=limit)
    parts = [p for key in ("images[]", "images") for p in form.getlist(key)]
    files = [p for p in parts if isinstance(p, UploadFile)]
    if not files:
        raise BadInput("no images: send each image as a multipart part named images[]")
    if len(files) > MAX_IMAGES:
        raise PayloadTooLarge(f"{len(files)} images; send at most {MAX_IMAGES}")
    images: list[tuple[str, bytes]] = []
    for i, f in enumerate(files):
        data = await f.read()
        if len(data) > limit:
            raise PayloadTooLarge(f"image {f.filename or i} is over {limit} bytes")
        images.append((f.filename or f"image {i}", data))
    await form.close()
    await run_in_threadpool(_check_images, images, cam_cfg, ctx.settings.ingest.max_image_side_px)
    await run_in_threadpool(jobs.check_room)
    with ctx.db.read() as uow:
        uow.rigs.require(rig)
    job_id = await run_in_threadpool(jobs.submit, rig, cam, images, uuid.uuid4().hex)
    return JSONResponse(
        {
            "job_id": job_id,
            "rig_id": rig,
            "camera_id": cam,
            "state": "queued",
            "images": len(images),
            "links": {"job": f"/v1/jobs/{job_id}"},
        },
        status_code=202,
        headers={"Location": f"/v1/jobs/{job_id}"},
    )


def _camera(settings: Settings, rig: str, cam: str) -> CameraConfig:
    r = settings.rig(rig)
    if r is None:
        raise NotFound(f"no rig {rig!r} in the configuration", details={"rig_id": rig})
    c = r.camera(cam)
    if c is None:
        raise NotFound(
            f"rig {rig!r} has no camera {cam!r}; its cameras are "
            f"{', '.join(x.id for x in r.cameras)}",
            details={"rig_id": rig, "camera_id": cam},
        )
    if r.board is None:
        raise BadInput(
            f"rig {rig!r} has no board in its configuration; add its board: keys "
            "(squares_x, squares_y, square_length, marker_length, dictionary)",
            details={"key": f"rigs[{rig}].board"},
        )
    return c


def _check_images(images: list[tuple[str, bytes]], cam: CameraConfig, max_side_px: int) -> None:
    """Every part decodes, within the size limit, all of one size, of the camera's aspect."""
    size: tuple[int, int] | None = None
    for name, data in images:
        img = cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_UNCHANGED) if data else None
        if img is None:
            raise InvalidImage(
                f"{name} is not an image OpenCV can decode; send PNG or JPEG",
                details={"image": name},
            )
        h, w = int(img.shape[0]), int(img.shape[1])
        if max(w, h) > max_side_px:
            raise PayloadTooLarge(
                f"{name} is {w}x{h}; images may be at most {max_side_px} px a side"
            )
        if size is None:
            size = (w, h)
        elif (w, h) != size:
            raise BadInput(
                f"{name} is {w}x{h} but the first image is {size[0]}x{size[1]}; "
                "send images of one resolution",
                details={"image": name},
            )
    assert size is not None
    w, h = size
    if abs(cam.width / w - cam.height / h) > 0.01 * cam.width / w:
        raise BadInput(
            f"the images are {w}x{h} but camera {cam.id} is configured as "
            f"{cam.width}x{cam.height}, another aspect ratio (a cropped stream?); send images "
            "at the configured resolution",
            details={"image_size": [w, h], "camera_size": [cam.width, cam.height]},
        )
