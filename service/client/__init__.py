"""Typed HTTP client for capture workers and recording software.

with CalwatchClient("http://127.0.0.1:8000", token) as cw:
    cw.start_episode("arm-1", "ep-1", started_at=t0)
    cw.post_frame("arm-1", "wrist", t, png_bytes, episode_id="ep-1")
    cw.post_robot_states("arm-1", states, episode_id="ep-1")
    cw.end_episode("arm-1", "ep-1", ended_at=t1)
"""

from service.client.client import CalwatchClient, EpisodeStart, FrameAck, TimedPose
from service.client.errors import UnexpectedResponse, error_from_response

__all__ = [
    "CalwatchClient",
    "EpisodeStart",
    "FrameAck",
    "TimedPose",
    "UnexpectedResponse",
    "error_from_response",
]
