"""Retargeting on the real Xsens recordings of ../shared/data (skipped when
the folder is absent): base height (eq. 8-11), CoM path (eq. 4-7), joint
ranges, contact mode, and the MVN facts the joint map relies on."""

from __future__ import annotations

import warnings
from functools import lru_cache

import numpy as np
import pytest
from pydrake.multibody.plant import MultibodyPlant

from icub_teleop.geometry import polygon
from icub_teleop.geometry.rotations import quat_to_matrix
from icub_teleop.motion.model import JOINT_INDEX, SEGMENT_INDEX, HumanMotion
from icub_teleop.motion.mvnx import read_mvnx
from icub_teleop.motion.yarp_dump import read_yarp_dump
from icub_teleop.retargeting import (
    DOUBLE_SUPPORT,
    LEFT_SUPPORT,
    RIGHT_SUPPORT,
    HumanStart,
    Retargeter,
    RetargetingConfig,
    RobotTargets,
    com_offset,
    foot_heights,
    foot_points,
    load_joint_map,
    retarget_motion,
    wrap_angle,
)
from icub_teleop.robot.icub import (
    JOINT_NAMES,
    AddIcub,
    IcubModel,
    joint_groups,
    load_robot_config,
)
from icub_teleop.robot.start_posture import load_start_posture, set_start_posture

TAKES = ("N-box", "N-knee", "N-oneFoot", "N-shift", "N-squat", "N-squat2", "N-yoga",
         "Nhandling", "Nhandlinwalk", "Ntorso", "Nupperbody", "Tbottle", "Tpipe", "Tsquat")
UPPER_BODY = [j for g in ("torso", "head", "left_arm", "right_arm") for j in joint_groups()[g]]


@pytest.fixture(scope="module")
def robot():
    """(plant, context at the start posture, IcubModel, RobotTargets)."""
    cfg = load_robot_config()
    plant = MultibodyPlant(0.0)
    inst = AddIcub(plant, None, cfg)
    plant.Finalize()
    icub = IcubModel.from_plant(plant, inst, cfg)
    posture = load_start_posture(cfg.robot)
    ctx = plant.CreateDefaultContext()
    set_start_posture(plant, ctx, icub, posture)
    return plant, ctx, icub, RobotTargets.from_plant(plant, icub, posture)


@lru_cache(maxsize=None)
def _take(folder: str) -> HumanMotion:
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # gap warnings of the reader
        return read_yarp_dump(folder)


def take(shared_data, name: str) -> HumanMotion:
    return _take(str(shared_data / "yarp" / name))


def run(robot, motion: HumanMotion, config: RetargetingConfig | None = None):
    targets = robot[3]
    r = Retargeter(targets, config or RetargetingConfig(), None, HumanStart.from_motion(motion))
    return r, retarget_motion(r, motion)


# --- the MVN facts the direction tests start from -----------------------------

def test_real_npose_forearms_are_pronated(shared_data):
    """Every real N-pose start has the MVN elbow axial angle near +90 deg
    (forearm pronated, palm facing the thigh): the start the direction tests
    use, and the reason the wrist's MVN z (flexion) axis points forward there."""
    for name in TAKES:
        if not name.startswith("N"):
            continue
        ja = np.degrees(take(shared_data, name).joint_angles[0])
        for side in ("Left", "Right"):
            assert 60.0 < ja[JOINT_INDEX[f"j{side}Elbow"], 1] < 120.0, (name, side)
            assert abs(ja[JOINT_INDEX[f"j{side}Wrist"], 1]) < 20.0, (name, side)


def test_real_mvnx_forearm_frames_have_the_wrist_flexion_axis_forward(shared_data):
    """In the MVNX export (orientations and joint angles agree there), arms
    hanging: the upper arm's y axis (elbow flexion axis) is lateral, the
    forearm's and hand's y axes (wrist flexion axis) point forward/backward."""
    m = read_mvnx(shared_data / "mvnx" / "inria_7x10_kicking-003.mvnx")
    R = quat_to_matrix(m.quat_WS[0])
    R_P = R[SEGMENT_INDEX["Pelvis"]]
    for side in ("Left", "Right"):
        y = lambda seg: R_P.T @ R[SEGMENT_INDEX[f"{side}{seg}"]][:, 1]  # noqa: E731
        assert abs(y("UpperArm")[1]) > 0.9
        assert abs(y("ForeArm")[0]) > 0.9 and abs(y("Hand")[0]) > 0.9
        assert 60 < np.degrees(m.joint_angles[0, JOINT_INDEX[f"j{side}Elbow"], 1]) < 120


# --- base height (eq. 8-11) -----------------------------------------------------

@pytest.mark.parametrize("name", ["N-squat", "N-squat2"])
def test_squat_drops_the_base_by_alpha_times_the_pelvis_drop(shared_data, robot, name):
    plant, ctx, icub, targets = robot
    m = take(shared_data, name)
    r, out = run(robot, m)
    # alpha from first principles: root_link above the soles / operator's pelvis height
    z_B = plant.GetBodyByName("root_link").EvalPoseInWorld(ctx).translation()[2]
    z_sole = plant.GetFrameByName("l_sole").CalcPoseInWorld(ctx).translation()[2]
    alpha = (z_B - z_sole) / m.pelvis_height()
    assert r.alpha(HumanStart.from_motion(m)) == pytest.approx(alpha, rel=1e-6)
    pelvis = m.p_WS[:, SEGMENT_INDEX["Pelvis"], 2]
    drop_H = pelvis[0] - pelvis
    drop_R = out["base_ref"][0, 0] - out["base_ref"][:, 0]
    i = int(np.argmax(drop_H))
    assert drop_H[i] > 0.3  # a deep squat
    assert drop_R[i] == pytest.approx(alpha * drop_H[i], rel=0.01)
    assert np.max(np.abs(drop_R - alpha * drop_H)) <= 0.01 * alpha * drop_H[i]
    assert out["base_ref"][0, 0] == pytest.approx(targets.p_WB_start[2], abs=1e-12)


