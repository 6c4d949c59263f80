"""The synthetic operator: an MVN-proportioned skeleton and a few motions.

This is the project's own built-in motion data. A `Skeleton` lays out the 23
MVN segments (MVN order, MVN parent tree, MVN segment origins: the proximal
joint of each segment, the Pelvis origin at the midpoint of the hip joint
centres) with lengths scaled by body height, and carries segment masses and
centres of mass. `make_motion(name)` builds one of `MOTIONS` as a
`HumanMotion` whose joint angles, segment poses and CoM agree by
construction: the legs come from an analytic leg IK (planted feet stay where
they are), every segment pose from `Skeleton.forward_kinematics` of the joint
angles, the CoM from `Skeleton.com` of the poses.

Frames and angles follow `joint_angles.py`: segment frames x forward, y left,
z up, all aligned with world in N-pose (arms hanging down by the sides, all
joint angles zero); joint angles MVN (x, y, z) = (abduction, internal
rotation, flexion) with the ISB signs, so equal angles on both sides give a
mirrored posture. Ground z = 0, soles on it in N-pose.

How the proportions were chosen (fractions of body height H)
------------------------------------------------------------
Lengths, Drillis & Contini (1966) as tabulated in Winter, *Biomechanics and
Motor Control of Human Movement* (4th ed., 2009, fig. 4.1): thigh 0.245,
shank 0.246, foot length 0.152, foot breadth 0.055, shoulder (acromion)
height 0.818. MVN places its joint centres a little differently from those
surface landmarks, so the layout was checked against the segment tables of
the real MVNX exports in ../shared/data (two subjects, ~1.68 and ~1.73 m)
and the paper's YARP dumps (pelvis 1.03-1.10 m):
- hip joint centres at 0.545 H (the MVNX subjects: 0.52 and 0.55 H; the
  paper's operators, their height estimated from the head segment, about
  0.55-0.57 H); the ankle origin then sits 0.054 H above the sole (MVN's
  own: 0.055-0.06 H, higher than the D&C malleolus height 0.039 H); hip
  centres +-0.048 H lateral of the Pelvis origin (MVN: 0.047-0.049 H);
- spine L5S1 / L4L3 / L1T12 / T9T8 / T1C7 / C1Head / vertex offsets of 0.057,
  0.061, 0.055, 0.055, 0.078, 0.051, 0.098 H: MVN's own spine ratios scaled
  so that the top of the head is at 1.000 H; the shoulder joints then sit at
  0.817 H (D&C acromion 0.818 H);
- clavicle (C7Shoulder) joints at T8 + (0, +-0.019, 0.044) H, shoulder
  joints 0.085 H further out (MVN values); upper arm 0.172, forearm 0.142,
  hand 0.104 H (between MVN's 0.168/0.139/0.104 and D&C's 0.186/0.146/0.108),
  giving an arm span of 1.044 H (adult men: 1.00-1.06 H);
- foot: heel 0.025 H behind the ankle, ball of foot (jBallFoot) 0.085 H ahead
  and 0.008 H above the sole, toe tip 0.042 H ahead of it (total 0.152 H).

Masses and CoM: de Leva, P. (1996), "Adjustments to Zatsiorsky-Seluyanov's
segment inertia parameters", J. Biomechanics 29(9):1223-1230, table 4, male
values (mass % of body mass; CoM % of the segment length from its proximal
end). The limbs map one to one onto MVN segments. The three trunk
sub-segments (lower: hip centres to omphalion, middle: to xiphion, upper: to
suprasternale; de Leva lengths 0.0837, 0.1238, 0.0980 H, together 0.3055 H,
which is MVN's hip-to-C7 length here, 0.306 H) are each given a linear mass
density along the spine that reproduces its mass and CoM, and that density
is integrated over the Pelvis, L5, L3, T12 and T8 extents; the two MVN
Shoulder (clavicle/scapula) segments take 0.8 % each out of the upper trunk,
the T8 CoM moved so the upper trunk's CoM is kept. The de Leva head
(vertex to C7) is split between Neck and Head keeping its mass and CoM, the
head's own CoM at 40 % of C1-to-vertex; the foot keeps its mass and CoM with
0.15 % of body mass in the Toe segment. Mass fractions sum to 1.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Callable, Optional, Sequence

import numpy as np

from ..errors import MotionDataError
from ..geometry.rotations import (
    quat_about_axis,
    quat_from_rpy,
    quat_multiply,
    quat_to_matrix,
)
from .joint_angles import (
    CHILD_INDEX,
    JOINT_ANGLE_SIGNS,
    PARENT_INDEX,
    angles_from_joint_rotation,
)
from .model import (
    FOOT_CONTACT_NAMES,
    JOINT_INDEX,
    JOINT_NAMES,
    JOINT_SEGMENTS,
    NUM_JOINTS,
    NUM_SEGMENTS,
    SEGMENT_INDEX,
    SEGMENT_NAMES,
    CalibrationFrame,
    HumanMotion,
)
from .mvnx import write_mvnx

__all__ = [
    "MOTIONS", "SEGMENT_MASS_FRACTIONS", "SEGMENT_COM_LOCAL_FRACTIONS",
    "PELVIS_HEIGHT_FRACTION", "CONTACT_HEIGHT", "Skeleton", "segment_com_local",
    "make_motion", "cli_synth",
]

# A foot point (heel, toe tip) touches the ground below this height [m].
CONTACT_HEIGHT = 0.005

# ---------------------------------------------------------------------------
# Geometry, fractions of body height H (see the module docstring).
# ---------------------------------------------------------------------------
_ANKLE_HEIGHT = 0.054
_SHANK = 0.246
_THIGH = 0.245
PELVIS_HEIGHT_FRACTION = _ANKLE_HEIGHT + _SHANK + _THIGH  # 0.545
_HIP_HALF_WIDTH = 0.048
_SPINE = {"L5": 0.057, "L3": 0.061, "T12": 0.055, "T8": 0.055,
          "Neck": 0.078, "Head": 0.051}  # offset of each origin above its parent
_HEAD_TOP = 0.098  # C1Head to vertex
_C7_SHOULDER = (0.019, 0.044)  # lateral, up from the T8 origin
_CLAVICLE = 0.085
_UPPER_ARM = 0.172
_FOREARM = 0.142
_HAND = 0.104
_HEEL_BACK = 0.025
_BALL_FWD = 0.085
_BALL_UP = 0.008  # jBallFoot above the sole
_TOE_TIP = 0.042
_FOOT_BREADTH = 0.055


def _joint_offset_fractions() -> np.ndarray:
    """(22, 3) child origin in its parent's frame in N-pose, fractions of H."""
    off = {}
    for seg, dz in _SPINE.items():
        off[seg] = (0.0, 0.0, dz)
    for side, s in (("Right", -1.0), ("Left", 1.0)):
        off[f"{side}Shoulder"] = (0.0, s * _C7_SHOULDER[0], _C7_SHOULDER[1])
        off[f"{side}UpperArm"] = (0.0, s * _CLAVICLE, 0.0)
        off[f"{side}ForeArm"] = (0.0, 0.0, -_UPPER_ARM)
        off[f"{side}Hand"] = (0.0, 0.0, -_FOREARM)
        off[f"{side}UpperLeg"] = (0.0, s * _HIP_HALF_WIDTH, 0.0)
        off[f"{side}LowerLeg"] = (0.0, 0.0, -_THIGH)
        off[f"{side}Foot"] = (0.0, 0.0, -_SHANK)
        off[f"{side}Toe"] = (_BALL_FWD, 0.0, _BALL_UP - _ANKLE_HEIGHT)
    return np.array([off[child] for _, child in JOINT_SEGMENTS], dtype=float)


