"""The floating base's height and orientation: the paper's base_sub task
(the retargeted pelvis, eq. 8-11, as root_link's reference).

Rows a subset of ("height", "roll", "pitch", "yaw") = v_WB.z and the world
axes x, y, z of w_WB; errors z_ref - z [m] and the rows of
log(R_WB_ref R_WB^T) [rad], R_WB_ref = RollPitchYaw(roll, pitch, yaw). J is
the base's rows of v itself (constant when the kinematics reads the base
from q). No feed-forward input (zero).
"""

from collections.abc import Sequence
from typing import Optional

import numpy as np

from ...geometry.rotations import rotation_log, rpy_to_matrix
from ..kinematics import RobotKinematics
from .base import Task, TaskError, select_rows

__all__ = ["BASE_ROWS", "BaseTask"]

BASE_ROWS = ("height", "roll", "pitch", "yaw")  # v_WB.z, then w_WB (world)


class BaseTask(Task):
    """The paper's base_sub: height of root_link's origin [m] and its
    orientation from roll/pitch/yaw [rad] (R_WB_ref = RollPitchYaw(rpy)).
    Rows ("height", "roll", "pitch", "yaw") = v_WB.z and w_WB (world);
    errors z_ref - z and log(R_WB_ref R_WB^T). The angular rows are the
    world axes x, y, z: with all three the full orientation is regulated."""

    def __init__(self, name: str, kin: RobotKinematics, *, gain: float, weight: float = 1.0,
                 rows: Optional[Sequence[str]] = None) -> None:
        self.rows = select_rows(rows, BASE_ROWS, f"task {name}")
        super().__init__(name, len(self.rows), gain, weight)
        self.frame = kin.base_frame
        self.height_ref = 0.0
        self.R_WB_ref = np.eye(3)
        self._frame_rows = np.array([5, 0, 1, 2])[self.rows]
        self._all_rows = len(self.rows) == len(BASE_ROWS) and bool(
            np.array_equal(self.rows, np.arange(len(BASE_ROWS))))

    def set_reference(self, base_ref: np.ndarray) -> None:
        """base_ref (4,): height [m], roll, pitch, yaw [rad]."""
        h, roll, pitch, yaw = np.asarray(base_ref, dtype=float).tolist()
        self.height_ref = h
        self.R_WB_ref = rpy_to_matrix((roll, pitch, yaw))

    def hold_current(self, kin: RobotKinematics) -> None:
        R, p = kin.frame_pose(self.frame)
        self.height_ref = float(p[2])
        self.R_WB_ref = R.copy()

    def _error(self, kin: RobotKinematics) -> np.ndarray:
        R_WB, p_WB = kin.frame_pose(self.frame)
        rx, ry, rz = rotation_log(self.R_WB_ref @ R_WB.T).tolist()
        e = np.array([self.height_ref - float(p_WB[2]), rx, ry, rz])
        return e if self._all_rows else e[self.rows]

    def evaluate(self, kin: RobotKinematics) -> TaskError:
        return TaskError(kin.frame_jacobian(self.frame)[self._frame_rows], self._error(kin))

    def constant_jacobian(self, kin: RobotKinematics) -> Optional[np.ndarray]:
        """The base's rows of v itself when kin reads the base from q."""
        return kin.frame_jacobian(self.frame)[self._frame_rows] if kin.base_from_q else None

    def rhs(self, kin: RobotKinematics) -> np.ndarray:
        return self.gain * self._error(kin) + self.feedforward
