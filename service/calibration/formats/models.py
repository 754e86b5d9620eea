"""Distortion-model names as other tools spell them."""

from __future__ import annotations

from service.calibration.formats._common import InvalidCalibrationFile
from service.vision.camera import ModelName

MODEL_ALIASES: dict[str, ModelName] = {
    "plumb_bob": "pinhole",
    "rational_polynomial": "rational",
    "equidistant": "fisheye",
    "pinhole": "pinhole",
    "rational": "rational",
    "fisheye": "fisheye",
    "radtan": "pinhole",
    "kannala_brandt": "fisheye",
}


def model_name(name: object, source: str) -> ModelName:
    key = str(name).strip().lower()
    if key not in MODEL_ALIASES:
        raise InvalidCalibrationFile(
            f"{source}: unknown distortion model {name!r}; use plumb_bob, rational_polynomial "
            "or equidistant (ROS), or pinhole, rational, fisheye"
        )
    return MODEL_ALIASES[key]
