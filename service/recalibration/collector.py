"""Settled frames for a recalibration or validation run, taken from the live ingest stream.

The ingest path calls ``FrameCollectors.wants(rig_id, camera_id, timestamp_s)`` for each frame it
receives (cheap: a dict look-up under a lock) and, when it answers True, decodes the image and
hands it over with ``offer(rig_id, camera_id, timestamp_s, image_gray)``. Both are thread-safe and
never raise for a frame nobody waits for. Outside a run ``wants`` is always False.

A run opens one window per pose: after a move returned at ``t_ret``, it waits for the first
``frames_per_pose`` frames of every camera with ``timestamp_s >= t_ret + settle_s`` ("first" by
timestamp: a frame that arrives late but is older than one already kept replaces the newest).
A camera that has sent too few frames when the window's time-out passes fails the run, named in
``CameraSilent``. A validation run's fast-motion capture opens a window without a frame limit
(``frames_per_pose=None``) up to an end time before it starts the motion, and closes it after.
"""

from __future__ import annotations

import threading
from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray

from service.errors import Conflict, RecalibrationFailed
from service.robots.clock import Clock

__all__ = ["CameraSilent", "CollectedFrame", "CollectionWindow", "FrameCollectors"]


class CameraSilent(RecalibrationFailed):
    """A camera sent too few frames after a pose settled."""

    code = "camera_silent"

    def __init__(self, camera_ids: Sequence[str], *, wanted: int, got: dict[str, int]) -> None:
        names = ", ".join(camera_ids)
        noun = "camera" if len(camera_ids) == 1 else "cameras"
        super().__init__(
            f"{noun} {names} sent fewer than {wanted} frames after the robot settled; check that "
            "its capture worker is running and pushing frames with robot-time timestamps",
            details={"cameras": list(camera_ids), "frames_wanted": wanted, "frames_got": got},
        )
        self.camera_ids = tuple(camera_ids)


@dataclass(frozen=True, slots=True, kw_only=True)
class CollectedFrame:
    """One frame kept for a run."""

    camera_id: str
    timestamp_s: float
    image_gray: NDArray[np.generic] = field(repr=False)  # (H, W) uint8 or uint16


class CollectionWindow:
    """The frames wanted from each camera of one rig between ``not_before_s`` and ``until_s``."""

    def __init__(
        self,
        *,
        rig_id: str,
        camera_ids: Sequence[str],
        not_before_s: float,
        frames_per_pose: int | None,
        until_s: float | None = None,
    ) -> None:
        if not camera_ids:
            raise ValueError("a collection window needs at least one camera")
        if frames_per_pose is not None and frames_per_pose < 1:
            raise ValueError(f"frames_per_pose must be >= 1, got {frames_per_pose!r}")
        if frames_per_pose is None and until_s is None:
            raise ValueError("a window without a frame limit needs an end time (until_s)")
        self.rig_id = rig_id
        self.camera_ids = tuple(camera_ids)
        self.not_before_s = float(not_before_s)
        self.until_s = None if until_s is None else float(until_s)
        self.frames_per_pose = frames_per_pose
        self._frames: dict[str, list[CollectedFrame]] = {c: [] for c in self.camera_ids}
        self._complete = threading.Event()

    # Both called with the owning FrameCollectors' lock held.
    def _wants(self, camera_id: str, timestamp_s: float) -> bool:
        kept = self._frames.get(camera_id)
        if kept is None or not timestamp_s >= self.not_before_s:
            return False
        if self.until_s is not None and timestamp_s > self.until_s:
            return False
        if any(f.timestamp_s == timestamp_s for f in kept):
            return False  # the same frame again (a resend)
        if self.frames_per_pose is None or len(kept) < self.frames_per_pose:
            return True
        return timestamp_s < kept[-1].timestamp_s

    def _add(self, frame: CollectedFrame) -> None:
        kept = self._frames[frame.camera_id]
        kept.append(frame)
        kept.sort(key=lambda f: f.timestamp_s)
        if self.frames_per_pose is not None:
            del kept[self.frames_per_pose :]
            if all(len(v) >= self.frames_per_pose for v in self._frames.values()):
                self._complete.set()

    def _snapshot(self) -> dict[str, list[CollectedFrame]]:
        return {c: list(v) for c, v in self._frames.items()}