def _point_fractions() -> dict[str, tuple[str, tuple[float, float, float]]]:
    """Named points (MVN point labels): segment and local position, fractions of H."""
    pts: dict[str, tuple[str, tuple[float, float, float]]] = {
        "pTopOfHead": ("Head", (0.0, 0.0, _HEAD_TOP)),
    }
    for side, s in (("Right", -1.0), ("Left", 1.0)):
        pts[f"p{side}TopOfHand"] = (f"{side}Hand", (0.0, 0.0, -_HAND))
        pts[f"p{side}HeelFoot"] = (f"{side}Foot", (-_HEEL_BACK, 0.0, -_ANKLE_HEIGHT))
        pts[f"p{side}Toe"] = (f"{side}Toe", (_TOE_TIP, 0.0, -_BALL_UP))
    return pts


# ---------------------------------------------------------------------------
# Masses and CoM (de Leva 1996, table 4, males).
# ---------------------------------------------------------------------------
# (mass fraction, CoM fraction of the length from the proximal end)
_DE_LEVA_MALE = {
    "head": (0.0694, 0.5002),        # vertex -> C7 (CoM from the vertex)
    "upper_trunk": (0.1596, 0.5066),  # suprasternale -> xiphion
    "middle_trunk": (0.1633, 0.4502),  # xiphion -> omphalion
    "lower_trunk": (0.1117, 0.6115),  # omphalion -> mid hip joint centres
    "upper_arm": (0.0271, 0.5772),   # shoulder -> elbow joint centre
    "forearm": (0.0162, 0.4574),     # elbow -> wrist joint centre
    "hand": (0.0061, 0.7900),        # wrist -> 3rd metacarpale
    "thigh": (0.1416, 0.4095),       # hip -> knee joint centre
    "shank": (0.0433, 0.4459),       # knee -> lateral malleolus
    "foot": (0.0137, 0.4415),        # heel -> toe tip
}
# de Leva's trunk sub-segment lengths (male, stature 1741 mm), fractions of H.
_DE_LEVA_TRUNK_LENGTHS = {"lower_trunk": 145.7 / 1741.0,
                          "middle_trunk": 215.5 / 1741.0,
                          "upper_trunk": 170.7 / 1741.0}
_DE_LEVA_HAND_LENGTH = 86.2 / 1741.0  # wrist -> 3rd metacarpale
_SHOULDER_GIRDLE_MASS = 0.008  # each MVN Shoulder segment, out of the upper trunk
_TOE_MASS = 0.0015  # each MVN Toe segment, out of the foot
_HEAD_OWN_COM = 0.40  # Head CoM at this fraction of C1 -> vertex


def _linear_density_integrals(m: float, mu: float, z0: float, z1: float,
                              a: float, b: float) -> tuple[float, float]:
    """Mass and first moment over [a, b] of a linear density on [z0, z1]
    with total mass m and mean position z0 + mu (z1 - z0)."""
    L = z1 - z0
    beta = 12.0 * (mu - 0.5)  # f(s) = 1 + beta (s - 1/2), s in [0, 1]
    assert abs(beta) <= 2.0, "density would be negative"
    sa = min(max((a - z0) / L, 0.0), 1.0)
    sb = min(max((b - z0) / L, 0.0), 1.0)
    m0 = (sb - sa) * (1 - beta / 2) + beta * (sb**2 - sa**2) / 2
    m1 = (1 - beta / 2) * (sb**2 - sa**2) / 2 + beta * (sb**3 - sa**3) / 3
    return m * m0, m * (z0 * m0 + L * m1)


