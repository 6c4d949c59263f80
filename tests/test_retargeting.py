"""Retargeting math (eq. 2-11), the joint map and config files, the contact
mode, robustness to bad frames (hypothesis), and the RetargetingMapper
LeafSystem in a diagram."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from hypothesis.extra import numpy as hnp
from pydrake.common.value import Value
from pydrake.math import RollPitchYaw
from pydrake.multibody.plant import MultibodyPlant
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import DiagramBuilder

from icub_teleop.errors import ConfigError, JointMapError, MotionDataError
from icub_teleop.geometry import polygon
from icub_teleop.geometry.rotations import matrix_to_quat, rot_y, rot_z
from icub_teleop.motion.faults import apply_replay_faults
from icub_teleop.motion.model import (
    JOINT_INDEX,
    NUM_JOINTS,
    SEGMENT_INDEX,
    CalibrationFrame,
    HumanFrame,
    HumanMotion,
)
from icub_teleop.motion.source import MvnSource, MvnSourceConfig, ReplayLatch
from icub_teleop.motion.synthetic import Skeleton, make_motion
from icub_teleop.retargeting import (
    DOUBLE_SUPPORT,
    LEFT_SUPPORT,
    RIGHT_SUPPORT,
    ComConfig,
    ContactConfig,
    ContactState,
    HumanStart,
    MapperTick,
    Retargeter,
    RetargetingConfig,
    RetargetingMapper,
    RobotTargets,
    SampleChecks,
    com_offset,
    com_orthogonal_displacement,
    foot_points,
    forward_normal,
    load_joint_map,
    load_retargeting_config,
    map_orthogonal_displacement,
    map_orthogonal_displacement_from_start,
    point_on_feet_line,
    retarget_motion,
    update_contact,
    wrap_angle,
)
from icub_teleop.robot.icub import (
    JOINT_NAMES,
    AddIcub,
    IcubModel,
    joint_groups,
    load_robot_config,
)
from icub_teleop.robot.start_posture import load_start_posture

SKEL = Skeleton(1.75)
P0, Q0 = SKEL.npose()
I_PELVIS = SEGMENT_INDEX["Pelvis"]


@pytest.fixture(scope="module")
def targets() -> RobotTargets:
    cfg = load_robot_config()
    plant = MultibodyPlant(0.0)
    inst = AddIcub(plant, None, cfg)
    plant.Finalize()
    icub = IcubModel.from_plant(plant, inst, cfg)
    return RobotTargets.from_plant(plant, icub, load_start_posture(cfg.robot))


def pose_frame(ja=None, p_pelvis=None, R_pelvis=None, t=0.0, index=0,
               contacts=None, com=None) -> HumanFrame:
    """A synthetic operator's frame by forward kinematics (N-pose defaults)."""
    ja = np.zeros((NUM_JOINTS, 3)) if ja is None else ja
    p = np.array([0.0, 0.0, SKEL.pelvis_height]) if p_pelvis is None else p_pelvis
    q = np.array([1.0, 0, 0, 0]) if R_pelvis is None else matrix_to_quat(R_pelvis)
    p_WS, q_WS = SKEL.forward_kinematics(p, q, ja)
    return HumanFrame(t=t, joint_angles=ja, p_WS=p_WS, quat_WS=q_WS,
                      p_WCoM=SKEL.com(p_WS, q_WS) if com is None else np.asarray(com, float),
                      foot_contacts=contacts, index=index)


NPOSE = pose_frame()
START = HumanStart.from_frame(NPOSE, pelvis_height=SKEL.pelvis_height, ground_z=0.0,
                              source="synthetic N-pose")


def retargeter(targets, **cfg) -> Retargeter:
    return Retargeter(targets, RetargetingConfig(**cfg), None, START)


def run_frames(r: Retargeter, frames):
    s = r.initial_state()
    for f in frames:
        s = r.step(s, f)
    return s


def with_positions(frame: HumanFrame, **changes) -> HumanFrame:
    return dataclasses.replace(frame, **changes)


# --- joint map and config files -------------------------------------------------

def test_joint_map_is_typed_and_complete():
    jm = load_joint_map()
    assert jm.A.shape == (32, 66) and jm.mapped.all()
    stack = {JOINT_NAMES[i] for i in np.flatnonzero(jm.stack)}
    groups = joint_groups()
    assert stack == set(groups["torso"] + groups["head"] + groups["left_arm"] + groups["right_arm"])
    assert np.all(np.isin(jm.A, (-1.0, 0.0, 1.0)))
    # the spine sums of the paper: three vertebral joints each, four for the yaw
    assert len(jm.sources_of("torso_pitch")) == 3 and len(jm.sources_of("torso_yaw")) == 4


@pytest.mark.parametrize("entry,message", [
    ("nose_pitch: {sources: [{joint: jC1Head, axis: z, sign: 1}]}", "unknown iCub joint"),
    ("neck_pitch: {sources: [{joint: jNose, axis: z, sign: 1}]}", "unknown MVN joint"),
    ("neck_pitch: {sources: [{joint: jC1Head, axis: w, sign: 1}]}", "axis"),
    ("neck_pitch: {sources: [{joint: jC1Head, axis: z, sign: 0.5}]}", "sign"),
    ("neck_pitch: {sources: [{joint: jC1Head, axis: z, sign: 1},"
     " {joint: jC1Head, axis: z, sign: -1}]}", "twice"),
])
def test_bad_joint_maps_are_rejected_naming_the_file(tmp_path, entry, message):
    path = tmp_path / "map.yaml"
    path.write_text("joints:\n  " + entry + "\n")
    with pytest.raises(JointMapError, match=message) as e:
        load_joint_map(path)
    assert str(path) in str(e.value)


