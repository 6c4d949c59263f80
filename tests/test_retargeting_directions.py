"""Anatomical direction tests of the joint map (models/joint_map.yaml).

One synthetic motion per mapped iCub joint (and per MVN component feeding it)
moves a single human joint angle; the retargeted robot must move the same way
in the world. Both sides are checked with forward kinematics: the human with
the synthetic Skeleton (MVN conventions of icub_teleop.geometry.rotations), the
robot with a MultibodyPlant holding the URDF iCub at its start posture.

Per case:
- the human point moves in the stated world direction (so the case's name
  is right about the MVN convention),
- exactly the stated iCub joints move,
- the robot point moves in the same world direction,
- the human segment and the robot link rotate about similar world axes.

The human's start is the N-pose as MVN reports it on real suits: all angles
zero except the elbows' axial angle, +90 deg (forearms pronated, palms facing
the thighs; every real take starts so, see
test_retargeting_real.py::test_real_npose_forearms_are_pronated). The robot's
start posture has its palms facing its thighs too.

test_every_sign_of_the_map_is_tested flips each sign of the map in turn and
requires at least one case to fail: a wrong sign cannot pass.

The legs are checked again from a half squat (each leg joint moved alone,
every leg sign flipped in turn), both legs together (mirror-symmetric and
antisymmetric motions), and on real takes, where the robot's hips follow
the operator's sideways tilt (the part of the legs' motion the CoM and base
tasks reproduce over fixed feet).
"""

from __future__ import annotations

import dataclasses
import warnings
from dataclasses import dataclass

import numpy as np
import pytest
from pydrake.multibody.plant import MultibodyPlant

from icub_teleop.app.kinematic import KinematicSetup, retarget_kinematic, with_periods
from icub_teleop.app.scenario import load_scenario, load_scenario_motion
from icub_teleop.geometry.rotations import quat_to_matrix
from icub_teleop.motion.model import (
    JOINT_INDEX,
    NUM_JOINTS,
    SEGMENT_INDEX,
    CalibrationFrame,
    HumanMotion,
)
from icub_teleop.motion.synthetic import Skeleton
from icub_teleop.retargeting import (
    AXES,
    HumanStart,
    JointMap,
    JointMapConfig,
    Retargeter,
    RetargetingConfig,
    RobotTargets,
    load_joint_map,
)
from icub_teleop.robot.icub import JOINT_NAMES, AddIcub, IcubModel, load_robot_config
from icub_teleop.robot.start_posture import load_start_posture

SKEL = Skeleton(1.75)
NPOSE_ANGLES = np.zeros((NUM_JOINTS, 3))
for _side in ("Left", "Right"):
    NPOSE_ANGLES[JOINT_INDEX[f"j{_side}Elbow"], 1] = np.radians(90.0)


@dataclass(frozen=True)
class Case:
    """A single-joint human motion and the world direction it must produce.

    joint.axis moved by deg from the N-pose; the point is the human segment
    (robot frame) origin plus an offset given in world at the start [m],
    carried by the body; expect: ((world axis, sign), ...) of its motion;
    robot_joints: the iCub joints that must move (and only they).
    """

    name: str
    joint: str
    axis: str
    deg: float
    human_segment: str
    human_offset: tuple
    robot_frame: str
    robot_offset: tuple
    expect: tuple
    robot_joints: tuple

    def __str__(self) -> str:
        return self.name


