"""Human -> iCub retargeting: the math of the paper's §IV-A to §IV-C
(eq. 2-11) and the contact mode, as plain functions and small classes.
`RetargetingMapper` (retargeting_mapper.py) runs it as a Drake system.

Joint angles (eq. 2-3). `models/joint_map.yaml` says which MVN joint angle
components feed each iCub joint, with which sign; the map is compiled into a
(32, 66) matrix A so that

    q_R = clamp(q_start_R + A wrap(q_H - q_start_H), q_lower, q_upper)

with q_H the 22 x 3 MVN angles flattened (joint-major, x y z), wrap() into
(-pi, pi], q_start_H the human's start frame (the calibration frame when it
carries joint angles, else the first frame: `RetargetingConfig.human_start`)
and q_start_R the robot start posture. Clamping is counted per joint.

CoM (eq. 4-7). The human's feet are the sole-centre stand-ins
`foot_points()`: the midpoint of the MVN Foot segment origin (the ankle
joint, ~0.05 H above the sole) and the Toe segment origin (the ball of the
foot), projected on the ground. The ankle alone sits at the back of the foot;
the midpoint is within ~1 cm of the middle of the sole, the point the robot's
sole centre stands for. o is the human CoM's normalised position along the
left->right foot line (eq. 4), rebuilt on the robot's foot line (eq. 5); the
CoM's signed distance from that line along the forward normal is mapped from
the human's back/forward range onto the robot's (eq. 6-7) and clamped. The
robot's range is where its support polygon (both sole rectangles at the start
posture, shrunk by a safety margin) crosses the forward normal through the
eq. (5) point; the human's comes from config (heel and toes behind/ahead of
the ankle for a reference pelvis height, scaled by the operator's), minus the
measured ankle -> stand-in offset so that it is relative to the same line.
`ComConfig.orthogonal_reference = "start"` anchors the map at the start instead
(the start CoM maps onto the robot's start CoM; same range ends).

Floating base (eq. 8-11). The robot's base is `root_link`: the floating body
of iCub's URDF and the plant, the waist link the hips hang from, i.e. the
counterpart of the MVN Pelvis (base of the human's kinematic tree; hip joints
are its children). The paper's base task is a task on its height and
orientation. Height: z_R = z_R,start + alpha (h_H - h_H,start), with
alpha = h_R / h_H the ratio of the robot's base height (root_link above the
soles in the start posture) to the operator's pelvis height in N-pose (eq. 10;
the paper's eq. 9 is written the other way round, eq. 10 fixes the meaning).
Orientation: the pelvis rotation since the start, R_start^T R_now, expressed
in the human's start heading frame (pelvis yaw only, z up) as roll, pitch,
yaw about its forward, left and up axes, clamped, then applied about the
robot's start heading frame to root_link's start orientation. root_link's own
x axis points backward (its URDF frame), so the output roll/pitch/yaw are
Drake RollPitchYaw angles of root_link in world, yaw near pi at start and
kept continuous around it.

Contact mode: double / left / right support, from the source's foot-contact
flags when it has them, else from each foot's height above the lower foot
(relative to the start frame) and speed, with hysteresis and a minimum dwell.
Only an output for now (the stack acts in double support).

Bad frames are rejected, counted per reason (REJECTION_REASONS) and the
last good output is held: wrong shapes, non-finite values, joint angles
outside (-pi, pi], a quaternion far from unit, a segment or the CoM metres
from the pelvis, coincident feet, and samples physically impossible after
the last good one (a joint angle or a segment position that moved more than
`SampleChecks` allows per sample, scaled by the sample interval). A live
start (no calibration) is taken only from a sample the next one agrees with.

Interrupted input (`ReferenceSmoother`, run by the mapper every tick): when
no new good sample came for `rate_hold_s` (or `hold_after_frames` sample
intervals of a slow source), the references hold: q_desired coasts to rest
with its rate ramped smoothly to zero over `rate_decay_s`, CoM and base hold.
When good samples return (or after rejected ones), the references blend from
that held trajectory to the live ones over `blend_s` (quintic weight: no jump
in position or velocity).
"""

import functools
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Optional, Union

import numpy as np
from pydrake.common.yaml import yaml_load_typed

from ..errors import JointMapError
from ..geometry import polygon
from ..geometry.rotations import quat_to_matrix, rot_z, rpy_from_matrix, rpy_to_matrix
from ..motion.model import JOINT_INDEX as MVN_JOINT_INDEX
from ..motion.model import JOINT_NAMES as MVN_JOINT_NAMES
from ..motion.model import NUM_JOINTS as MVN_NUM_JOINTS
from ..motion.model import NUM_SEGMENTS as MVN_NUM_SEGMENTS
from ..motion.model import (
    SEGMENT_INDEX,
    HumanFrame,
    HumanMotion,
)
from ..motion.model import SEGMENT_NAMES as MVN_SEGMENT_NAMES
from ..paths import models_dir
from ..records import fast_replace
from ..robot.icub import GROUPS, JOINT_NAMES, joint_groups
from ..robot.start_posture import set_start_posture, sole_centre_S

PathLike = Union[str, Path]

AXES = {"x": 0, "y": 1, "z": 2}
NUM_HUMAN_Q = 3 * MVN_NUM_JOINTS  # 66
HUMAN_START_MODES = ("calibration", "first_frame")
ORTHOGONAL_REFERENCES = ("feet_line", "start")

# contact_mode output values
DOUBLE_SUPPORT, LEFT_SUPPORT, RIGHT_SUPPORT = 0, 1, 2
CONTACT_MODE_NAMES = ("double", "left", "right")

_FOOT = (SEGMENT_INDEX["LeftFoot"], SEGMENT_INDEX["RightFoot"])
_TOE = (SEGMENT_INDEX["LeftToe"], SEGMENT_INDEX["RightToe"])
_FOOT_ROWS, _TOE_ROWS = np.array(_FOOT), np.array(_TOE)  # index arrays (list indexing converts per call)
_PELVIS = SEGMENT_INDEX["Pelvis"]
# MVN Euler angles are within (-pi, pi] (|x| <= pi/2); beyond this a frame is corrupt.
_MAX_ABS_ANGLE = math.pi + 1e-6
_QUAT_NORM_TOL = 1e-2
_MIN_FOOT_SEPARATION_M = 0.01


# ---------------------------------------------------------------------------
# Joint map (models/joint_map.yaml)
# ---------------------------------------------------------------------------
@dataclass
class JointSource:
    """One MVN joint angle component feeding an iCub joint: joint (MVN name),
    axis ("x", "y" or "z"), sign (+1 or -1)."""

    joint: str = ""
    axis: str = "z"
    sign: float = 1.0


@dataclass
class JointMapEntry:
    """An iCub joint: the sum of its sources; stack = the controller's stack
    tracks it (torso, neck, arms), else it is retargeted for logs only (legs)."""

    sources: list[JointSource] = field(default_factory=list)
    stack: bool = True


@dataclass
class JointMapConfig:
    """models/joint_map.yaml, typed: iCub joint name -> entry."""

    joints: dict[str, JointMapEntry] = field(default_factory=dict)


@dataclass(frozen=True)
class JointMap:
    """A compiled joint map, robot joints in robot.JOINT_NAMES order.

    A: (32, 66) dq_R = A dq_H, dq_H the MVN angles flattened (joint-major).
    mapped: (32,) bool, the joint has sources. stack: (32,) bool, the
    controller tracks it.
    """

    A: np.ndarray
    mapped: np.ndarray
    stack: np.ndarray
    config: JointMapConfig
    source: str = ""

    @staticmethod
    def from_config(cfg: JointMapConfig, source: str = "joint map") -> "JointMap":
        A = np.zeros((len(JOINT_NAMES), NUM_HUMAN_Q))
        stack = np.zeros(len(JOINT_NAMES), dtype=bool)
        for name, entry in cfg.joints.items():
            if name not in JOINT_NAMES:
                raise JointMapError(f"{source}: unknown iCub joint {name!r}")
            i = JOINT_NAMES.index(name)
            stack[i] = bool(entry.stack)
            for s in entry.sources:
                if s.joint not in MVN_JOINT_INDEX:
                    raise JointMapError(f"{source}: {name}: unknown MVN joint {s.joint!r}")
                if s.axis not in AXES:
                    raise JointMapError(f"{source}: {name}: axis must be x, y or z, got {s.axis!r}")
                if s.sign not in (1.0, -1.0):
                    raise JointMapError(f"{source}: {name}: sign must be +1 or -1, got {s.sign}")
                k = 3 * MVN_JOINT_INDEX[s.joint] + AXES[s.axis]
                if A[i, k] != 0.0:
                    raise JointMapError(f"{source}: {name}: {s.joint}.{s.axis} listed twice")
                A[i, k] = s.sign
        mapped = np.any(A != 0.0, axis=1)
        for arr in (A, mapped, stack):
            arr.setflags(write=False)
        return JointMap(A=A, mapped=mapped, stack=stack & mapped, config=cfg, source=source)

    def sources_of(self, joint: str) -> list[tuple[str, str, float]]:
        """[(MVN joint, axis, sign)] feeding an iCub joint."""
        e = self.config.joints.get(joint)
        return [] if e is None else [(s.joint, s.axis, s.sign) for s in e.sources]