@pytest.mark.parametrize("text", [None, "joints: [1, 2\n", "joints:\n  neck_pitch: {sources: 3}\n",
                                  "joints:\n  neck_pitch: {weight: 2}\n"])
def test_unreadable_joint_maps_are_a_joint_map_error_naming_the_file(tmp_path, text):
    path = tmp_path / "map.yaml"  # None: the file does not exist
    if text is not None:
        path.write_text(text)
    with pytest.raises(JointMapError) as e:
        load_joint_map(path)
    assert str(path) in str(e.value)


@pytest.mark.parametrize("text", [None, "period_s: [0.1\n", "perod_s: 0.01\n"])
def test_unreadable_retargeting_configs_are_a_config_error_naming_the_file(tmp_path, text):
    path = tmp_path / "retargeting.yaml"
    if text is not None:
        path.write_text(text)
    with pytest.raises(ConfigError) as e:
        load_retargeting_config(path)
    assert str(path) in str(e.value)


def test_a_frame_that_cannot_be_a_start_is_a_motion_data_error():
    with pytest.raises(MotionDataError, match="cannot start from this frame"):
        HumanStart.from_frame(with_positions(NPOSE, p_WCoM=np.full(3, np.nan)))
    with pytest.raises(MotionDataError, match="pelvis height"):
        HumanStart.from_frame(NPOSE, pelvis_height=0.05)
    with pytest.raises(ConfigError, match="human_start"):
        HumanStart.from_motion(make_motion("n_pose"), "t_pose")


def test_retargeting_config_loads_typed_from_yaml(tmp_path):
    path = tmp_path / "retargeting.yaml"
    path.write_text(
        "human_start: first_frame\nperiod_s: 0.01\ngroups: [torso, head]\n"
        "com: {robot_margin_m: 0.01, human_toe_front_m: 0.12, orthogonal_reference: start}\n"
        "base: {height_range_m: [-0.2, 0.02], max_yaw_deg: 60}\n"
        "contact: {min_dwell_s: 0.3, use_source_contacts: false}\n")
    cfg = load_retargeting_config(path)
    assert cfg.human_start == "first_frame" and cfg.period_s == 0.01
    assert cfg.groups == ["torso", "head"] and cfg.com.robot_margin_m == 0.01
    assert cfg.com.human_toe_front_m == 0.12 and cfg.com.human_heel_back_m == 0.05
    assert cfg.com.orthogonal_reference == "start"
    assert cfg.base.height_range_m == [-0.2, 0.02] and cfg.base.max_yaw_deg == 60
    assert cfg.contact.min_dwell_s == 0.3 and not cfg.contact.use_source_contacts


@pytest.mark.parametrize("change", [
    dict(human_start="t_pose"), dict(period_s=0.0), dict(groups=["tail"]),
    dict(com=dict(offset_range=[1.0, 0.0])), dict(base=dict(height_range_m=[0.1, 0.2])),
    dict(contact=dict(touch_height_m=0.05, lift_height_m=0.04)),
    dict(com=dict(orthogonal_reference="middle")),
])
def test_bad_configs_are_rejected(change):
    cfg = RetargetingConfig()
    for k, v in change.items():
        if isinstance(v, dict):
            setattr(cfg, k, dataclasses.replace(getattr(cfg, k), **v))
        else:
            setattr(cfg, k, v)
    with pytest.raises(ConfigError, match="RetargetingConfig"):
        cfg.validate()


# --- eq. (4)-(7) by hand --------------------------------------------------------

L, R = np.array([0.0, 0.1, 0.0]), np.array([0.0, -0.1, 0.0])


def test_eq4_offset_on_the_left_foot_is_0_midway_half_on_the_right_1():
    assert com_offset(L, L, R) == 0.0
    assert com_offset(R, L, R) == 1.0
    assert com_offset((L + R) / 2, L, R) == pytest.approx(0.5)
    # (0.05, 0.05) - L = (0.05, -0.05); . (0, -0.2) = 0.01; / 0.04 = 0.25
    assert com_offset([0.05, 0.05, 0.9], L, R) == pytest.approx(0.25)
    # off the line forward/backward does not change o
    assert com_offset([0.3, 0.0], L, R) == pytest.approx(0.5)


def test_eq4_and_orthogonal_displacement_on_a_turned_feet_line():
    l, r = np.array([1.0, 1.0]), np.array([2.0, 0.0])  # facing (1, 1)/sqrt(2)
    n = forward_normal(l, r)
    assert n == pytest.approx(np.array([1.0, 1.0]) / math.sqrt(2))
    c = (l + r) / 2 + 0.1 * n
    assert com_offset(c, l, r) == pytest.approx(0.5)
    assert com_orthogonal_displacement(c, l, r) == pytest.approx(0.1)
    assert com_orthogonal_displacement((l + r) / 2 - 0.03 * n, l, r) == pytest.approx(-0.03)


def test_eq5_reconstructs_the_point_between_the_robot_feet():
    lr, rr = np.array([0.0, 0.068]), np.array([0.0, -0.068])
    assert point_on_feet_line(0.0, lr, rr) == pytest.approx(lr)
    assert point_on_feet_line(1.0, lr, rr) == pytest.approx(rr)
    assert point_on_feet_line(0.25, lr, rr) == pytest.approx([0.0, 0.034])