class FrameCollectors:
    """Every open collection window, one per rig at most; the ingest path's way in."""

    def __init__(self) -> None:
        self._lock = threading.Lock()
        self._windows: dict[str, CollectionWindow] = {}

    def wants(self, rig_id: str, camera_id: str, timestamp_s: float) -> bool:
        """Whether a run waits for this camera's frame at ``timestamp_s`` (robot time)."""
        with self._lock:
            window = self._windows.get(rig_id)
            return window is not None and window._wants(camera_id, float(timestamp_s))

    def offer(
        self, rig_id: str, camera_id: str, timestamp_s: float, image_gray: NDArray[np.generic]
    ) -> None:
        """Hand over a decoded frame; kept only if a window still wants it (else ignored)."""
        image = np.asarray(image_gray)
        if image.ndim == 3 and image.shape[2] == 1:
            image = image[:, :, 0]
        if image.ndim != 2 or image.dtype not in (np.uint8, np.uint16):
            raise ValueError(
                f"offer() takes a gray (H, W) uint8 or uint16 image, got shape {image.shape} "
                f"dtype {image.dtype}"
            )
        t = float(timestamp_s)
        with self._lock:
            window = self._windows.get(rig_id)
            if window is None or not window._wants(camera_id, t):
                return
            frame = CollectedFrame(camera_id=camera_id, timestamp_s=t, image_gray=image.copy())
            window._add(frame)

    def open(
        self,
        rig_id: str,
        camera_ids: Sequence[str],
        *,
        not_before_s: float,
        frames_per_pose: int | None,
        until_s: float | None = None,
    ) -> CollectionWindow:
        """Start collecting for ``rig_id``; refused while another window of that rig is open."""
        window = CollectionWindow(
            rig_id=rig_id,
            camera_ids=camera_ids,
            not_before_s=not_before_s,
            frames_per_pose=frames_per_pose,
            until_s=until_s,
        )
        with self._lock:
            if rig_id in self._windows:
                raise Conflict(f"rig {rig_id!r} is already collecting frames for another run")
            self._windows[rig_id] = window
        return window

    def close(self, window: CollectionWindow) -> dict[str, list[CollectedFrame]]:
        """Stop collecting; the frames kept so far, per camera, oldest first."""
        with self._lock:
            if self._windows.get(window.rig_id) is window:
                del self._windows[window.rig_id]
            return window._snapshot()

    def is_open(self, rig_id: str) -> bool:
        """Whether a window of ``rig_id`` is open."""
        with self._lock:
            return rig_id in self._windows

    def collect(
        self,
        rig_id: str,
        camera_ids: Sequence[str],
        *,
        not_before_s: float,
        frames_per_pose: int,
        clock: Clock,
        timeout_s: float,
        poll_s: float = 0.05,
    ) -> dict[str, list[CollectedFrame]]:
        """Wait (on ``clock``) for ``frames_per_pose`` frames of every camera after ``not_before_s``.

        ``not_before_s`` is robot time (the frames' time base); ``timeout_s`` counts on
        ``clock`` from now, so it must cover the settle time too. Raises ``CameraSilent``
        naming every camera short of frames when it passes. The waits go through ``clock`` so
        that simulated time drives simulated capture.
        """
        window = self.open(
            rig_id, camera_ids, not_before_s=not_before_s, frames_per_pose=frames_per_pose
        )
        deadline_s = clock.now() + timeout_s
        try:
            while not window._complete.is_set():
                left_s = deadline_s - clock.now()
                if left_s <= 0:
                    break
                clock.wait(window._complete, min(poll_s, left_s))
        finally:
            frames = self.close(window)
        missing = [c for c in window.camera_ids if len(frames[c]) < frames_per_pose]
        if missing:
            raise CameraSilent(
                missing, wanted=frames_per_pose, got={c: len(frames[c]) for c in missing}
            )
        return frames