def _mass_table() -> tuple[np.ndarray, np.ndarray]:
    """(23,) mass fractions and (23, 3) CoM in the segment frames (fractions of H)."""
    mass = np.zeros(NUM_SEGMENTS)
    com = np.zeros((NUM_SEGMENTS, 3))
    idx = SEGMENT_INDEX
    # Trunk: heights above the hip centres of the MVN spine joints.
    z_origin = {"Pelvis": 0.0}
    z = 0.0
    for seg in ("L5", "L3", "T12", "T8", "Neck"):
        z += _SPINE[seg]
        z_origin[seg] = z
    z_c7 = z_origin["Neck"]
    bounds = {}
    zb = 0.0
    for name in ("lower_trunk", "middle_trunk", "upper_trunk"):
        L = _DE_LEVA_TRUNK_LENGTHS[name] * z_c7 / sum(_DE_LEVA_TRUNK_LENGTHS.values())
        bounds[name] = (zb, zb + L)
        zb += L
    # de Leva CoM positions are from the top end of each trunk sub-segment.
    tops = {"lower_trunk": True, "middle_trunk": True, "upper_trunk": True}
    trunk_segs = ("Pelvis", "L5", "L3", "T12", "T8")
    seg_ext = {s: (z_origin[s], z_origin[n]) for s, n in
               zip(trunk_segs, ("L5", "L3", "T12", "T8", "Neck"))}
    for name, (z0, z1) in bounds.items():
        m, c = _DE_LEVA_MALE[name]
        mu = 1.0 - c if tops[name] else c  # mean position measured from z0
        for s in trunk_segs:
            dm, dmz = _linear_density_integrals(m, mu, z0, z1, *seg_ext[s])
            mass[idx[s]] += dm
            com[idx[s], 2] += dmz
    for s in trunk_segs:  # first moment about the hips -> local CoM height
        com[idx[s], 2] = com[idx[s], 2] / mass[idx[s]] - z_origin[s]
    # Shoulder girdle out of T8, keeping T8 + shoulders' CoM.
    z_sh = _C7_SHOULDER[1]
    t8 = idx["T8"]
    first = mass[t8] * com[t8, 2]
    for side, s in (("Right", -1.0), ("Left", 1.0)):
        i = idx[f"{side}Shoulder"]
        mass[i] = _SHOULDER_GIRDLE_MASS
        com[i] = (0.0, s * _CLAVICLE / 2, 0.0)
        first -= mass[i] * z_sh
        mass[t8] -= mass[i]
    com[t8, 2] = first / mass[t8]
    # Head (vertex -> C7) split into Neck and Head, mass and CoM kept.
    m_h, c_h = _DE_LEVA_MALE["head"]
    neck_len, head_len = _SPINE["Head"], _HEAD_TOP
    z_com = (neck_len + head_len) * (1.0 - c_h)  # above C7
    z_neck, z_head = neck_len / 2, neck_len + _HEAD_OWN_COM * head_len
    w_head = (z_com - z_neck) / (z_head - z_neck)
    mass[idx["Head"]], mass[idx["Neck"]] = m_h * w_head, m_h * (1 - w_head)
    com[idx["Neck"], 2] = z_neck
    com[idx["Head"], 2] = z_head - neck_len
    for side, s in (("Right", -1.0), ("Left", 1.0)):
        for seg, key, length in ((f"{side}UpperArm", "upper_arm", _UPPER_ARM),
                                 (f"{side}ForeArm", "forearm", _FOREARM),
                                 (f"{side}UpperLeg", "thigh", _THIGH),
                                 (f"{side}LowerLeg", "shank", _SHANK)):
            m, c = _DE_LEVA_MALE[key]
            mass[idx[seg]] = m
            com[idx[seg]] = (0.0, 0.0, -c * length)
        m, c = _DE_LEVA_MALE["hand"]
        mass[idx[f"{side}Hand"]] = m
        com[idx[f"{side}Hand"]] = (0.0, 0.0, -c * _DE_LEVA_HAND_LENGTH)
        # Foot: heel -> toe tip along the sole; CoM height 0.45 of the ankle height.
        m, c = _DE_LEVA_MALE["foot"]
        foot_len = _HEEL_BACK + _BALL_FWD + _TOE_TIP
        c_foot = np.array([-_HEEL_BACK + c * foot_len, 0.0, -0.55 * _ANKLE_HEIGHT])
        c_toe_in_foot = np.array([_BALL_FWD + _TOE_TIP / 2, 0.0,
                                  -_ANKLE_HEIGHT + _BALL_UP / 2])
        ft, te = idx[f"{side}Foot"], idx[f"{side}Toe"]
        mass[te] = _TOE_MASS
        mass[ft] = m - _TOE_MASS
        com[te] = (_TOE_TIP / 2, 0.0, -_BALL_UP / 2)
        com[ft] = (m * c_foot - _TOE_MASS * c_toe_in_foot) / mass[ft]
    return mass, com


_MASS, _COM = _mass_table()
# Segment mass / body mass, SEGMENT_NAMES order (de Leva 1996); sums to 1.
SEGMENT_MASS_FRACTIONS: np.ndarray = _MASS / _MASS.sum()
SEGMENT_MASS_FRACTIONS.setflags(write=False)
# Segment CoM in its own frame (MVN axes, N-pose), fractions of body height.
SEGMENT_COM_LOCAL_FRACTIONS: np.ndarray = _COM
SEGMENT_COM_LOCAL_FRACTIONS.setflags(write=False)
del _MASS, _COM


def segment_com_local(height: float = 1.75) -> np.ndarray:
    """(23, 3) CoM of each segment in its own frame [m] for a body `height` [m]
    (MVN segment axes, SEGMENT_NAMES order; the origin is the segment's
    proximal joint, the Pelvis origin the midpoint of the hip centres)."""
    return height * np.array(SEGMENT_COM_LOCAL_FRACTIONS)


def _joint_quats(joint_angles: np.ndarray) -> np.ndarray:
    """(..., 22, 3) MVN joint angles -> (..., 22, 4) R_PC = Ry(a) Rx(b) Rz(c)."""
    s = JOINT_ANGLE_SIGNS
    b = joint_angles[..., 0] * s[:, 0]
    c = joint_angles[..., 1] * s[:, 1]
    a = joint_angles[..., 2] * s[:, 2]
    return quat_multiply(quat_multiply(quat_about_axis(1, a), quat_about_axis(0, b)), quat_about_axis(2, c))


