"""Small tags on rendered frames (bench/small_tags.py): the automatic settings against fixed ones.

Every tag is searched in its predicted region, as a fixed camera's detection thread does.
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from bench import small_tags
from service.vision.apriltag import (
    DetectionSettings,
    DetectorConfig,
    detect_tags,
)
from service.vision.detector_config import (
    DECIMATE_2_MIN_SIDE_PX,
    DEFAULT_MIN_TAG_PX,
    shortest_side_px,
)

N = 12  # frames per size
W_HALF = small_tags.W / 2
Frame = small_tags.Frame


@pytest.fixture(scope="module")
def frames() -> dict[float, list[Frame]]:
    return {side: small_tags.frames(side, N) for side in (16.0, 20.0, 40.0)}


def _run(
    frames: list[Frame], cfg: DetectorConfig | DetectionSettings
) -> tuple[int, list[float], list[np.ndarray]]:
    """(tags found within 2 px, median corner error px of each, corners of each frame)."""
    cam = small_tags.camera()
    found, errs, corners = 0, [], []
    for img, truth, expected in frames:
        dets = detect_tags(
            img, cam, size_m=small_tags.SIZE_M, cfg=cfg, expected_px={small_tags.TAG_ID: expected}
        )
        c = dets[0].corners_px if dets else np.full((4, 2), np.nan)
        corners.append(c)
        e = np.linalg.norm(c - truth, axis=1)
        if dets and e.max() < 2.0:
            found += 1
            errs.append(float(np.median(e)))
    return found, errs, corners


def test_auto_settings_find_the_16_px_tags_that_decimation_2_misses(
    frames: dict[float, list[Frame]],
) -> None:
    auto, _, _ = _run(frames[16.0], DetectionSettings())
    old, _, _ = _run(frames[16.0], DetectorConfig())  # the daemon's fixed settings before
    edges, _, _ = _run(frames[16.0], DetectionSettings(decimate=1.0, refine_edges=True))
    # measured: 10 / 2 / 1 of 12
    assert auto >= 0.75 * N
    assert old <= 0.4 * N
    assert edges <= 0.4 * N  # AprilTag's edge refinement at decimation 1 loses small tags


def test_small_tags_keep_a_tenth_of_a_pixel_with_two_refinement_passes(
    frames: dict[float, list[Frame]],
) -> None:
    found, errs, _ = _run(frames[20.0], DetectionSettings())
    one_pass = replace(DetectionSettings().attempts(20.0)[0], refine_passes=1)
    _, errs_1, _ = _run(frames[20.0], one_pass)
    # measured: 12 of 12, median 0.076 px (0.120 px with one pass)
    assert found == N
    assert np.median(errs) <= 0.1
    assert np.median(errs) < np.median(errs_1)


def test_tags_over_24_px_get_the_fast_settings_and_the_same_corners(
    frames: dict[float, list[Frame]],
) -> None:
    assert all(shortest_side_px(e) >= DECIMATE_2_MIN_SIDE_PX for _, _, e in frames[40.0])
    found, errs, auto = _run(frames[40.0], DetectionSettings())
    _, _, fixed = _run(frames[40.0], DetectorConfig())
    assert found == N and np.median(errs) <= 0.05
    for a, f in zip(auto, fixed, strict=True):
        np.testing.assert_array_equal(a, f)


def test_a_small_tag_away_from_its_region_needs_a_small_min_tag_px(
    frames: dict[float, list[Frame]],
) -> None:
    """Expected 150 px from where it is: only the whole-frame search can find it."""
    cam = small_tags.camera()
    found: dict[float, int] = {}
    for min_px in (DEFAULT_MIN_TAG_PX, 12.0):
        settings = DetectionSettings(min_tag_px=min_px)
        n = 0
        for img, truth, expected in frames[20.0]:
            moved = expected + np.array([150.0 if expected[:, 0].mean() < W_HALF else -150.0, 0])
            dets = detect_tags(
                img,
                cam,
                size_m=small_tags.SIZE_M,
                cfg=settings,
                expected_px={small_tags.TAG_ID: moved},
            )
            n += any(
                not d.from_roi and np.max(np.linalg.norm(d.corners_px - truth, axis=1)) < 2.0
                for d in dets
            )
        found[min_px] = n
    # measured: 9 and 12 of 12 (decimation 2, as before, against 1)
    assert found[DEFAULT_MIN_TAG_PX] <= 0.8 * N
    assert found[12.0] == N


def test_settings_follow_the_expected_size_and_the_fixed_keys() -> None:
    auto = DetectionSettings()
    assert [(c.quad_decimate, c.refine_edges) for c in auto.attempts(40.0)] == [
        (2.0, True),
        (1.0, False),
    ]
    assert [(c.quad_decimate, c.refine_edges, c.refine_passes) for c in auto.attempts(18.0)] == [
        (1.0, False, 2)
    ]
    assert auto.attempts(None) == auto.attempts(auto.min_tag_px)
    assert DetectionSettings(min_tag_px=12.0).attempts(None)[0].quad_decimate == 1.0
    # a whole-frame search is set for its smallest tag, but none smaller than min_tag_px
    assert auto.whole_frame([40.0, None]) == DetectorConfig()
    assert auto.whole_frame([12.0]) == DetectorConfig()
    assert DetectionSettings(min_tag_px=12.0).whole_frame([40.0, 14.0]).quad_decimate == 1.0
    assert DetectionSettings(min_tag_px=12.0).whole_frame([40.0]) == DetectorConfig()
    fixed = DetectionSettings(decimate=2.0, refine_edges=False)
    assert [(c.quad_decimate, c.refine_edges) for c in fixed.attempts(10.0)] == [(2.0, False)]
    assert auto.attempts(40.0)[0] == DetectorConfig()
    with pytest.raises(ValueError, match="decimate"):
        DetectionSettings(decimate=0.5)
    with pytest.raises(ValueError, match="min_tag_px"):
        DetectionSettings(min_tag_px=0.0)
