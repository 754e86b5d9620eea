"""A camera's calibration for a cropped and/or resized stream (training pipelines crop, then resize).

Pixel convention: (0, 0) is the centre of the top-left pixel. A crop of ``(x, y, w, h)`` pixels of
the full image moves the principal point by ``(-x, -y)`` and leaves focal lengths and distortion
unchanged; a resize then scales per axis as :meth:`CameraModel.scaled` does.
"""

from __future__ import annotations

import dataclasses

import numpy as np

from service.calibration.model import CameraCalibration
from service.errors import BadInput
from service.vision.camera import CameraModel

Crop = tuple[int, int, int, int]


class BadCrop(BadInput):
    """A crop that is not inside the image, or a size that is not positive."""

    code = "bad_crop"


def parse_crop(text: str) -> Crop:
    """``"x,y,w,h"`` (integer pixels) -> ``(x, y, w, h)``."""
    parts = [p.strip() for p in text.split(",")]
    try:
        x, y, w, h = (int(p) for p in parts)
    except ValueError:
        raise BadCrop(
            f"crop must be x,y,w,h in whole pixels of the full image, got {text!r}"
        ) from None
    return x, y, w, h


def cropped(m: CameraModel, crop: Crop) -> CameraModel:
    """The intrinsics of the ``(x, y, w, h)`` crop of ``m``'s image."""
    x, y, w, h = crop
    if x < 0 or y < 0 or w <= 0 or h <= 0 or x + w > m.width or y + h > m.height:
        raise BadCrop(
            f"crop {x},{y},{w},{h} is not inside the {m.width}x{m.height} image "
            "(x, y >= 0, w, h > 0, x + w <= width, y + h <= height)",
            details={"crop": [x, y, w, h], "width": m.width, "height": m.height},
        )
    K = m.K.copy()
    K[0, 2] -= x
    K[1, 2] -= y
    return CameraModel(model=m.model, width=w, height=h, K=K, dist=np.array(m.dist))


def adjust(
    cal: CameraCalibration, *, crop: Crop | None = None, size: tuple[int, int] | None = None
) -> CameraCalibration:
    """``cal`` for the image cropped by ``crop`` (first), then resized to ``size`` (w, h)."""
    m = cal.intrinsics
    if crop is not None:
        m = cropped(m, crop)
    if size is not None:
        w, h = size
        if w <= 0 or h <= 0:
            raise BadCrop(f"width and height must be positive, got {w}x{h}")
        m = m.scaled(w, h)
    return cal if m is cal.intrinsics else dataclasses.replace(cal, intrinsics=m)