# ---------------------------------------------------------------------------
# The skeleton.
# ---------------------------------------------------------------------------
class Skeleton:
    """MVN-proportioned 23-segment human, lengths scaled by `height` [m],
    segment masses for a body `mass` [kg] (see the module docstring).

    Attributes (SI): segment_names (23), segment_masses (23,) [kg],
    com_local (23, 3) [m] segment CoM in its frame, joint_offsets (22, 3) [m]
    child origin in the parent frame (N-pose), points {MVN label: (segment
    index, (3,) local position [m])}, pelvis_height [m] (N-pose, above the
    soles), thigh_length / shank_length / foot_breadth [m].
    """

    segment_names: tuple[str, ...] = SEGMENT_NAMES

    def __init__(self, height: float = 1.75, mass: float = 75.0):
        if not (np.isfinite(height) and 0.5 <= height <= 2.5):
            raise MotionDataError(f"body height must be in [0.5, 2.5] m, got {height}")
        if not (np.isfinite(mass) and mass > 0):
            raise MotionDataError(f"body mass must be positive, got {mass}")
        self.height = float(height)
        self.mass = float(mass)
        H = self.height
        self.segment_masses = self.mass * np.array(SEGMENT_MASS_FRACTIONS)
        self.com_local = segment_com_local(H)
        self.joint_offsets = H * _joint_offset_fractions()
        self.points = {label: (SEGMENT_INDEX[seg], H * np.array(p))
                       for label, (seg, p) in _point_fractions().items()}
        self.pelvis_height = H * PELVIS_HEIGHT_FRACTION
        self.thigh_length = H * _THIGH
        self.shank_length = H * _SHANK
        self.ankle_height = H * _ANKLE_HEIGHT
        self.foot_breadth = H * _FOOT_BREADTH

    # -- kinematics --------------------------------------------------------
    def forward_kinematics(self, p_W_pelvis: np.ndarray, quat_W_pelvis: np.ndarray,
                           joint_angles: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Segment origins and orientations from the pelvis pose and the joint
        angles. p_W_pelvis (..., 3) [m], quat_W_pelvis (..., 4) unit (w, x, y, z),
        joint_angles (..., 22, 3) [rad] -> p_WS (..., 23, 3) [m],
        quat_WS (..., 23, 4) with w >= 0."""
        ja = np.asarray(joint_angles, dtype=float)
        p0 = np.asarray(p_W_pelvis, dtype=float)
        q0 = np.asarray(quat_W_pelvis, dtype=float)
        q0 = q0 / np.linalg.norm(q0, axis=-1, keepdims=True)
        lead = np.broadcast_shapes(p0.shape[:-1], q0.shape[:-1], ja.shape[:-2])
        q_pc = _joint_quats(np.broadcast_to(ja, lead + (NUM_JOINTS, 3)))
        p = np.empty(lead + (NUM_SEGMENTS, 3))
        q = np.empty(lead + (NUM_SEGMENTS, 4))
        p[..., 0, :] = p0
        q[..., 0, :] = q0
        R_parent = {}
        for j in range(NUM_JOINTS):
            pi, ci = PARENT_INDEX[j], CHILD_INDEX[j]
            if pi not in R_parent:
                R_parent[pi] = quat_to_matrix(q[..., pi, :])
            p[..., ci, :] = p[..., pi, :] + R_parent[pi] @ self.joint_offsets[j]
            q[..., ci, :] = quat_multiply(q[..., pi, :], q_pc[..., j, :])
        q /= np.linalg.norm(q, axis=-1, keepdims=True)
        q *= np.where(q[..., :1] < 0, -1.0, 1.0)
        return p, q

    def com(self, p_WS: np.ndarray, quat_WS: np.ndarray) -> np.ndarray:
        """Body CoM (..., 3) [m] from segment poses (..., 23, 3) and (..., 23, 4)."""
        R = quat_to_matrix(quat_WS)
        c = np.asarray(p_WS) + np.einsum("...ij,...j->...i", R, self.com_local)
        return np.einsum("s,...si->...i", self.segment_masses, c) / self.mass

    def point_position(self, p_WS: np.ndarray, quat_WS: np.ndarray,
                       label: str) -> np.ndarray:
        """World position (..., 3) [m] of a named point (`points`, MVN label,
        e.g. "pLeftHeelFoot", "pLeftToe", "pTopOfHead", "pRightTopOfHand")."""
        s, p_local = self.points[label]
        R = quat_to_matrix(np.asarray(quat_WS)[..., s, :])
        return np.asarray(p_WS)[..., s, :] + R @ p_local

    def sole_corners(self, p_WS: np.ndarray, quat_WS: np.ndarray,
                     side: str) -> np.ndarray:
        """(..., 4, 3) corners of a foot's sole rectangle (heel to toe tip,
        foot breadth wide) [m]; side "Left" or "Right". The toe part is taken
        rigid with the foot (jBallFoot at zero)."""
        i = SEGMENT_INDEX[f"{side}Foot"]
        H = self.height
        x0, x1 = -_HEEL_BACK * H, (_BALL_FWD + _TOE_TIP) * H
        w = self.foot_breadth / 2
        zc = -self.ankle_height
        local = np.array([[x0, -w, zc], [x1, -w, zc], [x1, w, zc], [x0, w, zc]])
        R = quat_to_matrix(np.asarray(quat_WS)[..., i, :])
        return (np.asarray(p_WS)[..., i, None, :]
                + np.einsum("...ij,kj->...ki", R, local))

    def npose(self) -> tuple[np.ndarray, np.ndarray]:
        """Segment poses (23, 3), (23, 4) of the N-pose standing at the world
        origin, soles on z = 0, facing +x."""
        return self.forward_kinematics(np.array([0.0, 0.0, self.pelvis_height]),
                                       np.array([1.0, 0.0, 0.0, 0.0]),
                                       np.zeros((NUM_JOINTS, 3)))

    def segment_points(self) -> dict[str, dict[str, np.ndarray]]:
        """Per segment, its MVN points (the proximal joint at the origin, the
        child joints, the named points) in the segment frame [m], as MVNX
        `<segments>` lists them."""
        out: dict[str, dict[str, np.ndarray]] = {s: {} for s in SEGMENT_NAMES}
        out["Pelvis"]["pHipOrigin"] = np.zeros(3)
        for j, (par, child) in enumerate(JOINT_SEGMENTS):
            out[child][JOINT_NAMES[j]] = np.zeros(3)
            out[par][JOINT_NAMES[j]] = self.joint_offsets[j].copy()
        for label, (s, p) in self.points.items():
            out[SEGMENT_NAMES[s]][label] = p.copy()
        return out

    # -- inverse kinematics of a leg ----------------------------------------
    def leg_ik(self, p_W_hip: np.ndarray, p_W_ankle: np.ndarray,
               x_W_foot: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Analytic leg IK: thigh and shank orientations R_WS (..., 3, 3) that
        put the ankle at p_W_ankle from the hip at p_W_hip (both (..., 3) [m]),
        the knee bending forward in the plane of the hip-ankle line and the
        foot's forward axis x_W_foot (..., 3). Returns (R_thigh, R_shank,
        reach_excess [m], > 0 where the ankle is out of reach; there the leg
        is straight towards it)."""
        L1, L2 = self.thigh_length, self.shank_length
        d = p_W_ankle - p_W_hip
        dn = np.linalg.norm(d, axis=-1)
        excess = dn - (L1 + L2)
        dh = d / dn[..., None]
        # Straight to rounding counts as straight, so that N-pose is exact.
        r = np.where(dn > (L1 + L2) * (1 - 1e-12), L1 + L2, dn)
        cos_a = np.clip((L1**2 + r**2 - L2**2) / (2 * L1 * r), -1.0, 1.0)
        # sin of the hip angle from the triangle's area (Heron): exact zero
        # for a straight leg, where 1 - cos^2 would leave rounding noise.
        area16 = np.maximum(0.0, (L1 + L2 + r) * (L2 - L1 + r) * (L1 - L2 + r)
                            * (L1 + L2 - r))
        sin_a = np.sqrt(area16) / (2 * L1 * r)
        f = x_W_foot - np.sum(x_W_foot * dh, axis=-1, keepdims=True) * dh
        f /= np.linalg.norm(f, axis=-1, keepdims=True)
        knee = p_W_hip + L1 * (cos_a[..., None] * dh + sin_a[..., None] * f)
        n = np.cross(f, dh)
        n /= np.linalg.norm(n, axis=-1, keepdims=True)

        def frame(z):
            z = z / np.linalg.norm(z, axis=-1, keepdims=True)
            x = np.cross(n, z)
            return np.stack([x, n, z], axis=-1)

        return frame(p_W_hip - knee), frame(knee - (p_W_hip + r[..., None] * dh)), excess