def joint_map_path() -> Path:
    return models_dir() / "joint_map.yaml"


def load_joint_map(path: Optional[PathLike] = None) -> JointMap:
    """Read and compile models/joint_map.yaml (or `path`)."""
    path = Path(path) if path else joint_map_path()
    cfg = yaml_load_typed(schema=JointMapConfig, filename=str(path))
    return JointMap.from_config(cfg, source=str(path))


# ---------------------------------------------------------------------------
# Config
# ---------------------------------------------------------------------------
@dataclass
class ComConfig:
    """CoM mapping (eq. 4-7).

    human_heel_back_m / human_toe_front_m: how far the operator's CoM may go
      behind / ahead of the ankle [m] (heel; ball of the foot) for a pelvis
      height of human_reference_pelvis_height_m (a 1.75 m person: 0.545 H);
      scaled by the operator's N-pose pelvis height when scale_human_range.
    robot_margin_m: the robot's support polygon is shrunk by this [m].
    offset_range: o of eq. (4) is clamped to it (0 = left foot, 1 = right).
    orthogonal_reference: "feet_line": eq. (6)-(7) as in the paper, one
      linear map of [-back_H, forw_H] onto [-back_R, forw_R]; "start": the
      same ends, but the human's start displacement maps onto the robot's
      start CoM (piecewise linear), so the reference does not jump at the
      start when the operator's neutral CoM is not where the ranges put it.
    """

    human_heel_back_m: float = 0.05
    human_toe_front_m: float = 0.15
    human_reference_pelvis_height_m: float = 0.954
    scale_human_range: bool = True
    robot_margin_m: float = 0.04  # as the ZMP corrector's fore-aft margin
    offset_range: list[float] = field(default_factory=lambda: [0.0, 1.0])
    orthogonal_reference: str = "start"  # project default: no jump at the start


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


@dataclass
class ContactConfig:
    """Contact-mode detection.

    use_source_contacts: use the frame's foot_contacts when present.
    lift_height_m: a foot in contact is lifted once it is this high [m]
      above the lower foot (heights relative to the start frame).
    touch_height_m, touch_speed_m_s: a lifted foot is in contact again when
      lower than this [m] and slower than this [m/s] (hysteresis).
    min_dwell_s: a new mode must hold this long [s] before it is reported.
    """

    use_source_contacts: bool = True
    lift_height_m: float = 0.04
    touch_height_m: float = 0.02
    touch_speed_m_s: float = 0.3
    min_dwell_s: float = 0.15


@dataclass
class SampleChecks:
    """What a sample may not do (it is rejected and counted, issue 9).

    max_joint_step_deg: change of any MVN joint angle component per sample
      at reference_rate_hz [deg], scaled by the sample interval (default
      30 deg per 1/240 s = 7200 deg/s, far beyond any human joint; the
      recordings in shared/data stay under 6 deg).
    max_position_step_m: the same for any segment position [m] (0.1 m per
      1/240 s = 24 m/s).
    reference_rate_hz: the rate these per-sample bounds are given at [Hz];
      an interval shorter than 1 / reference_rate_hz counts as one such
      sample (time-code rounding).
    max_quaternion_norm_error: | |q| - 1 | allowed on any segment.
    max_segment_distance_m: any segment origin or the CoM this far from the
      pelvis [m] is a corrupt sample (a raised hand is ~1.3 m from it).
    confirm_start: a start taken from the stream (no calibration) needs the
      next sample to pass the step checks against it.
    """

    max_joint_step_deg: float = 30.0
    max_position_step_m: float = 0.1
    reference_rate_hz: float = 240.0
    max_quaternion_norm_error: float = 0.01
    max_segment_distance_m: float = 2.0
    confirm_start: bool = True


@dataclass
class RetargetingConfig:
    """RetargetingMapper settings (yaml_load_typed).

    human_start: "calibration" (q_start_H from the motion's calibration frame
      when it carries joint angles, else its first frame) or "first_frame"
      (the first frame the mapper receives). Live streams have no
      calibration: the first received frame is the start either way.
    period_s: update period [s].
    joint_map: path of the joint map YAML ("" = models/joint_map.yaml).
    groups: robot joint groups retargeted (robot.GROUPS names); the others
      stay at q_start_R. The legs are retargeted for logs only (the joint
      map's `stack: false`).
    max_position_m: frames with a segment or CoM farther than this from the
      world origin are rejected [m].
    rate_hold_s, hold_after_frames: no new good sample for the longer of
      rate_hold_s [s] and hold_after_frames sample intervals (estimated from
      the samples): the input counts as interrupted and the references hold.
    rate_decay_s: q_desired_rate then ramps smoothly to zero over this [s]
      (q_desired coasts to rest with it); 0: at once (a velocity step).
    blend_s: when good samples return after an interruption or rejected
      samples, the references blend from the held ones to the live ones over
      this [s]; 0: they jump.
    checks: SampleChecks.
    """

    human_start: str = "calibration"
    period_s: float = 0.004
    rate_max_gap_s: float = 0.05  # q_desired_rate only across frames this close [s]
    rate_hold_s: float = 0.03  # no new good sample for this long: hold [s]
    hold_after_frames: float = 2.5  # ... or this many sample intervals [-]
    rate_decay_s: float = 0.2  # [s]
    blend_s: float = 0.5  # [s]
    joint_map: str = ""
    groups: list[str] = field(default_factory=lambda: list(GROUPS))
    max_position_m: float = 1000.0
    com: ComConfig = field(default_factory=ComConfig)
    base: BaseConfig = field(default_factory=BaseConfig)
    contact: ContactConfig = field(default_factory=ContactConfig)
    checks: SampleChecks = field(default_factory=SampleChecks)

    def validate(self) -> None:
        """Raise ValueError naming the first bad field."""
        def bad(msg: str):
            raise ValueError(f"RetargetingConfig: {msg}")

        if self.human_start not in HUMAN_START_MODES:
            bad(f"human_start must be one of {HUMAN_START_MODES}, got {self.human_start!r}")
        if not (math.isfinite(self.period_s) and self.period_s > 0):
            bad(f"period_s must be > 0, got {self.period_s}")
        unknown = [g for g in self.groups if g not in GROUPS]
        if unknown:
            bad(f"unknown groups {unknown}; valid: {list(GROUPS)}")
        if not self.max_position_m > 0:
            bad("max_position_m must be > 0")
        for name in ("rate_max_gap_s", "rate_hold_s", "hold_after_frames", "rate_decay_s",
                     "blend_s"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v >= 0):
                bad(f"{name} must be >= 0, got {v}")
        k = self.checks
        for name in ("max_joint_step_deg", "max_position_step_m", "reference_rate_hz",
                     "max_quaternion_norm_error", "max_segment_distance_m"):
            v = getattr(k, name)
            if not (math.isfinite(v) and v > 0):
                bad(f"checks.{name} must be > 0, got {v}")
        c = self.com
        if not (c.human_heel_back_m + c.human_toe_front_m > 0):
            bad("com: the human back/forward range must have a positive length")
        if not c.human_reference_pelvis_height_m > 0:
            bad("com.human_reference_pelvis_height_m must be > 0")
        if not (math.isfinite(c.robot_margin_m) and c.robot_margin_m >= 0):
            bad("com.robot_margin_m must be >= 0")
        if len(c.offset_range) != 2 or not c.offset_range[0] < c.offset_range[1]:
            bad("com.offset_range must be [min, max] with min < max")
        if c.orthogonal_reference not in ORTHOGONAL_REFERENCES:
            bad(f"com.orthogonal_reference must be one of {ORTHOGONAL_REFERENCES}")
        b = self.base
        if len(b.height_range_m) != 2 or not b.height_range_m[0] <= 0.0 <= b.height_range_m[1]:
            bad("base.height_range_m must be [min <= 0, max >= 0]")
        if not (0 <= b.max_roll_deg <= 180 and 0 <= b.max_pitch_deg < 90
                and 0 <= b.max_yaw_deg <= 180):
            bad("base: max_roll_deg and max_yaw_deg must be in [0, 180], max_pitch_deg"
                " in [0, 90) (roll-pitch-yaw angles)")
        k = self.contact
        if not (0 < k.touch_height_m <= k.lift_height_m):
            bad("contact: need 0 < touch_height_m <= lift_height_m")
        if not (k.touch_speed_m_s > 0 and k.min_dwell_s >= 0):
            bad("contact: touch_speed_m_s must be > 0 and min_dwell_s >= 0")