def _cases() -> list[Case]:
    cs: list[Case] = []
    spine = ("jL4L3", "jL1T12", "jT9T8")
    for j in spine:
        cs.append(Case(f"trunk bent forward at {j}: the upper chest goes forward",
                       j, "z", 15, "T8", (0, 0, 0.3), "chest", (0, 0, 0.2),
                       (("x", +1),), ("torso_pitch",)))
        cs.append(Case(f"trunk bent left at {j}: the upper chest goes left",
                       j, "x", -15, "T8", (0, 0, 0.3), "chest", (0, 0, 0.2),
                       (("y", +1),), ("torso_roll",)))
    for j in ("jL5S1",) + spine:
        cs.append(Case(f"trunk twisted left at {j}: a point in front of the chest goes left",
                       j, "y", 20, "T8", (0.2, 0, 0.1), "chest", (0.15, 0, 0.1),
                       (("y", +1),), ("torso_yaw",)))
    cs += [
        Case("neck turned left: a point in front of the face goes left",
             "jC1Head", "y", 30, "Head", (0.15, 0, 0.05), "head", (0.1, 0, 0.05),
             (("y", +1),), ("neck_yaw",)),
        Case("neck bent forward: the top of the head goes forward",
             "jC1Head", "z", 20, "Head", (0, 0, 0.2), "head", (0, 0, 0.12),
             (("x", +1),), ("neck_pitch",)),
        Case("head tilted left: the top of the head goes left",
             "jC1Head", "x", -15, "Head", (0, 0, 0.2), "head", (0, 0, 0.12),
             (("y", +1),), ("neck_roll",)),
    ]
    for side, s, lat in (("Right", "r", -1), ("Left", "l", +1)):
        hand, robot_hand = f"{side}Hand", f"{s}_hand"
        med = -lat
        cs += [
            Case(f"{side.lower()} shoulder flexion: the hand goes forward and up",
                 f"j{side}Shoulder", "z", 40, hand, (0, 0, 0), robot_hand, (0, 0, 0),
                 (("x", +1), ("z", +1)), (f"{s}_shoulder_pitch",)),
            Case(f"{side.lower()} shoulder abduction: the hand goes out and up",
                 f"j{side}Shoulder", "x", 30, hand, (0, 0, 0), robot_hand, (0, 0, 0),
                 (("y", lat), ("z", +1)), (f"{s}_shoulder_roll",)),
            Case(f"{side.lower()} shoulder internal rotation: a point in front of the"
                 " wrist goes medially",
                 f"j{side}Shoulder", "y", 30, hand, (0.1, 0, 0), robot_hand, (0.1, 0, 0),
                 (("y", med),), (f"{s}_shoulder_yaw",)),
            Case(f"{side.lower()} elbow flexion: the hand goes forward and up",
                 f"j{side}Elbow", "z", 40, hand, (0, 0, 0), robot_hand, (0, 0, 0),
                 (("x", +1), ("z", +1)), (f"{s}_elbow",)),
            Case(f"{side.lower()} forearm pronation (MVN elbow y): the palm turns backward",
                 f"j{side}Elbow", "y", 30, hand, (0, 0.08 * med, -0.05), robot_hand,
                 (0, 0.06 * med, -0.05), (("x", -1),), (f"{s}_wrist_prosup",)),
            Case(f"{side.lower()} forearm pronation (MVN wrist y): the palm turns backward",
                 f"j{side}Wrist", "y", 30, hand, (0, 0.08 * med, -0.05), robot_hand,
                 (0, 0.06 * med, -0.05), (("x", -1),), (f"{s}_wrist_prosup",)),
            Case(f"{side.lower()} wrist flexion: the fingers go towards the palm (medially)",
                 f"j{side}Wrist", "z", 8, hand, (0, 0, -0.1), robot_hand, (0, 0, -0.08),
                 (("y", med),), (f"{s}_wrist_pitch",)),
            Case(f"{side.lower()} wrist extension: the fingers go away from the palm",
                 f"j{side}Wrist", "z", -30, hand, (0, 0, -0.1), robot_hand, (0, 0, -0.08),
                 (("y", lat),), (f"{s}_wrist_pitch",)),
            Case(f"{side.lower()} wrist radial deviation (MVN x): the fingers go forward",
                 f"j{side}Wrist", "x", 15, hand, (0, 0, -0.1), robot_hand, (0, 0, -0.08),
                 (("x", +1),), (f"{s}_wrist_yaw",)),
        ]
    for side, s, lat in (("Right", "r", -1), ("Left", "l", +1)):
        foot, sole = f"{side}Foot", f"{s}_sole"
        med = -lat
        cs += [
            Case(f"{side.lower()} hip flexion: the foot goes forward",
                 f"j{side}Hip", "z", 30, foot, (0, 0, 0), sole, (0, 0, 0),
                 (("x", +1),), (f"{s}_hip_pitch",)),
            Case(f"{side.lower()} knee flexion: the foot goes backward",
                 f"j{side}Knee", "z", 30, foot, (0, 0, 0), sole, (0, 0, 0),
                 (("x", -1),), (f"{s}_knee",)),
            Case(f"{side.lower()} hip abduction: the foot goes out",
                 f"j{side}Hip", "x", 20, foot, (0, 0, 0), sole, (0, 0, 0),
                 (("y", lat),), (f"{s}_hip_roll",)),
            Case(f"{side.lower()} hip internal rotation: the toes turn in",
                 f"j{side}Hip", "y", 20, foot, (0.15, 0, 0), sole, (0.11, 0, 0),
                 (("y", med),), (f"{s}_hip_yaw",)),
            Case(f"{side.lower()} ankle dorsiflexion: the toes go up",
                 f"j{side}Ankle", "z", 10, foot, (0.15, 0, 0), sole, (0.11, 0, 0),
                 (("z", +1),), (f"{s}_ankle_pitch",)),
            Case(f"{side.lower()} ankle eversion (MVN x): the outer edge of the foot goes up",
                 f"j{side}Ankle", "x", 10, foot, (0, 0.05 * lat, 0), sole, (0, 0.03 * lat, 0),
                 (("z", +1),), (f"{s}_ankle_roll",)),
        ]
    return cs


