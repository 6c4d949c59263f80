"""The ablation's unclamped CoM map (retargeting.com.clamp false) and the
time-warp motion variant (speed=K)."""

import warnings

import numpy as np
import pytest
from pydrake.multibody.plant import MultibodyPlant

from icub_teleop.errors import MotionDataError
from icub_teleop.geometry import polygon
from icub_teleop.motion.load import load_motion
from icub_teleop.motion.model import HumanFrame
from icub_teleop.motion.synthetic import Skeleton
from icub_teleop.motion.variants import apply_variant, speed_up
from icub_teleop.retargeting import (
    ComConfig,
    HumanStart,
    Retargeter,
    RetargetingConfig,
    RobotTargets,
    foot_points,
    forward_normal,
    map_orthogonal_displacement,
    map_orthogonal_displacement_from_start,
    retarget_motion,
)
from icub_teleop.robot.icub import AddIcub, IcubModel, load_robot_config
from icub_teleop.robot.start_posture import load_start_posture

SKEL = Skeleton(1.75)


@pytest.fixture(scope="module")
def targets() -> RobotTargets:
    cfg = load_robot_config()
    plant = MultibodyPlant(0.0)
    inst = AddIcub(plant, None, cfg)
    plant.Finalize()
    icub = IcubModel.from_plant(plant, inst, cfg)
    return RobotTargets.from_plant(plant, icub, load_start_posture(cfg.robot))


def _npose(com=None) -> HumanFrame:
    ja = np.zeros((22, 3))
    p_WS, q_WS = SKEL.forward_kinematics(np.array([0.0, 0.0, SKEL.pelvis_height]),
                                         np.array([1.0, 0, 0, 0]), ja)
    return HumanFrame(t=0.0, joint_angles=ja, p_WS=p_WS, quat_WS=q_WS,
                      p_WCoM=SKEL.com(p_WS, q_WS) if com is None else np.asarray(com, float),
                      foot_contacts=None, index=0)


NPOSE = _npose()
START = HumanStart.from_frame(NPOSE, pelvis_height=SKEL.pelvis_height, ground_z=0.0,
                              source="synthetic N-pose")


def _map(targets, com_xy, clamp: bool, reference: str = "start"):
    cfg = RetargetingConfig(com=ComConfig(clamp=clamp, orthogonal_reference=reference))
    r = Retargeter(targets, cfg, None, START)
    s = r.step(r.initial_state(), _npose(np.r_[com_xy, 0.9]))
    assert s.frames_mapped == 1
    return r, s.output


def test_eq6_eq7_unclamped_extrapolate_linearly():
    # inside the range: the same numbers as the clamped map, bit for bit
    for d in (-0.04, 0.0, 0.1):
        assert map_orthogonal_displacement(d, 0.05, 0.15, 0.03, 0.05, clamp=False) == \
            map_orthogonal_displacement(d, 0.05, 0.15, 0.03, 0.05)
        assert map_orthogonal_displacement_from_start(d, 0.02, 0.05, 0.15, 0.0, 0.03, 0.05,
                                                      clamp=False) == \
            map_orthogonal_displacement_from_start(d, 0.02, 0.05, 0.15, 0.0, 0.03, 0.05)
    # past the forward end: the clamped map stops at the robot's end, the
    # unclamped one goes on with the same slope
    o_c, d_c = map_orthogonal_displacement(0.35, 0.05, 0.15, 0.03, 0.05)
    o_u, d_u = map_orthogonal_displacement(0.35, 0.05, 0.15, 0.03, 0.05, clamp=False)
    assert (o_c, d_c) == (1.0, pytest.approx(0.05))
    assert o_u == pytest.approx(2.0) and d_u == pytest.approx(2.0 * 0.08 - 0.03)
    _, d_s = map_orthogonal_displacement_from_start(-0.25, 0.02, 0.05, 0.15, 0.0, 0.03, 0.05,
                                                    clamp=False)
    assert d_s < -0.03 - 0.05  # behind the robot's back end, by the back slope