def load_retargeting_config(path: PathLike) -> RetargetingConfig:
    cfg = yaml_load_typed(schema=RetargetingConfig, filename=str(path))
    cfg.validate()
    return cfg


# ---------------------------------------------------------------------------
# Small helpers
# ---------------------------------------------------------------------------
def wrap_angle(a):
    """Angles [rad] wrapped into (-pi, pi]."""
    return np.pi - np.mod(np.pi - np.asarray(a, dtype=float), 2.0 * np.pi)


def _row_norms(x: np.ndarray) -> np.ndarray:
    """np.linalg.norm(x, axis=1) of a real (N, k) array, by its own formula
    (sqrt of the row sums of x * x: the same bits) without its overhead."""
    return np.sqrt(np.add.reduce(x * x, axis=1))


def _wrap_angle_float(a: float) -> float:
    """wrap_angle of one angle [rad] on Python floats: float % is np.mod's
    algorithm (fmod, then the divisor's sign), so the same bits."""
    return math.pi - (math.pi - a) % (2.0 * math.pi)


def foot_points(p_WS: np.ndarray) -> np.ndarray:
    """(2, 3) left, right sole-centre stand-ins [m]: midpoint of the MVN Foot
    (ankle) and Toe (ball of the foot) segment origins."""
    p = np.asarray(p_WS, dtype=float)
    return 0.5 * (p[_FOOT_ROWS] + p[_TOE_ROWS])


def foot_heights(p_WS: np.ndarray) -> np.ndarray:
    """(2,) left, right lowest point of Foot/Toe origins, z [m]."""
    p = np.asarray(p_WS, dtype=float)
    return np.minimum(p[_FOOT_ROWS, 2], p[_TOE_ROWS, 2])


def forward_normal(p_WL: np.ndarray, p_WR: np.ndarray) -> np.ndarray:
    """(2,) unit ground normal of the left->right foot line, pointing
    forward (the line direction turned +90 deg about z)."""
    u = np.asarray(p_WR, dtype=float)[:2] - np.asarray(p_WL, dtype=float)[:2]
    return _forward_normal_of(u)


def _forward_normal_of(u: np.ndarray) -> np.ndarray:
    """forward_normal of the (2,) left->right direction u [m]
    (math.sqrt(u.dot(u)) is np.linalg.norm's own formula)."""
    u = u / math.sqrt(u.dot(u))
    return np.array([-u[1], u[0]])


def _com_on_feet_line(p_WCoM: np.ndarray, p_WL: np.ndarray, p_WR: np.ndarray
                      ) -> tuple[float, float]:
    """(o of eq. 4, Delta_CoM of eq. 6 [m]): com_offset and
    com_orthogonal_displacement from one pass over the xy of the points."""
    l = np.asarray(p_WL, dtype=float)[:2]
    d = np.asarray(p_WR, dtype=float)[:2] - l
    c_l = np.asarray(p_WCoM, dtype=float)[:2] - l
    return float(c_l.dot(d) / d.dot(d)), float(c_l.dot(_forward_normal_of(d)))


def com_offset(p_WCoM: np.ndarray, p_WL: np.ndarray, p_WR: np.ndarray) -> float:
    """Eq. (4): normalised position o of the CoM ground projection along the
    feet line, 0 at the left foot, 1 at the right (xy of 3-D points used)."""
    return _com_on_feet_line(p_WCoM, p_WL, p_WR)[0]


def point_on_feet_line(o: float, p_WL: np.ndarray, p_WR: np.ndarray) -> np.ndarray:
    """Eq. (5): (2,) p_L + o (p_R - p_L) [m]."""
    l = np.asarray(p_WL, dtype=float)[:2]
    return l + o * (np.asarray(p_WR, dtype=float)[:2] - l)


def com_orthogonal_displacement(p_WCoM: np.ndarray, p_WL: np.ndarray,
                                p_WR: np.ndarray) -> float:
    """Delta_CoM of eq. (6): signed distance [m] of the CoM ground projection
    from the feet line, positive forward."""
    return _com_on_feet_line(p_WCoM, p_WL, p_WR)[1]


def map_orthogonal_displacement(delta_H: float, back_H: float, forw_H: float,
                                back_R: float, forw_R: float) -> tuple[float, float]:
    """Eq. (6)-(7): the human's displacement delta_H in [-back_H, forw_H] [m]
    onto the robot's [-back_R, forw_R]; returns (o', Delta_CoM,R [m]) with o'
    clamped to [0, 1] (so the robot's stays in its range)."""
    o2 = (delta_H + back_H) / (forw_H + back_H)
    o2 = min(max(o2, 0.0), 1.0)
    return o2, o2 * (forw_R + back_R) - back_R


def map_orthogonal_displacement_from_start(
        delta_H: float, delta_H0: float, back_H: float, forw_H: float,
        delta_R0: float, back_R: float, forw_R: float) -> tuple[float, float]:
    """Eq. (6)-(7) anchored at the start: [-back_H, delta_H0, forw_H] onto
    [-back_R, delta_R0, forw_R], piecewise linear, clamped [m]. The starts
    are first pulled 1 % of the range inside it. Returns (o', Delta_CoM,R)
    with o' the robot's normalised position in its range."""
    eh, er = 0.01 * (forw_H + back_H), 0.01 * (forw_R + back_R)
    h0 = min(max(delta_H0, -back_H + eh), forw_H - eh)
    r0 = min(max(delta_R0, -back_R + er), forw_R - er)
    if delta_H >= h0:
        d = r0 + (min(delta_H, forw_H) - h0) / (forw_H - h0) * (forw_R - r0)
    else:
        d = r0 - (h0 - max(delta_H, -back_H)) / (h0 + back_H) * (r0 + back_R)
    return (d + back_R) / (forw_R + back_R), d


def line_extent_in_polygon(poly: polygon.SupportPolygon, p0: np.ndarray,
                           n: np.ndarray) -> tuple[float, float]:
    """(t_min, t_max) [m] such that p0 + t n is inside the polygon, n a unit
    direction; raises ValueError when the line misses the polygon."""
    An = poly.A @ n
    s = poly.b - poly.A @ p0
    lo, hi = -math.inf, math.inf
    for a, r in zip(An.tolist(), s.tolist()):
        if abs(a) < 1e-12:
            if r < 0:
                raise ValueError("the line misses the support polygon")
        elif a > 0:
            hi = min(hi, r / a)
        else:
            lo = max(lo, r / a)
    if not lo <= hi:
        raise ValueError("the line misses the support polygon")
    return lo, hi


def heading_rotation(R_WF: np.ndarray, forward_axis: np.ndarray) -> np.ndarray:
    """(3, 3) yaw-only rotation whose x axis is the ground projection of the
    frame's `forward_axis` (in the frame's coordinates)."""
    f = np.asarray(R_WF, dtype=float) @ np.asarray(forward_axis, dtype=float)
    return rot_z(math.atan2(f[1], f[0]))


# ---------------------------------------------------------------------------
# What the mapper needs from the robot and from the human's start
# ---------------------------------------------------------------------------
@dataclass(frozen=True)
class RobotTargets:
    """The robot's side of the mapping, from the start posture.

    q_start, q_lower, q_upper: (32,) [rad], robot.JOINT_NAMES order.
    X_WB_start: root_link pose (R_WB (3, 3), p_WB (3,) [m]).
    p_WSoles: (2, 3) left, right sole-rectangle centres [m].
    support: both sole rectangles' hull (world xy) at the start posture.
    ground_z: height of the soles [m].
    p_WCoM_start: (3,) robot CoM at the start posture [m].
    v_limit: (32,) commanded joint speed limits [rad/s] (None: unknown).
    """

    q_start: np.ndarray
    q_lower: np.ndarray
    q_upper: np.ndarray
    R_WB_start: np.ndarray
    p_WB_start: np.ndarray
    p_WSoles: np.ndarray
    support: polygon.SupportPolygon
    p_WCoM_start: np.ndarray
    ground_z: float = 0.0
    v_limit: Optional[np.ndarray] = None

    @property
    def base_height(self) -> float:
        """root_link height above the soles in the start posture [m]."""
        return float(self.p_WB_start[2] - self.ground_z)

    @staticmethod
    def from_plant(plant, icub, posture) -> "RobotTargets":
        """From a finalized plant with iCub (AddIcub), its IcubModel and the
        StartPosture (start_posture.load_start_posture())."""
        ctx = plant.CreateDefaultContext()
        set_start_posture(plant, ctx, icub, posture)
        X_WB = plant.GetBodyByName(icub.base_body_name, icub.model_instance).EvalPoseInWorld(ctx)
        c = sole_centre_S(icub.config)
        soles, corners = [], []
        for name in icub.sole_frame_names:
            X_WS = plant.GetFrameByName(name, icub.model_instance).CalcPoseInWorld(ctx)
            soles.append(X_WS.multiply(c))
            corners.extend(X_WS.multiply(p) for p in icub.p_SC)
        soles = np.array(soles)
        return RobotTargets(
            q_start=posture.joint_vector(), q_lower=icub.q_lower.copy(),
            q_upper=icub.q_upper.copy(), R_WB_start=X_WB.rotation().matrix(),
            p_WB_start=X_WB.translation().copy(), p_WSoles=soles,
            support=polygon.convex_hull(np.array(corners)[:, :2]),
            p_WCoM_start=plant.CalcCenterOfMassPositionInWorld(ctx),
            ground_z=float(np.mean(soles[:, 2])), v_limit=icub.v_limit.copy())