def test_eq6_eq7_map_the_human_range_onto_the_robot_range():
    back_H, forw_H, back_R, forw_R = 0.12, 0.08, 0.04, 0.06
    assert map_orthogonal_displacement(forw_H, back_H, forw_H, back_R, forw_R) == \
        pytest.approx((1.0, forw_R))
    assert map_orthogonal_displacement(-back_H, back_H, forw_H, back_R, forw_R) == \
        pytest.approx((0.0, -back_R))
    # delta_H = -0.02: o' = (-0.02 + 0.12) / 0.2 = 0.5; 0.5 * 0.1 - 0.04 = 0.01
    assert map_orthogonal_displacement(-0.02, back_H, forw_H, back_R, forw_R) == \
        pytest.approx((0.5, 0.01))
    # beyond the human's range: clamped at the robot's
    assert map_orthogonal_displacement(0.5, back_H, forw_H, back_R, forw_R)[1] == \
        pytest.approx(forw_R)
    assert map_orthogonal_displacement(-0.5, back_H, forw_H, back_R, forw_R)[1] == \
        pytest.approx(-back_R)


def test_eq6_eq7_anchored_at_the_start():
    f = map_orthogonal_displacement_from_start
    back_H, forw_H, back_R, forw_R = 0.12, 0.08, 0.05, 0.05
    # start (human 0.02 ahead) -> robot start (0)
    assert f(0.02, 0.02, back_H, forw_H, 0.0, back_R, forw_R)[1] == pytest.approx(0.0)
    assert f(forw_H, 0.02, back_H, forw_H, 0.0, back_R, forw_R)[1] == pytest.approx(forw_R)
    assert f(-back_H, 0.02, back_H, forw_H, 0.0, back_R, forw_R)[1] == pytest.approx(-back_R)
    # halfway from the start to the front: (0.02 + 0.08) / 2 = 0.05 -> 0.025
    assert f(0.05, 0.02, back_H, forw_H, 0.0, back_R, forw_R) == pytest.approx((0.75, 0.025))
    assert f(1.0, 0.02, back_H, forw_H, 0.0, back_R, forw_R)[1] == pytest.approx(forw_R)


def _robot_front_back(targets: RobotTargets, margin: float) -> tuple[float, float]:
    """The safe polygon's front and back x [m] from the sole geometry of
    models/icub.yaml: sole centre x plus x_front (x_back) minus the centre
    offset, moved in by the margin."""
    f = load_robot_config().feet
    c = (f.x_back + f.x_front) / 2
    x = targets.p_WSoles[0, 0]
    return x + f.x_front - c - margin, x + f.x_back - c + margin


def _eq5_config() -> ComConfig:
    """A robot margin smaller than half a sole's width (2.7 cm), the same
    every way: the feet line's ends (the sole centres) are inside the safe
    polygon, so eq. (5) shows unclamped. (The default 4 cm fore-aft and
    5.5 cm sideways clamp them: see the next tests.)"""
    return ComConfig(robot_margin_m=0.02, robot_margin_y_m=-1.0)


def test_com_on_the_left_foot_midway_and_at_the_human_limits(targets):
    r = retargeter(targets, com=_eq5_config())
    back_H, forw_H = r.human_com_range(START)
    feet = foot_points(NPOSE.p_WS)
    n = forward_normal(feet[0], feet[1])
    margin = r.config.com.robot_margin_m
    front, back = _robot_front_back(targets, margin)
    cases = [  # (human CoM xy, expected robot o, expected robot x)
        (feet[1, :2] + forw_H * n, 1.0, front),   # right foot, human's forward max
        (feet[0, :2] - back_H * n, 0.0, back),    # left foot, human's backward max
        ((feet[0, :2] + feet[1, :2]) / 2 + forw_H * n, 0.5, front),
    ]
    for com_xy, o, x in cases:
        s = run_frames(r, [with_positions(NPOSE, p_WCoM=np.r_[com_xy, 0.9])])
        p = s.output.p_WCoM_desired
        assert s.output.o == pytest.approx(o)
        assert p[0] == pytest.approx(x, abs=1e-6)  # the IK posture: soles flat to ~1e-6
        Lr, Rr = targets.p_WSoles[:, :2]
        assert p[1] == pytest.approx((Lr + o * (Rr - Lr))[1], abs=1e-6)
        assert polygon.signed_distance(r.safe_polygon, p) >= -1e-12


def test_com_beyond_the_feet_is_clamped_onto_the_feet_line_ends(targets):
    r = retargeter(targets, com=_eq5_config())
    feet = foot_points(NPOSE.p_WS)
    far_left = feet[0, :2] + 3 * (feet[0, :2] - feet[1, :2])
    s = run_frames(r, [with_positions(NPOSE, p_WCoM=np.r_[far_left, 0.9])])
    assert s.output.o == 0.0
    assert s.output.p_WCoM_desired[1] == pytest.approx(targets.p_WSoles[0, 1])


