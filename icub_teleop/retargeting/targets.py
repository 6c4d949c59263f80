"""The two sides' start: what the map needs from the robot (`RobotTargets`)
and from the operator (`HumanStart`).

The robot's side is read once from its start posture: the commanded joint
range and q_start_R (eq. 2-3), root_link's start pose (eq. 8-11), the sole
centres and the support polygon (eq. 4-7), the start CoM. The operator's is
one frame of a recording (`HumanStart.from_motion`, RetargetingConfig's
human_start: the calibration frame or the first frame, below), or the
first good sample of a live stream (the retargeter makes it with
`from_frame`); it
fixes q_start_H (eq. 2), the pelvis start pose and height (eq. 8-11, alpha
of eq. 10 from the N-pose pelvis height), the ground and the feet (eq. 4-7,
contact). A frame that cannot be a start is a `MotionDataError`.

The references are deltas from the start (eq. 2-3, 8): at the start the
robot's start posture stands for the operator's pose, so the start must be
a pose the operator holds where the take begins. A recording's calibration
frame is that pose only when it agrees with the first frame
(`calibration_problem`: the same ground, the pelvis at the same place and
heading, every joint angle close); otherwise (an MVNX calibration is the
body model's reference layout, placed anywhere in the world, its joint
angles MVN's zeros) the first frame is the start (`start_frame`, human_start
"auto"), as for a window of a take (scenario motion.start_s; "calibration"
keeps the take's N-pose for a window cut out of it): the first joint, base and
feet references are then the robot's start posture's. What still differs
at the first sample (the CoM's place along the feet line, eq. 4-5, is not a
delta) blends in from the start posture (mapper.py): a replay starts
without a jump.
"""

import functools
import math
from dataclasses import dataclass
from typing import Optional

import numpy as np

from ..errors import ConfigError, MotionDataError
from ..geometry import polygon
from ..geometry.rotations import quat_to_matrix
from ..motion.model import SEGMENT_INDEX, HumanFrame, HumanMotion
from ..robot.start_posture import set_start_posture, sole_centre_S
from .base import heading_rotation
from .checks import frame_problem
from .com import com_orthogonal_displacement, foot_heights, foot_points, forward_normal
from .numeric import wrap_angle

__all__ = ["CALIBRATION_TOLERANCES", "HUMAN_START_MODES", "HumanStart", "RobotTargets",
           "calibration_problem", "start_frame"]

HUMAN_START_MODES = ("auto", "calibration", "first_frame")

# How far a calibration frame may be from a take's first frame and still be
# the operator's start pose there: ground [m], pelvis horizontal position
# [m], pelvis height above the ground [m], pelvis heading [deg], any joint
# angle [deg].
CALIBRATION_TOLERANCES = {"ground_m": 0.05, "pelvis_offset_m": 0.25, "pelvis_height_m": 0.10,
                          "heading_deg": 20.0, "joint_deg": 30.0}

_FOOT = (SEGMENT_INDEX["LeftFoot"], SEGMENT_INDEX["RightFoot"])
_PELVIS = SEGMENT_INDEX["Pelvis"]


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


def _heading_deg(quat_WPelvis: np.ndarray) -> float:
    R = quat_to_matrix(np.asarray(quat_WPelvis, dtype=float), normalize=True)
    return math.degrees(math.atan2(R[1, 0], R[0, 0]))


def calibration_problem(motion: HumanMotion) -> Optional[str]:
    """Why the motion's calibration frame is not the operator's pose where
    the take begins (None: it is, or there is none with joint angles): its
    ground, pelvis position, height or heading, or a joint angle, farther
    from the first frame's than CALIBRATION_TOLERANCES."""
    cal = motion.start_frame()
    if cal.index >= 0:  # no calibration with joint angles: the first frame already
        return None
    first = motion.frame(0)
    tol = CALIBRATION_TOLERANCES
    p_c, p_f = np.asarray(cal.p_WS, dtype=float), np.asarray(first.p_WS, dtype=float)
    g_c, g_f = float(np.min(foot_heights(p_c))), float(np.min(foot_heights(p_f)))
    checks = (
        ("ground", abs(g_c - g_f), tol["ground_m"], "m"),
        ("pelvis position", float(np.linalg.norm(p_c[_PELVIS, :2] - p_f[_PELVIS, :2])),
         tol["pelvis_offset_m"], "m"),
        ("pelvis height", abs((p_c[_PELVIS, 2] - g_c) - (p_f[_PELVIS, 2] - g_f)),
         tol["pelvis_height_m"], "m"),
        ("pelvis heading", abs(math.degrees(float(wrap_angle(math.radians(
            _heading_deg(cal.quat_WS[_PELVIS]) - _heading_deg(first.quat_WS[_PELVIS])))))),
         tol["heading_deg"], "deg"),
        ("joint angle", float(np.degrees(np.max(np.abs(wrap_angle(
            np.asarray(first.joint_angles) - np.asarray(cal.joint_angles)))))),
         tol["joint_deg"], "deg"),
    )
    for what, d, limit, unit in checks:
        if not d <= limit:
            return f"the calibration's {what} is {d:.3g} {unit} from the first frame's"
    return None


def start_frame(motion: HumanMotion, human_start: str = "auto") -> HumanFrame:
    """The frame a recording's start is made of: human_start "auto":
    motion.start_frame() (the calibration frame when it has joint angles)
    when calibration_problem finds none, else the first frame;
    "calibration": motion.start_frame() whatever the first frame is (the
    user vouches for it: e.g. a window of a take that starts mid-motion,
    from the take's N-pose); "first_frame": the first frame."""
    if human_start not in HUMAN_START_MODES:
        raise ConfigError(f"human_start must be one of {HUMAN_START_MODES}, "
                          f"got {human_start!r}")
    if human_start == "calibration" or (human_start == "auto"
                                        and calibration_problem(motion) is None):
        return motion.start_frame()
    return motion.frame(0)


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
        Raises MotionDataError if the frame is unusable (see frame_problem)."""
        problem = frame_problem(frame)
        if problem:
            raise MotionDataError(f"{source}: cannot start from this frame: {problem}")
        p = np.asarray(frame.p_WS, dtype=float)
        g = float(np.min(foot_heights(p))) if ground_z is None else float(ground_z)
        h = float(p[_PELVIS, 2] - g) if pelvis_height is None else float(pelvis_height)
        if not (math.isfinite(h) and h > 0.1):
            raise MotionDataError(f"{source}: pelvis height {h} m above the ground is implausible")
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
    def from_motion(motion: HumanMotion, human_start: str = "auto") -> "HumanStart":
        """The start of `start_frame(motion, human_start)`: human_start
        "auto": the calibration frame if it has joint angles and is the
        operator's pose at the first frame (calibration_problem), else the
        first frame; "calibration": the calibration frame when it has joint
        angles; "first_frame": motion.frame(0). Either way alpha uses
        motion.pelvis_height()."""
        frame = start_frame(motion, human_start)
        kind = "calibration" if frame.index < 0 else "first frame"
        if frame.index >= 0 and human_start == "auto" and motion.start_frame().index < 0:
            kind = f"first frame: {calibration_problem(motion)}"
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