# ---------------------------------------------------------------------------
# Time profiles.
# ---------------------------------------------------------------------------
def _minjerk(tau: np.ndarray) -> np.ndarray:
    """Minimum-jerk 0 -> 1 on tau in [0, 1]: zero velocity and acceleration
    at both ends (C2)."""
    tau = np.clip(tau, 0.0, 1.0)
    return tau**3 * (10 - 15 * tau + 6 * tau**2)


# A key is (time [s], value) or (time, value, warp); warp p > 1 makes the
# segment ending at this key start slowly and finish fast (minjerk(tau**p),
# still C2): a fall.
def _track(t: np.ndarray, keys: Sequence[tuple],
           quadratic_at_zero: bool = False) -> np.ndarray:
    """Piecewise minimum-jerk interpolation through keys, held outside them.

    quadratic_at_zero (scalar tracks): a segment leaving or reaching 0 does it
    quadratically in the min-jerk phase s (s**2, 1 - (1 - s)**2). Used for the
    pelvis drop: from straight legs the knee angle grows like the square root
    of the leg shortening, so a shortening in s**2 keeps the knee C2."""
    times = [k[0] for k in keys]
    vals = [np.asarray(k[1], dtype=float) for k in keys]
    assert all(b > a for a, b in zip(times, times[1:])), keys
    out = np.empty(t.shape + vals[0].shape)
    out[...] = vals[0]
    for i in range(1, len(keys)):
        warp = keys[i][2] if len(keys[i]) > 2 else 1.0
        tau = np.clip((t - times[i - 1]) / (times[i] - times[i - 1]), 0.0, 1.0)
        s = _minjerk(tau**warp)
        if quadratic_at_zero and vals[i - 1].ndim == 0:
            if vals[i - 1] == 0.0:
                s = s**2
            elif vals[i] == 0.0:
                s = 1.0 - (1.0 - s) ** 2
        sel = t >= times[i - 1]
        out[sel] = (vals[i - 1] + s[sel, ...].reshape((-1,) + (1,) * vals[0].ndim)
                    * (vals[i] - vals[i - 1]))
    return out


# ---------------------------------------------------------------------------
# Motion plans.
# ---------------------------------------------------------------------------
@dataclass
class _FootPlan:
    """A foot's target: N-pose position lifted by `lift` [fraction of H] and
    pitched by `pitch` [deg, + toes down] about `pivot` ("ankle" or "heel")."""
    lift: list = field(default_factory=lambda: [(0.0, 0.0)])
    pitch: list = field(default_factory=lambda: [(0.0, 0.0)])
    pivot: str = "ankle"


@dataclass
class _Plan:
    """A motion as keyframed channels (lengths in fractions of H, angles in deg).

    pelvis_drop: pelvis lowered from its N-pose height.
    pelvis_rpy: pelvis roll, pitch (+ forward), yaw.
    com_shift: desired CoM ground offset (x, y) from its N-pose position; the
      pelvis xy is solved so the CoM follows it. None: pelvis_xy instead.
    joints: MVN joint name -> keys of (x, y, z) angles; legs come from IK.

    Rule for straight legs (N-pose): the knee angle grows like the square root
    of the leg shortening, so from straight legs only the (quadratic) pelvis
    drop may start; anything that changes a leg's length linearly (pelvis
    roll, foot lift or pitch) starts once the knees are bent and ends before
    they straighten. `make_motion` raises if a plan asks a leg for more than
    its length.
    """
    duration: float
    pelvis_drop: list = field(default_factory=lambda: [(0.0, 0.0)])
    pelvis_rpy: list = field(default_factory=lambda: [(0.0, (0.0, 0.0, 0.0))])
    com_shift: Optional[list] = None
    pelvis_xy: list = field(default_factory=lambda: [(0.0, (0.0, 0.0))])
    joints: dict = field(default_factory=dict)
    left_foot: _FootPlan = field(default_factory=_FootPlan)
    right_foot: _FootPlan = field(default_factory=_FootPlan)
    description: str = ""


def _zero_like(v):
    """Zero of the same shape as a key value."""
    return tuple(0 for _ in v) if isinstance(v, tuple) else 0.0


def _both(joints: dict, name: str, keys: list) -> None:
    """The same ISB angles on both sides (a mirrored motion): name without side,
    e.g. "Shoulder" -> jRightShoulder and jLeftShoulder."""
    joints[f"jRight{name}"] = keys
    joints[f"jLeft{name}"] = keys


def _spread(joints: dict, names: Sequence[str], weights: Sequence[float],
            keys: list) -> None:
    """Distribute a total (x, y, z) over several joints (e.g. the spine)."""
    for n, w in zip(names, weights):
        joints[n] = [(k[0], tuple(w * v for v in k[1])) + tuple(k[2:]) for k in keys]


_SPINE_JOINTS = ("jL5S1", "jL4L3", "jL1T12", "jT9T8")
_SPINE_WEIGHTS = (0.2, 0.3, 0.3, 0.2)


def _plan_n_pose() -> _Plan:
    p = _Plan(duration=6.0, description="standing in N-pose, small postural sway")
    p.pelvis_drop = [(0.0, 0.0), (0.5, 0.0), (1.3, 0.002), (4.7, 0.002), (5.5, 0.0)]
    p.com_shift = [(0.0, (0.0, 0.0)), (1.3, (0.0, 0.0)), (2.1, (0.004, 0.002)),
                   (2.9, (-0.002, -0.002)), (3.7, (0.003, -0.001)),
                   (4.5, (-0.001, 0.002)), (5.1, (0.0, 0.0))]
    _both(p.joints, "Shoulder", [(0.0, (0, 0, 0)), (0.5, (0, 0, 0)), (2.0, (2, 0, 3)),
                                 (3.5, (1, 0, -2)), (5.0, (0, 0, 0))])
    _both(p.joints, "Elbow", [(0.0, (0, 0, 0)), (0.5, (0, 0, 0)), (2.0, (0, 0, 6)),
                              (5.0, (0, 0, 0))])
    p.joints["jC1Head"] = [(0.0, (0, 0, 0)), (0.5, (0, 0, 0)), (2.5, (1, 3, 2)),
                           (4.5, (0, 0, 0))]
    return p