@dataclass(frozen=True)
class HumanStart:
    """The human's reference (start) pose for eq. (2), (8) and the feet.

    joint_angles: (22, 3) q_start_H [rad].
    R_WPelvis: (3, 3) start pelvis orientation. pelvis_z: its height in the
      motion's world [m].
    ground_z: the floor in the motion's world [m] (lowest Foot/Toe origin).
    pelvis_height: pelvis above the ground in N-pose [m] (alpha, eq. 10).
    p_WFeet: (2, 3) sole-centre stand-ins at the start [m].
    foot_z: (2,) start foot heights (foot_heights) [m].
    foot_ahead_m: mean distance the stand-in lies ahead of the ankle [m].
    com_delta_m: the start CoM's displacement ahead of the feet line [m].
    source: where it came from (for logs).
    """

    joint_angles: np.ndarray
    R_WPelvis: np.ndarray
    pelvis_z: float
    ground_z: float
    pelvis_height: float
    p_WFeet: np.ndarray
    foot_z: np.ndarray
    foot_ahead_m: float
    com_delta_m: float = 0.0
    source: str = ""

    @staticmethod
    def from_frame(frame: HumanFrame, pelvis_height: Optional[float] = None,
                   ground_z: Optional[float] = None, source: str = "first frame"
                   ) -> "HumanStart":
        """From one frame; the ground defaults to its lowest Foot/Toe origin,
        the N-pose pelvis height to this frame's pelvis above that ground.
        Raises ValueError if the frame is unusable (see frame_problem)."""
        problem = frame_problem(frame)
        if problem:
            raise ValueError(f"{source}: cannot start from this frame: {problem}")
        p = np.asarray(frame.p_WS, dtype=float)
        g = float(np.min(foot_heights(p))) if ground_z is None else float(ground_z)
        h = float(p[_PELVIS, 2] - g) if pelvis_height is None else float(pelvis_height)
        if not (math.isfinite(h) and h > 0.1):
            raise ValueError(f"{source}: pelvis height {h} m above the ground is implausible")
        feet = foot_points(p)
        n = forward_normal(feet[0], feet[1])
        ahead = float(np.mean([(feet[i, :2] - p[_FOOT[i], :2]) @ n for i in (0, 1)]))
        q = np.asarray(frame.quat_WS, dtype=float)[_PELVIS]
        return HumanStart(
            joint_angles=np.array(frame.joint_angles, dtype=float),
            R_WPelvis=quat_to_matrix(q / np.linalg.norm(q)), pelvis_z=float(p[_PELVIS, 2]),
            ground_z=g, pelvis_height=h, p_WFeet=feet, foot_z=foot_heights(p),
            foot_ahead_m=ahead,
            com_delta_m=com_orthogonal_displacement(frame.p_WCoM, feet[0], feet[1]),
            source=source)

    @staticmethod
    def from_motion(motion: HumanMotion, human_start: str = "calibration") -> "HumanStart":
        """human_start "calibration": motion.start_frame() (the calibration
        frame if it has joint angles, else the first frame); "first_frame":
        motion.frame(0). Either way alpha uses motion.pelvis_height()."""
        if human_start not in HUMAN_START_MODES:
            raise ValueError(f"human_start must be one of {HUMAN_START_MODES}")
        frame = motion.start_frame() if human_start == "calibration" else motion.frame(0)
        kind = ("calibration" if frame.index < 0 else "first frame")
        return HumanStart.from_frame(frame, pelvis_height=motion.pelvis_height(),
                                     ground_z=motion.ground_z,
                                     source=f"{motion.source} ({kind})")

    @property
    def pelvis_start_height(self) -> float:
        """Start frame's pelvis above the ground [m]."""
        return self.pelvis_z - self.ground_z

    @functools.cached_property
    def R_WH0(self) -> np.ndarray:
        """(3, 3) the start heading frame: the start pelvis yaw only (its
        forward x axis projected on the ground), z up; computed once."""
        return heading_rotation(self.R_WPelvis, np.array([1.0, 0.0, 0.0]))


# Why a sample is rejected: the mapper counts each (its `rejections` port).
REJECTION_REASONS = (
    "not_a_frame",        # not a HumanFrame / fields not numeric
    "bad_shape",          # arrays of the wrong shapes
    "non_finite",         # NaN or inf anywhere
    "angle_range",        # a joint angle outside (-pi, pi]
    "quaternion_norm",    # a segment quaternion far from unit
    "position_range",     # a segment or the CoM beyond max_position_m of the origin
    "segment_far",        # a segment or the CoM metres from the pelvis
    "feet_coincide",      # the two feet at one point
    "joint_jump",         # a joint angle moved more than possible since the last good sample
    "position_jump",      # a segment moved more than possible since the last good sample
    "start_unconfirmed",  # a live start candidate the next sample disagreed with
    "bad_start",          # cannot start from this sample (e.g. implausible pelvis height)
    "mapping_failed",     # the mapping raised or gave non-finite references
)
REJECTION_INDEX = {r: i for i, r in enumerate(REJECTION_REASONS)}


def sample_problem(frame, max_position_m: float = 1000.0,
                   checks: Optional[SampleChecks] = None) -> tuple[str, str]:
    """("", "") if the frame can be retargeted, else (reason, message), the
    reason one of REJECTION_REASONS. Without `checks` only the pelvis
    quaternion is checked for unit norm and no segment-distance check is made."""
    if not isinstance(frame, HumanFrame):
        return "not_a_frame", f"not a HumanFrame ({type(frame).__name__})"
    try:
        ja = np.asarray(frame.joint_angles, dtype=float)
        p = np.asarray(frame.p_WS, dtype=float)
        q = np.asarray(frame.quat_WS, dtype=float)
        c = np.asarray(frame.p_WCoM, dtype=float)
        t = float(frame.t)
    except (TypeError, ValueError, OverflowError):
        return "not_a_frame", "fields are not numeric arrays"
    if ja.shape != (MVN_NUM_JOINTS, 3) or p.shape != (MVN_NUM_SEGMENTS, 3) \
            or q.shape != (MVN_NUM_SEGMENTS, 4) or c.shape != (3,):
        return "bad_shape", "fields have wrong shapes"
    fc = frame.foot_contacts
    if fc is not None and np.shape(fc) != (4,):
        return "bad_shape", "foot_contacts has a wrong shape"
    # (the values are finite from here on: x.max() > m is np.any(x > m))
    if not (math.isfinite(t) and np.isfinite(ja).all() and np.isfinite(p).all()
            and np.isfinite(q).all() and np.isfinite(c).all()):
        return "non_finite", "non-finite value"
    if ja.max() > _MAX_ABS_ANGLE or ja.min() < -_MAX_ABS_ANGLE:
        return "angle_range", "joint angle outside (-pi, pi]"
    if checks is None:
        if abs(np.linalg.norm(q[_PELVIS]) - 1.0) > _QUAT_NORM_TOL:
            return "quaternion_norm", "pelvis quaternion is not unit"
    else:
        err = np.abs(_row_norms(q) - 1.0)
        if err.max() > checks.max_quaternion_norm_error:
            k = int(np.argmax(err))
            return "quaternion_norm", (f"{MVN_SEGMENT_NAMES[k]} quaternion norm"
                                       f" {np.linalg.norm(q[k]):.3g} is not unit")
    if np.abs(p).max() > max_position_m or np.abs(c).max() > max_position_m:
        return "position_range", f"position farther than {max_position_m} m"
    if checks is not None:
        d = _row_norms(np.concatenate((p, c[None])) - p[_PELVIS])  # the segments, then the CoM
        if d.max() > checks.max_segment_distance_m:
            k = int(np.argmax(d))
            name = MVN_SEGMENT_NAMES[k] if k < MVN_NUM_SEGMENTS else "CoM"
            return "segment_far", f"{name} is {d[k]:.2f} m from the pelvis"
    feet = foot_points(p)
    u = feet[1, :2] - feet[0, :2]
    if math.sqrt(u.dot(u)) < _MIN_FOOT_SEPARATION_M:  # np.linalg.norm's formula
        return "feet_coincide", "feet coincide"
    return "", ""


def frame_problem(frame, max_position_m: float = 1000.0) -> str:
    """'' if the frame can be retargeted, else why not (sample_problem's
    message, without the SampleChecks)."""
    return sample_problem(frame, max_position_m)[1]


