"""Robot adapters: the protocol, the simulated robot and the HTTP bridge.

``RobotAdapter`` is what a recalibration run drives (``state``, ``move``, ``stop``); every
failure raises a ``service.errors.RobotError``. ``make_robot`` builds one from a rig's
``robot`` settings.
"""

from service.robots.clock import Clock, ScaledClock, SimClock, WallClock
from service.robots.factory import make_robot
from service.robots.http import HttpRobot
from service.robots.motion import MotionLimits, interpolate_T, move_duration_s, plan_motion
from service.robots.poses import parse_pose, pose_json
from service.robots.protocol import RobotAdapter, RobotState
from service.robots.sim import DEFAULT_HOME_T_BASE_EE, ReachLimits, SimRobot

__all__ = [
    "DEFAULT_HOME_T_BASE_EE",
    "Clock",
    "HttpRobot",
    "MotionLimits",
    "ReachLimits",
    "RobotAdapter",
    "RobotState",
    "ScaledClock",
    "SimClock",
    "SimRobot",
    "WallClock",
    "interpolate_T",
    "make_robot",
    "move_duration_s",
    "parse_pose",
    "plan_motion",
    "pose_json",
]