def test_with_the_default_margin_the_line_ends_are_clamped_into_the_safe_polygon(targets):
    r = retargeter(targets)
    assert r.config.com.robot_margin_m > 0.027  # more than half a sole's width
    feet = foot_points(NPOSE.p_WS)
    far_left = feet[0, :2] + 3 * (feet[0, :2] - feet[1, :2])
    s = run_frames(r, [with_positions(NPOSE, p_WCoM=np.r_[far_left, 0.9])])
    p = s.output.p_WCoM_desired
    assert s.output.o == 0.0
    assert polygon.signed_distance(r.safe_polygon, p) == pytest.approx(0.0, abs=1e-5)
    assert abs(p[1]) < abs(targets.p_WSoles[0, 1])


def test_start_anchored_reference_maps_the_start_onto_the_robot_start(targets):
    cfg = RetargetingConfig()
    cfg.com.orthogonal_reference = "start"
    r = Retargeter(targets, cfg, None, START)
    s = run_frames(r, [NPOSE])
    assert s.output.p_WCoM_desired == pytest.approx(targets.p_WCoM_start[:2], abs=1e-9)
    # the paper's map does not (the synthetic operator's CoM is over its ankles)
    paper = RetargetingConfig()
    paper.com.orthogonal_reference = "feet_line"
    s2 = run_frames(Retargeter(targets, paper, None, START), [NPOSE])
    assert abs(s2.output.p_WCoM_desired[0] - targets.p_WCoM_start[0]) > 0.01


# --- eq. (2)-(3) ------------------------------------------------------------------

def test_delta_q_wraps_across_pi_and_clamps_with_counts(targets):
    jm = load_joint_map()
    i_yaw = JOINT_NAMES.index("neck_yaw")
    ja0 = np.zeros((NUM_JOINTS, 3))
    ja0[JOINT_INDEX["jC1Head"], 1] = np.radians(179.0)
    start = HumanStart.from_frame(pose_frame(ja0), pelvis_height=SKEL.pelvis_height)
    r = Retargeter(targets, RetargetingConfig(), jm, start)
    ja1 = ja0.copy()
    ja1[JOINT_INDEX["jC1Head"], 1] = np.radians(-179.0)  # +2 deg through 180
    s = run_frames(r, [pose_frame(ja1, index=1)])
    assert np.degrees(s.output.q_desired[i_yaw] - targets.q_start[i_yaw]) == pytest.approx(2.0)
    # right shoulder flexion of 150 deg: shoulder_pitch -150 clamps at its -95 limit
    i_sp = JOINT_NAMES.index("r_shoulder_pitch")
    frames = []
    for k in range(3):
        ja = np.zeros((NUM_JOINTS, 3))
        ja[JOINT_INDEX["jRightShoulder"], 2] = np.radians(150.0 + k)
        frames.append(pose_frame(ja, t=0.1 * k, index=k))
    s = run_frames(retargeter(targets), frames)
    assert s.output.q_desired[i_sp] == pytest.approx(targets.q_lower[i_sp])
    assert s.clamp_counts[i_sp] == 3 and s.clamp_counts.sum() == 3
    assert wrap_angle(np.array([np.pi, -np.pi, 3 * np.pi])) == pytest.approx([np.pi] * 3)


def test_groups_left_out_and_joints_not_mapped_stay_at_the_start(targets):
    ja = np.zeros((NUM_JOINTS, 3))
    ja[JOINT_INDEX["jRightShoulder"], 2] = np.radians(40.0)
    ja[JOINT_INDEX["jL4L3"], 2] = np.radians(10.0)
    r = Retargeter(targets, RetargetingConfig(groups=["torso"]), None, START)
    q = run_frames(r, [pose_frame(ja)]).output.q_desired
    moved = {JOINT_NAMES[i] for i in np.flatnonzero(np.abs(q - targets.q_start) > 1e-12)}
    assert moved == {"torso_pitch"}


def test_human_start_calibration_or_first_frame(targets):
    """The calibration frame (when it has joint angles) or the first frame
    defines q_start_H."""
    cal_ja = np.zeros((NUM_JOINTS, 3))
    first_ja = np.zeros((NUM_JOINTS, 3))
    first_ja[JOINT_INDEX["jC1Head"], 1] = np.radians(10.0)  # operator already looks left
    f0 = pose_frame(first_ja)
    m = HumanMotion(
        t=np.array([0.0]), joint_angles=f0.joint_angles[None], p_WS=f0.p_WS[None],
        quat_WS=f0.quat_WS[None], p_WCoM=f0.p_WCoM[None], source="test", rate_hz=100.0,
        calibration=CalibrationFrame(kind="npose", p_WS=P0, quat_WS=Q0,
                                     pelvis_height=SKEL.pelvis_height, joint_angles=cal_ja))
    i = JOINT_NAMES.index("neck_yaw")
    for mode, expected in (("calibration", 10.0), ("first_frame", 0.0)):
        cfg = RetargetingConfig(human_start=mode)
        r = Retargeter(targets, cfg, None, HumanStart.from_motion(m, cfg.human_start))
        out = retarget_motion(r, m)
        assert np.degrees(out["q_desired"][0, i] - targets.q_start[i]) == pytest.approx(expected)