def sample_interval(t: float, t_prev: float, now: Optional[float], now_prev: float,
                    checks: SampleChecks) -> float:
    """Interval [s] between a sample at t and the previous good one at t_prev
    (their time stamps; when these do not advance, e.g. a sender restarted
    its time code, the mapper's times now, now_prev), at least one sample
    at checks.reference_rate_hz."""
    dt = t - t_prev
    if not (math.isfinite(dt) and dt > 0.0):
        dt = (now - now_prev) if now is not None else math.nan
    if not (math.isfinite(dt) and dt > 0.0):
        dt = 0.0
    return max(dt, 1.0 / checks.reference_rate_hz)


def step_problem(ja: np.ndarray, p_WS: np.ndarray, ja_prev: np.ndarray,
                 p_prev: np.ndarray, dt: float, checks: SampleChecks) -> tuple[str, str]:
    """("", "") or (reason, message) when a sample moved more than possible
    in dt [s] since the previous good one: joint angles (22, 3) [rad]
    (wrapped differences), segment positions (23, 3) [m]."""
    n = dt * checks.reference_rate_hz  # in reference samples
    dq = np.abs(wrap_angle(np.asarray(ja, dtype=float) - ja_prev))
    lim = math.radians(checks.max_joint_step_deg) * n
    if dq.max() > lim:  # np.any(dq > lim), NaN included (nan > lim is False)
        j, a = np.unravel_index(int(np.argmax(dq)), dq.shape)
        return "joint_jump", (f"{MVN_JOINT_NAMES[j]}.{'xyz'[a]} moved"
                              f" {math.degrees(dq[j, a]):.1f} deg in {dt * 1e3:.1f} ms"
                              f" (at most {math.degrees(lim):.1f})")
    dp = _row_norms(np.asarray(p_WS, dtype=float) - p_prev)
    lim = checks.max_position_step_m * n
    if dp.max() > lim:
        k = int(np.argmax(dp))
        return "position_jump", (f"{MVN_SEGMENT_NAMES[k]} moved {dp[k]:.3f} m in"
                                 f" {dt * 1e3:.1f} ms (at most {lim:.3f})")
    return "", ""


# ---------------------------------------------------------------------------
# Contact mode
# ---------------------------------------------------------------------------
@dataclass(frozen=True)
class ContactState:
    """Contact detector memory. in_contact: (left, right); mode: reported;
    candidate: the mode the feet show now, since candidate_since [s];
    p_last, t_last: last stand-in positions (2, 3) [m] and their time [s];
    speed: (2,) foot speeds [m/s]."""

    in_contact: tuple[bool, bool] = (True, True)
    mode: int = DOUBLE_SUPPORT
    candidate: int = DOUBLE_SUPPORT
    candidate_since: float = 0.0
    p_last: Optional[np.ndarray] = None
    t_last: float = -math.inf
    speed: np.ndarray = field(default_factory=lambda: np.zeros(2))


def mode_of(in_contact: tuple[bool, bool], previous: int) -> int:
    """Support mode shown by the feet; no foot down keeps `previous`."""
    left, right = in_contact
    if left and right:
        return DOUBLE_SUPPORT
    if left:
        return LEFT_SUPPORT
    if right:
        return RIGHT_SUPPORT
    return previous


def update_contact(state: ContactState, cfg: ContactConfig, t: float,
                   p_feet: np.ndarray, lift: np.ndarray,
                   source_contacts: Optional[np.ndarray]) -> ContactState:
    """One detector step at frame time t [s]. p_feet: (2, 3) stand-ins [m];
    lift: (2,) foot heights above the lower foot [m]; source_contacts: (4,)
    flags (FOOT_CONTACT_NAMES order) or None."""
    speed = state.speed
    if state.p_last is not None and t > state.t_last:
        speed = _row_norms(p_feet - state.p_last) / (t - state.t_last)
    if source_contacts is not None and cfg.use_source_contacts:
        f = np.asarray(source_contacts, dtype=bool)
        contact = (bool(f[0] or f[1]), bool(f[2] or f[3]))
    else:
        contact = tuple(
            (h <= cfg.lift_height_m) if was else
            (h < cfg.touch_height_m and v < cfg.touch_speed_m_s)
            for was, h, v in zip(state.in_contact, lift, speed))
    cand = mode_of(contact, state.candidate)
    since = state.candidate_since
    if cand != state.candidate or t < since:
        since = t
    mode = state.mode
    if cand != mode and t - since >= cfg.min_dwell_s:
        mode = cand
    return ContactState(in_contact=contact, mode=mode, candidate=cand,
                        candidate_since=since, p_last=np.array(p_feet, dtype=float),
                        t_last=t, speed=np.asarray(speed, dtype=float))


# ---------------------------------------------------------------------------
# The retargeter
# ---------------------------------------------------------------------------
@dataclass(frozen=True)
class RetargetingOutput:
    """One set of references.

    q_desired: (32,) [rad]. p_WCoM_desired: (2,) [m]. base_ref: (4,) root_link
    height [m], roll, pitch, yaw [rad] in world. contact_mode: 0 double,
    1 left, 2 right. human_q: (66,) the human's MVN angles [rad].
    o, o_orthogonal: eq. (4) (clamped) and eq. (6) offsets (diagnostics).
    base_rpy_delta: (3,) the clamped pelvis rotation since the start, roll,
    pitch, yaw about the heading axes [rad].
    """

    q_desired: np.ndarray
    p_WCoM_desired: np.ndarray
    base_ref: np.ndarray
    contact_mode: int
    human_q: np.ndarray
    o: float = 0.5
    o_orthogonal: float = 0.5
    base_rpy_delta: np.ndarray = field(default_factory=lambda: np.zeros(3))
    q_desired_rate: np.ndarray = field(default_factory=lambda: np.zeros(32))  # [rad/s]


@dataclass(frozen=True)
class RetargetingState:
    """Everything the retargeter remembers between frames (immutable).

    start: the human start (None until the first good frame in live mode).
    clamp_counts: (32,) frames in which each joint was clamped.
    frames_mapped / frames_rejected: counters. last_problem: why the last
    rejected frame was rejected. last_key: (t, index) of the last processed
    frame (a frame seen again is not processed twice).
    rejections: (len(REJECTION_REASONS),) rejected frames per reason.
    last_good: the last mapped frame (the step checks' reference), with
      good_now: the mapper's time [s] when it was mapped.
    candidate: a live start waiting for the next sample to confirm it.
    rejected_since_good: frames rejected since the last mapped one.
    frame_interval_s: estimate of the source's sample interval [s].
    """

    start: Optional[HumanStart]
    output: RetargetingOutput
    contact: ContactState
    clamp_counts: np.ndarray
    frames_mapped: int = 0
    frames_rejected: int = 0
    last_problem: str = ""
    last_key: Optional[tuple] = None
    rejections: np.ndarray = field(
        default_factory=lambda: np.zeros(len(REJECTION_REASONS), dtype=np.int64))
    last_good: Optional[HumanFrame] = None
    good_now: float = math.nan
    candidate: Optional[HumanFrame] = None
    rejected_since_good: int = 0
    frame_interval_s: float = math.nan

    def rejections_by_reason(self) -> dict[str, int]:
        """{reason: count} of the reasons that occurred."""
        return {r: int(n) for r, n in zip(REJECTION_REASONS, self.rejections) if n}

    def __deepcopy__(self, memo) -> "RetargetingState":
        """Immutable (never changed in place): Drake deep-copies abstract
        state on every unrestricted update, so a copy may share this one."""
        return self