def _plan_squat() -> _Plan:
    p = _Plan(duration=6.0, description="deep squat, heels down, arms forward")
    down, bottom, up, end = 0.5, 2.5, 3.3, 5.3
    p.pelvis_drop = [(0.0, 0.0), (down, 0.0), (bottom, 0.21), (up, 0.21), (end, 0.0)]
    p.pelvis_rpy = [(0.0, (0, 0, 0)), (down, (0, 0, 0)), (bottom, (0, 32, 0)),
                    (up, (0, 32, 0)), (end, (0, 0, 0))]
    p.com_shift = [(0.0, (0.0, 0.0)), (down, (0.0, 0.0)), (bottom, (0.012, 0.0)),
                   (up, (0.012, 0.0)), (end, (0.0, 0.0))]
    _spread(p.joints, _SPINE_JOINTS, _SPINE_WEIGHTS,
            [(0.0, (0, 0, 0)), (down, (0, 0, 0)), (bottom, (0, 0, 12)),
             (up, (0, 0, 12)), (end, (0, 0, 0))])
    p.joints["jC1Head"] = [(0.0, (0, 0, 0)), (down, (0, 0, 0)), (bottom, (0, 0, -20)),
                           (up, (0, 0, -20)), (end, (0, 0, 0))]
    _both(p.joints, "Shoulder", [(0.0, (0, 0, 0)), (down, (0, 0, 0)),
                                 (bottom, (5, 0, 115)), (up, (5, 0, 115)),
                                 (end, (0, 0, 0))])
    _both(p.joints, "Elbow", [(0.0, (0, 0, 0)), (down, (0, 0, 0)),
                              (bottom, (0, 0, 10)), (up, (0, 0, 10)), (end, (0, 0, 0))])
    return p


def _plan_hip_roll() -> _Plan:
    """Knees soften first (see _Plan), then sways of 1.3 s from side to side,
    the CoM 92 % of the way to each foot centre. The operator's own LIPM ZMP
    then swings ~4 cm beyond each foot centre, just inside the soles (a
    motion a person can do); a robot copying it, its CoM brought near each
    foot centre at the same pace, is meant to need the ZMP correction (not
    checked here against the robot model)."""
    p = _Plan(duration=10.0, description="exaggerated lateral hip sway over each foot")
    y = 0.92 * _HIP_HALF_WIDTH  # CoM 92 % of the way to each foot centre
    roll = 7.0
    ts = [0.9 + 1.3 * k for k in range(7)]  # 0.9 ... 8.7 s
    sides = [0.0, 1.0, -1.0, 1.0, -1.0, 1.0, 0.0]  # + = left
    p.pelvis_drop = [(0.0, 0.0), (0.5, 0.0), (1.3, 0.02), (ts[6], 0.02),
                     (ts[6] + 0.8, 0.0)]
    p.com_shift = [(0.0, (0.0, 0.0))] + [(t, (0.0, s * y)) for t, s in zip(ts, sides)]
    p.pelvis_rpy = [(0.0, (0, 0, 0))] + [(t, (s * roll, 0, 0)) for t, s in zip(ts, sides)]
    # The trunk bends back against the pelvis roll, and a bit more.
    _spread(p.joints, _SPINE_JOINTS, _SPINE_WEIGHTS,
            [(0.0, (0, 0, 0))] + [(t, (-1.6 * s * roll, 0, 0)) for t, s in zip(ts, sides)])
    p.joints["jC1Head"] = [(0.0, (0, 0, 0))] + [(t, (0.6 * s * roll, 0, 0))
                                                for t, s in zip(ts, sides)]
    _both(p.joints, "Shoulder", [(0.0, (0, 0, 0)), (ts[0], (0, 0, 0)), (ts[1], (20, 0, 5)),
                                 (ts[5], (20, 0, 5)), (ts[6], (0, 0, 0))])
    _both(p.joints, "Elbow", [(0.0, (0, 0, 0)), (ts[0], (0, 0, 0)), (ts[1], (0, 0, 30)),
                              (ts[5], (0, 0, 30)), (ts[6], (0, 0, 0))])
    return p


def _plan_grasp() -> _Plan:
    p = _Plan(duration=6.5, description="bend forward, knees bent, right hand reaches down")
    a, b, c, d = 0.5, 2.5, 3.7, 5.8
    def hold(v):
        z = _zero_like(v)
        return [(0.0, z), (a, z), (b, v), (c, v), (d, z)]
    p.pelvis_drop = hold(0.14)
    p.pelvis_rpy = hold((0, 45, -5))
    p.com_shift = hold((0.012, -0.004))
    _spread(p.joints, _SPINE_JOINTS, _SPINE_WEIGHTS, hold((-4, -12, 35)))
    p.joints["jT1C7"] = hold((0, 0, -10))
    p.joints["jC1Head"] = hold((0, -5, -10))
    p.joints["jRightShoulder"] = hold((10, 20, 80))
    p.joints["jRightElbow"] = hold((0, 30, 10))
    p.joints["jRightWrist"] = [(0.0, (0, 0, 0)), (a, (0, 0, 0)), (b, (0, 0, -20)),
                               (b + 0.6, (0, 0, 25)), (c, (0, 0, 25)), (d, (0, 0, 0))]
    p.joints["jLeftShoulder"] = hold((5, 0, 45))
    p.joints["jLeftElbow"] = hold((0, 0, 40))
    return p


def _plan_arms() -> _Plan:
    """Both arms through their ranges (abduction kept below the 90 deg
    singularity of the ZXY angles, where MVN's own angles flip), slowly
    enough for a robot to follow: every key-frame interval is stretched by
    _ARMS_TIME_SCALE so that the retargeted joint speeds stay under iCub's
    ~100 deg/s (peak human speeds ~130 deg/s before the robot's ranges clip
    them)."""
    k = _ARMS_TIME_SCALE

    def keys(pairs):
        return [(k * t, v) for t, v in pairs]

    p = _Plan(duration=k * 12.6, description="both arms through their ranges of motion")
    sh = [(0.0, (0, 0, 0)), (0.5, (0, 0, 0)),
          (1.8, (0, 0, 170)), (3.0, (0, 0, 0)),      # flexion
          (3.9, (0, 0, -50)), (4.8, (0, 0, 0)),      # extension
          (6.0, (85, 0, 0)),                          # abduction
          (6.9, (85, 70, 0)), (8.0, (85, -85, 0)),    # internal / external rotation
          (9.0, (0, 0, 0)), (12.1, (0, 0, 0))]
    _both(p.joints, "Shoulder", keys(sh))
    _both(p.joints, "C7Shoulder", keys([(0.0, (0, 0, 0)), (0.5, (0, 0, 0)), (1.8, (18, 0, 0)),
                                        (3.0, (0, 0, 0)), (4.8, (0, 0, 0)), (6.0, (15, 0, 0)),
                                        (8.0, (15, 0, 0)), (9.0, (0, 0, 0))]))
    _both(p.joints, "Elbow", keys([(0.0, (0, 0, 0)), (6.0, (0, 0, 0)), (6.5, (0, 0, 90)),
                                   (8.0, (0, 0, 90)), (9.0, (0, 0, 0)), (10.0, (0, 0, 145)),
                                   (11.4, (0, 0, 145)), (12.1, (0, 0, 0))]))
    _both(p.joints, "Wrist", keys([(0.0, (0, 0, 0)), (9.0, (0, 0, 0)), (9.5, (0, 70, 60)),
                                   (10.3, (0, -70, -60)), (10.9, (25, 0, 0)),
                                   (11.5, (-30, 0, 0)), (12.1, (0, 0, 0))]))
    return p