def test_live_mode_starts_from_the_first_received_frame(targets):
    # without the confirmation by the next sample (tests/test_robustness.py)
    r = Retargeter(targets, RetargetingConfig(checks=SampleChecks(confirm_start=False)),
                   None, None)
    s = r.initial_state()
    assert s.start is None
    s = r.step(s, None)  # nothing received yet: hold
    assert s.start is None and s.frames_mapped == 0
    ja = np.zeros((NUM_JOINTS, 3))
    ja[JOINT_INDEX["jC1Head"], 1] = np.radians(20.0)
    s = r.step(s, pose_frame(ja, p_pelvis=np.array([2.0, 1.0, SKEL.pelvis_height]), index=7))
    assert s.start is not None
    assert s.output.q_desired == pytest.approx(targets.q_start)
    assert s.output.base_ref == pytest.approx(r.initial_output().base_ref)
    assert r.alpha(s.start) == pytest.approx(targets.base_height / (SKEL.pelvis_height - P0[SEGMENT_INDEX["LeftToe"], 2]))
    ja2 = ja.copy()
    ja2[JOINT_INDEX["jC1Head"], 1] = np.radians(35.0)
    s = r.step(s, pose_frame(ja2, p_pelvis=np.array([2.0, 1.0, SKEL.pelvis_height]), index=8))
    i = JOINT_NAMES.index("neck_yaw")
    assert np.degrees(s.output.q_desired[i] - targets.q_start[i]) == pytest.approx(15.0)


# --- floating base (eq. 8-11) --------------------------------------------------

def test_base_height_follows_the_pelvis_scaled_by_alpha(targets):
    m = make_motion("squat")
    start = HumanStart.from_motion(m)
    r = Retargeter(targets, RetargetingConfig(), None, start)
    out = retarget_motion(r, m)
    alpha = targets.base_height / m.pelvis_height()
    assert r.alpha(start) == pytest.approx(alpha)
    drop_H = m.p_WS[0, I_PELVIS, 2] - m.p_WS[:, I_PELVIS, 2]
    drop_R = targets.p_WB_start[2] - out["base_ref"][:, 0]
    assert drop_R == pytest.approx(alpha * drop_H, abs=1e-12)
    assert drop_H.max() > 0.3


def base_rotation(base_ref: np.ndarray) -> np.ndarray:
    return RollPitchYaw(base_ref[1:4]).ToRotationMatrix().matrix()


@pytest.mark.parametrize("heading_deg", [0.0, 90.0, -150.0])
def test_base_orientation_is_the_pelvis_rotation_in_the_heading_frame(targets, heading_deg):
    """Pitching forward / turning left in the operator's own heading makes
    root_link pitch forward (about world +y) / turn left (about +z), wherever
    the operator faces in the MVN world."""
    Rh = rot_z(np.radians(heading_deg))
    start = HumanStart.from_frame(pose_frame(R_pelvis=Rh), pelvis_height=SKEL.pelvis_height)
    r = Retargeter(targets, RetargetingConfig(), None, start)
    R_WB0 = targets.R_WB_start
    f = -R_WB0[:, 0]  # the robot faces along root_link's -x
    G = rot_z(math.atan2(f[1], f[0]))  # its heading frame (~ world)
    th = np.radians(20.0)
    # pitch forward about the operator's own left axis
    s = run_frames(r, [pose_frame(R_pelvis=Rh @ rot_y(th), index=1)])
    assert base_rotation(s.output.base_ref) == pytest.approx(G @ rot_y(th) @ G.T @ R_WB0, abs=1e-9)
    assert s.output.base_rpy_delta == pytest.approx([0.0, th, 0.0], abs=1e-12)
    # a point 1 m ahead of the robot goes down when it pitches forward
    ahead = base_rotation(s.output.base_ref) @ R_WB0.T @ np.array([1.0, 0, 0])
    assert ahead[2] < -0.3
    s = run_frames(r, [pose_frame(R_pelvis=rot_z(th) @ Rh, index=2)])
    assert base_rotation(s.output.base_ref) == pytest.approx(rot_z(th) @ R_WB0, abs=1e-9)
    # yaw stays continuous near root_link's start yaw of ~pi
    assert abs(s.output.base_ref[3] - RollPitchYaw(R_WB0).yaw_angle()) == pytest.approx(th)
    # large rotations are clamped (pitch 80 deg -> 45)
    s = run_frames(r, [pose_frame(R_pelvis=Rh @ rot_y(np.radians(80.0)), index=3)])
    assert s.output.base_rpy_delta[1] == pytest.approx(np.radians(45.0))


def test_base_height_is_clamped(targets):
    r = retargeter(targets)
    low = pose_frame(p_pelvis=np.array([0.0, 0.0, 0.2]))
    s = run_frames(r, [low])
    assert s.output.base_ref[0] == pytest.approx(targets.p_WB_start[2] + r.config.base.height_range_m[0])


# --- contact mode --------------------------------------------------------------

def lifted(frame: HumanFrame, side: str, h: float, t: float, index: int) -> HumanFrame:
    p = frame.p_WS.copy()
    for seg in (f"{side}Foot", f"{side}Toe"):
        p[SEGMENT_INDEX[seg], 2] += h
    return dataclasses.replace(frame, p_WS=p, t=t, index=index)


def test_contact_mode_from_foot_height_with_hysteresis_and_dwell(targets):
    r = retargeter(targets)  # lift 4 cm, touch 2 cm, dwell 0.15 s
    dt = 0.01
    heights = ([0.0] * 10 + [0.03] * 30 + [0.06] * 10 + [0.06] * 40 + [0.03] * 30
               + [0.01] * 40)
    s, modes = r.initial_state(), []
    for k, h in enumerate(heights):
        # steps between levels are instantaneous: the speed check only matters after
        s = r.step(s, lifted(NPOSE, "Right", h, t=k * dt, index=k))
        modes.append(s.output.contact_mode)
    modes = np.array(modes)
    assert np.all(modes[:40] == DOUBLE_SUPPORT)                # 3 cm: not lifted
    first_left = int(np.argmax(modes == LEFT_SUPPORT))
    assert first_left * dt == pytest.approx(40 * dt + 0.15, abs=1.5 * dt)  # after the dwell
    assert np.all(modes[first_left:120] == LEFT_SUPPORT)       # 3 cm again: still lifted
    assert modes[-1] == DOUBLE_SUPPORT                         # down at 1 cm, still


