"""The one data model of a human motion, whatever its source (MVNX, YARP dump,
BVH, network stream, synthetic operator).

Everything is SI and in the MVN conventions (DESIGN.md §4):
- world frame Z up (the readers convert),
- 23 segments in MVN order (segment ID = index + 1),
- 22 joints in MVN order, each 3 Euler angles (x, y, z) [rad] in MVN's
  ZXY / ISB convention: x ≈ abduction / lateral bending, y ≈ internal /
  axial rotation, z ≈ flexion / extension,
- quaternions (w, x, y, z), unit, giving the orientation of each segment in
  world (R_WS).
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
from typing import Optional

import numpy as np

from ..errors import MotionDataError

SEGMENT_NAMES: tuple[str, ...] = (
    "Pelvis", "L5", "L3", "T12", "T8", "Neck", "Head",
    "RightShoulder", "RightUpperArm", "RightForeArm", "RightHand",
    "LeftShoulder", "LeftUpperArm", "LeftForeArm", "LeftHand",
    "RightUpperLeg", "RightLowerLeg", "RightFoot", "RightToe",
    "LeftUpperLeg", "LeftLowerLeg", "LeftFoot", "LeftToe",
)
JOINT_NAMES: tuple[str, ...] = (
    "jL5S1", "jL4L3", "jL1T12", "jT9T8", "jT1C7", "jC1Head",
    "jRightC7Shoulder", "jRightShoulder", "jRightElbow", "jRightWrist",
    "jLeftC7Shoulder", "jLeftShoulder", "jLeftElbow", "jLeftWrist",
    "jRightHip", "jRightKnee", "jRightAnkle", "jRightBallFoot",
    "jLeftHip", "jLeftKnee", "jLeftAnkle", "jLeftBallFoot",
)
# MVNX v4 names two joints differently; readers map them onto JOINT_NAMES.
JOINT_NAME_ALIASES: dict[str, str] = {
    "jRightT4Shoulder": "jRightC7Shoulder",
    "jLeftT4Shoulder": "jLeftC7Shoulder",
}
# (parent segment, child segment) of each joint, by segment name.
JOINT_SEGMENTS: tuple[tuple[str, str], ...] = (
    ("Pelvis", "L5"), ("L5", "L3"), ("L3", "T12"), ("T12", "T8"),
    ("T8", "Neck"), ("Neck", "Head"),
    ("T8", "RightShoulder"), ("RightShoulder", "RightUpperArm"),
    ("RightUpperArm", "RightForeArm"), ("RightForeArm", "RightHand"),
    ("T8", "LeftShoulder"), ("LeftShoulder", "LeftUpperArm"),
    ("LeftUpperArm", "LeftForeArm"), ("LeftForeArm", "LeftHand"),
    ("Pelvis", "RightUpperLeg"), ("RightUpperLeg", "RightLowerLeg"),
    ("RightLowerLeg", "RightFoot"), ("RightFoot", "RightToe"),
    ("Pelvis", "LeftUpperLeg"), ("LeftUpperLeg", "LeftLowerLeg"),
    ("LeftLowerLeg", "LeftFoot"), ("LeftFoot", "LeftToe"),
)
FOOT_CONTACT_NAMES: tuple[str, ...] = (
    "LeftFoot_Heel", "LeftFoot_Toe", "RightFoot_Heel", "RightFoot_Toe",
)
NUM_SEGMENTS = len(SEGMENT_NAMES)  # 23
NUM_JOINTS = len(JOINT_NAMES)  # 22

SEGMENT_INDEX = {name: i for i, name in enumerate(SEGMENT_NAMES)}
JOINT_INDEX = {name: i for i, name in enumerate(JOINT_NAMES)}

# Tolerance on |q| - 1 accepted by validation (readers normalise first).
UNIT_QUATERNION_TOL = 1e-3


@dataclass(frozen=True)
class HumanFrame:
    """One sample of the operator.

    t: time [s] on the motion's own time base.
    joint_angles: (22, 3) [rad], MVN joint order and axis convention.
    p_WS: (23, 3) segment origins in world [m], Z up.
    quat_WS: (23, 4) segment orientations in world, unit (w, x, y, z).
    p_WCoM: (3,) body centre of mass in world [m].
    foot_contacts: (4,) bool, FOOT_CONTACT_NAMES order, or None if unknown.
    index: sample index in its motion (or the stream's sample counter).
    """

    t: float
    joint_angles: np.ndarray
    p_WS: np.ndarray
    quat_WS: np.ndarray
    p_WCoM: np.ndarray
    foot_contacts: Optional[np.ndarray] = None
    index: int = 0

    def segment_position(self, name: str) -> np.ndarray:
        return self.p_WS[SEGMENT_INDEX[name]]

    def joint_angle(self, name: str) -> np.ndarray:
        return self.joint_angles[JOINT_INDEX[name]]

    def is_finite(self) -> bool:
        return bool(
            np.isfinite(self.t)
            and np.all(np.isfinite(self.joint_angles))
            and np.all(np.isfinite(self.p_WS))
            and np.all(np.isfinite(self.quat_WS))
            and np.all(np.isfinite(self.p_WCoM))
        )


@dataclass(frozen=True)
class CalibrationFrame:
    """The operator's calibration pose (N-pose or T-pose).

    kind: "npose", "tpose", "tpose-isb" or "identity" (as the source names it),
      or "first-frame" when the source has none and the first sample stands in.
    joint_angles: (22, 3) [rad], or None if the source does not give them
      (MVNX calibration frames carry segment poses only).
    p_WS, quat_WS: (23, 3) [m] and (23, 4) segment poses.
    pelvis_height: height of the pelvis origin above the ground [m], the
      ground taken as the lowest foot/toe segment origin minus nothing: the
      readers compute it from the data (see `pelvis_height_above_ground`).
    """

    kind: str
    p_WS: np.ndarray
    quat_WS: np.ndarray
    pelvis_height: float
    joint_angles: Optional[np.ndarray] = None


def pelvis_height_above_ground(p_WS: np.ndarray, ground_z: float) -> float:
    """Pelvis origin height above the ground plane at `ground_z` [m]."""
    return float(p_WS[SEGMENT_INDEX["Pelvis"], 2] - ground_z)


@dataclass(frozen=True)
class HumanMotion:
    """A whole recording of one operator, N samples.

    t: (N,) [s], strictly increasing, starting where the source starts (the
      readers shift it so that t[0] = 0).
    joint_angles: (N, 22, 3) [rad].
    p_WS: (N, 23, 3) [m]; quat_WS: (N, 23, 4) unit (w, x, y, z).
    p_WCoM: (N, 3) [m].
    foot_contacts: (N, 4) bool or None.
    calibration: the N-/T-pose frame, or None.
    ground_z: world height of the floor the operator stands on [m].
    source: where it came from (a path, "synthetic:squat", "udp://...").
    rate_hz: nominal sample rate [Hz].
    """

    t: np.ndarray
    joint_angles: np.ndarray
    p_WS: np.ndarray
    quat_WS: np.ndarray
    p_WCoM: np.ndarray
    source: str
    rate_hz: float
    foot_contacts: Optional[np.ndarray] = None
    calibration: Optional[CalibrationFrame] = None
    ground_z: float = 0.0
    metadata: dict = field(default_factory=dict)

    def __post_init__(self):
        validate_motion(self)

    @property
    def num_samples(self) -> int:
        return int(self.t.shape[0])

    @property
    def duration(self) -> float:
        return float(self.t[-1] - self.t[0]) if self.num_samples > 1 else 0.0

    def frame(self, i: int) -> HumanFrame:
        return HumanFrame(
            t=float(self.t[i]),
            joint_angles=self.joint_angles[i],
            p_WS=self.p_WS[i],
            quat_WS=self.quat_WS[i],
            p_WCoM=self.p_WCoM[i],
            foot_contacts=(None if self.foot_contacts is None
                           else self.foot_contacts[i]),
            index=int(i),
        )

    def index_at(self, t: float) -> int:
        """Index of the last sample at or before time t (zero-order hold),
        clamped to the recording."""
        i = int(np.searchsorted(self.t, t, side="right")) - 1
        return min(max(i, 0), self.num_samples - 1)

    def frame_at(self, t: float) -> HumanFrame:
        return self.frame(self.index_at(t))

    def start_frame(self) -> HumanFrame:
        """The frame that defines q_start_H (eq. 2): the calibration frame
        when it carries joint angles, else the first sample."""
        cal = self.calibration
        if cal is not None and cal.joint_angles is not None:
            return HumanFrame(
                t=float(self.t[0]), joint_angles=cal.joint_angles,
                p_WS=cal.p_WS, quat_WS=cal.quat_WS, p_WCoM=self.p_WCoM[0],
                foot_contacts=None, index=-1)
        return self.frame(0)

    def pelvis_height(self) -> float:
        """Operator's pelvis height above the ground in the calibration pose
        (N-pose) [m], or in the first sample when there is none."""
        if self.calibration is not None:
            return self.calibration.pelvis_height
        return pelvis_height_above_ground(self.p_WS[0], self.ground_z)

    def slice(self, start: int, stop: int) -> "HumanMotion":
        """Samples [start, stop), times kept as they are."""
        return dataclasses.replace(
            self,
            t=self.t[start:stop], joint_angles=self.joint_angles[start:stop],
            p_WS=self.p_WS[start:stop], quat_WS=self.quat_WS[start:stop],
            p_WCoM=self.p_WCoM[start:stop],
            foot_contacts=(None if self.foot_contacts is None
                           else self.foot_contacts[start:stop]))


def validate_motion(m: HumanMotion) -> None:
    """Raise MotionDataError naming m.source and the first problem found."""
    src = m.source
    n = m.t.shape[0] if np.ndim(m.t) == 1 else -1
    if n < 1:
        raise MotionDataError(f"{src}: no samples (t must be a non-empty 1-D array)")

    def check_shape(name, arr, shape):
        if arr is None or tuple(np.shape(arr)) != shape:
            raise MotionDataError(
                f"{src}: {name} has shape {None if arr is None else np.shape(arr)},"
                f" expected {shape}")

    check_shape("joint_angles", m.joint_angles, (n, NUM_JOINTS, 3))
    check_shape("p_WS (segment positions)", m.p_WS, (n, NUM_SEGMENTS, 3))
    check_shape("quat_WS (segment orientations)", m.quat_WS, (n, NUM_SEGMENTS, 4))
    check_shape("p_WCoM", m.p_WCoM, (n, 3))
    if m.foot_contacts is not None:
        check_shape("foot_contacts", m.foot_contacts, (n, 4))
    for name in ("t", "joint_angles", "p_WS", "quat_WS", "p_WCoM"):
        arr = getattr(m, name)
        bad = ~np.isfinite(arr)
        if bad.any():
            i = int(np.argwhere(bad.reshape(n, -1) if arr.ndim > 1 else bad)[0][0])
            raise MotionDataError(f"{src}: {name} has a non-finite value at sample {i}")
    if n > 1:
        dt = np.diff(m.t)
        if np.any(dt <= 0):
            i = int(np.argmax(dt <= 0)) + 1
            raise MotionDataError(
                f"{src}: time stamps not strictly increasing at sample {i}"
                f" (t={m.t[i - 1]:.6f} then {m.t[i]:.6f})")
    norms = np.linalg.norm(m.quat_WS, axis=-1)
    err = np.abs(norms - 1.0)
    if np.any(err > UNIT_QUATERNION_TOL):
        i, s = np.argwhere(err > UNIT_QUATERNION_TOL)[0]
        raise MotionDataError(
            f"{src}: orientation of segment {SEGMENT_NAMES[s]} at sample {i}"
            f" is not a unit quaternion (norm {norms[i, s]:.6f})")
    if not (np.isfinite(m.rate_hz) and m.rate_hz > 0):
        raise MotionDataError(f"{src}: sample rate must be positive, got {m.rate_hz}")
    cal = m.calibration
    if cal is not None:
        check_shape("calibration p_WS", cal.p_WS, (NUM_SEGMENTS, 3))
        check_shape("calibration quat_WS", cal.quat_WS, (NUM_SEGMENTS, 4))
        if cal.joint_angles is not None:
            check_shape("calibration joint_angles", cal.joint_angles, (NUM_JOINTS, 3))
        if not np.isfinite(cal.pelvis_height):
            raise MotionDataError(f"{src}: calibration pelvis height is not finite")


def normalize_quaternions(quat: np.ndarray) -> np.ndarray:
    """Unit quaternions, sign fixed so that w >= 0. Zero-norm rows stay zero
    (validation then rejects them)."""
    q = np.asarray(quat, dtype=float)
    n = np.linalg.norm(q, axis=-1, keepdims=True)
    with np.errstate(invalid="ignore", divide="ignore"):
        out = np.where(n > 0, q / n, q)
    sign = np.where(out[..., :1] < 0, -1.0, 1.0)
    return out * sign