_ARMS_TIME_SCALE = 3.0


def _plan_one_foot() -> _Plan:
    p = _Plan(duration=8.4, description="weight onto the left foot, right foot lifted")
    shift, lift, top, hold, down, back = 0.7, 2.2, 3.0, 4.8, 5.6, 7.1
    p.pelvis_drop = [(0.0, 0.0), (0.5, 0.0), (1.3, 0.012), (back, 0.012),
                     (back + 0.8, 0.0)]
    p.com_shift = [(0.0, (0.0, 0.0)), (shift, (0.0, 0.0)), (lift, (0.012, _HIP_HALF_WIDTH)),
                   (down, (0.012, _HIP_HALF_WIDTH)), (back, (0.0, 0.0))]
    p.pelvis_rpy = [(0.0, (0, 0, 0)), (shift, (0, 0, 0)), (lift, (3, 4, 0)),
                    (down, (3, 4, 0)), (back, (0, 0, 0))]
    _spread(p.joints, _SPINE_JOINTS, _SPINE_WEIGHTS,
            [(0.0, (0, 0, 0)), (shift, (0, 0, 0)), (lift, (-3, 0, 0)),
             (down, (-3, 0, 0)), (back, (0, 0, 0))])
    _both(p.joints, "Shoulder", [(0.0, (0, 0, 0)), (shift, (0, 0, 0)), (lift, (30, 0, 10)),
                                 (down, (30, 0, 10)), (back, (0, 0, 0))])
    _both(p.joints, "Elbow", [(0.0, (0, 0, 0)), (shift, (0, 0, 0)), (lift, (0, 0, 20)),
                              (down, (0, 0, 20)), (back, (0, 0, 0))])
    p.right_foot = _FootPlan(
        lift=[(0.0, 0.0), (lift, 0.0), (top, 0.075), (hold, 0.075), (down, 0.0)],
        # toes down a little once the foot is clear of the floor, flat again before touch-down
        pitch=[(0.0, 0.0), (lift + 0.3, 0.0), (top, 8.0), (hold, 8.0), (down - 0.3, 0.0)])
    return p


def _plan_fall_back() -> _Plan:
    """Loses balance backwards, sinks with the CoM far behind the heels and the
    toes coming up, is caught and helped back up to N-pose."""
    p = _Plan(duration=5.1, description="loses balance backwards, caught, back up")
    a, b, c, d = 0.5, 1.8, 2.4, 4.5
    heel_behind = -(_HEEL_BACK + 0.07)  # CoM target x, relative to the ankle
    p.com_shift = [(0.0, (0.0, 0.0)), (a, (0.0, 0.0)), (b, (heel_behind, 0.0), 1.5),
                   (c, (heel_behind, 0.0)), (d, (0.0, 0.0))]
    p.pelvis_drop = [(0.0, 0.0), (a, 0.0), (b, 0.22, 1.5), (c, 0.22), (d, 0.0)]
    p.pelvis_rpy = [(0.0, (0, 0, 0)), (a, (0, 0, 0)), (b, (0, -12, 0), 1.5),
                    (c, (0, -12, 0)), (d, (0, 0, 0))]
    _spread(p.joints, _SPINE_JOINTS, _SPINE_WEIGHTS,
            [(0.0, (0, 0, 0)), (a, (0, 0, 0)), (b, (0, 0, 28), 1.5),
             (c, (0, 0, 28)), (d, (0, 0, 0))])
    p.joints["jC1Head"] = [(0.0, (0, 0, 0)), (a, (0, 0, 0)), (b, (0, 0, 20), 1.5),
                           (c, (0, 0, 20)), (d, (0, 0, 0))]
    _both(p.joints, "Shoulder", [(0.0, (0, 0, 0)), (a, (0, 0, 0)), (b, (15, 0, 95), 1.5),
                                 (c, (15, 0, 95)), (d, (0, 0, 0))])
    _both(p.joints, "Elbow", [(0.0, (0, 0, 0)), (a, (0, 0, 0)), (b, (0, 0, 25), 1.5),
                              (c, (0, 0, 25)), (d, (0, 0, 0))])
    # Toes come up once the knees have started to give (see _plan_hip_roll).
    toes_up = [(0.0, 0.0), (a + 0.2, 0.0), (b, -15.0, 1.5), (c, -15.0), (d - 0.3, 0.0)]
    p.left_foot = _FootPlan(pitch=toes_up, pivot="heel")
    p.right_foot = _FootPlan(pitch=toes_up, pivot="heel")
    return p


_PLANS: dict[str, Callable[[], _Plan]] = {
    "n_pose": _plan_n_pose,
    "squat": _plan_squat,
    "hip_roll": _plan_hip_roll,
    "grasp": _plan_grasp,
    "arms": _plan_arms,
    "one_foot": _plan_one_foot,
    "fall_back": _plan_fall_back,
}
MOTIONS: tuple[str, ...] = tuple(_PLANS)


# ---------------------------------------------------------------------------
# Plan -> poses.
# ---------------------------------------------------------------------------
def _foot_targets(skel: Skeleton, t: np.ndarray, plan: _FootPlan,
                  side: str) -> tuple[np.ndarray, np.ndarray]:
    """Ankle position (N, 3) [m] and foot orientation (N, 3, 3) over time."""
    H = skel.height
    s = 1.0 if side == "Left" else -1.0
    lift = H * _track(t, plan.lift)
    pitch = np.radians(_track(t, plan.pitch))
    c, sn = np.cos(pitch), np.sin(pitch)
    R = np.zeros(t.shape + (3, 3))
    R[:, 0, 0], R[:, 0, 2], R[:, 1, 1], R[:, 2, 0], R[:, 2, 2] = c, sn, 1, -sn, c
    ankle0 = np.array([0.0, s * _HIP_HALF_WIDTH * H, skel.ankle_height])
    if plan.pivot == "ankle":
        pivot_local = np.zeros(3)
    elif plan.pivot == "heel":
        pivot_local = skel.points[f"p{side}HeelFoot"][1]
    else:
        raise ValueError(f"unknown foot pivot {plan.pivot!r}")
    pivot_W = ankle0 + pivot_local
    pivot_W = pivot_W + np.stack([0 * lift, 0 * lift, lift], axis=-1)
    p_ankle = pivot_W - R @ pivot_local
    return p_ankle, R


