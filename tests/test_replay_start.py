"""The start of a replay (retargeting/targets.py start_frame, the mapper's
start blend): the references are deltas from the operator's start (eq. 2-3,
8), so a calibration frame that is not the operator's pose where the take
begins (an MVNX export's: the body model's reference layout) is not the
start: the first frame is. What still differs from the robot's start
posture at the first sample (the CoM's place along the feet line, eq. 4-5,
is not a delta) blends in from it over the mapper's blend_s, as a live
start does: no replay starts with a jump."""

import math
import warnings

import numpy as np
import pytest

from icub_teleop.app.kinematic import retarget_kinematic, with_periods
from icub_teleop.app.scenario import load_scenario, load_scenario_motion
from icub_teleop.motion.load import load_motion
from icub_teleop.motion.model import (
    JOINT_INDEX,
    NUM_JOINTS,
    CalibrationFrame,
    HumanMotion,
)
from icub_teleop.motion.synthetic import Skeleton, make_motion
from icub_teleop.retargeting import (
    BLEND,
    TRACK,
    WAIT,
    HumanStart,
    MapperTick,
    RetargetingConfig,
    RobotTargets,
    calibration_problem,
    start_frame,
)
from icub_teleop.robot.icub import JOINT_NAMES, load_robot_config
from icub_teleop.robot.start_posture import load_start_posture
from icub_teleop.robot.station import MakeKinematicPlant

MVNX = ("inria_7x10_kicking-003.mvnx", "andresfr_test_mocap.mvnx")
T = 0.004  # the controller tick [s]
PEAK_SLOPE = 1.875  # max of d smootherstep / ds


@pytest.fixture(scope="module")
def targets() -> RobotTargets:
    cfg = load_robot_config()
    plant, icub = MakeKinematicPlant(cfg)
    return RobotTargets.from_plant(plant, icub, load_start_posture(cfg.robot))


def _replay(path: str, end_s: float = 1.2):
    """The replay scenario's kinematic references of `path` over [0, end_s]
    at the controller tick (the recording after its 0.5 s lead-in)."""
    sc = load_scenario("replay")
    sc.motion.source = str(path)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        motion = load_scenario_motion(sc)
    sc = with_periods(sc, T)
    return sc, motion, retarget_kinematic(motion, sc, period_s=T, end_s=end_s)


@pytest.mark.parametrize("name", MVNX)
def test_an_mvnx_replay_starts_in_the_start_posture_without_a_step(shared_data, name, targets):
    """Both MVNX exports' calibration frames stand elsewhere than their
    first frames (kicking: 1.3 m away and turned 156 deg; andresfr: its
    ground 0.79 m higher): the first frame is the start, so the first
    references are the start posture's (joints, base height and
    orientation), and the CoM, whose place along the feet line is not a
    delta, reaches the first frame's over the blend, never faster than the
    quintic blend moves it."""
    path = shared_data / "mvnx" / name
    sc, motion, res = _replay(path)
    problem = calibration_problem(motion)
    assert problem is not None and "from the first frame's" in problem
    assert start_frame(motion, "auto").index == 0
    assert start_frame(motion, "first_frame").index == 0
    assert start_frame(motion, "calibration").index == -1  # forced: the reference layout
    t = res["t"]
    hold = t <= sc.motion.hold_start_s  # the operator holds the first frame
    q0, com0, base0 = res["q_desired"][0], res["p_WCoM_desired"][0], res["base_ref"][0]
    np.testing.assert_array_equal(q0, targets.q_start)
    # through the lead-in: joints and base stay at the start, the CoM blends
    np.testing.assert_allclose(res["q_desired"][hold], np.broadcast_to(q0, (hold.sum(), 32)),
                               rtol=0, atol=1e-12)
    np.testing.assert_allclose(res["base_ref"][hold], np.broadcast_to(base0, (hold.sum(), 4)),
                               rtol=0, atol=1e-12)
    blend_s = sc.retargeting.blend_s
    com = res["p_WCoM_desired"][hold]
    offset = float(np.max(np.abs(com[-1] - com0)))  # the first frame's CoM, reached
    assert offset > 0.005  # a real offset blended in, not a trivial case
    steps = np.abs(np.diff(com, axis=0)).max(axis=1)
    assert steps.max() <= PEAK_SLOPE * offset * T / blend_s * 1.001
    mode = res["mapper_input"][:, 0]
    assert mode[1] == BLEND and mode[np.argmax(t > sc.motion.hold_start_s + 2 * T)] == TRACK
    # after the lead-in, every reference moves only as the operator does:
    # no step beyond the recording's own
    for key, bound in (("base_ref", math.radians(3.0)), ("p_WCoM_desired", 0.005)):
        assert np.abs(np.diff(res[key], axis=0)).max() < bound, key