CASES = _cases()


# --- the human side ------------------------------------------------------------

def single_joint_motion(joint: str, axis: str, deg: float) -> HumanMotion:
    """Two frames: the N-pose and the N-pose with joint.axis moved by deg,
    poses by the Skeleton's forward kinematics, pelvis fixed."""
    ja = np.stack([NPOSE_ANGLES, NPOSE_ANGLES])
    ja[1, JOINT_INDEX[joint], AXES[axis]] += np.radians(deg)
    p_pelvis = np.array([0.0, 0.0, SKEL.pelvis_height])
    q_pelvis = np.array([1.0, 0.0, 0.0, 0.0])
    p_WS, q_WS = SKEL.forward_kinematics(p_pelvis, q_pelvis, ja)
    cal = CalibrationFrame(kind="npose", p_WS=p_WS[0], quat_WS=q_WS[0],
                           pelvis_height=SKEL.pelvis_height, joint_angles=ja[0].copy())
    return HumanMotion(t=np.array([0.0, 0.5]), joint_angles=ja, p_WS=p_WS, quat_WS=q_WS,
                       p_WCoM=SKEL.com(p_WS, q_WS), source=f"test:{joint}.{axis}",
                       rate_hz=2.0, foot_contacts=np.ones((2, 4), dtype=bool),
                       calibration=cal)


def human_motion_of(case: Case) -> tuple[np.ndarray, np.ndarray]:
    """World displacement of the case's human point [m] and rotation vector
    of its segment [rad]."""
    m = single_joint_motion(case.joint, case.axis, case.deg)
    i = SEGMENT_INDEX[case.human_segment]
    R = quat_to_matrix(m.quat_WS[:, i])
    off_local = R[0].T @ np.array(case.human_offset, dtype=float)
    p = [m.p_WS[k, i] + R[k] @ off_local for k in (0, 1)]
    return p[1] - p[0], rotation_vector(R[1] @ R[0].T)


def rotation_vector(R: np.ndarray) -> np.ndarray:
    c = np.clip((np.trace(R) - 1) / 2, -1, 1)
    angle = np.arccos(c)
    w = np.array([R[2, 1] - R[1, 2], R[0, 2] - R[2, 0], R[1, 0] - R[0, 1]])
    n = np.linalg.norm(w)
    return np.zeros(3) if n < 1e-12 else angle * w / n


# --- the robot side ------------------------------------------------------------

