"""The frame collector of a recalibration run: which frames a pose keeps."""

from __future__ import annotations

import numpy as np

from service.recalibration.collector import FrameCollectors


def test_a_resent_frame_is_not_kept_twice_once_the_pose_has_its_frames() -> None:
    """frames_per_pose 2: the first two frames after settling are kept; a resend of the first
    (same timestamp) is not kept again, neither while the window fills nor once it is full,
    and an earlier new frame still replaces the later kept one."""
    collectors = FrameCollectors()
    window = collectors.open("arm", ["cam"], not_before_s=10.0, frames_per_pose=2)
    img = np.zeros((4, 4), np.uint8)
    for t in (10.2, 10.2, 10.5, 10.2, 10.5):
        collectors.offer("arm", "cam", t, img)
    assert [f.timestamp_s for f in collectors.close(window)["cam"]] == [10.2, 10.5]
    window = collectors.open("arm", ["cam"], not_before_s=10.0, frames_per_pose=2)
    for t in (10.2, 10.5, 10.3, 10.3):
        collectors.offer("arm", "cam", t, img)
    assert [f.timestamp_s for f in collectors.close(window)["cam"]] == [10.2, 10.3]