def _pose(skel: Skeleton, p_pelvis: np.ndarray, q_pelvis: np.ndarray,
          upper: np.ndarray, feet: dict, check_reach: bool):
    """Joint angles and segment poses for a pelvis trajectory, upper-body
    angles and foot targets (legs by IK). Returns (joint_angles, p_WS, quat_WS)."""
    R_pelvis = quat_to_matrix(q_pelvis)
    R_PC = np.broadcast_to(np.eye(3), upper.shape[:-2] + (NUM_JOINTS, 3, 3)).copy()
    legs = []
    for side in ("Right", "Left"):
        j_hip = JOINT_INDEX[f"j{side}Hip"]
        p_ankle, R_foot = feet[side]
        p_hip = p_pelvis + R_pelvis @ skel.joint_offsets[j_hip]
        R_th, R_sh, excess = skel.leg_ik(p_hip, p_ankle, R_foot[..., :, 0])
        if check_reach and np.any(excess > 1e-9 * skel.height):
            i = int(np.argmax(excess))
            raise RuntimeError(f"synthetic motion: {side} ankle out of reach by"
                               f" {excess[i]:.4f} m at sample {i}")
        for jn, Rp, Rc in ((f"j{side}Hip", R_pelvis, R_th),
                           (f"j{side}Knee", R_th, R_sh),
                           (f"j{side}Ankle", R_sh, R_foot)):
            R_PC[..., JOINT_INDEX[jn], :, :] = np.swapaxes(Rp, -1, -2) @ Rc
            legs.append(JOINT_INDEX[jn])
    ja = np.array(upper, copy=True)
    ja[..., legs, :] = angles_from_joint_rotation(R_PC)[..., legs, :]
    for side in ("Right", "Left"):
        ja[..., JOINT_INDEX[f"j{side}BallFoot"], :] = 0.0
    p_WS, q_WS = skel.forward_kinematics(p_pelvis, q_pelvis, ja)
    return ja, p_WS, q_WS


def _realise(skel: Skeleton, plan: _Plan, rate_hz: float):
    H = skel.height
    n = int(math.ceil(plan.duration * rate_hz - 1e-9)) + 1
    t = np.arange(n) / rate_hz
    upper = np.zeros((n, NUM_JOINTS, 3))
    for name, keys in plan.joints.items():
        upper[:, JOINT_INDEX[name], :] = np.radians(_track(t, keys))
    rpy = np.radians(_track(t, plan.pelvis_rpy))
    q_pelvis = quat_from_rpy(rpy)
    z = skel.pelvis_height - H * _track(t, plan.pelvis_drop, quadratic_at_zero=True)
    feet = {"Left": _foot_targets(skel, t, plan.left_foot, "Left"),
            "Right": _foot_targets(skel, t, plan.right_foot, "Right")}

    def build(xy, check=False):
        p = np.column_stack([xy, z])
        return _pose(skel, p, q_pelvis, upper, feet, check)

    if plan.com_shift is None:
        xy = H * _track(t, plan.pelvis_xy)
    else:
        p0, q0 = skel.npose()
        target = skel.com(p0, q0)[:2] + H * _track(t, plan.com_shift)
        xy = np.zeros((n, 2))
        # Newton on the pelvis xy so that the CoM ground projection hits the
        # target (finite-difference 2x2 Jacobian per sample).
        h = 1e-4 * H
        for _ in range(8):
            c = skel.com(*build(xy)[1:])[:, :2]
            err = target - c
            if np.max(np.abs(err)) < 1e-10 * H:
                break
            J = np.empty((n, 2, 2))
            for k in range(2):
                dxy = xy.copy()
                dxy[:, k] += h
                J[:, :, k] = (skel.com(*build(dxy)[1:])[:, :2] - c) / h
            xy = xy + np.linalg.solve(J, err[..., None])[..., 0]
    ja, p_WS, q_WS = build(xy, check=True)
    return t, ja, p_WS, q_WS


def _foot_contacts(skel: Skeleton, p_WS: np.ndarray, q_WS: np.ndarray) -> np.ndarray:
    """(N, 4) bool, FOOT_CONTACT_NAMES order: heel / toe tip below CONTACT_HEIGHT."""
    labels = {"LeftFoot_Heel": "pLeftHeelFoot", "LeftFoot_Toe": "pLeftToe",
              "RightFoot_Heel": "pRightHeelFoot", "RightFoot_Toe": "pRightToe"}
    return np.stack([skel.point_position(p_WS, q_WS, labels[c])[..., 2] < CONTACT_HEIGHT
                     for c in FOOT_CONTACT_NAMES], axis=-1)


def make_motion(name: str, height: float = 1.75, rate_hz: float = 240.0,
                mass: float = 75.0) -> HumanMotion:
    """A synthetic operator's motion (one of MOTIONS) for a body `height` [m]
    and `mass` [kg], sampled at `rate_hz` [Hz], starting and ending in N-pose
    (fall_back: caught and helped back up), ground at z = 0."""
    if name not in _PLANS:
        raise MotionDataError(f"unknown synthetic motion {name!r}; valid: {', '.join(MOTIONS)}")
    if not (np.isfinite(rate_hz) and rate_hz > 0):
        raise MotionDataError(f"sample rate must be positive, got {rate_hz} Hz")
    skel = Skeleton(height, mass)
    plan = _PLANS[name]()
    t, ja, p_WS, q_WS = _realise(skel, plan, float(rate_hz))
    p0, q0 = skel.npose()
    cal = CalibrationFrame(kind="npose", p_WS=p0, quat_WS=q0,
                           pelvis_height=float(skel.pelvis_height),
                           joint_angles=np.zeros((NUM_JOINTS, 3)))
    return HumanMotion(
        t=t, joint_angles=ja, p_WS=p_WS, quat_WS=q_WS, p_WCoM=skel.com(p_WS, q_WS),
        source=f"synthetic:{name}", rate_hz=float(rate_hz),
        foot_contacts=_foot_contacts(skel, p_WS, q_WS), calibration=cal, ground_z=0.0,
        metadata={"generator": "icub_teleop.motion.synthetic", "motion": name,
                  "description": plan.description, "height_m": float(height),
                  "mass_kg": float(mass)})


def cli_synth(args) -> int:
    """`icub-teleop synth MOTION --out FILE.mvnx [--height H] [--rate HZ]`."""
    motion = make_motion(args.motion, height=args.height, rate_hz=args.rate)
    write_mvnx(motion, args.out)
    print(f"wrote {args.out}: synthetic {args.motion}, {motion.num_samples} frames"
          f" at {motion.rate_hz:g} Hz ({motion.duration:.2f} s), operator height"
          f" {args.height:g} m, pelvis {motion.pelvis_height():.3f} m")
    return 0