def test_contact_mode_from_source_flags_ignores_blips_shorter_than_the_dwell(targets):
    r = retargeter(targets)
    both, left_only = np.ones(4, bool), np.array([True, True, False, False])
    flags = [both] * 5 + [left_only] * 5 + [both] * 5 + [left_only] * 30 + [both] * 30
    s, modes = r.initial_state(), []
    for k, f in enumerate(flags):
        s = r.step(s, dataclasses.replace(NPOSE, foot_contacts=f, t=0.01 * k, index=k))
        modes.append(s.output.contact_mode)
    modes = np.array(modes)
    assert np.all(modes[:30] == DOUBLE_SUPPORT)   # the 50 ms blip is ignored
    assert LEFT_SUPPORT in modes[30:45] and modes[-1] == DOUBLE_SUPPORT


def test_update_contact_keeps_the_mode_when_no_foot_is_down():
    cfg = ContactConfig(min_dwell_s=0.0)
    s = update_contact(ContactState(), cfg, 0.0, np.zeros((2, 3)), np.zeros(2),
                       np.array([False, False, True, True]))
    assert s.mode == RIGHT_SUPPORT
    s = update_contact(s, cfg, 0.01, np.zeros((2, 3)), np.zeros(2), np.zeros(4, bool))
    assert s.mode == RIGHT_SUPPORT


# --- bad frames ----------------------------------------------------------------

def test_non_finite_frames_are_rejected_counted_and_the_output_held(targets):
    r = retargeter(targets)
    ja = np.zeros((NUM_JOINTS, 3))
    ja[JOINT_INDEX["jC1Head"], 1] = 0.3
    good = pose_frame(ja, t=0.0, index=0)
    bad_ja = ja.copy()
    bad_ja[3, 1] = np.nan
    bad = dataclasses.replace(good, joint_angles=bad_ja, t=0.01, index=1)
    s1 = run_frames(r, [good])
    s = r.step(s1, bad)
    assert s.frames_rejected == 1 and "non-finite" in s.last_problem
    assert s.output is s1.output
    s = r.step(s, bad)  # the same sample again: not counted twice
    assert s.frames_rejected == 1
    s = r.step(s, dataclasses.replace(good, t=0.02, index=2))
    assert s.frames_mapped == 2 and s.frames_rejected == 1
    for junk in ("frame", 3, dataclasses.replace(good, p_WS=np.zeros((5, 3)), index=3),
                 dataclasses.replace(good, joint_angles=ja + 7.0, index=4),
                 dataclasses.replace(good, quat_WS=np.zeros((23, 4)), index=5)):
        s = r.step(s, junk)
    assert s.frames_rejected == 6 and s.frames_mapped == 2


# --- property tests ------------------------------------------------------------

ANY = st.floats(allow_nan=True, allow_infinity=True)


def _arr(shape, elements):
    return hnp.arrays(np.float64, shape, elements=elements)


@st.composite
def frames(draw):
    kind = draw(st.sampled_from(["perturbed"] * 4 + ["wild", "junk", "shape"]))
    if kind == "junk":
        return draw(st.sampled_from([None, 0, "frame", (1, 2), NPOSE.p_WS]))
    t = draw(st.one_of(st.floats(0, 100), ANY))
    index = draw(st.integers(-5, 10**6))
    contacts = draw(st.one_of(st.none(), hnp.arrays(bool, 4)))
    if kind == "shape":
        return HumanFrame(t=t, joint_angles=np.zeros((draw(st.integers(0, 30)), 3)),
                          p_WS=NPOSE.p_WS, quat_WS=NPOSE.quat_WS, p_WCoM=NPOSE.p_WCoM,
                          foot_contacts=contacts, index=index)
    if kind == "wild":
        return HumanFrame(t=t, joint_angles=draw(_arr((NUM_JOINTS, 3), ANY)),
                          p_WS=draw(_arr((23, 3), ANY)), quat_WS=draw(_arr((23, 4), ANY)),
                          p_WCoM=draw(_arr(3, ANY)), foot_contacts=contacts, index=index)
    ja = draw(_arr((NUM_JOINTS, 3), st.floats(-math.pi, math.pi)))
    p = NPOSE.p_WS + draw(_arr((23, 3), st.floats(-0.6, 0.6)))
    q = draw(_arr((23, 4), st.floats(-1, 1)))
    if draw(st.sampled_from([True, True, True, False])):  # mostly unit
        q = q / np.maximum(np.linalg.norm(q, axis=1, keepdims=True), 1e-300)
    com = NPOSE.p_WCoM + draw(_arr(3, st.floats(-2, 2)))
    return HumanFrame(t=t, joint_angles=ja, p_WS=p, quat_WS=q, p_WCoM=com,
                      foot_contacts=contacts, index=index)