class RobotFk:
    """iCub at its start posture, floating base fixed there."""

    def __init__(self):
        self.cfg = load_robot_config()
        self.plant = MultibodyPlant(0.0)
        inst = AddIcub(self.plant, None, self.cfg)
        self.plant.Finalize()
        self.icub = IcubModel.from_plant(self.plant, inst, self.cfg)
        self.posture = load_start_posture(self.cfg.robot)
        self.targets = RobotTargets.from_plant(self.plant, self.icub, self.posture)
        self.ctx = self.plant.CreateDefaultContext()
        from icub_teleop.robot.start_posture import set_start_posture
        set_start_posture(self.plant, self.ctx, self.icub, self.posture)
        self.q0 = self.plant.GetPositions(self.ctx).copy()

    def pose(self, q_joints: np.ndarray, frame: str):
        q = self.q0.copy()
        q[self.icub.q_index] = q_joints
        self.plant.SetPositions(self.ctx, q)
        X = self.plant.GetFrameByName(frame).CalcPoseInWorld(self.ctx)
        return X.rotation().matrix(), X.translation()


@pytest.fixture(scope="module")
def robot() -> RobotFk:
    return RobotFk()


def retarget(robot: RobotFk, joint_map: JointMap, m: HumanMotion) -> np.ndarray:
    r = Retargeter(robot.targets, RetargetingConfig(), joint_map, HumanStart.from_motion(m))
    state = r.initial_state()
    for i in range(m.num_samples):
        state = r.step(state, m.frame(i))
    assert state.frames_rejected == 0, state.last_problem
    return state.output.q_desired


def moves(d: np.ndarray, expect: tuple) -> list[str]:
    """Which expectations ((axis, sign), ...) the displacement d misses."""
    n = np.linalg.norm(d)
    bad = []
    for axis, sign in expect:
        if not (n > 2e-3 and sign * d[AXES[axis]] > 0.2 * n):
            bad.append(f"{'+-'[sign < 0]}{axis}")
    return bad


def check(case: Case, robot: RobotFk, joint_map: JointMap) -> list[str]:
    """The case's failures (empty: it passes)."""
    failures = []
    d_H, w_H = human_motion_of(case)
    if moves(d_H, case.expect):
        failures.append(f"human point moved {np.round(d_H, 4)}, not {case.expect}:"
                        " the case misreads the MVN convention")
    m = single_joint_motion(case.joint, case.axis, case.deg)
    q = retarget(robot, joint_map, m)
    moved = {JOINT_NAMES[i] for i in np.flatnonzero(np.abs(q - robot.targets.q_start) > 1e-9)}
    if moved != set(case.robot_joints):
        failures.append(f"robot joints moved {sorted(moved)}, expected {list(case.robot_joints)}")
    R0, p0 = robot.pose(robot.targets.q_start, case.robot_frame)
    R1, p1 = robot.pose(q, case.robot_frame)
    off = R0.T @ np.array(case.robot_offset, dtype=float)
    d_R = (p1 + R1 @ off) - (p0 + R0 @ off)
    miss = moves(d_R, case.expect)
    if miss:
        failures.append(f"robot point moved {np.round(d_R, 4)}: misses {miss}")
    w_R = rotation_vector(R1 @ R0.T)
    cos = w_H @ w_R / max(np.linalg.norm(w_H) * np.linalg.norm(w_R), 1e-12)
    if cos < 0.5:
        failures.append(f"rotation axes disagree: human {np.round(w_H, 3)},"
                        f" robot {np.round(w_R, 3)} (cos {cos:.2f})")
    return failures


# --- the tests -----------------------------------------------------------------

@pytest.mark.parametrize("case", CASES, ids=str)
def test_single_joint_motion_moves_the_robot_the_same_way(case: Case, robot: RobotFk):
    failures = check(case, robot, load_joint_map())
    assert not failures, f"{case.name}: " + "; ".join(failures)


def test_every_mapped_joint_and_every_source_has_a_case():
    jm = load_joint_map()
    covered_joints = {j for c in CASES for j in c.robot_joints}
    assert covered_joints == {JOINT_NAMES[i] for i in np.flatnonzero(jm.mapped)}
    assert len(covered_joints) == 32
    covered_sources = {(c.joint, c.axis) for c in CASES}
    for joint in JOINT_NAMES:
        for src, axis, _ in jm.sources_of(joint):
            assert (src, axis) in covered_sources, f"{joint}: {src}.{axis} has no case"


