"""A simulated capture loop for runs on a simulated rig, driven by simulated time.

``CaptureClock`` is a ``SimClock`` that tells its listeners every interval of time that passes.
``SimCapture`` listens: for each frame time ``k / frame_rate_hz`` in the interval, and each
camera a run wants a frame from (``FrameCollectors.wants``), it renders what the camera sees at
the simulated robot's pose at that time (perturbations applied: a bumped camera, a slipped
mount, a clock offset) and offers it. So a run's waits (robot motion, settle, frame collection)
advance time, and the frames arrive exactly as a capture worker pushing at ``frame_rate_hz``
would send them, with no wall-clock sleep. Only wanted frames are rendered.
"""

from __future__ import annotations

import dataclasses
import math
import threading
from collections.abc import Callable, Iterable, Mapping, Sequence
from typing import Protocol

import numpy as np
from numpy.typing import NDArray

from service.recalibration.collector import FrameCollectors
from service.robots.clock import SimClock
from service.sim import Scene, render_frame

Array = NDArray[np.float64]
Listener = Callable[[float, float], None]


class CaptureClock(SimClock):
    """Simulated time that calls ``listener(t0, t1)`` for every advance from t0 to t1."""

    def __init__(self, start_s: float = 0.0) -> None:
        super().__init__(start_s)
        self._listeners: list[Listener] = []
        self._advancing = threading.Lock()

    def listen(self, listener: Listener) -> None:
        self._listeners.append(listener)

    def advance(self, duration_s: float) -> None:
        # One advance at a time, so listeners see contiguous, non-overlapping intervals.
        with self._advancing:
            t0 = self.now()
            super().advance(duration_s)
            t1 = self.now()
            for listener in self._listeners:
                listener(t0, t1)


class PoseSource(Protocol):
    def pose_at(self, t_s: float) -> Array:
        """(4, 4) T_base_ee at robot time ``t_s``."""


class SimCapture:
    """Frames of ``scene``'s cameras at ``frame_rate_hz``, offered to ``collectors``.

    ``scenes``: ``(from_s, scene)`` changes over time (e.g. the board knocked mid-run);
    ``silent``: cameras that send nothing; ``size``: render every camera at (width, height)
    (the intrinsics scaled per axis) for speed.
    """

    def __init__(
        self,
        *,
        scene: Scene,
        robot: PoseSource,
        collectors: FrameCollectors,
        rig_id: str,
        frame_rate_hz: float = 10.0,
        seed: int = 0,
        silent: Iterable[str] = (),
        scenes: Sequence[tuple[float, Scene]] = (),
    ) -> None:
        if not frame_rate_hz > 0:
            raise ValueError(f"frame_rate_hz must be positive, got {frame_rate_hz!r}")
        self.robot = robot
        self.collectors = collectors
        self.rig_id = rig_id
        self.frame_rate_hz = float(frame_rate_hz)
        self.silent = set(silent)
        self._scenes = sorted([(-math.inf, scene), *scenes], key=lambda p: p[0])
        self._rng = np.random.default_rng([seed, 17])
        self.frames_rendered = 0

    def scene_at(self, t_s: float) -> Scene:
        current = self._scenes[0][1]
        for start_s, sc in self._scenes:
            if t_s >= start_s:
                current = sc
        return current

    def attach(self, clock: CaptureClock) -> SimCapture:
        clock.listen(self)
        return self

    def __call__(self, t0_s: float, t1_s: float) -> None:
        """Render and offer the wanted frames exposed in (t0_s, t1_s]."""
        k0 = math.floor(t0_s * self.frame_rate_hz + 1e-9) + 1
        k1 = math.floor(t1_s * self.frame_rate_hz + 1e-9)
        for k in range(k0, k1 + 1):
            t = k / self.frame_rate_hz
            scene = self.scene_at(t)
            for cam in scene.cameras:
                cid = cam.camera_id
                if cid in self.silent:
                    continue
                stamp = scene.camera_timestamp(cid, t)
                if not self.collectors.wants(self.rig_id, cid, stamp):
                    continue
                T0 = self.robot.pose_at(t)
                T1 = self.robot.pose_at(t + scene.imaging.exposure_s)
                image = render_frame(scene, cid, T0, t, self._rng, T_base_ee_end=T1)
                if image.ndim == 3:
                    image = image.mean(axis=2).astype(np.uint8)
                self.frames_rendered += 1
                self.collectors.offer(self.rig_id, cid, stamp, image)


def scaled_scene(scene: Scene, sizes: Mapping[str, tuple[int, int]]) -> Scene:
    """``scene`` with the cameras named in ``sizes`` rendering at (width, height) (intrinsics
    scaled per axis); the others keep their size."""
    cams = tuple(
        dataclasses.replace(c, model=c.model.scaled(*sizes[c.camera_id]))
        if c.camera_id in sizes
        else c
        for c in scene.cameras
    )
    return dataclasses.replace(scene, cameras=cams)
