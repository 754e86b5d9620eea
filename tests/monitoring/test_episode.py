"""A whole episode's analysis: references established first, then drift flagged."""

from __future__ import annotations

import numpy as np
from monitoring_rig import TAG_IDS, calibration, fixed_episode, scene, wrist_episode

from service.calibration.model import TagReference
from service.monitoring import Thresholds, analyze_episode
from service.sim.perturb import bump_camera

FRAME_TIMES = np.arange(0.0, 0.8, 0.2)
CALS = [calibration("fixed"), calibration("wrist")]


def _episode(perturb: list, seed: int) -> tuple[list, object]:
    frames, robot = wrist_episode(scene(perturb), FRAME_TIMES, seed=seed, speed_m_s=0.3)
    return frames + fixed_episode(scene(perturb), 3, seed=seed + 1), robot


def test_first_episode_establishes_references_and_a_bump_is_flagged_next() -> None:
    frames, robot = _episode([], 40)
    first = analyze_episode(
        CALS, frames, robot, [], fixed_tag_ids=frozenset(TAG_IDS), thresholds=Thresholds()
    )
    kinds = {(m.camera_id, m.kind) for m in first.metrics}
    assert kinds == {
        ("fixed", "fixed_tag_drift_mm"),
        ("fixed", "camera_shift_mm"),
        ("fixed", "camera_rotation_deg"),
        ("wrist", "wrist_discrepancy_mm"),
        ("wrist", "wrist_discrepancy_window_mm"),
        ("wrist", "temporal_offset_ms"),
    }
    assert all(m.detail.get("reference_established") for m in first.metrics)
    assert not first.flagged
    made = {(r.camera_id, r.tag_id) for r in first.references_established}
    assert made == {(c, t) for c in ("fixed", None) for t in TAG_IDS}

    refs = [
        TagReference(tag_id=r.tag_id, camera_id=r.camera_id, T_base_tag=r.T_base_tag)
        for r in first.references_established
    ]
    history = {"wrist": [m.value for m in first.metrics if m.kind == "wrist_discrepancy_mm"]}
    frames, robot = _episode([bump_camera("fixed", -1.0, [0.003, 0.0, 0.0], [0, 0, 0])], 50)
    second = analyze_episode(
        CALS,
        frames,
        robot,
        refs,
        fixed_tag_ids=frozenset(TAG_IDS),
        thresholds=Thresholds(),
        wrist_history_mm=history,
    )
    by = {(m.camera_id, m.kind): m for m in second.metrics}
    assert second.flagged and second.references_established == ()
    assert by[("fixed", "fixed_tag_drift_mm")].flagged
    assert not by[("wrist", "wrist_discrepancy_mm")].flagged
    assert by[("wrist", "wrist_discrepancy_window_mm")].n_samples == 2
    assert not any(m.detail.get("reference_established") for m in second.metrics)