def flipped(jm: JointMap, joint: str, k: int) -> JointMap:
    cfg = JointMapConfig(joints={
        name: dataclasses.replace(e, sources=[dataclasses.replace(s) for s in e.sources])
        for name, e in jm.config.joints.items()})
    s = cfg.joints[joint].sources[k]
    s.sign = -s.sign
    return JointMap.from_config(cfg, source=f"{jm.source} with {joint}[{k}] flipped")


def _all_sources() -> list[tuple[str, int]]:
    jm = load_joint_map()
    return [(j, k) for j in JOINT_NAMES for k in range(len(jm.sources_of(j)))]


@pytest.mark.parametrize("joint,k", _all_sources())
def test_every_sign_of_the_map_is_tested(joint: str, k: int, robot: RobotFk):
    jm = flipped(load_joint_map(), joint, k)
    src, axis, _ = jm.sources_of(joint)[k]
    relevant = [c for c in CASES if (c.joint, c.axis) == (src, axis)]
    assert relevant, f"no case moves {src}.{axis}"
    failing = [c.name for c in relevant if check(c, robot, jm)]
    assert failing, f"flipping {joint} <- {src}.{axis} passes every case"


# --- the legs away from the start posture, and both legs together ---------------

# The operator half squatting: both hips flexed 40 deg, knees 60 deg, ankles
# dorsiflexed 5 deg (MVN z), from the N-pose calibration; the robot at the
# posture this maps onto (inside its ranges: the ankle pitch has 16 deg left).
SQUAT_ANGLES = NPOSE_ANGLES.copy()
for _side in ("Left", "Right"):
    SQUAT_ANGLES[JOINT_INDEX[f"j{_side}Hip"], 2] = np.radians(40.0)
    SQUAT_ANGLES[JOINT_INDEX[f"j{_side}Knee"], 2] = np.radians(60.0)
    SQUAT_ANGLES[JOINT_INDEX[f"j{_side}Ankle"], 2] = np.radians(5.0)
LEG_CASES = [c for c in CASES if c.robot_frame.endswith("_sole")]


def motion_from(base: np.ndarray, moved: np.ndarray) -> HumanMotion:
    """Two frames, `base` then `moved` MVN angles (22, 3) [rad], calibrated
    in the N-pose (the joint map's deltas are from it), pelvis fixed."""
    ja = np.stack([base, moved])
    p_pelvis = np.array([0.0, 0.0, SKEL.pelvis_height])
    q_pelvis = np.array([1.0, 0.0, 0.0, 0.0])
    p_WS, q_WS = SKEL.forward_kinematics(p_pelvis, q_pelvis, ja)
    p_c, q_c = SKEL.forward_kinematics(p_pelvis, q_pelvis, NPOSE_ANGLES[None])
    cal = CalibrationFrame(kind="npose", p_WS=p_c[0], quat_WS=q_c[0],
                           pelvis_height=SKEL.pelvis_height, joint_angles=NPOSE_ANGLES.copy())
    return HumanMotion(t=np.array([0.0, 0.5]), joint_angles=ja, p_WS=p_WS, quat_WS=q_WS,
                       p_WCoM=SKEL.com(p_WS, q_WS), source="test: two poses", rate_hz=2.0,
                       foot_contacts=np.ones((2, 4), dtype=bool), calibration=cal)


def retarget_frames(robot: RobotFk, joint_map: JointMap, m: HumanMotion) -> list[np.ndarray]:
    """q_desired after each frame of m, from its N-pose calibration (the
    start, whatever the first frame)."""
    start = HumanStart.from_frame(m.start_frame(), pelvis_height=m.pelvis_height(),
                                  ground_z=m.ground_z)
    r = Retargeter(robot.targets, RetargetingConfig(), joint_map, start)
    state, out = r.initial_state(), []
    for i in range(m.num_samples):
        state = r.step(state, m.frame(i))
        out.append(state.output.q_desired)
    assert state.frames_rejected == 0, state.last_problem
    return out


