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
`jointAngle` field to float precision: tests/test_rotations.py).
"""

from __future__ import annotations

import math

import numpy as np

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


def quat_to_matrix(quat: np.ndarray) -> np.ndarray:
    """(..., 4) unit quaternions (w, x, y, z) -> (..., 3, 3) rotation matrices.

    One quaternion (4,) is computed on Python floats (the same IEEE
    operations in the same order as the array code: the same bits)."""
    q = np.asarray(quat, dtype=float)
    if q.shape == (4,):
        w, x, y, z = q.tolist()
        return np.array([
            [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
            [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
            [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)]])
    w, x, y, z = q[..., 0], q[..., 1], q[..., 2], q[..., 3]
    R = np.empty(q.shape[:-1] + (3, 3))
    R[..., 0, 0] = 1 - 2 * (y * y + z * z)
    R[..., 0, 1] = 2 * (x * y - w * z)
    R[..., 0, 2] = 2 * (x * z + w * y)
    R[..., 1, 0] = 2 * (x * y + w * z)
    R[..., 1, 1] = 1 - 2 * (x * x + z * z)
    R[..., 1, 2] = 2 * (y * z - w * x)
    R[..., 2, 0] = 2 * (x * z - w * y)
    R[..., 2, 1] = 2 * (y * z + w * x)
    R[..., 2, 2] = 1 - 2 * (x * x + y * y)
    return R


def matrix_to_quat(R: np.ndarray) -> np.ndarray:
    """(..., 3, 3) rotation matrices -> (..., 4) unit quaternions (w, x, y, z),
    w >= 0.

    Shepperd's method: the components are divided by the largest of
    |w|, |x|, |y|, |z|, so rotations by ~180 deg (w ~ 0) keep the relative
    signs of x, y, z (taking each sign from R[2,1] - R[1,2] etc. loses them).
    """
    R = np.asarray(R, dtype=float)
    m = lambda i, j: R[..., i, j]  # noqa: E731
    d = np.stack([1 + m(0, 0) + m(1, 1) + m(2, 2),
                  1 + m(0, 0) - m(1, 1) - m(2, 2),
                  1 - m(0, 0) + m(1, 1) - m(2, 2),
                  1 - m(0, 0) - m(1, 1) + m(2, 2)], axis=-1)  # 4 * component^2
    k = np.argmax(d, axis=-1)
    s = 2.0 * np.sqrt(np.maximum(np.take_along_axis(d, k[..., None], -1)[..., 0], 1e-300))
    # each row: 4 * (w, x, y, z) * c_k, with c_k the largest component
    w_ = m(2, 1) - m(1, 2), m(0, 2) - m(2, 0), m(1, 0) - m(0, 1)
    cand = np.stack([
        np.stack([d[..., 0], w_[0], w_[1], w_[2]], -1),
        np.stack([w_[0], d[..., 1], m(0, 1) + m(1, 0), m(0, 2) + m(2, 0)], -1),
        np.stack([w_[1], m(0, 1) + m(1, 0), d[..., 2], m(1, 2) + m(2, 1)], -1),
        np.stack([w_[2], m(0, 2) + m(2, 0), m(1, 2) + m(2, 1), d[..., 3]], -1),
    ], axis=-2)
    q = np.take_along_axis(cand, k[..., None, None], -2)[..., 0, :] / s[..., None]
    q /= np.linalg.norm(q, axis=-1, keepdims=True)
    return q * np.where(q[..., :1] < 0, -1.0, 1.0)


def _scalar(a) -> bool:
    """a is one angle (a number or a 0-d array)."""
    return isinstance(a, (float, int)) or (isinstance(a, np.ndarray) and a.ndim == 0)


# One angle: the matrix from math.cos/sin (the same values as numpy's for
# float64) as one np.array call, ~5x faster than the array code's.

def rot_x(a):
    """(..., 3, 3) rotation by a [rad] about x."""
    if _scalar(a):
        c, s = math.cos(a), math.sin(a)
        return np.array([[1.0, 0.0, 0.0], [0.0, c, -s], [0.0, s, c]])
    a = np.asarray(a, dtype=float)
    c, s = np.cos(a), np.sin(a)
    R = np.zeros(a.shape + (3, 3))
    R[..., 0, 0] = 1
    R[..., 1, 1], R[..., 1, 2], R[..., 2, 1], R[..., 2, 2] = c, -s, s, c
    return R


def rot_y(a):
    """(..., 3, 3) rotation by a [rad] about y."""
    if _scalar(a):
        c, s = math.cos(a), math.sin(a)
        return np.array([[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]])
    a = np.asarray(a, dtype=float)
    c, s = np.cos(a), np.sin(a)
    R = np.zeros(a.shape + (3, 3))
    R[..., 1, 1] = 1
    R[..., 0, 0], R[..., 0, 2], R[..., 2, 0], R[..., 2, 2] = c, s, -s, c
    return R


def rot_z(a):
    """(..., 3, 3) rotation by a [rad] about z."""
    if _scalar(a):
        c, s = math.cos(a), math.sin(a)
        return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
    a = np.asarray(a, dtype=float)
    c, s = np.cos(a), np.sin(a)
    R = np.zeros(a.shape + (3, 3))
    R[..., 2, 2] = 1
    R[..., 0, 0], R[..., 0, 1], R[..., 1, 0], R[..., 1, 1] = c, -s, s, c
    return R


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


def rpy_from_matrix(R: np.ndarray) -> np.ndarray:
    """(..., 3, 3) -> (..., 3) roll, pitch, yaw [rad], R = Rz(yaw) Ry(pitch) Rx(roll)
    (Drake's RollPitchYaw convention). One matrix: the same numpy arcsin /
    arctan2 on its entries (numpy's, not math's: they differ in the last bit
    on CPUs where numpy vectorises them), in fewer calls."""
    R = np.asarray(R, dtype=float)
    if R.shape == (3, 3):
        roll, yaw = np.arctan2((R[2, 1], R[1, 0]), (R[2, 2], R[0, 0])).tolist()
        pitch = float(np.arcsin(min(max(-float(R[2, 0]), -1.0), 1.0)))
        return np.array([roll, pitch, yaw])
    pitch = np.arcsin(np.clip(-R[..., 2, 0], -1.0, 1.0))
    roll = np.arctan2(R[..., 2, 1], R[..., 2, 2])
    yaw = np.arctan2(R[..., 1, 0], R[..., 0, 0])
    return np.stack([roll, pitch, yaw], axis=-1)
