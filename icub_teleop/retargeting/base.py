"""The floating-base map, human -> iCub (the paper's eq. 8-11).

The robot's base is `root_link`: the floating body of iCub's URDF and the
plant, the waist link the hips hang from, i.e. the counterpart of the MVN
Pelvis (base of the human's kinematic tree; hip joints are its children).
The paper's base task is a task on its height and orientation (`BaseMap`).

Height: z_R = z_R,start + alpha (h_H - h_H,start), clamped to
`BaseConfig.height_range_m`, with alpha = h_R / h_H the ratio of the
robot's base height (root_link above the soles in the start posture) to the
operator's pelvis height in N-pose (eq. 10; the paper's eq. 9 is written the
other way round, eq. 10 fixes the meaning).

Orientation: the pelvis rotation since the start, R_start^T R_now,
expressed in the human's start heading frame (pelvis yaw only, z up) as
roll, pitch, yaw about its forward, left and up axes, clamped, then applied
about the robot's start heading frame to root_link's start orientation.
root_link's own x axis points backward (its URDF frame), so the output
roll/pitch/yaw are Drake RollPitchYaw angles of root_link in world, yaw near
pi at start and kept continuous around it.
"""

import math
from dataclasses import dataclass, field

import numpy as np

from ..geometry.rotations import quat_to_matrix, rot_z, rpy_from_matrix, rpy_to_matrix
from .numeric import wrap_angle_float

__all__ = ["BaseConfig", "BaseMap", "heading_rotation"]


@dataclass
class BaseConfig:
    """Floating-base mapping (eq. 8-11) and its safety clamps.

    height_range_m: [min, max] robot base height change from the start [m].
    max_roll_deg, max_pitch_deg, max_yaw_deg: clamp of the orientation
      change from the start, about the heading frame's axes [deg].
    """

    height_range_m: list[float] = field(default_factory=lambda: [-0.30, 0.05])
    max_roll_deg: float = 30.0
    max_pitch_deg: float = 45.0
    max_yaw_deg: float = 90.0


def heading_rotation(R_WF: np.ndarray, forward_axis: np.ndarray) -> np.ndarray:
    """(3, 3) yaw-only rotation whose x axis is the ground projection of the
    frame's `forward_axis` (in the frame's coordinates)."""
    f = np.asarray(R_WF, dtype=float) @ np.asarray(forward_axis, dtype=float)
    return rot_z(math.atan2(f[1], f[0]))


class BaseMap:
    """Eq. (8)-(11) onto one robot (see the module docstring).

    robot: targets.RobotTargets (root_link's start pose and height above the
    soles); cfg: BaseConfig.
    """

    def __init__(self, robot, cfg: BaseConfig) -> None:
        self.config = cfg
        self.R_WB_start = robot.R_WB_start
        self.z_WB_start = robot.p_WB_start[2]
        self.base_height = robot.base_height
        # robot heading: root_link's x axis points backward
        self.R_WG0 = heading_rotation(robot.R_WB_start, np.array([-1.0, 0.0, 0.0]))
        self.yaw_B0 = float(rpy_from_matrix(robot.R_WB_start)[2])
        self._rpy_limit = np.radians([cfg.max_roll_deg, cfg.max_pitch_deg, cfg.max_yaw_deg])
        self._rpy_lower = -self._rpy_limit

    def alpha(self, start) -> float:
        """Eq. (10): robot base height / human N-pose pelvis height
        (start: the targets.HumanStart)."""
        return self.base_height / start.pelvis_height

    def initial(self) -> np.ndarray:
        """(4,) base_ref of the start posture: root_link height [m], roll,
        pitch, yaw [rad] in world."""
        rpy = rpy_from_matrix(self.R_WB_start)
        return np.array([self.z_WB_start, *rpy])

    def map(self, start, z_WPelvis: float, quat_WPelvis: np.ndarray
            ) -> tuple[np.ndarray, np.ndarray]:
        """(base_ref (4,): root_link height [m], roll, pitch, yaw [rad] in
        world; the clamped pelvis rotation since the start (3,), roll, pitch,
        yaw about the heading axes [rad]) for the pelvis at height z_WPelvis
        [m] with orientation quat_WPelvis (4,) (w, x, y, z) in the motion's
        world, start: the targets.HumanStart."""
        b = self.config
        dz = self.alpha(start) * (z_WPelvis - start.pelvis_z)
        dz = min(max(dz, b.height_range_m[0]), b.height_range_m[1])
        # orientation: pelvis rotation since the start in the heading frame
        qp = quat_WPelvis
        R_WP = quat_to_matrix(qp / math.sqrt(qp.dot(qp)))  # np.linalg.norm's formula
        R_WH0 = start.R_WH0
        R_delta = R_WH0.T @ R_WP @ start.R_WPelvis.T @ R_WH0
        rpy = rpy_from_matrix(R_delta).clip(self._rpy_lower, self._rpy_limit)
        R_WB = self.R_WG0 @ rpy_to_matrix(rpy) @ self.R_WG0.T @ self.R_WB_start
        roll, pitch, yaw = rpy_from_matrix(R_WB).tolist()
        yaw = self.yaw_B0 + wrap_angle_float(yaw - self.yaw_B0)
        return np.array([self.z_WB_start + dz, roll, pitch, yaw]), rpy
