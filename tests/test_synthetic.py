"""The synthetic operator: skeleton anthropometry, kinematic consistency and
the physical sense of each motion."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays

from icub_teleop.geometry.rotations import quat_from_rpy, quat_to_matrix
from icub_teleop.motion.joint_angles import joint_angles_from_orientations
from icub_teleop.motion.model import (
    FOOT_CONTACT_NAMES,
    JOINT_INDEX,
    JOINT_SEGMENTS,
    NUM_JOINTS,
    SEGMENT_INDEX,
    SEGMENT_NAMES,
    HumanMotion,
)
from icub_teleop.motion.synthetic import (
    CONTACT_HEIGHT,
    MOTIONS,
    SEGMENT_MASS_FRACTIONS,
    Skeleton,
    make_motion,
    segment_com_local,
)

H = 1.75
SKEL = Skeleton(H)


@pytest.fixture(scope="module")
def motions() -> dict[str, HumanMotion]:
    return {name: make_motion(name) for name in MOTIONS}


def contact_point(m: HumanMotion, contact: str) -> np.ndarray:
    """World position (N, 3) of the foot point behind a foot-contact flag."""
    side, part = contact.split("Foot_")
    label = f"p{side}HeelFoot" if part == "Heel" else f"p{side}Toe"
    return SKEL.point_position(m.p_WS, m.quat_WS, label)


def deg(m: HumanMotion, joint: str, axis: int) -> np.ndarray:
    return np.degrees(m.joint_angles[:, JOINT_INDEX[joint], axis])


# --- anthropometry ---------------------------------------------------------

def test_mass_fractions_sum_to_one_and_are_positive():
    assert SEGMENT_MASS_FRACTIONS.shape == (23,)
    assert np.all(SEGMENT_MASS_FRACTIONS > 0)
    assert SEGMENT_MASS_FRACTIONS.sum() == pytest.approx(1.0, abs=1e-12)
    # de Leva (1996) males: the limbs as tabulated, the trunk 43.46 %.
    f = dict(zip(SEGMENT_NAMES, SEGMENT_MASS_FRACTIONS))
    assert f["LeftUpperLeg"] == pytest.approx(0.1416)
    assert f["RightUpperArm"] == pytest.approx(0.0271)
    assert f["LeftFoot"] + f["LeftToe"] == pytest.approx(0.0137)
    trunk = sum(f[s] for s in ("Pelvis", "L5", "L3", "T12", "T8",
                               "RightShoulder", "LeftShoulder"))
    assert trunk == pytest.approx(0.4346)
    assert f["Neck"] + f["Head"] == pytest.approx(0.0694)
    sk = Skeleton(1.6, mass=60.0)
    assert sk.segment_masses.sum() == pytest.approx(60.0)


def test_npose_proportions():
    p, q = SKEL.npose()
    assert np.allclose(q, [1, 0, 0, 0])
    ratio = p[SEGMENT_INDEX["Pelvis"], 2] / H
    assert 0.53 <= ratio <= 0.56
    assert SKEL.point_position(p, q, "pTopOfHead")[2] == pytest.approx(H)
    for label in ("pLeftHeelFoot", "pLeftToe", "pRightHeelFoot", "pRightToe"):
        assert SKEL.point_position(p, q, label)[2] == pytest.approx(0.0, abs=1e-12)
    # hands hang by the sides, below the hips
    hand = SKEL.point_position(p, q, "pRightTopOfHand")
    assert hand[1] < -0.05 * H and 0.35 * H < hand[2] < 0.45 * H
    # whole-body CoM a little above the hips, over the feet (~0.55-0.58 H)
    com = SKEL.com(p, q)
    assert 0.54 * H < com[2] < 0.59 * H
    heel = SKEL.point_position(p, q, "pLeftHeelFoot")[0]
    toe = SKEL.point_position(p, q, "pLeftToe")[0]
    assert heel < com[0] < toe
    assert com[1] == pytest.approx(0.0, abs=1e-12)


def test_arm_span_is_about_height():
    ja = np.zeros((NUM_JOINTS, 3))
    ja[JOINT_INDEX["jRightShoulder"], 0] = np.pi / 2  # abduction (ISB: + on both sides)
    ja[JOINT_INDEX["jLeftShoulder"], 0] = np.pi / 2
    p, q = SKEL.forward_kinematics([0, 0, SKEL.pelvis_height], [1, 0, 0, 0], ja)
    r = SKEL.point_position(p, q, "pRightTopOfHand")
    left = SKEL.point_position(p, q, "pLeftTopOfHand")
    assert r[2] == pytest.approx(left[2]) and r[1] < 0 < left[1]
    assert r[2] == pytest.approx(p[SEGMENT_INDEX["RightUpperArm"], 2])  # horizontal
    span = np.linalg.norm(left - r)
    assert 0.97 * H < span < 1.06 * H


def test_segment_layout_follows_the_mvn_tree():
    p, _ = SKEL.npose()
    for j, (parent, child) in enumerate(JOINT_SEGMENTS):
        assert np.allclose(p[SEGMENT_INDEX[child]] - p[SEGMENT_INDEX[parent]],
                           SKEL.joint_offsets[j])
    # left / right mirror images
    for s in SEGMENT_NAMES:
        if s.startswith("Left"):
            r = SEGMENT_INDEX["Right" + s[4:]]
            assert np.allclose(p[SEGMENT_INDEX[s]] * [1, -1, 1], p[r])
    pts = SKEL.segment_points()
    assert np.allclose(pts["Pelvis"]["jLeftHip"], [0, 0.048 * H, 0])
    assert "jLeftHip" in pts["LeftUpperLeg"] and "pLeftToe" in pts["LeftToe"]


def test_segment_com_local_scales_with_height():
    assert np.allclose(segment_com_local(2.0), segment_com_local(1.0) * 2.0)
    c = segment_com_local(H)[SEGMENT_INDEX["LeftUpperLeg"]]
    assert c == pytest.approx([0, 0, -0.4095 * SKEL.thigh_length])  # de Leva thigh


def test_skeleton_rejects_bad_body_size():
    with pytest.raises(ValueError, match="height"):
        Skeleton(height=0.0)
    with pytest.raises(ValueError, match="mass"):
        Skeleton(mass=-1.0)


# --- kinematics -------------------------------------------------------------

angles = arrays(np.float64, (NUM_JOINTS, 3),
                elements=st.floats(-1.4, 1.4, allow_nan=False))


@settings(max_examples=40, deadline=None)
@given(ja=angles, rpy=arrays(np.float64, 3, elements=st.floats(-3.0, 3.0)))
def test_forward_kinematics_reproduces_joint_angles(ja, rpy):
    """FK then the MVN angle extraction gives back the angles (|abduction| <
    90 deg, the other two in (-pi, pi))."""
    q0 = quat_from_rpy(rpy)
    p, q = SKEL.forward_kinematics(np.array([0.1, -0.2, 0.9]), q0, ja)
    assert np.allclose(np.linalg.norm(q, axis=-1), 1.0, atol=1e-14)
    assert np.all(q[:, 0] >= 0)
    assert np.allclose(joint_angles_from_orientations(q), ja, atol=1e-9)
    # segment lengths are kept whatever the angles
    for j, (parent, child) in enumerate(JOINT_SEGMENTS):
        d = p[SEGMENT_INDEX[child]] - p[SEGMENT_INDEX[parent]]
        assert np.linalg.norm(d) == pytest.approx(np.linalg.norm(SKEL.joint_offsets[j]))


def test_forward_kinematics_is_vectorised():
    rng = np.random.default_rng(3)
    ja = rng.uniform(-1, 1, (2, 5, NUM_JOINTS, 3))
    p0 = rng.uniform(-1, 1, (2, 5, 3))
    q0 = rng.normal(size=(2, 5, 4))
    q0 /= np.linalg.norm(q0, axis=-1, keepdims=True)
    p, q = SKEL.forward_kinematics(p0, q0, ja)
    assert p.shape == (2, 5, 23, 3) and q.shape == (2, 5, 23, 4)
    p1, q1 = SKEL.forward_kinematics(p0[1, 3], q0[1, 3], ja[1, 3])
    assert np.allclose(p[1, 3], p1) and np.allclose(q[1, 3], q1)
    c = SKEL.com(p, q)
    assert c.shape == (2, 5, 3)
    # CoM by hand: mass-weighted segment CoMs in world
    R = quat_to_matrix(q1)
    seg_com = p1 + np.einsum("sij,sj->si", R, SKEL.com_local)
    assert np.allclose(c[1, 3], SKEL.segment_masses @ seg_com / SKEL.mass)


def test_leg_ik_reaches_and_bends_forward():
    hip = np.array([[0.0, 0.0, 0.8], [0.1, 0.05, 0.7]])
    ankle = np.array([[0.05, 0.0, 0.1], [0.0, 0.0, 0.1]])
    R_th, R_sh, excess = SKEL.leg_ik(hip, ankle, np.array([[1.0, 0, 0], [1.0, 0, 0]]))
    assert np.all(excess < 0)
    knee = hip - SKEL.thigh_length * R_th[..., :, 2]
    ank = knee - SKEL.shank_length * R_sh[..., :, 2]
    assert np.allclose(ank, ankle, atol=1e-12)
    # the knee is in front of the hip-ankle line, thigh and shank share the knee axis
    assert np.all(np.cross(ankle - hip, knee - hip)[:, 1] < 0)
    assert np.allclose(R_th[..., :, 1], R_sh[..., :, 1])


# --- every motion -----------------------------------------------------------

@pytest.mark.parametrize("name", MOTIONS)
def test_motion_is_consistent(motions, name):
    m = motions[name]
    assert m.source == f"synthetic:{name}" and m.rate_hz == 240.0
    # "a few seconds" each; arms is slowed to robot joint speeds (~38 s)
    assert 4.0 <= m.duration <= (40.0 if name == "arms" else 13.0)
    assert np.allclose(np.diff(m.t), 1 / 240.0)
    assert np.allclose(SKEL.com(m.p_WS, m.quat_WS), m.p_WCoM, atol=1e-12)
    assert np.allclose(joint_angles_from_orientations(m.quat_WS), m.joint_angles,
                       atol=1e-9, rtol=0)
    p, q = SKEL.forward_kinematics(m.p_WS[:, 0], m.quat_WS[:, 0], m.joint_angles)
    assert np.allclose(p, m.p_WS, atol=1e-12) and np.allclose(q, m.quat_WS, atol=1e-12)
    assert m.foot_contacts.shape == (m.num_samples, 4)
    assert m.foot_contacts.dtype == bool


@pytest.mark.parametrize("name", MOTIONS)
def test_motion_starts_and_ends_in_npose(motions, name):
    m = motions[name]
    cal = m.calibration
    assert cal.kind == "npose" and np.all(cal.joint_angles == 0)
    assert cal.pelvis_height == pytest.approx(0.545 * H) == m.pelvis_height()
    for i in (0, -1):
        assert np.allclose(m.joint_angles[i], 0.0, atol=1e-9)
        assert np.allclose(m.p_WS[i], cal.p_WS, atol=1e-9)
        assert np.all(m.foot_contacts[i])
    assert np.all(np.isclose(m.joint_angles[: int(0.4 * m.rate_hz)], 0.0, atol=1e-9))


@pytest.mark.parametrize("name", MOTIONS)
def test_motion_is_smooth(motions, name):
    """C2 profiles: no joint angle jumps, and finite-difference jerk of every
    segment origin stays bounded (an acceleration step would show as a jerk
    of the order of the step times the 240 Hz rate)."""
    m = motions[name]
    dt = 1.0 / m.rate_hz
    assert np.degrees(np.abs(np.diff(m.joint_angles, axis=0))).max() < 2.0
    jerk = np.linalg.norm(np.diff(m.p_WS, 3, axis=0), axis=-1) / dt**3
    assert jerk.max() < 250.0
    # the pelvis in particular moves like a person, not a robot arm
    acc = np.linalg.norm(np.diff(m.p_WS[:, 0], 2, axis=0), axis=-1) / dt**2
    assert acc.max() < (8.0 if name == "fall_back" else 3.0)  # the fall is caught


@pytest.mark.parametrize("name", MOTIONS)
def test_feet_planted_in_support(motions, name):
    m = motions[name]
    for k, contact in enumerate(FOOT_CONTACT_NAMES):
        pt = contact_point(m, contact)
        on = m.foot_contacts[:, k]
        assert np.all(pt[:, 2] > -1e-9), f"{contact} below the ground"
        assert np.all(pt[on, 2] < CONTACT_HEIGHT)
        slip = np.linalg.norm(pt[on, :2] - pt[0, :2], axis=-1)
        assert slip.max() < 1e-3, f"{contact} slips {slip.max():.4f} m"
    # feet that stay down are flat on the floor, exactly, all along
    flat = {"one_foot": ("Left",), "fall_back": ()}.get(name, ("Left", "Right"))
    for side in flat:
        sole = SKEL.sole_corners(m.p_WS, m.quat_WS, side)
        assert np.allclose(sole[..., 2], 0.0, atol=1e-9)
        assert np.allclose(sole, sole[0], atol=1e-9)


def _lipm_zmp(m: HumanMotion) -> np.ndarray:
    dt = 1.0 / m.rate_hz
    acc = np.gradient(np.gradient(m.p_WCoM, dt, axis=0), dt, axis=0)
    return m.p_WCoM[:, :2] - (m.p_WCoM[:, 2:] / 9.81) * acc[:, :2]


@pytest.mark.parametrize("name", [n for n in MOTIONS if n != "fall_back"])
def test_operator_could_really_do_it(motions, name):
    """Except for the fall, the operator's own (LIPM) ZMP stays inside the
    soles on the ground."""
    m = motions[name]
    zmp = _lipm_zmp(m)
    for i in range(0, m.num_samples, 4):
        corners = []
        for side in ("Left", "Right"):
            c = m.foot_contacts[i, FOOT_CONTACT_NAMES.index(f"{side}Foot_Heel")]
            if c:
                corners.append(SKEL.sole_corners(m.p_WS[i], m.quat_WS[i], side))
        box = np.concatenate(corners)[:, :2]  # feet parallel: the hull is the box
        assert np.all(zmp[i] >= box.min(0) - 1e-6) and np.all(zmp[i] <= box.max(0) + 1e-6), \
            f"t={m.t[i]:.2f}: ZMP {zmp[i]} outside {box.min(0)}..{box.max(0)}"


# --- each motion does what its name says -----------------------------------

def test_n_pose_only_sways(motions):
    m = motions["n_pose"]
    assert np.all(m.foot_contacts)
    assert np.ptp(m.p_WCoM[:, 0]) < 0.02 and np.ptp(m.p_WCoM[:, 1]) < 0.02
    assert np.ptp(m.p_WCoM[:, 0]) > 0.002  # it does sway
    assert np.abs(m.joint_angles).max() < np.radians(15)


def test_squat(motions):
    m = motions["squat"]
    drop = m.p_WS[0, 0, 2] - m.p_WS[:, 0, 2].min()
    assert 0.3 <= drop <= 0.4
    assert deg(m, "jRightKnee", 2).max() > 90 and deg(m, "jLeftKnee", 2).max() > 90
    assert deg(m, "jRightHip", 2).max() > 90  # hip flexion, thighs ~horizontal
    assert np.all(m.foot_contacts)  # heels stay down
    heel = contact_point(m, "LeftFoot_Heel")[0, 0]
    toe = contact_point(m, "LeftFoot_Toe")[0, 0]
    assert np.all((m.p_WCoM[:, 0] > heel + 0.03) & (m.p_WCoM[:, 0] < toe - 0.05))
    # the trunk leans forward: the pelvis pitches forward, the pelvis moves back
    i = int(np.argmin(m.p_WS[:, 0, 2]))
    R = quat_to_matrix(m.quat_WS[i, SEGMENT_INDEX["T8"]])
    assert R[0, 2] > np.sin(np.radians(25))
    assert m.p_WS[i, 0, 0] < -0.1


def test_hip_roll(motions):
    m = motions["hip_roll"]
    assert np.all(m.foot_contacts)
    y_left = m.p_WS[0, SEGMENT_INDEX["LeftFoot"], 1]
    y_right = m.p_WS[0, SEGMENT_INDEX["RightFoot"], 1]
    com_y = m.p_WCoM[:, 1]
    assert com_y.max() > 0.85 * y_left and com_y.min() < 0.85 * y_right
    pelvis_y = m.p_WS[:, 0, 1]
    assert pelvis_y.max() > com_y.max() and pelvis_y.min() < com_y.min()
    # several sways, both ways
    crossings = np.count_nonzero(np.diff(np.sign(com_y[np.abs(com_y) > 0.02])))
    assert crossings >= 4
    # the operator's ZMP is pushed past the foot centres (dynamic, not static)
    zmp_y = _lipm_zmp(m)[:, 1]
    assert zmp_y.max() > y_left + 0.02 and zmp_y.min() < y_right - 0.02
    assert np.abs(deg(m, "jRightHip", 0)).max() > 8  # hip ab/adduction


def test_grasp(motions):
    m = motions["grasp"]
    assert np.all(m.foot_contacts)
    hand = SKEL.point_position(m.p_WS, m.quat_WS, "pRightTopOfHand")
    assert hand[:, 2].min() < 0.2 * H  # reaches down
    assert hand[:, 0].max() > 0.15  # in front of the body
    spine_flexion = sum(deg(m, j, 2) for j in ("jL5S1", "jL4L3", "jL1T12", "jT9T8"))
    assert spine_flexion.max() > 25
    assert deg(m, "jRightKnee", 2).max() > 30
    assert deg(m, "jRightShoulder", 2).max() > 60


def test_arms_cover_their_ranges(motions):
    m = motions["arms"]
    for side in ("Right", "Left"):
        sh = f"j{side}Shoulder"
        assert deg(m, sh, 2).max() > 160 and deg(m, sh, 2).min() < -40  # flex / ext
        assert deg(m, sh, 0).max() > 80  # abduction (below the 90 deg singularity)
        assert deg(m, sh, 1).max() > 60 and deg(m, sh, 1).min() < -60  # int / ext rot
        assert deg(m, f"j{side}Elbow", 2).max() > 130
        w = f"j{side}Wrist"
        assert deg(m, w, 2).max() > 50 and deg(m, w, 2).min() < -50
        assert np.ptp(deg(m, w, 1)) > 100 and np.ptp(deg(m, w, 0)) > 40
    # mirrored: left is the right seen in a mirror
    r = m.p_WS[:, SEGMENT_INDEX["RightHand"]]
    left = m.p_WS[:, SEGMENT_INDEX["LeftHand"]]
    assert np.allclose(left * [1, -1, 1], r, atol=1e-12)
    # legs unmoved
    assert np.all(m.foot_contacts) and np.allclose(m.p_WS[:, 0], m.p_WS[0, 0])


def test_one_foot(motions):
    m = motions["one_foot"]
    c = m.foot_contacts
    assert np.all(c[:, 0]) and np.all(c[:, 1])  # left foot always down
    heel = contact_point(m, "RightFoot_Heel")[:, 2]
    toe = contact_point(m, "RightFoot_Toe")[:, 2]
    up = np.minimum(heel, toe) >= 0.08
    assert up.sum() / m.rate_hz >= 1.0
    assert np.max(np.minimum(heel, toe)) < 0.2
    # one contiguous lift, during which the right foot reports no contact
    assert np.count_nonzero(np.diff(up.astype(int))) == 2
    assert not np.any(c[up, 2]) and not np.any(c[up, 3])
    # ... and the CoM is over the left sole the whole time the right foot is off
    off = ~c[:, 2] & ~c[:, 3]
    sole = SKEL.sole_corners(m.p_WS, m.quat_WS, "Left")
    com = m.p_WCoM
    inside = ((com[:, 0] > sole[:, :, 0].min(1)) & (com[:, 0] < sole[:, :, 0].max(1))
              & (com[:, 1] > sole[:, :, 1].min(1)) & (com[:, 1] < sole[:, :, 1].max(1)))
    assert np.all(inside[off])
    assert np.all(np.abs(com[off, 1] - m.p_WS[0, SEGMENT_INDEX["LeftFoot"], 1]) < 0.02)


def test_fall_back(motions):
    m = motions["fall_back"]
    heel = contact_point(m, "LeftFoot_Heel")[0, 0]
    assert m.p_WCoM[:, 0].min() < heel - 0.08  # well behind the heels
    assert m.p_WS[0, 0, 2] - m.p_WS[:, 0, 2].min() > 0.25  # pelvis drops
    c = m.foot_contacts
    assert np.all(c[:, 0]) and np.all(c[:, 2])  # heels stay down
    assert not np.all(c[:, 1])  # the toes come up
    # it is a fall: the CoM accelerates backwards far beyond what standing allows
    zmp_x = _lipm_zmp(m)[:, 0]
    assert zmp_x.min() < heel - 0.1


# --- the factory --------------------------------------------------------------

def test_make_motion_rejects_unknown_names_and_bad_rates():
    with pytest.raises(ValueError) as e:
        make_motion("moonwalk")
    for name in MOTIONS:
        assert name in str(e.value)
    with pytest.raises(ValueError, match="rate"):
        make_motion("squat", rate_hz=0.0)
    with pytest.raises(ValueError, match="height"):
        make_motion("squat", height=-1.0)


@pytest.mark.parametrize("name", ["squat", "one_foot", "fall_back"])
def test_motion_scales_with_height(motions, name):
    """A shorter operator does the same motion: same joint angles, all
    positions scaled."""
    m = motions[name]
    s = make_motion(name, height=1.5, mass=55.0)
    k = 1.5 / H
    assert s.num_samples == m.num_samples
    assert np.allclose(s.joint_angles, m.joint_angles, atol=1e-8)
    assert np.allclose(s.p_WS, k * m.p_WS, atol=1e-9)
    assert np.allclose(s.p_WCoM, k * m.p_WCoM, atol=1e-9)
    assert s.pelvis_height() == pytest.approx(k * m.pelvis_height())


def test_motion_is_a_function_of_time_not_of_samples(motions):
    m = motions["hip_roll"]
    s = make_motion("hip_roll", rate_hz=60.0)
    assert s.rate_hz == 60.0 and s.duration == pytest.approx(m.duration)
    assert np.allclose(s.t, m.t[::4])
    assert np.allclose(s.joint_angles, m.joint_angles[::4], atol=1e-8)
    assert np.allclose(s.p_WCoM, m.p_WCoM[::4], atol=1e-9)


# --- command line -------------------------------------------------------------

def test_cli_synth_writes_an_mvnx_that_reads_back(tmp_path, capsys):
    mvnx = pytest.importorskip("icub_teleop.motion.mvnx")
    from icub_teleop.app.cli import main

    out = tmp_path / "one_foot.mvnx"
    assert main(["synth", "one_foot", "--out", str(out), "--rate", "60",
                 "--height", "1.6"]) == 0
    line = capsys.readouterr().out.strip()
    assert str(out) in line and "one_foot" in line and "\n" not in line
    back = mvnx.read_mvnx(out)
    ref = make_motion("one_foot", height=1.6, rate_hz=60.0)
    assert back.num_samples == ref.num_samples
    assert back.rate_hz == pytest.approx(60.0)
    assert np.allclose(back.joint_angles, ref.joint_angles, atol=1e-6)
    assert np.allclose(back.p_WS, ref.p_WS, atol=1e-6)
    assert np.allclose(back.p_WCoM, ref.p_WCoM, atol=1e-6)


def test_cli_synth_unknown_motion_is_a_user_error(tmp_path, capsys):
    from icub_teleop.app.cli import main

    assert main(["synth", "moonwalk", "--out", str(tmp_path / "x.mvnx")]) == 2
    err = capsys.readouterr().err
    assert "moonwalk" in err and "squat" in err
    assert not (tmp_path / "x.mvnx").exists()
