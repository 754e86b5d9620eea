"""The robot adapter protocol a recalibration run drives: state, move, stop."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Protocol

import numpy as np
from numpy.typing import ArrayLike, NDArray

from service.geometry import validate_T

Array = NDArray[np.float64]


@dataclass(frozen=True, slots=True, kw_only=True)
class RobotState:
    """The robot at ``timestamp_s`` (robot time base): end-effector pose and whether it moves."""

    timestamp_s: float
    T_base_ee: Array = field(repr=False)  # (4, 4) float64, validated
    moving: bool

    def __post_init__(self) -> None:
        if not np.isfinite(self.timestamp_s):
            raise ValueError(f"timestamp_s must be finite, got {self.timestamp_s!r}")
        T = validate_T(self.T_base_ee).copy()
        T.setflags(write=False)
        object.__setattr__(self, "T_base_ee", T)
        object.__setattr__(self, "timestamp_s", float(self.timestamp_s))
        object.__setattr__(self, "moving", bool(self.moving))


class RobotAdapter(Protocol):
    """What Calwatch needs of a robot. Every failure raises a ``service.errors.RobotError``."""

    def state(self) -> RobotState:
        """The current state."""

    def move(self, T_base_ee: ArrayLike) -> RobotState:
        """Move the end effector to ``T_base_ee`` (4, 4); return once the motion is done."""

    def stop(self) -> None:
        """Stop any motion now (safe to call when idle)."""