def test_the_yarp_takes_calibration_is_their_first_frame(shared_data):
    """A YARP dump's calibration is its first sample: the start stays the
    calibration (its joint angles, as before)."""
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        m = load_motion(str(shared_data / "yarp" / "N-knee"))
    assert calibration_problem(m) is None
    assert start_frame(m).index == -1
    assert HumanStart.from_motion(m).source.endswith("(calibration)")


def test_synthetic_operators_start_in_their_calibration_without_a_blend(targets):
    """The synthetic scenarios start in their calibration pose: the first
    references are taken at once, as before (no blend, tracking from the
    first tick)."""
    m = make_motion("squat")
    assert calibration_problem(m) is None and start_frame(m).index == -1
    tick = MapperTick.for_motion(targets, m)
    rstate, sstate = tick.initial_state()
    rstate, sstate = tick.tick(rstate, sstate, (m.frame(0),), 0.0)
    assert sstate.mode == TRACK and sstate.blends == 0
    np.testing.assert_array_equal(sstate.refs.q_desired, targets.q_start)


def _two_frame_motion(cal_ja: np.ndarray, first_ja: np.ndarray, shift_m=(0.0, 0.0)):
    """A still operator in `first_ja` (1 s at 100 Hz), calibrated in
    `cal_ja`, the calibration's pelvis shifted by shift_m [m] (xy)."""
    skel = Skeleton(1.75)
    p0 = np.array([0.0, 0.0, skel.pelvis_height])
    q0 = np.array([1.0, 0.0, 0.0, 0.0])
    p_WS, q_WS = skel.forward_kinematics(p0, q0, first_ja[None])
    p_c, q_c = skel.forward_kinematics(p0 + [*shift_m, 0.0], q0, cal_ja[None])
    n = 100
    rep = lambda a: np.repeat(a, n, axis=0)  # noqa: E731
    return HumanMotion(
        t=np.arange(n) / 100.0, joint_angles=rep(first_ja[None]), p_WS=rep(p_WS),
        quat_WS=rep(q_WS), p_WCoM=rep(skel.com(p_WS, q_WS)), source="test", rate_hz=100.0,
        calibration=CalibrationFrame(kind="npose", p_WS=p_c[0], quat_WS=q_c[0],
                                     pelvis_height=skel.pelvis_height, joint_angles=cal_ja))


def test_a_calibration_in_another_pose_blends_the_first_references_in(targets):
    """A calibration at the take's place whose pose the operator left (the
    head turned 20 deg at the first frame): it stays the start (eq. 2), and
    the neck's first reference, 20 deg from the start posture, blends in
    over blend_s instead of jumping, at most at the quintic's peak rate."""
    cal = np.zeros((NUM_JOINTS, 3))
    first = cal.copy()
    first[JOINT_INDEX["jC1Head"], 1] = math.radians(20.0)
    m = _two_frame_motion(cal, first)
    assert calibration_problem(m) is None
    cfg = RetargetingConfig()
    tick = MapperTick.for_motion(targets, m, cfg)
    rstate, sstate = tick.initial_state()
    assert sstate.mode == WAIT
    j = JOINT_NAMES.index("neck_yaw")
    q, modes = [], []
    for k in range(int(1.0 / T)):
        now = k * T
        frames = (m.frame_at(now),) if k % 2 == 0 else ()
        rstate, sstate = tick.tick(rstate, sstate, frames, now)
        q.append(sstate.refs.q_desired[j] - targets.q_start[j])
        modes.append(sstate.mode)
    q = np.degrees(np.array(q))
    assert q[0] == pytest.approx(0.0, abs=1e-9) and modes[0] == BLEND
    assert q[-1] == pytest.approx(20.0, abs=1e-9) and modes[-1] == TRACK
    assert np.abs(np.diff(q)).max() <= PEAK_SLOPE * 20.0 * T / cfg.blend_s * 1.001
    assert np.all(np.diff(q) >= -1e-12)  # monotonic: no overshoot
    assert sstate.blends == 1


def test_a_calibration_elsewhere_is_not_the_start():
    """Each way a calibration can disagree with the first frame names
    itself; the first frame is then the start."""
    zeros = np.zeros((NUM_JOINTS, 3))
    far = zeros.copy()
    far[JOINT_INDEX["jRightElbow"], 1] = math.radians(90.0)  # a real N-pose's pronation
    for m, what in ((_two_frame_motion(zeros, zeros, (1.0, 0.0)), "pelvis position"),
                    (_two_frame_motion(zeros, far), "joint angle")):
        assert what in calibration_problem(m)
        assert start_frame(m).index == 0
        assert "first frame: the calibration's" in HumanStart.from_motion(m).source
    assert start_frame(_two_frame_motion(zeros, zeros, (0.1, 0.0))).index == -1