def point_motion(R0, p0, R1, p1, offset_W0) -> np.ndarray:
    off = R0.T @ np.asarray(offset_W0, dtype=float)
    return (p1 + R1 @ off) - (p0 + R0 @ off)


def check_at(case: Case, base: np.ndarray, robot: RobotFk, joint_map: JointMap) -> list[str]:
    """The case's joint moved from the pose `base` instead of the N-pose:
    the robot link must rotate like the human segment (rotation axes within
    60 deg), its point move like the human's (the same), and only its iCub
    joints move. Ankle roll: the rotation only (the MVN foot origin is the
    ankle, at the height of the roll axis, the robot's sole 7 cm below it:
    a point beside the foot rises on the human and swings sideways on the
    robot)."""
    moved = base.copy()
    moved[JOINT_INDEX[case.joint], AXES[case.axis]] += np.radians(case.deg)
    m = motion_from(base, moved)
    i = SEGMENT_INDEX[case.human_segment]
    R_H = quat_to_matrix(m.quat_WS[:, i])
    d_H = point_motion(R_H[0], m.p_WS[0, i], R_H[1], m.p_WS[1, i], case.human_offset)
    w_H = rotation_vector(R_H[1] @ R_H[0].T)
    q0, q1 = retarget_frames(robot, joint_map, m)
    failures = []
    moved_joints = {JOINT_NAMES[k] for k in np.flatnonzero(np.abs(q1 - q0) > 1e-9)}
    if moved_joints != set(case.robot_joints):
        failures.append(f"robot joints moved {sorted(moved_joints)}")
    R0, p0 = robot.pose(q0, case.robot_frame)
    R1, p1 = robot.pose(q1, case.robot_frame)
    d_R = point_motion(R0, p0, R1, p1, case.robot_offset)
    w_R = rotation_vector(R1 @ R0.T)
    pairs = [("rotation axis", w_H, w_R)]
    if not (case.joint.endswith("Ankle") and case.axis == "x"):
        pairs.append(("point", d_H, d_R))
    for what, a, b in pairs:
        cos = a @ b / max(np.linalg.norm(a) * np.linalg.norm(b), 1e-12)
        if not cos > 0.5:
            failures.append(f"{what}: human {np.round(a, 4)}, robot {np.round(b, 4)} "
                            f"(cos {cos:.2f})")
    return failures


@pytest.mark.parametrize("case", LEG_CASES, ids=str)
def test_each_leg_joint_moves_the_robot_the_same_way_from_a_half_squat(case: Case,
                                                                      robot: RobotFk):
    """The leg signs hold away from the start posture too: from a half
    squat (hips 40, knees 60, ankles 20 deg), each leg joint moved alone
    moves the robot's sole like the human's foot (MVN's flexion-first
    Euler order and iCub's pitch-roll-yaw hip chain agree)."""
    failures = check_at(case, SQUAT_ANGLES, robot, load_joint_map())
    assert not failures, f"{case.name}, from a half squat: " + "; ".join(failures)


@pytest.mark.parametrize("joint,k", [(j, k) for j, k in _all_sources()
                                     if j.startswith(("l_hip", "r_hip", "l_knee", "r_knee",
                                                      "l_ankle", "r_ankle"))])
def test_every_leg_sign_is_tested_from_a_half_squat(joint: str, k: int, robot: RobotFk):
    jm = flipped(load_joint_map(), joint, k)
    src, axis, _ = jm.sources_of(joint)[k]
    relevant = [c for c in LEG_CASES if (c.joint, c.axis) == (src, axis)]
    assert relevant and any(check_at(c, SQUAT_ANGLES, robot, jm) for c in relevant), \
        f"flipping {joint} <- {src}.{axis} passes from a half squat"


def _both_hips(x_deg: tuple, y_deg: tuple) -> np.ndarray:
    """N-pose with (left, right) hip abduction x_deg and internal rotation
    y_deg [deg] (MVN x, y)."""
    ja = NPOSE_ANGLES.copy()
    for side, x, y in zip(("Left", "Right"), x_deg, y_deg):
        ja[JOINT_INDEX[f"j{side}Hip"], 0] = np.radians(x)
        ja[JOINT_INDEX[f"j{side}Hip"], 1] = np.radians(y)
    return ja


