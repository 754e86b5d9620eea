"""Fixed-camera monitors on rendered episodes: drift flags, camera motion, the ee projection."""

from __future__ import annotations

import numpy as np
import pytest
from monitoring_rig import (
    EE_TAG_ID,
    EE_TAG_SIZE_M,
    R_BASE_EE_DOWN,
    T_BASE_FIXED,
    T_EE_TAG,
    TAG_CENTRE,
    TAG_IDS,
    TAG_SIZE_M,
    calibration,
    detect_frame,
    fixed_episode,
    scene,
    tags,
    wrist_episode,
)

from service.calibration.model import TagReference
from service.geometry import make_T
from service.monitoring import (
    RobotTrajectory,
    camera_motion,
    ee_projection,
    ee_tag_temporal_offset,
    establish_camera_references,
    fixed_tag_drift,
)
from service.sim.perturb import ClockOffset, bump_camera

THRESHOLD_MM = 2.0  # the seed's 2 mm rule
SHIFT_M = 0.0025
EPISODES = 12
FRAMES = 3


@pytest.fixture(scope="module")
def references() -> list[TagReference]:
    """This camera's references, established from a first clean episode (as the service does)."""
    est = establish_camera_references(
        calibration("fixed"), fixed_episode(scene(), 5, seed=999), tag_ids=frozenset(TAG_IDS)
    )
    assert [r.tag_id for r in est] == list(TAG_IDS)
    return [
        TagReference(
            tag_id=r.tag_id, camera_id=r.camera_id, T_base_tag=r.T_base_tag, n_frames=r.n_frames
        )
        for r in est
    ]


def _rotation_moving_tags_by(shift_m: float) -> np.ndarray:
    """A pan (about the camera's y axis) that moves the tag cluster by ``shift_m``."""
    return np.array([0.0, shift_m / np.linalg.norm(T_BASE_FIXED[:3, 3] - TAG_CENTRE), 0.0])


def _flags(perturb: list, references: list[TagReference], seed0: int) -> list[float]:
    cal = calibration("fixed")
    values = []
    for e in range(EPISODES):
        m = fixed_tag_drift(
            cal,
            fixed_episode(scene(perturb), FRAMES, seed=seed0 + e),
            references,
            threshold_mm=THRESHOLD_MM,
        )
        assert m.n_samples == FRAMES and m.unit == "mm"
        values.append(m.value if m.flagged else -1.0 if m.value is None else -m.value)
    return values


def test_untouched_camera_is_not_flagged(references: list[TagReference]) -> None:
    values = _flags([], references, 0)
    assert all(v < 0 for v in values), values
    assert max(-v for v in values) < 1.0  # noise floor well under the 2 mm threshold


def test_camera_moved_2_5_mm_is_flagged(references: list[TagReference]) -> None:
    direction = np.array([0.6, -0.3, 0.74])
    bump = bump_camera("fixed", -1.0, SHIFT_M * direction / np.linalg.norm(direction), [0, 0, 0])
    values = _flags([bump], references, 100)
    assert all(v > THRESHOLD_MM for v in values), values
    assert np.median(values) == pytest.approx(2.5, abs=0.3)


def test_rotation_moving_tags_2_5_mm_is_flagged(references: list[TagReference]) -> None:
    bump = bump_camera("fixed", -1.0, [0, 0, 0], _rotation_moving_tags_by(SHIFT_M))
    values = _flags([bump], references, 200)
    assert all(v > THRESHOLD_MM for v in values), values


def test_camera_motion_explains_a_shift_and_a_rotation(references: list[TagReference]) -> None:
    cal = calibration("fixed")
    shift = bump_camera("fixed", -1.0, [0.004, 0, 0], [0, 0, 0])
    s_mm, r_deg = camera_motion(
        cal,
        fixed_episode(scene([shift]), 4, seed=300),
        references,
        shift_threshold_mm=THRESHOLD_MM,
        rotation_threshold_deg=0.1,
    )
    assert s_mm.value == pytest.approx(4.0, abs=0.2) and s_mm.flagged
    assert r_deg.value is not None and r_deg.value < 0.02
    pan = _rotation_moving_tags_by(0.004)
    s_mm, r_deg = camera_motion(
        cal,
        fixed_episode(scene([bump_camera("fixed", -1.0, [0, 0, 0], pan)]), 4, seed=301),
        references,
        shift_threshold_mm=THRESHOLD_MM,
        rotation_threshold_deg=0.1,
    )
    assert r_deg.value == pytest.approx(np.degrees(np.linalg.norm(pan)), abs=0.02)
    # a pan about the camera centre moves the tags, not the camera
    assert r_deg.flagged and s_mm.value is not None and s_mm.value < 0.3


def test_references_missing_gives_a_reason_not_a_number() -> None:
    cal = calibration("fixed")
    m = fixed_tag_drift(cal, fixed_episode(scene(), 1, seed=5), [], threshold_mm=THRESHOLD_MM)
    assert m.value is None and not m.flagged and m.detail["reason"] == "no_reference_tags_seen"
    with pytest.raises(ValueError, match="parent 'base'"):
        fixed_tag_drift(calibration("wrist"), [], [], threshold_mm=THRESHOLD_MM)


def test_ee_projection_px_is_small_until_the_camera_moves() -> None:
    T_base_ee = make_T(R_BASE_EE_DOWN, TAG_CENTRE + np.array([0.0, -0.05, 0.2]))
    times = np.arange(0.0, 1.0, 0.25)
    robot = RobotTrajectory(times_s=np.array([-1.0, 2.0]), T_base_ee=np.stack([T_base_ee] * 2))
    sizes = {**dict.fromkeys(TAG_IDS, TAG_SIZE_M), EE_TAG_ID: EE_TAG_SIZE_M}
    cal = calibration("fixed")
    results = []
    for perturb in ([], [bump_camera("fixed", -1.0, [0.003, 0, 0], [0, 0, 0])]):
        sc = scene(perturb, ee_tag=True)
        rng = np.random.default_rng(7)
        frames = [detect_frame(sc, "fixed", T_base_ee, float(t), rng, cal, sizes) for t in times]
        results.append(
            ee_projection(
                cal,
                frames,
                robot,
                ee_tag_id=EE_TAG_ID,
                ee_tag_size_m=EE_TAG_SIZE_M,
                T_ee_tag=T_EE_TAG,
                threshold_px=1.0,
            )
        )
    clean, moved = results
    assert clean.n_samples == len(times) and clean.value is not None and clean.value < 0.3
    # 3 mm at ~0.6 m with fx 700 px is about 3.5 px
    assert moved.value is not None and moved.value > 2.0 and moved.flagged
    assert len(tags()) == len(TAG_IDS)


def test_fixed_camera_clock_offset_from_the_moving_ee_tag() -> None:
    sizes = {**dict.fromkeys(TAG_IDS, TAG_SIZE_M), EE_TAG_ID: EE_TAG_SIZE_M}
    clock = ClockOffset(camera_id="fixed", start_s=-100.0, offset_s=0.015)
    times = np.arange(0.0, 1.4, 1 / 15)
    frames, robot = wrist_episode(
        scene([clock], ee_tag=True),
        times,
        seed=11,
        speed_m_s=0.3,
        camera_id="fixed",
        height_m=0.2,
        sizes=sizes,
    )
    m = ee_tag_temporal_offset(
        calibration("fixed"),
        frames,
        robot,
        ee_tag_id=EE_TAG_ID,
        T_ee_tag=T_EE_TAG,
        threshold_ms=5.0,
    )
    assert m.n_samples >= 15
    assert m.value == pytest.approx(15.0, abs=1.0) and m.flagged