class Retargeter:
    """The pure retargeting step: `step(state, frame) -> state`.

    robot: RobotTargets; config: RetargetingConfig; joint_map: a compiled
    JointMap (default: config.joint_map or models/joint_map.yaml);
    human_start: the start when known in advance, for a recording
    `HumanStart.from_motion(motion, config.human_start)`; None (live) starts
    from the first good frame received.
    """

    def __init__(self, robot: RobotTargets, config: Optional[RetargetingConfig] = None,
                 joint_map: Optional[JointMap] = None,
                 human_start: Optional[HumanStart] = None) -> None:
        self.config = cfg = config or RetargetingConfig()
        cfg.validate()
        self.robot = robot
        self.joint_map = joint_map or load_joint_map(cfg.joint_map or None)
        self.human_start = human_start
        groups = joint_groups()
        active = np.zeros(len(JOINT_NAMES), dtype=bool)
        for g in cfg.groups:
            active[[JOINT_NAMES.index(n) for n in groups[g]]] = True
        self.retargeted = active & self.joint_map.mapped
        self._A = self.joint_map.A * self.retargeted[:, None]
        if np.any(robot.q_start < robot.q_lower - 1e-9) or np.any(robot.q_start > robot.q_upper + 1e-9):
            raise ValueError("robot start posture is outside the commanded range")
        # robot feet line and its safe polygon
        self.p_WL_R, self.p_WR_R = robot.p_WSoles[0, :2], robot.p_WSoles[1, :2]
        self.n_R = forward_normal(self.p_WL_R, self.p_WR_R)
        self.safe_polygon = polygon.shrink(robot.support, cfg.com.robot_margin_m)
        self._safe_centroid = polygon.centroid(self.safe_polygon)
        # robot heading: root_link's x axis points backward
        self.R_WG0 = heading_rotation(robot.R_WB_start, np.array([-1.0, 0.0, 0.0]))
        self.yaw_B0 = float(rpy_from_matrix(robot.R_WB_start)[2])
        b = cfg.base
        self._rpy_limit = np.radians([b.max_roll_deg, b.max_pitch_deg, b.max_yaw_deg])
        self._rpy_lower = -self._rpy_limit

    # -- initial state and outputs --------------------------------------
    def initial_output(self) -> RetargetingOutput:
        r = self.robot
        rpy = rpy_from_matrix(r.R_WB_start)
        o0 = com_offset(r.p_WCoM_start, self.p_WL_R, self.p_WR_R)
        p0 = polygon.project(self.safe_polygon, r.p_WCoM_start[:2])
        return RetargetingOutput(
            q_desired=r.q_start.copy(), p_WCoM_desired=p0,
            base_ref=np.array([r.p_WB_start[2], *rpy]), contact_mode=DOUBLE_SUPPORT,
            human_q=np.zeros(NUM_HUMAN_Q), o=float(o0))

    def initial_state(self) -> RetargetingState:
        return RetargetingState(start=self.human_start, output=self.initial_output(),
                                contact=ContactState(),
                                clamp_counts=np.zeros(len(JOINT_NAMES), dtype=np.int64))

    def alpha(self, start: HumanStart) -> float:
        """Eq. (10): robot base height / human N-pose pelvis height."""
        return self.robot.base_height / start.pelvis_height

    def human_com_range(self, start: HumanStart) -> tuple[float, float]:
        """(back, forward) [m] of the human CoM relative to its feet line."""
        c = self.config.com
        s = start.pelvis_height / c.human_reference_pelvis_height_m if c.scale_human_range else 1.0
        return s * c.human_heel_back_m + start.foot_ahead_m, s * c.human_toe_front_m - start.foot_ahead_m

    # -- the step --------------------------------------------------------
    def step(self, state: RetargetingState, frame, now: Optional[float] = None
             ) -> RetargetingState:
        """Map one frame; a repeated frame is ignored, a bad one rejected
        (frames_rejected + 1, its reason counted, outputs held). now: the
        caller's clock [s] (the mapper's simulation time), used when the
        frames' time stamps do not advance. Never raises on data."""
        if frame is None:
            return state
        key = _frame_key(frame)
        if key is not None and key == state.last_key:
            return state
        seen = dict(last_key=key)
        checks = self.config.checks
        reason, problem = sample_problem(frame, self.config.max_position_m, checks)
        reference = state.last_good if state.last_good is not None else state.candidate
        if not reason and reference is not None:
            ref_now = state.good_now if state.last_good is not None else math.nan
            dt = sample_interval(float(frame.t), float(reference.t), now, ref_now, checks)
            reason, problem = step_problem(frame.joint_angles, frame.p_WS,
                                           reference.joint_angles, reference.p_WS, dt, checks)
            if reason and state.last_good is None:  # the candidate was the odd one
                return self._reject(fast_replace(state, candidate=frame, **seen),
                                    "start_unconfirmed", f"live start not confirmed: {problem}")
        start = state.start
        if not reason and start is None:
            if checks.confirm_start and state.candidate is None:
                return fast_replace(state, candidate=frame, **seen)
            try:
                start = HumanStart.from_frame(state.candidate or frame,
                                              source="first received frame")
            except ValueError as e:
                reason, problem = "bad_start", str(e)
        if not reason:
            try:
                with np.errstate(over="raise", invalid="raise", divide="raise", under="ignore"):
                    out, clamped, contact = self._map(start, state, frame)
                if not _finite_output(out):
                    reason, problem = "mapping_failed", "non-finite result"
            except (ValueError, ArithmeticError, np.linalg.LinAlgError) as e:
                reason, problem = "mapping_failed", f"mapping failed: {e}"
        if reason:
            return self._reject(fast_replace(state, **seen), reason, problem)
        interval = state.frame_interval_s
        if state.last_good is not None:
            dt = float(frame.t) - float(state.last_good.t)
            di = _index_step(frame, state.last_good)
            if di > 0 and 0.0 < dt <= self.config.rate_max_gap_s:  # per sample, no gaps
                dt = dt / di
                interval = dt if not math.isfinite(interval) else 0.95 * interval + 0.05 * dt
        return fast_replace(
            state, start=start, output=out, contact=contact,
            clamp_counts=state.clamp_counts + clamped, frames_mapped=state.frames_mapped + 1,
            last_good=frame, good_now=math.nan if now is None else float(now), candidate=None,
            rejected_since_good=0, frame_interval_s=interval, **seen)

    @staticmethod
    def _reject(state: RetargetingState, reason: str, problem: str) -> RetargetingState:
        counts = state.rejections.copy()
        counts[REJECTION_INDEX[reason]] += 1
        return fast_replace(state, frames_rejected=state.frames_rejected + 1,
                            last_problem=f"{reason}: {problem}", rejections=counts,
                            rejected_since_good=state.rejected_since_good + 1)

    def _map(self, start: HumanStart, state: RetargetingState, frame: HumanFrame):
        cfg, r = self.config, self.robot
        ja = np.asarray(frame.joint_angles, dtype=float)
        p_WS = np.asarray(frame.p_WS, dtype=float)
        # eq. (2)-(3), clamped
        dq_H = wrap_angle(ja - start.joint_angles).reshape(-1)
        q = r.q_start + self._A @ dq_H
        q_c = q.clip(r.q_lower, r.q_upper)
        clamped = (q_c != q).astype(np.int64)
        # eq. (4)-(7)
        feet = foot_points(p_WS)
        c = cfg.com
        o, delta_H = _com_on_feet_line(frame.p_WCoM, feet[0], feet[1])  # eq. (4), (6)
        o_c = min(max(o, c.offset_range[0]), c.offset_range[1])
        p_line = point_on_feet_line(o_c, self.p_WL_R, self.p_WR_R)
        if polygon.signed_distance(self.safe_polygon, p_line) < 0:
            # onto the polygon, then 1 um inside: on the boundary itself an
            # edge a few urad off parallel to n would bound the extent at t = 0
            p_line = polygon.project(self.safe_polygon, p_line)
            inward = self._safe_centroid - p_line
            p_line = p_line + 1e-6 * inward / max(math.sqrt(inward.dot(inward)), 1e-12)
        t_lo, t_hi = line_extent_in_polygon(self.safe_polygon, p_line, self.n_R)
        back_H, forw_H = self.human_com_range(start)
        if c.orthogonal_reference == "start":
            d_R0 = min(max(float((r.p_WCoM_start[:2] - p_line) @ self.n_R), t_lo), t_hi)
            o2, delta_R = map_orthogonal_displacement_from_start(
                delta_H, start.com_delta_m, back_H, forw_H, d_R0, -t_lo, t_hi)
        else:
            o2, delta_R = map_orthogonal_displacement(delta_H, back_H, forw_H, -t_lo, t_hi)
        p_com = p_line + delta_R * self.n_R
        if polygon.signed_distance(self.safe_polygon, p_com) < 0:  # rounding only
            p_com = polygon.project(self.safe_polygon, p_com)
        # eq. (8)-(11): height
        b = cfg.base
        dz = self.alpha(start) * (p_WS[_PELVIS, 2] - start.pelvis_z)
        dz = min(max(dz, b.height_range_m[0]), b.height_range_m[1])
        # orientation: pelvis rotation since the start in the heading frame
        qp = np.asarray(frame.quat_WS, dtype=float)[_PELVIS]
        R_WP = quat_to_matrix(qp / math.sqrt(qp.dot(qp)))  # np.linalg.norm's formula
        R_WH0 = start.R_WH0
        R_delta = R_WH0.T @ R_WP @ start.R_WPelvis.T @ R_WH0
        rpy = rpy_from_matrix(R_delta).clip(self._rpy_lower, self._rpy_limit)
        R_WB = self.R_WG0 @ rpy_to_matrix(rpy) @ self.R_WG0.T @ r.R_WB_start
        roll, pitch, yaw = rpy_from_matrix(R_WB).tolist()
        yaw = self.yaw_B0 + _wrap_angle_float(yaw - self.yaw_B0)
        base_ref = np.array([r.p_WB_start[2] + dz, roll, pitch, yaw])
        # contact mode
        lift = (foot_heights(p_WS) - start.foot_z)
        lift = lift - lift.min()
        contact = update_contact(state.contact, cfg.contact, float(frame.t), feet, lift,
                                 frame.foot_contacts)
        # q_desired_rate: the finite difference since the last mapped frame
        # over the frames' time stamps (zero on the first frame and after a
        # gap; kept when the time stamps restart, e.g. the sender did). A
        # stream's time codes have 1 ms resolution (4 or 5 ms apart at 240 Hz):
        # when they agree with it, the sample-counter step times the estimated
        # sample interval is used instead (no +-12 % rate jitter).
        rate = np.zeros(q_c.shape)
        prev = state.last_good
        dt = None if prev is None else float(frame.t) - float(prev.t)
        if state.frames_mapped > 0 and dt is not None:
            di = _index_step(frame, prev)
            T = state.frame_interval_s
            if di > 0 and math.isfinite(T) and abs(dt - di * T) <= _TIME_CODE_RESOLUTION_S:
                dt = di * T
            if 0.0 < dt <= cfg.rate_max_gap_s:
                rate = (q_c - state.output.q_desired) / dt
            elif dt <= 0.0:
                rate = state.output.q_desired_rate
        out = RetargetingOutput(
            q_desired=q_c, p_WCoM_desired=np.asarray(p_com, dtype=float), base_ref=base_ref,
            contact_mode=int(contact.mode), human_q=ja.reshape(-1).copy(), o=float(o_c),
            o_orthogonal=float(o2), base_rpy_delta=rpy, q_desired_rate=rate)
        return out, clamped, contact


