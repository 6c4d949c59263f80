"""The pose of one frame of the robot (the soles, a hand, the head), in
world or in the frame itself.

Rows ("rx", "ry", "rz", "x", "y", "z"): the spatial velocity of the frame's
origin, angular then translational. Error [log(R_WF_ref R_WF^T) [rad],
p_WF_ref - p_WF [m]], both re-expressed in the expression frame E (world,
or F itself for `expressed_in="local"`); J the rows of F's spatial velocity
Jacobian in E; feed-forward the reference spatial velocity (w, v) in E
[rad/s, m/s].
"""

from collections.abc import Sequence
from typing import Optional

import numpy as np

from ...errors import ControllerConfigError
from ...geometry.rotations import rotation_log
from ..kinematics import RobotKinematics
from .base import Task, TaskError, select_rows

__all__ = ["FRAME_ROWS", "FramePoseTask"]

FRAME_ROWS = ("rx", "ry", "rz", "x", "y", "z")  # spatial velocity rows: w then v


class FramePoseTask(Task):
    """Pose of a frame F of the robot: rows of [log(R_WF_ref R_WF^T), p_WF_ref - p_WF]
    (rotation vector [rad], position [m]), both re-expressed in frame E
    (`expressed_in="world"` or `"local"` = F itself). `rows` picks a subset of
    ("rx", "ry", "rz", "x", "y", "z"). Feed-forward: the reference spatial
    velocity (w, v) in E [rad/s, m/s]. For the feet: hold each sole at its pose."""

    def __init__(self, name: str, kin: RobotKinematics, frame_name: str, *,
                 gain: float, weight: float = 1.0, rows: Optional[Sequence[str]] = None,
                 expressed_in: str = "world") -> None:
        if expressed_in not in ("world", "local"):
            raise ControllerConfigError(f"task {name}: expressed_in must be 'world' or 'local', "
                                        f"got {expressed_in!r}")
        self.rows = select_rows(rows, FRAME_ROWS, f"task {name}")
        super().__init__(name, len(self.rows), gain, weight)
        if not kin.plant.HasFrameNamed(frame_name, kin.icub.model_instance):
            raise ControllerConfigError(f"task {name}: the robot has no frame {frame_name!r}")
        self.frame = kin.frame(frame_name)
        self.frame_name = frame_name
        self.local = expressed_in == "local"
        self._all_rows = np.array_equal(self.rows, np.arange(len(FRAME_ROWS)))
        self.R_WF_ref = np.eye(3)
        self.p_WF_ref = np.zeros(3)

    def set_reference(self, R_WF: np.ndarray, p_WF: np.ndarray,
                      V_ref: Optional[np.ndarray] = None) -> None:
        """Reference pose (R_WF (3, 3), p_WF [m]); V_ref (6,) optional (w, v) in E."""
        self.R_WF_ref = np.asarray(R_WF, dtype=float)
        self.p_WF_ref = np.asarray(p_WF, dtype=float)
        self.feedforward = np.zeros(self.dim) if V_ref is None else np.asarray(V_ref)[self.rows]

    def hold_current(self, kin: RobotKinematics) -> None:
        R, p = kin.frame_pose(self.frame)
        self.set_reference(R, p)

    def evaluate(self, kin: RobotKinematics) -> TaskError:
        R_WF, p_WF = kin.frame_pose(self.frame)
        J = kin.frame_jacobian(self.frame)
        e = np.concatenate([rotation_log(self.R_WF_ref @ R_WF.T), self.p_WF_ref - p_WF])
        if self.local:
            R_FW = R_WF.T
            e = np.concatenate([R_FW @ e[:3], R_FW @ e[3:]])
            J = np.vstack([R_FW @ J[:3], R_FW @ J[3:]])
        if self._all_rows:  # the kinematics' cached array: read, never written
            return TaskError(J, e)
        return TaskError(J[self.rows], e[self.rows])

    def fill(self, kin: RobotKinematics, J_out: np.ndarray, b_out: np.ndarray) -> None:
        if self.local or not self._all_rows:
            super().fill(kin, J_out, b_out)
            return
        # target()'s arithmetic, written in place (the same bits)
        R_WF, p_WF = kin.frame_pose(self.frame)
        kin.frame_jacobian_into(self.frame, J_out)
        np.multiply(self.gain, rotation_log(self.R_WF_ref @ R_WF.T), out=b_out[:3])
        np.multiply(self.gain, self.p_WF_ref - p_WF, out=b_out[3:])
        b_out += self.feedforward