@pytest.mark.parametrize("reference", ["start", "feet_line"])
def test_unclamped_com_map_leaves_the_safe_polygon_where_the_clamped_one_stops(
        targets, reference):
    feet = foot_points(NPOSE.p_WS)
    n = forward_normal(feet[0], feet[1])
    mid = (feet[0, :2] + feet[1, :2]) / 2
    far_left = feet[0, :2] + 1.0 * (feet[0, :2] - feet[1, :2])
    for com_xy in (mid + 0.4 * n, far_left, mid - 0.3 * n):
        r, clamped = _map(targets, com_xy, True, reference)
        _, raw = _map(targets, com_xy, False, reference)
        assert polygon.signed_distance(r.safe_polygon, clamped.p_WCoM_desired) >= -1e-9
        assert polygon.signed_distance(r.safe_polygon, raw.p_WCoM_desired) < -0.02
    # beyond the left foot: o goes on past 0 (eq. 4 unclamped) by the human's ratio
    _, raw = _map(targets, far_left, False, reference)
    assert raw.o == pytest.approx(-1.0, abs=0.02)


def test_unclamped_map_is_the_clamped_one_for_a_balanced_operator(targets):
    _, a = _map(targets, NPOSE.p_WCoM[:2], True)
    _, b = _map(targets, NPOSE.p_WCoM[:2], False)
    np.testing.assert_array_equal(a.p_WCoM_desired, b.p_WCoM_desired)


def test_unclamped_map_on_a_real_take_equals_the_clamped_one_inside_the_polygon(
        targets, shared_data):
    """N-squat's operator never leaves the robot's safe range: the raw mode's
    difference there is the corrector, not the mapper."""
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        m = load_motion(str(shared_data / "yarp" / "N-squat"))
    start = HumanStart.from_motion(m, "calibration")
    out = {}
    for clamp in (True, False):
        r = Retargeter(targets, RetargetingConfig(com=ComConfig(clamp=clamp)), None, start)
        out[clamp] = retarget_motion(r, m)["p_WCoM_desired"]
    inside = np.array([polygon.signed_distance(r.safe_polygon, p) > 1e-6 for p in out[False]])
    assert inside.mean() > 0.5
    np.testing.assert_allclose(out[True][inside], out[False][inside], atol=1e-12)


# --- speed=K ----------------------------------------------------------------------
def _take(shared_data, name="N-squat"):
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        return load_motion(str(shared_data / "yarp" / name))


def test_speed_variant_plays_the_recording_k_times_faster(shared_data):
    m = _take(shared_data)
    for k in (2.0, 0.5, 3.0):
        f = apply_variant(m, f"speed={k:g}")
        assert f.num_samples == m.num_samples
        assert f.duration == pytest.approx(m.duration / k)
        assert f.rate_hz == pytest.approx(m.rate_hz * k)
        np.testing.assert_allclose(np.diff(f.t), np.diff(m.t) / k, rtol=1e-12)
        np.testing.assert_array_equal(f.joint_angles, m.joint_angles)
        np.testing.assert_array_equal(f.p_WCoM, m.p_WCoM)
        assert f.calibration is m.calibration
        assert f.metadata["variant"] == f"speed={k:g}"
    # combined with the other variants, in order
    g = apply_variant(m, "speed=2,compress=1:2:2")
    assert g.duration == pytest.approx(m.duration / 2 - 0.5)


@pytest.mark.parametrize("spec", ["speed=0", "speed=-1", "speed=x", "speed=nan", "speed="])
def test_bad_speed_variants_are_named_errors(shared_data, spec):
    m = _take(shared_data)
    with pytest.raises(MotionDataError, match="speed"):
        apply_variant(m, spec)
    with pytest.raises(MotionDataError):
        speed_up(m, 0.0)