# --- CoM (eq. 4-7) --------------------------------------------------------------

def robot_offsets(targets: RobotTargets, p_WCoM_desired: np.ndarray) -> np.ndarray:
    L, R = targets.p_WSoles
    return np.array([com_offset(p, L, R) for p in p_WCoM_desired])


def human_offsets(m: HumanMotion) -> np.ndarray:
    out = []
    for i in range(m.num_samples):
        f = foot_points(m.p_WS[i])
        out.append(com_offset(m.p_WCoM[i], f[0], f[1]))
    return np.array(out)


def assert_inside(r: Retargeter, targets: RobotTargets, p: np.ndarray) -> None:
    assert np.all(polygon.signed_distance(r.safe_polygon, p) >= -1e-9)
    margin = r.config.com.robot_margin_m
    assert np.all(polygon.signed_distance(targets.support, p) >= margin - 1e-9)


def _eq5_config() -> RetargetingConfig:
    """A robot CoM margin under half a sole's width (2.7 cm), so that the
    ends of the feet line are inside the safe polygon and eq. (5) is exact
    all the way onto each foot (the default 5.5 cm sideways clamps at
    o ~ 0.2 / 0.8); the same margin every way."""
    cfg = RetargetingConfig()
    cfg.com.robot_margin_m = 0.02
    cfg.com.robot_margin_y_m = -1.0
    return cfg


def test_nshift_moves_the_com_reference_towards_the_right_foot_inside_the_polygon(
        shared_data, robot):
    targets = robot[3]
    m = take(shared_data, "N-shift")
    r, out = run(robot, m, _eq5_config())
    o_R, o_H = robot_offsets(targets, out["p_WCoM_desired"]), human_offsets(m)
    assert_inside(r, targets, out["p_WCoM_desired"])
    # eq. (5): the robot's offset along its feet line is the human's
    assert o_R == pytest.approx(np.clip(o_H, 0, 1), abs=1e-9)
    # the operator starts in the middle and shifts onto the right foot
    # (the recording ends there)
    assert 0.4 < o_R[0] < 0.6 and o_R.max() > 0.85
    assert o_R[-1] - o_R[0] > 0.3


@pytest.mark.parametrize("name,foot,back", [("N-yoga", "right", True),
                                            ("N-oneFoot", "left", False)])
def test_com_reference_goes_onto_one_foot_and_back(shared_data, robot, name, foot, back):
    """N-yoga: onto the right foot (the left one lifted high) and back to the
    middle; N-oneFoot: onto the left foot, where the recording ends."""
    targets = robot[3]
    m = take(shared_data, name)
    r, out = run(robot, m, _eq5_config())
    o_R = robot_offsets(targets, out["p_WCoM_desired"])
    assert_inside(r, targets, out["p_WCoM_desired"])
    assert o_R == pytest.approx(np.clip(human_offsets(m), 0, 1), abs=1e-9)
    on_foot = o_R > 0.9 if foot == "right" else o_R < 0.1
    assert on_foot.any()
    assert 0.35 < o_R[0] < 0.65
    if back:
        k = int(np.argmax(on_foot))
        assert k < m.num_samples - 1 and 0.3 < o_R[-1] < 0.7


@pytest.mark.parametrize("name,support,lifted", [("N-oneFoot", LEFT_SUPPORT, 1),
                                                ("N-yoga", RIGHT_SUPPORT, 0)])
def test_contact_mode_follows_the_lifted_foot(shared_data, robot, name, support, lifted):
    m = take(shared_data, name)
    _, out = run(robot, m)
    mode = out["contact_mode"]
    lift = np.array([foot_heights(p) for p in m.p_WS])
    lift -= lift[0]
    lift -= lift.min(axis=1, keepdims=True)
    up = lift[:, lifted] > 0.08  # clearly lifted
    assert up.any()
    assert np.all(mode[up] == support)
    assert mode[0] == DOUBLE_SUPPORT and mode[-1] == DOUBLE_SUPPORT
    down = lift.max(axis=1) < 0.01
    assert np.mean(mode[down] == DOUBLE_SUPPORT) > 0.95


# --- joint ranges ---------------------------------------------------------------

@pytest.mark.parametrize("name", TAKES)
def test_retargeted_joints_stay_within_the_commanded_ranges(shared_data, robot, name):
    targets = robot[3]
    m = take(shared_data, name)
    r, out = run(robot, m)
    q = out["q_desired"]
    assert int(out["frames_rejected"]) == 0
    assert np.all(q >= targets.q_lower - 1e-12) and np.all(q <= targets.q_upper + 1e-12)
    # where not clamped, eq. (2)-(3) hold exactly
    A = load_joint_map().A
    dq = wrap_angle(m.joint_angles - m.start_frame().joint_angles).reshape(m.num_samples, -1)
    q_free = targets.q_start + dq @ A.T
    clamped = (q_free < targets.q_lower) | (q_free > targets.q_upper)
    assert q[~clamped] == pytest.approx(q_free[~clamped], abs=1e-12)
    assert out["clamp_counts"] == pytest.approx(clamped.sum(axis=0))
    upper = [JOINT_NAMES.index(j) for j in UPPER_BODY]
    assert np.all(np.isfinite(q[:, upper]))