# ---------------------------------------------------------------------------
# Interrupted input: hold, coast to rest, blend back in
# ---------------------------------------------------------------------------
def smootherstep(s: float) -> float:
    """Quintic 0 -> 1 on [0, 1] (zero slope and curvature at both ends)."""
    s = min(max(s, 0.0), 1.0)
    return s * s * s * (s * (6.0 * s - 15.0) + 10.0)


def smootherstep_slope(s: float) -> float:
    """d smootherstep / ds."""
    if not 0.0 < s < 1.0:
        return 0.0
    return 30.0 * s * s * (1.0 - s) * (1.0 - s)


def coast(tau: float, decay_s: float) -> tuple[float, float]:
    """(distance per unit initial speed [s], speed gain [-]) after tau [s] of
    a coast whose speed ramps 1 -> 0 as 1 - smootherstep(tau / decay_s)
    (decay_s = inf: constant speed)."""
    if tau <= 0.0:
        return 0.0, 1.0
    if math.isinf(decay_s):
        return tau, 1.0
    if decay_s <= 0.0:
        return 0.0, 0.0
    s = min(tau / decay_s, 1.0)
    integral_S = s ** 6 - 3.0 * s ** 5 + 2.5 * s ** 4  # int_0^s smootherstep
    return decay_s * (s - integral_S), 1.0 - smootherstep(s)


TRACK, HOLD, BLEND, WAIT = 0, 1, 2, 3  # ReferenceSmoother modes
SMOOTHER_MODE_NAMES = ("track", "hold", "blend", "wait")


@dataclass(frozen=True)
class CommandedReferences:
    """What the mapper sends on: q_desired (32,) [rad], q_desired_rate (32,)
    [rad/s], p_WCoM_desired (2,) [m], base_ref (4,) [m, rad]."""

    q_desired: np.ndarray
    q_desired_rate: np.ndarray
    p_WCoM_desired: np.ndarray
    base_ref: np.ndarray

    @staticmethod
    def of(out: RetargetingOutput) -> "CommandedReferences":
        return CommandedReferences(out.q_desired, out.q_desired_rate, out.p_WCoM_desired,
                                   out.base_ref)


@dataclass(frozen=True)
class SmootherState:
    """ReferenceSmoother memory (immutable).

    refs: the references sent at the last tick. mode: TRACK, HOLD, BLEND or
    WAIT (no good sample yet). The held trajectory (HOLD, and the start of a
    BLEND): q_desired = q0 + v0 * coast(t - t_coast, decay_s) (clamped to
    the range), CoM com0 and base base0. t_blend, blend_s, progress: start
    [s], nominal length [s] and progress (0 -> 1) of the blend.
    weight: the held trajectory's weight in the last output (1 holding,
    1 -> 0 blending, 0 tracking).
    """

    refs: CommandedReferences
    mode: int = WAIT
    q0: Optional[np.ndarray] = None
    v0: Optional[np.ndarray] = None
    com0: Optional[np.ndarray] = None
    base0: Optional[np.ndarray] = None
    t_coast: float = 0.0
    decay_s: float = 0.0
    t_blend: float = 0.0
    blend_s: float = 0.0
    progress: float = 0.0  # of the blend, 0 -> 1 (at 1 / blend_s per second, or slower)
    t_refs: float = 0.0  # the time refs stand for (tracking: the target's mapping time)
    clock_ratio: float = 1.0  # stream seconds per tick second (live, see ReferenceSmoother)
    clock_estimate: float = 1.0
    clock_ref: Optional[tuple] = None  # (tick time, frame time) of the estimate's start
    clock_updates: int = 0
    holds: int = 0
    blends: int = 0
    weight: float = 1.0

    def __deepcopy__(self, memo) -> "SmootherState":
        return self  # immutable (see RetargetingState)


