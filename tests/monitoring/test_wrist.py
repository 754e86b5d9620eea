"""Wrist-camera monitors on rendered episodes: hand-eye discrepancy, its window, clock offset."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
from monitoring_rig import TAG_IDS, calibration, fixed_episode, scene, wrist_episode
from numpy.typing import ArrayLike

from service.calibration.model import TagReference
from service.monitoring import (
    RobotTrajectory,
    establish_rig_references,
    temporal_offset,
    wrist_discrepancy,
    wrist_discrepancy_window,
)
from service.sim.perturb import ClockOffset, slip_mount

WINDOW = 10
FRAME_TIMES = np.arange(0.0, 0.8, 0.2)  # four frames an episode (5 Hz sampling)


@pytest.fixture(scope="module")
def rig_references() -> list[TagReference]:
    """Rig-wide references from a first clean episode: the fixed camera and the wrist via FK."""
    frames, robot = wrist_episode(scene(), FRAME_TIMES, seed=900, speed_m_s=0.3)
    frames += fixed_episode(scene(), 3, seed=901)
    est = establish_rig_references(
        [calibration("fixed"), calibration("wrist")], frames, robot, tag_ids=frozenset(TAG_IDS)
    )
    assert [r.tag_id for r in est] == list(TAG_IDS)
    assert all(r.camera_id is None and r.n_frames >= 5 for r in est), [
        (r.tag_id, r.n_frames) for r in est
    ]
    return [TagReference(tag_id=r.tag_id, camera_id=None, T_base_tag=r.T_base_tag) for r in est]


def _episode_value(sc, seed: int, refs: list[TagReference]) -> float:
    frames, robot = wrist_episode(sc, FRAME_TIMES + 10.0 * seed, seed=seed, speed_m_s=0.3)
    m = wrist_discrepancy(calibration("wrist"), frames, robot, refs, threshold_mm=3.0)
    assert m.value is not None and m.n_samples == len(FRAME_TIMES)
    return m.value


def test_window_stays_low_without_slip_and_crosses_3mm_within_10_episodes_after(
    rig_references: list[TagReference],
) -> None:
    clean = [_episode_value(scene(), s, rig_references) for s in range(30)]
    windows = [
        wrist_discrepancy_window("wrist", clean[: i + 1], window=WINDOW, threshold_mm=3.0)
        for i in range(len(clean))
    ]
    assert all(w.value is not None and w.value < 1.5 and not w.flagged for w in windows)
    slip = slip_mount("wrist", -1.0, 0.0, [0.004, 0.0, 0.0], [0.0, 0.0, 0.0])
    history = list(clean)
    crossed_at = None
    for k in range(1, 11):
        history.append(_episode_value(scene([slip]), 100 + k, rig_references))
        w = wrist_discrepancy_window("wrist", history, window=WINDOW, threshold_mm=3.0)
        assert w.n_samples == WINDOW
        if w.flagged and crossed_at is None:
            crossed_at = k
    assert crossed_at is not None and crossed_at <= 10
    assert history[-1] == pytest.approx(4.0, abs=0.5)


def test_window_is_the_mean_of_the_last_n_measured_episodes() -> None:
    w = wrist_discrepancy_window("wrist", [9.0, None, 1.0, 2.0, 3.0], window=3, threshold_mm=3.0)
    assert w.value == pytest.approx(2.0) and w.n_samples == 3 and not w.flagged
    empty = wrist_discrepancy_window("wrist", [None], window=3, threshold_mm=3.0)
    assert empty.value is None and empty.detail["reason"] == "no_measured_episodes"
    with pytest.raises(ValueError, match="window"):
        wrist_discrepancy_window("wrist", [], window=0, threshold_mm=3.0)


@pytest.mark.parametrize("offset_ms", [-20.0, -10.0, 10.0, 20.0])
def test_clock_offsets_measured_within_1ms_at_0_3_m_per_s(
    offset_ms: float, rig_references: list[TagReference]
) -> None:
    clock = ClockOffset(camera_id="wrist", start_s=-100.0, offset_s=offset_ms / 1000.0)
    times = np.arange(0.0, 1.6, 1 / 15)  # 24 frames
    frames, robot = wrist_episode(scene([clock]), times, seed=int(offset_ms) + 500, speed_m_s=0.3)
    m = temporal_offset(calibration("wrist"), frames, robot, rig_references, threshold_ms=5.0)
    assert m.value == pytest.approx(offset_ms, abs=1.0)
    assert m.flagged and m.unit == "ms" and m.n_samples == len(times)


def test_still_robot_gives_null_unobservable(rig_references: list[TagReference]) -> None:
    frames, robot = wrist_episode(scene(), np.arange(0.0, 1.0, 0.1), seed=7, speed_m_s=0.0)
    m = temporal_offset(calibration("wrist"), frames, robot, rig_references, threshold_ms=5.0)
    assert m.value is None and m.detail["reason"] == "unobservable" and not m.flagged
    # A still robot still has a discrepancy to measure.
    d = wrist_discrepancy(calibration("wrist"), frames, robot, rig_references, threshold_mm=3.0)
    assert d.value is not None and d.value < 1.0


def test_wrist_monitors_refuse_a_fixed_camera(rig_references: list[TagReference]) -> None:
    frames, robot = wrist_episode(scene(), FRAME_TIMES, seed=8, speed_m_s=0.3)
    with pytest.raises(ValueError, match="parent 'ee'"):
        wrist_discrepancy(calibration("fixed"), frames, robot, rig_references, threshold_mm=3.0)


def test_a_clock_step_forward_is_missing_data_not_motion(
    rig_references: list[TagReference],
) -> None:
    """The robot's clock (frames and states alike) jumps 60 s forward at 0.8 s: read in arrival
    order, the trajectory has a gap there; the clock offset uses only frames whose +-100 ms
    search stays on one side of it, and comes out as without the step."""
    times = np.arange(0.0, 1.6, 1 / 15)  # 24 frames
    frames, robot = wrist_episode(scene(), times, seed=41, speed_m_s=0.3)

    def jump(t: ArrayLike) -> np.ndarray:
        a = np.asarray(t, dtype=np.float64)
        return np.where(a >= 0.8, a + 60.0, a)

    stepped = [dataclasses.replace(f, timestamp_s=float(jump(f.timestamp_s))) for f in frames]
    arrived = RobotTrajectory.from_arrivals(jump(robot.times_s), robot.T_base_ee)
    assert [round(c.step_s) for c in arrived.clock_steps] == [60] and len(arrived.gaps_s) == 1
    m = temporal_offset(calibration("wrist"), stepped, arrived, rig_references, threshold_ms=5.0)
    far = np.abs(times - 0.8) > 0.1 + 1e-9  # the shifted frame time stays off the gap
    assert m.n_samples == int(np.sum(far)) and m.value is not None
    assert abs(m.value) < 1.0 and not m.flagged, m
    d = wrist_discrepancy(calibration("wrist"), stepped, arrived, rig_references, threshold_mm=3.0)
    # every frame but one that may fall between the step and the first state after it
    assert d.n_samples >= len(times) - 1 and d.value is not None and d.value < 1.0


def test_missing_robot_states_are_not_interpolated_across(
    rig_references: list[TagReference],
) -> None:
    """States missing for 0.4 s (the ee turns 2 rad of its circle meanwhile): the frames in the
    gap are left out of the discrepancy; interpolated across, they would be far off."""
    times = np.arange(0.0, 1.6, 1 / 15)
    frames, robot = wrist_episode(scene(), times, seed=43, speed_m_s=0.3)
    lost = (robot.times_s > 0.6) & (robot.times_s < 1.0)
    t, T = robot.times_s[~lost], robot.T_base_ee[~lost]
    arrived = RobotTrajectory.from_arrivals(t, T, max_gap_s=0.2)
    assert len(arrived.gaps_s) == 1 and [round(c.step_s, 1) for c in arrived.clock_steps] == [0.4]
    d = wrist_discrepancy(calibration("wrist"), frames, arrived, rig_references, threshold_mm=3.0)
    lo, hi = arrived.gaps_s[0]
    assert 0.59 < lo <= 0.6 and 1.0 <= hi < 1.01
    in_gap = int(np.sum((times > lo) & (times < hi)))
    assert d.n_samples == len(times) - in_gap and d.detail["p95_mm"] < 1.0, d
    gapless = RobotTrajectory.from_states(t, T)
    bad = wrist_discrepancy(calibration("wrist"), frames, gapless, rig_references, threshold_mm=3.0)
    assert bad.n_samples == len(times) and bad.detail["p95_mm"] > 10.0, bad
