"""A simulated capture worker: renders what each camera sees and pushes it to a running daemon.

It does what a real capture worker and the robot's FK publisher do, over the public HTTP API
(``service.client``): start an episode, send every camera's frame at ``rate_hz`` (rendered by
:func:`service.sim.render_frame` at the robot's pose at that instant, stamped with the camera's
clock as the scene's perturbations make it), send the FK poses at ``state_hz``, end the
episode. Simulated time is robot time minus ``time_base_s``; perturbations of the scene are in
simulated time. ``realtime`` paces the frames at the wall clock (through ``sleep``).
"""

from __future__ import annotations

import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field

import cv2
import numpy as np
from numpy.typing import NDArray

from service.client import CalwatchClient
from service.sim.render import render_frame
from service.sim.scene import Scene

Array = NDArray[np.float64]
#: Seconds of FK sent ahead in one request.
STATE_BLOCK_S = 1.0


@dataclass(frozen=True, slots=True, kw_only=True)
class _State:
    timestamp_s: float
    T_base_ee: Array = field(repr=False)


@dataclass(frozen=True, slots=True, kw_only=True)
class CaptureReport:
    """What one recorded episode sent: frames per status, robot states accepted."""

    episode_id: str
    frames_sent: int
    queued: int
    sampled_out: int
    states_accepted: int
    calibration_version: int | None


class SimCaptureWorker:
    """Renders ``scene`` through each of ``cameras`` and streams frames and FK to a daemon.

    ``pose_at(t_s)``: the end effector's (4, 4) pose at simulated time ``t_s`` (a
    ``Trajectory.pose``, or any function). ``encoding``: ``png`` or ``jpg``.
    """

    def __init__(
        self,
        client: CalwatchClient,
        rig_id: str,
        scene: Scene,
        pose_at: Callable[[float], Array],
        *,
        cameras: Sequence[str] | None = None,
        rate_hz: float = 5.0,
        state_hz: float = 100.0,
        time_base_s: float = 0.0,
        encoding: str = "png",
        seed: int = 0,
        realtime: bool = False,
        sleep: Callable[[float], None] = time.sleep,
        monotonic: Callable[[], float] = time.monotonic,
    ) -> None:
        if rate_hz <= 0 or state_hz <= 0:
            raise ValueError("rate_hz and state_hz must be positive")
        if encoding not in ("png", "jpg"):
            raise ValueError("encoding must be png or jpg")
        self.client = client
        self.rig_id = rig_id
        self.scene = scene
        self.pose_at = pose_at
        self.cameras = (
            list(cameras) if cameras is not None else [c.camera_id for c in scene.cameras]
        )
        self.rate_hz = rate_hz
        self.state_hz = state_hz
        self.time_base_s = time_base_s
        self.encoding = encoding
        self.rng = np.random.default_rng(seed)
        self.realtime = realtime
        self._sleep = sleep
        self._monotonic = monotonic

    def frame(self, camera_id: str, t_s: float) -> tuple[float, bytes]:
        """``(robot-time stamp, encoded image)`` of ``camera_id`` exposed at sim time ``t_s``."""
        T0 = self.pose_at(t_s)
        exposure = self.scene.imaging.exposure_s
        T1 = self.pose_at(t_s + exposure) if exposure > 0 else None
        img = render_frame(self.scene, camera_id, T0, t_s, self.rng, T_base_ee_end=T1)
        ok, buf = cv2.imencode(f".{self.encoding}", img)
        if not ok:
            raise RuntimeError(f"OpenCV could not encode a {self.encoding} frame")
        stamp = self.time_base_s + self.scene.camera_timestamp(camera_id, t_s)
        return stamp, buf.tobytes()

    def record_episode(self, episode_id: str, t0_s: float, duration_s: float) -> CaptureReport:
        """Start ``episode_id`` at sim time ``t0_s``, stream ``duration_s`` of it, end it."""
        start = self.client.start_episode(self.rig_id, episode_id, self.time_base_s + t0_s)
        n_frames = max(int(np.floor(duration_s * self.rate_hz)) + 1, 1)
        margin = 0.25
        # FK goes out ahead of the frames it belongs to, in blocks of STATE_BLOCK_S, as a robot
        # streams it: the daemon then places the ee tag (and a wrist camera's tags) from FK.
        state_times = np.arange(t0_s - margin, t0_s + duration_s + margin, 1.0 / self.state_hz)
        sent_until = 0
        queued = sampled = accepted = 0
        wall0 = self._monotonic()
        for k in range(n_frames):
            t = t0_s + k / self.rate_hz
            if self.realtime:
                ahead = (t - t0_s) - (self._monotonic() - wall0)
                if ahead > 0:
                    self._sleep(ahead)
            if sent_until < state_times.size and state_times[sent_until] <= t + margin:
                upto = int(np.searchsorted(state_times, t + STATE_BLOCK_S, side="right"))
                accepted += self._send_states(episode_id, state_times[sent_until:upto])
                sent_until = upto
            for cam in self.cameras:
                stamp, data = self.frame(cam, t)
                ack = self.client.post_frame(
                    self.rig_id,
                    cam,
                    stamp,
                    data,
                    episode_id=episode_id,
                    frame_id=f"{episode_id}:{cam}:{k}",
                )
                queued += ack.status == "queued"
                sampled += ack.status == "sampled_out"
        accepted += self._send_states(episode_id, state_times[sent_until:])
        self.client.end_episode(self.rig_id, episode_id, self.time_base_s + t0_s + duration_s)
        return CaptureReport(
            episode_id=episode_id,
            frames_sent=n_frames * len(self.cameras),
            queued=queued,
            sampled_out=sampled,
            states_accepted=accepted,
            calibration_version=start.calibration_version,
        )

    def _send_states(self, episode_id: str, times_s: Array) -> int:
        if times_s.size == 0:
            return 0
        states = [
            _State(timestamp_s=self.time_base_s + float(t), T_base_ee=self.pose_at(float(t)))
            for t in times_s
        ]
        return self.client.post_robot_states(self.rig_id, states, episode_id=episode_id)
