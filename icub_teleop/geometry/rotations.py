"""Rotations, in one place: quaternions (w, x, y, z), rotation matrices,
rotation vectors and Drake's roll-pitch-yaw, vectorised with numpy.

Conventions: a quaternion is (w, x, y, z), Hamilton product; a rotation
matrix R_AB maps B's coordinates into A's; roll-pitch-yaw is Drake's
RollPitchYaw, R = Rz(yaw) Ry(pitch) Rx(roll) (extrinsic X-Y-Z); a rotation
vector r = axis * angle [rad]. Functions taking one rotation compute it on
Python floats (a 3x3 matrix is too small for numpy's per-call overhead; the
IEEE operations are those of the array code), and accept arrays of them
where the docstring says (..., n).

The MVN joint-angle convention built on these is in
icub_teleop.motion.joint_angles.
"""

from __future__ import annotations

import math

import numpy as np

__all__ = [
    "matrix_to_quat", "min_rotation", "quat_about_axis", "quat_exp", "quat_from_rpy",
    "quat_multiply", "quat_to_matrix", "rot_axis", "rot_x", "rot_y", "rot_z",
    "rotation_log", "rpy_from_matrix", "rpy_to_matrix", "slerp",
]


def quat_to_matrix(quat: np.ndarray, normalize: bool = False) -> np.ndarray:
    """(..., 4) quaternions (w, x, y, z) -> (..., 3, 3) rotation matrices.

    normalize: divide by the norm first (an integrated quaternion drifts off
    unit length); else the quaternions are taken as unit. One quaternion (4,)
    is computed on Python floats (the same IEEE operations in the same order
    as the array code: the same bits)."""
    q = np.asarray(quat, dtype=float)
    if q.shape == (4,):
        if normalize:
            q = q / math.sqrt(q.dot(q))  # the norm by np.linalg.norm's own formula
        w, x, y, z = q.tolist()
        return np.array([
            [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
            [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
            [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)]])
    if normalize:
        q = q / np.linalg.norm(q, axis=-1, keepdims=True)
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
# float64) as one np.array call, without the array code's per-call overhead.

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


def rot_axis(axis: int, a):
    """(..., 3, 3) rotation by a [rad] about coordinate axis 0 (x), 1 (y) or 2 (z)."""
    return (rot_x, rot_y, rot_z)[axis](a)


def rpy_to_matrix(rpy) -> np.ndarray:
    """(3,) Drake RollPitchYaw (roll, pitch, yaw) [rad] -> R = Rz(yaw) Ry(pitch)
    Rx(roll), in closed form on Python floats (tests compare it with Drake's)."""
    r, p, y = rpy.tolist() if isinstance(rpy, np.ndarray) else (float(a) for a in rpy)
    cr, sr, cp, sp, cy, sy = math.cos(r), math.sin(r), math.cos(p), math.sin(p), math.cos(y), math.sin(y)
    return np.array([[cy * cp, cy * sp * sr - sy * cr, cy * sp * cr + sy * sr],
                     [sy * cp, sy * sp * sr + cy * cr, sy * sp * cr - cy * sr],
                     [-sp, cp * sr, cp * cr]])


def rotation_log(R: np.ndarray) -> np.ndarray:
    """Rotation vector (axis * angle [rad]) of a rotation matrix, angle in [0, pi]."""
    (r00, r01, r02), (r10, r11, r12), (r20, r21, r22) = R.tolist()
    c = 0.5 * (r00 + r11 + r22 - 1.0)
    wx, wy, wz = r21 - r12, r02 - r20, r10 - r01
    angle = math.atan2(0.5 * math.sqrt(wx * wx + wy * wy + wz * wz), c)
    if angle < 1e-6:
        k = 0.5 * (1.0 + angle * angle / 6.0)
        return np.array([k * wx, k * wy, k * wz])
    if math.pi - angle > 1e-4:
        k = angle / (2.0 * math.sin(angle))
        return np.array([k * wx, k * wy, k * wz])
    # near pi: sym((R + I) / 2) = a a^T + O((pi - angle)^2); axis from its largest diagonal
    w = np.array([wx, wy, wz])
    B = 0.25 * (R + R.T) + 0.5 * np.eye(3)
    k = int(np.argmax(np.diag(B)))
    a = B[:, k] / np.sqrt(max(B[k, k], 1e-300))
    a /= np.linalg.norm(a)
    if a @ w < 0.0:
        a = -a
    return angle * a


def quat_multiply(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Hamilton product a b of (..., 4) quaternions (w, x, y, z)."""
    if np.shape(a) == (4,) and np.shape(b) == (4,):
        aw, ax, ay, az = a.tolist() if isinstance(a, np.ndarray) else a
        bw, bx, by, bz = b.tolist() if isinstance(b, np.ndarray) else b
        return np.array([aw * bw - ax * bx - ay * by - az * bz,
                         aw * bx + ax * bw + ay * bz - az * by,
                         aw * by - ax * bz + ay * bw + az * bx,
                         aw * bz + ax * by - ay * bx + az * bw])
    pw, px, py, pz = np.moveaxis(np.asarray(a, dtype=float), -1, 0)
    qw, qx, qy, qz = np.moveaxis(np.asarray(b, dtype=float), -1, 0)
    return np.stack([pw * qw - px * qx - py * qy - pz * qz,
                     pw * qx + px * qw + py * qz - pz * qy,
                     pw * qy - px * qz + py * qw + pz * qx,
                     pw * qz + px * qy - py * qx + pz * qw], axis=-1)


def quat_about_axis(axis: int, angle) -> np.ndarray:
    """(..., 4) quaternion of the rotation by angle [rad] about coordinate axis
    0 (x), 1 (y) or 2 (z)."""
    angle = np.asarray(angle, dtype=float)
    q = np.zeros(angle.shape + (4,))
    q[..., 0] = np.cos(angle / 2)
    q[..., 1 + axis] = np.sin(angle / 2)
    return q


def quat_from_rpy(rpy: np.ndarray) -> np.ndarray:
    """(..., 3) roll, pitch, yaw [rad] -> (..., 4) quaternion of Rz(yaw) Ry(pitch)
    Rx(roll), exact to rounding (no matrix round trip)."""
    rpy = np.asarray(rpy, dtype=float)
    return quat_multiply(quat_multiply(quat_about_axis(2, rpy[..., 2]),
                                       quat_about_axis(1, rpy[..., 1])),
                         quat_about_axis(0, rpy[..., 0]))


def quat_exp(r: np.ndarray) -> np.ndarray:
    """Unit quaternion (w, x, y, z) of the rotation vector r [rad]."""
    r = np.asarray(r, dtype=float)
    angle = math.sqrt(r.dot(r))  # |r| as np.linalg.norm computes it
    rx, ry, rz = r.tolist()
    if angle < 1e-12:
        return np.array([1.0, 0.5 * rx, 0.5 * ry, 0.5 * rz])
    s = float(np.sin(0.5 * angle)) / angle
    return np.array([float(np.cos(0.5 * angle)), s * rx, s * ry, s * rz])


def slerp(q0: np.ndarray, q1: np.ndarray, f: float) -> np.ndarray:
    """(..., 4) quaternions, shortest-path spherical interpolation at fraction f."""
    dot = np.sum(q0 * q1, axis=-1, keepdims=True)
    q1 = np.where(dot < 0, -q1, q1)
    dot = np.clip(np.abs(dot), -1.0, 1.0)
    theta = np.arccos(dot)
    s = np.sin(theta)
    small = s < 1e-9
    with np.errstate(invalid="ignore", divide="ignore"):
        w0 = np.where(small, 1.0 - f, np.sin((1 - f) * theta) / s)
        w1 = np.where(small, f, np.sin(f * theta) / s)
    q = w0 * q0 + w1 * q1
    return q / np.linalg.norm(q, axis=-1, keepdims=True)


def min_rotation(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """(3, 3) the smallest rotation taking unit vector a onto unit vector b."""
    v = np.cross(a, b)
    c = float(np.dot(a, b))
    if c < -1.0 + 1e-12:  # opposite: half turn about any perpendicular axis
        axis = np.cross(a, [1.0, 0, 0])
        if np.linalg.norm(axis) < 1e-6:
            axis = np.cross(a, [0, 1.0, 0])
        axis /= np.linalg.norm(axis)
        return 2.0 * np.outer(axis, axis) - np.eye(3)
    K = np.array([[0, -v[2], v[1]], [v[2], 0, -v[0]], [-v[1], v[0], 0]])
    return np.eye(3) + K + K @ K / (1.0 + c)
