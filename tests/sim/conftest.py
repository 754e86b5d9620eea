"""The ``model`` fixture: each of the three camera models at 1280x720, by name."""

from __future__ import annotations

import pytest
from sim_helpers import MODELS

from service.vision.camera import CameraModel


@pytest.fixture(params=sorted(MODELS))
def model(request: pytest.FixtureRequest) -> CameraModel:
    return MODELS[request.param]()