def _soles(robot: RobotFk, q: np.ndarray) -> np.ndarray:
    """(2, 3) left, right sole origins at q minus at the start [m]."""
    return np.array([robot.pose(q, f)[1] - robot.pose(robot.targets.q_start, f)[1]
                     for f in ("l_sole", "r_sole")])


def test_both_legs_mirror_symmetric_and_antisymmetric(robot: RobotFk):
    """Both legs at once, the two ways the real takes move them. Knees out
    (both hips abducted and rotated externally by the same angles, MVN's
    mirror-image convention): the robot's feet move out as mirror images,
    its left and right hip roll and yaw by the same joint values (the
    URDF's left and right axes are mirrored). The legs tilted sideways (left
    hip abducted, right adducted): both robot feet move the same way in the
    world, the joint values opposite. A side whose sign was wrong would
    turn one into the other."""
    jm = load_joint_map()
    q0 = robot.targets.q_start
    idx = {n: JOINT_NAMES.index(n) for n in ("l_hip_roll", "r_hip_roll", "l_hip_yaw",
                                             "r_hip_yaw")}
    # knees out
    _, q = retarget_frames(robot, jm, motion_from(NPOSE_ANGLES, _both_hips((10, 10), (-15, -15))))
    dq = q - q0
    assert dq[idx["l_hip_roll"]] == pytest.approx(dq[idx["r_hip_roll"]]) != 0
    assert dq[idx["l_hip_yaw"]] == pytest.approx(dq[idx["r_hip_yaw"]]) != 0
    d = _soles(robot, q)
    assert d[0, 1] > 0.01 and d[1, 1] < -0.01  # out: left to +y, right to -y
    assert d[0, 1] == pytest.approx(-d[1, 1], rel=1e-6)
    # tilted sideways (the pelvis shifting right over the feet)
    _, q = retarget_frames(robot, jm, motion_from(NPOSE_ANGLES, _both_hips((8, -8), (0, 0))))
    dq = q - q0
    assert dq[idx["l_hip_roll"]] == pytest.approx(-dq[idx["r_hip_roll"]]) != 0
    d = _soles(robot, q)
    assert d[0, 1] > 0.01 and d[1, 1] > 0.01  # both feet to +y of the pelvis


def test_on_real_takes_the_robots_hips_follow_the_operators_sideways_tilt(shared_data):
    """Why the per-side correlations of hip roll have opposite signs on the
    real takes (summary leg_joint_correlation_per_joint), though every sign
    above is right: the operators' hip roll is mostly mirror-symmetric (both
    hips abduct as they squat, knees out), which the robot, moved through its
    CoM and base over fixed feet, does not do (its left and right hip roll
    move as opposite joint values: the legs tilting sideways together). The
    part it does do, the antisymmetric one, follows the operator's."""
    for take in ("N-knee", "N-squat"):
        sc = load_scenario("replay")
        sc.motion.source = str(shared_data / "yarp" / take)
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            m = load_scenario_motion(sc)
        T = 1.0 / m.rate_hz
        sc = with_periods(sc, T)
        setup = KinematicSetup.make(sc)
        res = retarget_kinematic(m, sc, period_s=T, setup=setup)
        qi = np.asarray(setup.icub.q_index)
        l, r = JOINT_NAMES.index("l_hip_roll"), JOINT_NAMES.index("r_hip_roll")
        human = np.degrees(res["q_desired"][:, [l, r]])
        rob = np.degrees(res["q"][:, qi[[l, r]]])
        sym_h, sym_r = human.mean(axis=1), rob.mean(axis=1)
        anti_h, anti_r = (human[:, 0] - human[:, 1]) / 2, (rob[:, 0] - rob[:, 1]) / 2
        assert sym_h.std() > 1.5 and sym_r.std() < 0.1 * sym_h.std(), take
        c = np.corrcoef(anti_h, anti_r)[0, 1]
        assert c > 0.8, f"{take}: antisymmetric hip roll correlation {c:.2f}"
