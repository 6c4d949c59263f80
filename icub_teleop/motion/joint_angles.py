"""Quaternions and the MVN joint-angle convention, vectorised with numpy.

MVN segment frames (Z-up world, N-pose calibration): x forward, y left, z up,
all aligned with world in N-pose. A joint's rotation is that of the child
segment in its parent, R_PC = R_WP^T R_WC. MVN reports it as ISB "ZXY" Euler
angles; in the MVN segment axes that is the intrinsic sequence
  R_PC = R_y(a) R_x(b) R_z(c)
(flexion about the lateral y axis first, then abduction about x, then axial
rotation about z), reported as the triple (x, y, z) = (s_x b, s_y c, s_z a)
with per-joint signs so that flexion, abduction and internal rotation are
positive on both sides (ISB). The signs below were identified on the real
MVNX exports in shared/data (every joint of every frame reproduces the file's
`jointAngle` field to float precision: tests/test_joint_angles.py).
"""

from __future__ import annotations

import numpy as np

from ..geometry.rotations import quat_to_matrix, rot_x, rot_y, rot_z
from .model import JOINT_NAMES, JOINT_SEGMENTS, SEGMENT_INDEX

# (s_x, s_y, s_z) per joint, JOINT_NAMES order.
_MID = (1.0, 1.0, 1.0)
_RIGHT = (-1.0, 1.0, -1.0)
_LEFT = (1.0, -1.0, -1.0)
_RIGHT_FLEX_BACK = (-1.0, 1.0, 1.0)  # knee, ball of foot: flexion the other way
_LEFT_FLEX_BACK = (1.0, -1.0, 1.0)
_SIGNS = {
    "jL5S1": _MID, "jL4L3": _MID, "jL1T12": _MID, "jT9T8": _MID,
    "jT1C7": _MID, "jC1Head": _MID,
    "jRightC7Shoulder": _RIGHT, "jRightShoulder": _RIGHT,
    "jRightElbow": _RIGHT, "jRightWrist": _RIGHT,
    "jLeftC7Shoulder": _LEFT, "jLeftShoulder": _LEFT,
    "jLeftElbow": _LEFT, "jLeftWrist": _LEFT,
    "jRightHip": _RIGHT, "jRightKnee": _RIGHT_FLEX_BACK,
    "jRightAnkle": _RIGHT, "jRightBallFoot": _RIGHT_FLEX_BACK,
    "jLeftHip": _LEFT, "jLeftKnee": _LEFT_FLEX_BACK,
    "jLeftAnkle": _LEFT, "jLeftBallFoot": _LEFT_FLEX_BACK,
}
JOINT_ANGLE_SIGNS = np.array([_SIGNS[n] for n in JOINT_NAMES])  # (22, 3)
PARENT_INDEX = np.array([SEGMENT_INDEX[p] for p, _ in JOINT_SEGMENTS])
CHILD_INDEX = np.array([SEGMENT_INDEX[c] for _, c in JOINT_SEGMENTS])


def joint_rotation_from_angles(joint_angles: np.ndarray) -> np.ndarray:
    """(..., 22, 3) MVN joint angles [rad] -> (..., 22, 3, 3) R_PC."""
    ja = np.asarray(joint_angles, dtype=float)
    s = JOINT_ANGLE_SIGNS
    b = ja[..., 0] * s[:, 0]
    c = ja[..., 1] * s[:, 1]
    a = ja[..., 2] * s[:, 2]
    return rot_y(a) @ rot_x(b) @ rot_z(c)


def angles_from_joint_rotation(R_PC: np.ndarray) -> np.ndarray:
    """(..., 22, 3, 3) R_PC -> (..., 22, 3) MVN joint angles [rad].

    Inverse of joint_rotation_from_angles for |b| < 90 deg (abduction), the
    intrinsic y-x-z decomposition: R = R_y(a) R_x(b) R_z(c).
    """
    R = np.asarray(R_PC, dtype=float)
    # R_y(a) R_x(b) R_z(c): R[1,2] = -sin b; R[0,2] = sin a cos b;
    # R[2,2] = cos a cos b; R[1,0] = cos b sin c; R[1,1] = cos b cos c.
    b = np.arcsin(np.clip(-R[..., 1, 2], -1.0, 1.0))
    a = np.arctan2(R[..., 0, 2], R[..., 2, 2])
    c = np.arctan2(R[..., 1, 0], R[..., 1, 1])
    s = JOINT_ANGLE_SIGNS
    return np.stack([b * s[:, 0], c * s[:, 1], a * s[:, 2]], axis=-1)


def joint_angles_from_orientations(quat_WS: np.ndarray) -> np.ndarray:
    """(..., 23, 4) segment orientations -> (..., 22, 3) MVN joint angles [rad]."""
    R_WS = quat_to_matrix(quat_WS)
    R_WP = R_WS[..., PARENT_INDEX, :, :]
    R_WC = R_WS[..., CHILD_INDEX, :, :]
    R_PC = np.swapaxes(R_WP, -1, -2) @ R_WC
    return angles_from_joint_rotation(R_PC)