class ReferenceSmoother:
    """The references the mapper sends, made smooth across interrupted input
    (see the module docstring): `tick(state, now, target, since_good_s,
    hold_after_s, resumed)` once per mapper tick.

    - Tracking: q_desired moves on from the latest target at its rate
      until the next sample (first-order hold: no staircase between
      samples, none when samples arrive irregularly).
    - Interrupted (no good sample for hold_after_s): HOLD. q_desired coasts
      from the last references, its rate ramping to zero over decay_s [s];
      CoM and base hold.
    - Good samples again: BLEND from that held trajectory to the live
      references over blend_s [s] with the quintic weight w = 1 -
      smootherstep(tau / blend_s): out = w h + (1 - w) x and its rate
      w h' + (1 - w) x' + w' (h - x), continuous in position and velocity.
    - A good sample after rejected ones (no interruption): BLEND from the
      last references extrapolated at their rate, over blend_s *
      sqrt(offset / step_rad) (offset: the largest joint offset to the live
      references; a full one-sample jump step_rad blends over blend_s, a
      smaller one faster with the same peak acceleration), so that an
      accepted step never jumps and a dropped sample costs no lag.

    - clock_compensation (live): the target's rate is per second of the
      stream's time codes; when the simulation runs slower than real time
      the operator moves faster in simulated time. The ratio of stream time
      to tick time is measured over >= CLOCK_BASELINE_S between good samples
      and the rate (and its first-order hold) scaled by it, the ratio
      slewing by at most CLOCK_SLEW per tick (1 at real time; replay: 1).

    - A blend progresses at 1 / blend_s, or slower while its own rate on
      the offset (at most 1.875 x progress rate x offset) would need more
      than BLEND_SPEED_FRACTION of a joint's speed limit v_limit beside the
      target's rate; a hold coasts from a rate within v_limit: the robot is
      never asked to move faster than it can (it would lag, then stop with
      a jolt).

    q_lower, q_upper: (32,) commanded range [rad]; step_rad: the one-sample
    joint jump bound [rad] (SampleChecks.max_joint_step_deg); v_limit: (32,)
    joint speed limits [rad/s] or None.
    """

    CLOCK_BASELINE_S = 0.25
    CLOCK_SLEW = 0.005
    BLEND_SPEED_FRACTION = 0.9

    def __init__(self, q_lower: np.ndarray, q_upper: np.ndarray, decay_s: float,
                 blend_s: float, step_rad: float = math.radians(30.0),
                 clock_compensation: bool = False,
                 v_limit: Optional[np.ndarray] = None) -> None:
        self.q_lower, self.q_upper = np.asarray(q_lower), np.asarray(q_upper)
        self.decay_s, self.blend_s = float(decay_s), float(blend_s)
        self.step_rad = float(step_rad)
        self.clock_compensation = bool(clock_compensation)
        self.v_limit = None if v_limit is None else np.asarray(v_limit, dtype=float)

    def _progress_rate(self, nominal_s: float, offset: np.ndarray,
                       target_rate: np.ndarray) -> float:
        """d(blend progress)/dt [1/s]: 1 / nominal_s, or slower so that the
        blend's own rate on the offset (32,) [rad] between the held and the
        live references (at most 1.875 x progress rate x offset) stays
        within what the target moving at target_rate (32,) [rad/s] leaves of
        BLEND_SPEED_FRACTION of the speed limits (at least a quarter)."""
        rate = 1.0 / nominal_s
        if self.v_limit is None:
            return rate
        room = np.maximum(self.BLEND_SPEED_FRACTION * self.v_limit - np.abs(target_rate),
                          0.25 * self.v_limit)
        e = np.abs(offset)
        moving = e > 1e-12
        if moving.any():
            rate = min(rate, float(np.min(room[moving] / (1.875 * e[moving]))))
        return rate

    def _clock(self, st: SmootherState, now: float, t_target: float,
               frame_t: float) -> SmootherState:
        """Update the stream-to-tick clock ratio (when a good sample was
        mapped this tick) and slew the ratio used towards the estimate."""
        est, ref, n = st.clock_estimate, st.clock_ref, st.clock_updates
        if t_target == now and math.isfinite(frame_t):
            if ref is None or frame_t < ref[1] or now < ref[0]:  # start, restarted time base
                ref = (now, frame_t)
            elif now - ref[0] >= self.CLOCK_BASELINE_S:
                r = (frame_t - ref[1]) / (now - ref[0])
                if 0.1 <= r <= 10.0:
                    est = r if n == 0 else 0.7 * est + 0.3 * r
                    n += 1
                ref = (now, frame_t)
        ratio = st.clock_ratio + min(max(est - st.clock_ratio, -self.CLOCK_SLEW),
                                     self.CLOCK_SLEW)
        return fast_replace(st, clock_ratio=ratio, clock_estimate=est, clock_ref=ref,
                            clock_updates=n)

    def initial_state(self, out: RetargetingOutput) -> SmootherState:
        return SmootherState(CommandedReferences.of(out))

    def _held(self, st: SmootherState, now: float) -> CommandedReferences:
        d, g = coast(now - st.t_coast, st.decay_s)
        q = st.q0 + d * st.v0
        qc = q.clip(self.q_lower, self.q_upper)
        v = np.where(qc == q, g * st.v0, 0.0)
        return CommandedReferences(qc, v, st.com0, st.base0)

    def _hold_from(self, st: SmootherState, refs: CommandedReferences, now: float,
                   **changes) -> SmootherState:
        v0 = refs.q_desired_rate
        if self.v_limit is not None:
            v0 = np.clip(v0, -self.v_limit, self.v_limit)
        return fast_replace(st, q0=refs.q_desired, v0=v0,
                            com0=refs.p_WCoM_desired, base0=refs.base_ref,
                            t_coast=now, **changes)

    def _moving(self, st: SmootherState, target: RetargetingOutput, t_target: float,
                now: float) -> CommandedReferences:
        """The target moved on at its rate (in tick time: times the clock
        ratio) since it was mapped (first-order hold; the tick never sees
        more than hold_after_s of it)."""
        v = target.q_desired_rate * st.clock_ratio
        q = target.q_desired + v * max(0.0, now - t_target)
        qc = q.clip(self.q_lower, self.q_upper)
        return CommandedReferences(qc, np.where(qc == q, v, 0.0), target.p_WCoM_desired,
                                   target.base_ref)

    def tick(self, st: SmootherState, now: float, target: RetargetingOutput,
             t_target: float, hold_after_s: float, resumed: bool,
             blend_first: bool = False, frame_t: float = math.nan) -> SmootherState:
        """One tick at time now [s]. target: the retargeter's latest output,
        mapped at t_target [s] (-inf: no good sample yet) from a sample time
        stamped frame_t [s]; resumed: a good sample came after rejected ones
        this tick; blend_first: the first good sample blends in from the
        initial references (a live start, the operator may be moving)
        instead of being taken at once."""
        if self.clock_compensation:
            st = self._clock(st, now, t_target, frame_t)
        interrupted = now - t_target > hold_after_s
        mode = st.mode
        if mode == WAIT:
            if interrupted:
                return st
            if blend_first:
                st = self._hold_from(st, st.refs, now, mode=HOLD, decay_s=self.decay_s)
                mode = HOLD
            else:
                return fast_replace(st, refs=self._moving(st, target, t_target, now),
                                    mode=TRACK, weight=0.0, t_refs=now)
        if interrupted:
            if mode != HOLD:  # from the references sent last, moving on from then
                st = self._hold_from(st, st.refs, min(st.t_refs, now), mode=HOLD,
                                     holds=st.holds + 1, decay_s=self.decay_s)
            return fast_replace(st, refs=self._held(st, now), weight=1.0, t_refs=now)
        if mode == HOLD:  # good samples again: blend from the held trajectory
            st = fast_replace(st, mode=BLEND, t_blend=now, blends=st.blends + 1,
                              blend_s=self.blend_s, progress=0.0)
        elif resumed:  # after rejected samples: from the last references, extrapolated
            st = self._hold_from(st, st.refs, st.t_refs, mode=BLEND, t_blend=now,
                                 decay_s=math.inf, blends=st.blends + 1, progress=0.0)
            e = float(np.max(np.abs(self._moving(st, target, t_target, now).q_desired
                                    - self._held(st, now).q_desired)))
            st = fast_replace(st, blend_s=self.blend_s * math.sqrt(min(1.0, e / self.step_rad)))
        if st.mode == BLEND and st.blend_s > 0.0:
            h = self._held(st, now)
            x = self._moving(st, target, t_target, now)
            rate = self._progress_rate(st.blend_s, h.q_desired - x.q_desired, x.q_desired_rate)
            s = st.progress + (rate * (now - st.t_refs) if now > st.t_blend else 0.0)
            if s < 1.0:
                w = 1.0 - smootherstep(s)
                dw = -smootherstep_slope(s) * rate
                q = w * h.q_desired + (1.0 - w) * x.q_desired
                v = (w * h.q_desired_rate + (1.0 - w) * x.q_desired_rate
                     + dw * (h.q_desired - x.q_desired))
                refs = CommandedReferences(
                    q.clip(self.q_lower, self.q_upper), v,
                    w * h.p_WCoM_desired + (1.0 - w) * x.p_WCoM_desired,
                    w * h.base_ref + (1.0 - w) * x.base_ref)
                return fast_replace(st, refs=refs, weight=w, t_refs=now, progress=s)
        if st.mode == BLEND:
            st = fast_replace(st, mode=TRACK)
        return fast_replace(st, refs=self._moving(st, target, t_target, now), weight=0.0,
                            t_refs=now)


_TIME_CODE_RESOLUTION_S = 1.0e-3 + 1e-9  # MVN stream header time code: ms


def _index_step(frame: HumanFrame, prev: HumanFrame) -> int:
    """Sample-counter (index) step from prev to frame; <= 0 when unknown."""
    try:
        return int(frame.index) - int(prev.index)
    except (TypeError, ValueError, OverflowError):
        return 0


def _frame_key(frame) -> Optional[tuple]:
    """(time stamp, index) identifying a sample (repr so that NaN == NaN)."""
    try:
        return (repr(float(frame.t)), int(frame.index))
    except (AttributeError, TypeError, ValueError, OverflowError):
        return None


def _finite_output(out: RetargetingOutput) -> bool:
    return bool(np.isfinite(out.q_desired).all() and np.isfinite(out.p_WCoM_desired).all()
                and np.isfinite(out.base_ref).all() and np.isfinite(out.human_q).all())


def retarget_motion(retargeter: Retargeter, motion: HumanMotion) -> dict[str, np.ndarray]:
    """Run the retargeter over every frame of a motion (offline). Returns
    arrays over the frames: q_desired (N, 32), p_WCoM_desired (N, 2),
    base_ref (N, 4), contact_mode (N,), o (N,), o_orthogonal (N,),
    clamp_counts (32,), frames_rejected (scalar)."""
    state = retargeter.initial_state()
    rows: dict[str, list] = {k: [] for k in ("q_desired", "p_WCoM_desired", "base_ref",
                                               "contact_mode", "o", "o_orthogonal")}
    for i in range(motion.num_samples):
        state = retargeter.step(state, motion.frame(i))
        for k in rows:
            rows[k].append(getattr(state.output, k))
    out = {k: np.array(v) for k, v in rows.items()}
    out["clamp_counts"] = state.clamp_counts.copy()
    out["frames_rejected"] = np.array(state.frames_rejected)
    return out


__all__ = [
    "BaseConfig", "ComConfig", "ContactConfig", "ContactState", "HumanStart",
    "JointMap", "JointMapConfig", "JointMapEntry", "JointMapError", "JointSource",
    "RetargetingConfig", "RetargetingOutput", "RetargetingState", "Retargeter",
    "CommandedReferences", "ReferenceSmoother", "SampleChecks", "SmootherState",
    "REJECTION_REASONS", "SMOOTHER_MODE_NAMES", "coast", "sample_interval", "sample_problem",
    "smootherstep", "smootherstep_slope", "step_problem", "HOLD", "BLEND", "TRACK", "WAIT",
    "RobotTargets", "com_offset", "com_orthogonal_displacement", "foot_points",
    "forward_normal", "frame_problem", "line_extent_in_polygon", "load_joint_map",
    "load_retargeting_config", "map_orthogonal_displacement",
    "map_orthogonal_displacement_from_start", "point_on_feet_line",
    "retarget_motion", "update_contact", "wrap_angle",
    "DOUBLE_SUPPORT", "LEFT_SUPPORT", "RIGHT_SUPPORT", "CONTACT_MODE_NAMES",
]
