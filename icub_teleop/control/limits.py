"""Joint position and speed limits as bounds on the joint speeds over one
controller tick (every level of the stack keeps them).

For a tick of dt [s] at joint angles q [rad]:

    clip(gain (q_lower - q) / dt, -v_limit, v_limit) <= qdot
        <= clip(gain (q_upper - q) / dt, -v_limit, v_limit)

so that q + qdot dt stays in [q_lower, q_upper] (gain in (0, 1]: the share
of the distance to a limit one tick may cover) and |qdot| <= v_limit
[rad/s]. From outside the range a joint moves back at most at v_limit. The
floating base's velocity is free.
"""

from dataclasses import dataclass

import numpy as np

from ..errors import ControllerConfigError, RobotConfigError
from ..robot.icub import IcubModel

__all__ = ["JointLimits"]


@dataclass
class JointLimits:
    """Joint position and speed limits as bounds on qdot over one tick dt:

        clip(gain (q_lower - q) / dt, -v_limit, v_limit) <= qdot
            <= clip(gain (q_upper - q) / dt, -v_limit, v_limit)

    so q + qdot dt stays in [q_lower, q_upper] (gain in (0, 1]) and
    |qdot| <= v_limit. From outside the range it moves back at most at
    v_limit. The base velocity is free."""

    q_lower: np.ndarray  # [rad]
    q_upper: np.ndarray  # [rad]
    v_limit: np.ndarray  # [rad/s]
    gain: float = 1.0

    def __post_init__(self) -> None:
        if not 0.0 < self.gain <= 1.0:
            raise ControllerConfigError(f"joint-limit gain must be in (0, 1], got {self.gain}")
        if np.any(self.q_lower >= self.q_upper) or np.any(self.v_limit <= 0):
            raise RobotConfigError("joint limits need q_lower < q_upper and v_limit > 0")

    @staticmethod
    def from_model(icub: IcubModel, gain: float = 1.0) -> "JointLimits":
        """The commanded ranges and speed limits of `icub` (copied)."""
        return JointLimits(icub.q_lower.copy(), icub.q_upper.copy(), icub.v_limit.copy(), gain)

    def velocity_bounds(self, q: np.ndarray, dt: float) -> tuple[np.ndarray, np.ndarray]:
        """(lower, upper) (32,) bounds on qdot [rad/s] at joint angles q [rad]."""
        k = self.gain / dt
        # np.clip(x, -v, v) as minimum(maximum(x, -v), v), without its overhead
        v_max = self.v_limit
        v_min = -v_max
        lo = np.minimum(np.maximum(k * (self.q_lower - q), v_min), v_max)
        hi = np.minimum(np.maximum(k * (self.q_upper - q), v_min), v_max)
        return lo, hi