def assert_output_sane(r: Retargeter, targets: RobotTargets, out) -> None:
    q, p, b = out.q_desired, out.p_WCoM_desired, out.base_ref
    assert np.all(np.isfinite(q)) and np.all(np.isfinite(p)) and np.all(np.isfinite(b))
    assert np.all(np.isfinite(out.human_q))
    assert np.all(q >= targets.q_lower) and np.all(q <= targets.q_upper)
    assert polygon.signed_distance(r.safe_polygon, p) >= -1e-9
    lo, hi = r.config.base.height_range_m
    assert targets.p_WB_start[2] + lo - 1e-12 <= b[0] <= targets.p_WB_start[2] + hi + 1e-12
    lim = np.radians([r.config.base.max_roll_deg, r.config.base.max_pitch_deg,
                      r.config.base.max_yaw_deg])
    assert np.all(np.abs(out.base_rpy_delta) <= lim + 1e-12)
    assert out.contact_mode in (DOUBLE_SUPPORT, LEFT_SUPPORT, RIGHT_SUPPORT)


@settings(max_examples=300, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(st.lists(frames(), min_size=1, max_size=8), st.booleans())
def test_arbitrary_frames_never_raise_and_outputs_stay_finite_and_in_range(
        targets, sequence, live):
    r = Retargeter(targets, RetargetingConfig(), None, None if live else START)
    s = r.initial_state()
    for f in sequence:
        s2 = r.step(s, f)
        assert s2.frames_mapped + s2.frames_rejected >= s.frames_mapped + s.frames_rejected
        assert np.all(s2.clamp_counts >= s.clamp_counts)
        s = s2
        assert_output_sane(r, targets, s.output)
    assert s.frames_mapped + s.frames_rejected <= len(sequence)


# --- the LeafSystem -------------------------------------------------------------

OUTPUTS = {"q_desired": 32, "p_WCoM_desired": 2, "base_ref": 4, "contact_mode": 1,
           "clamp_counts": 32, "human_q": 66, "status": 3}


def test_mapper_ports(targets):
    mapper = RetargetingMapper(targets, RetargetingConfig(), START)
    assert [mapper.get_input_port(k).get_name() for k in range(mapper.num_input_ports())] \
        == ["human_frame", "human_frames"]
    for name, size in OUTPUTS.items():
        assert mapper.GetOutputPort(name).size() == size


def test_mapper_in_a_diagram_with_the_mvn_source(targets):
    m = make_motion("grasp")
    cfg = RetargetingConfig()
    builder = DiagramBuilder()
    src = builder.AddSystem(MvnSource(MvnSourceConfig(), m))
    mapper = builder.AddSystem(RetargetingMapper.for_motion(targets, m, cfg))
    builder.Connect(src.GetOutputPort("human_frame"), mapper.GetInputPort("human_frame"))
    diagram = builder.Build()
    sim = Simulator(diagram)
    sim.AdvanceTo(3.0)  # the grasp's bend is held from 2.5 s
    ctx = mapper.GetMyContextFromRoot(sim.get_context())
    out = {name: mapper.GetOutputPort(name).Eval(ctx) for name in OUTPUTS}
    # the frame behind the outputs, and the same mapping done by hand
    hq = out["human_q"].reshape(NUM_JOINTS, 3)
    i = int(np.argmin(np.abs(m.joint_angles - hq).reshape(m.num_samples, -1).sum(axis=1)))
    assert m.joint_angles[i] == pytest.approx(hq, abs=0)
    assert 2.99 <= m.t[i] <= 3.0
    ref = run_frames(Retargeter(targets, cfg, None, HumanStart.from_motion(m)), [m.frame(i)])
    assert out["q_desired"] == pytest.approx(ref.output.q_desired, abs=1e-12)
    assert out["p_WCoM_desired"] == pytest.approx(ref.output.p_WCoM_desired, abs=1e-12)
    assert out["base_ref"] == pytest.approx(ref.output.base_ref, abs=1e-12)
    # the grasp bends forward and lowers the pelvis: the references moved
    assert out["base_ref"][0] < targets.p_WB_start[2] - 0.05
    i_tp = JOINT_NAMES.index("torso_pitch")
    assert out["q_desired"][i_tp] > targets.q_start[i_tp] + np.radians(20)
    assert out["status"][2] == 1.0 and out["status"][1] == 0.0
    assert out["contact_mode"][0] == DOUBLE_SUPPORT


@pytest.mark.parametrize("live", [False, True])
def test_the_mapper_system_and_the_plain_tick_give_the_same_states(targets, live):
    """MvnSource -> RetargetingMapper in a Simulator, and ReplayLatch ->
    MapperTick driven by hand at the same ticks (the kinematic fast path's
    way): the same states after every tick, bit for bit, through lost
    samples, jumps (rejected), a dropout (hold, blend) and, live, a start
    taken from the stream."""
    clean = make_motion("grasp")
    replay = apply_replay_faults(clean, "loss=0.2,jump=0.05,dropout=0.2@1.0,seed=2")
    cfg = RetargetingConfig()
    motion = None if live else clean
    T = cfg.period_s
    builder = DiagramBuilder()
    src = builder.AddSystem(MvnSource(MvnSourceConfig(period_s=T), replay))
    mapper = builder.AddSystem(RetargetingMapper.for_motion(targets, motion, cfg))
    builder.Connect(src.GetOutputPort("human_frames"), mapper.GetInputPort("human_frames"))
    sim = Simulator(builder.Build())
    sim.Initialize()
    ctx = mapper.GetMyContextFromRoot(sim.get_context())

    tick = MapperTick.for_motion(targets, motion, cfg)
    latch = ReplayLatch(replay, MvnSourceConfig().timeout_s)
    rs, ss = tick.initial_state()
    latched = latch.initial()
    frames, latched = latched.frames, latch.latch(0.0, latched)  # initialization
    rs, ss = tick.tick(rs, ss, frames, 0.0)

    def same(k: int) -> None:
        a, b = mapper.state(ctx), mapper.smoother_state(ctx)
        assert (a.frames_mapped, a.frames_rejected, a.last_problem) == \
            (rs.frames_mapped, rs.frames_rejected, rs.last_problem), k
        assert np.array_equal(a.rejections, rs.rejections)
        assert repr(a.good_now) == repr(rs.good_now)  # nan before the first good sample
        for name in ("q_desired", "q_desired_rate", "p_WCoM_desired", "base_ref"):
            assert np.array_equal(getattr(b.refs, name), getattr(ss.refs, name)), (k, name)
        assert (b.mode, b.weight, b.holds, b.blends) == (ss.mode, ss.weight, ss.holds, ss.blends)

    same(-1)
    n = int(2.0 / T)
    for k in range(n):
        frames, latched = latched.frames, latch.latch(k * T, latched)
        rs, ss = tick.tick(rs, ss, frames, k * T)
        sim.AdvanceTo(k * T + T / 2)  # past the updates at k T
        same(k)
    assert rs.frames_rejected > 0 and ss.holds >= 1 and ss.blends >= 1
    assert rs.frames_mapped > n / 2


@pytest.mark.parametrize("period", [0.004, 0.01])
def test_mapper_ticks_at_its_configured_period(targets, period):
    # a 1 kHz motion latched every 1 ms: every mapper tick sees a new frame
    m = make_motion("n_pose", rate_hz=1000.0)
    builder = DiagramBuilder()
    src = builder.AddSystem(MvnSource(MvnSourceConfig(period_s=0.001), m))
    mapper = builder.AddSystem(RetargetingMapper.for_motion(
        targets, m, RetargetingConfig(period_s=period)))
    builder.Connect(src.GetOutputPort("human_frame"), mapper.GetInputPort("human_frame"))
    sim = Simulator(builder.Build())
    sim.AdvanceTo(1.0 + period / 2)  # ticks at k * period, k = 0 .. 1 / period
    ctx = mapper.GetMyContextFromRoot(sim.get_context())
    status = mapper.GetOutputPort("status").Eval(ctx)
    # initialization + one per tick after t = 0 (the tick at 0 sees the same frame)
    assert status[0] == round(1.0 / period) + 1


def test_mapper_outputs_are_latched_not_recomputed_per_eval(targets):
    # live: no start yet (taken from the first frame, without confirmation,
    # and not blended in: time does not advance here)
    mapper = RetargetingMapper(
        targets, RetargetingConfig(checks=SampleChecks(confirm_start=False), blend_s=0.0), None)
    ctx = mapper.CreateDefaultContext()
    port = mapper.GetInputPort("human_frame")
    q_port = mapper.GetOutputPort("q_desired")
    assert q_port.Eval(ctx) == pytest.approx(targets.q_start)
    port.FixValue(ctx, Value[object](None))
    mapper.ExecuteForcedEvents(ctx)
    assert mapper.GetOutputPort("status").Eval(ctx)[2] == 0.0  # nothing received
    port.FixValue(ctx, Value[object](NPOSE))
    mapper.ExecuteForcedEvents(ctx)  # the first frame is the start
    assert mapper.GetOutputPort("status").Eval(ctx) == pytest.approx([1, 0, 1])
    ja = np.zeros((NUM_JOINTS, 3))
    ja[JOINT_INDEX["jC1Head"], 1] = 0.2
    port.FixValue(ctx, Value[object](pose_frame(ja, index=1)))
    i = JOINT_NAMES.index("neck_yaw")
    assert q_port.Eval(ctx)[i] == pytest.approx(targets.q_start[i])  # not yet latched
    mapper.ExecuteForcedEvents(ctx)
    assert q_port.Eval(ctx)[i] == pytest.approx(targets.q_start[i] + 0.2)


@pytest.fixture(scope="module")
def mapper_and_context(targets):
    mapper = RetargetingMapper(targets, RetargetingConfig(), START)
    return mapper, mapper.CreateDefaultContext()


@settings(max_examples=100, deadline=None, suppress_health_check=[
    HealthCheck.too_slow, HealthCheck.function_scoped_fixture])
@given(st.lists(frames(), min_size=1, max_size=5))
def test_mapper_system_survives_arbitrary_inputs(targets, mapper_and_context, sequence):
    mapper, ctx = mapper_and_context
    ctx.SetAbstractState(0, mapper.retargeter.initial_state())
    port = mapper.GetInputPort("human_frame")
    for f in sequence:
        port.FixValue(ctx, Value[object](f))
        mapper.ExecuteForcedEvents(ctx)
        out = {name: mapper.GetOutputPort(name).Eval(ctx) for name in OUTPUTS}
        assert all(np.all(np.isfinite(v)) for v in out.values())
        q = out["q_desired"]
        assert np.all(q >= targets.q_lower) and np.all(q <= targets.q_upper)
        assert polygon.signed_distance(mapper.retargeter.safe_polygon,
                                       out["p_WCoM_desired"]) >= -1e-9
        assert out["contact_mode"][0] in (0.0, 1.0, 2.0)
