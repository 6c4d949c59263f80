"""The IK tasks (control.tasks), the kinematics they read (control.kinematics)
and the joint limits (control.limits): Jacobians against finite
differences, rotations, joint limits."""

import numpy as np
import pytest
from pydrake.math import RollPitchYaw
from pydrake.multibody.tree import JacobianWrtVariable

from icub_teleop.control.kinematics import RobotKinematics
from icub_teleop.control.limits import JointLimits
from icub_teleop.control.tasks import (
    BaseTask,
    ComTask,
    FramePoseTask,
    JointReference,
    PostureTask,
)
from icub_teleop.geometry.rotations import (
    matrix_to_quat,
    quat_exp,
    quat_multiply,
    quat_to_matrix,
    rotation_log,
)
from icub_teleop.robot.station import MakeKinematicPlant


@pytest.fixture(scope="module")
def kin():
    plant, icub = MakeKinematicPlant()
    return RobotKinematics(plant, icub)


def random_configuration(kin: RobotKinematics, rng) -> np.ndarray:
    """A random base pose and joint angles inside the commanded ranges."""
    q = kin.q.copy()
    quat = rng.standard_normal(4)
    q[kin.quat_slice] = quat / np.linalg.norm(quat)
    q[kin.pos_slice] = rng.uniform(-0.5, 0.5, 3) + [0, 0, 0.6]
    q[kin.joint_q_index] = rng.uniform(kin.icub.q_lower, kin.icub.q_upper)
    return q


def all_tasks(kin: RobotKinematics) -> list:
    icub = kin.icub
    return [
        FramePoseTask("lFoot", kin, "l_sole", gain=1.0),
        FramePoseTask("rFoot_local", kin, "r_sole", gain=1.0, expressed_in="local"),
        FramePoseTask("hand_xz_rz", kin, "l_hand", gain=1.0, rows=["rz", "x", "z"]),
        FramePoseTask("head_local_rx_y", kin, "head", gain=1.0, rows=["rx", "y"],
                      expressed_in="local"),
        ComTask("com_xy", kin, gain=1.0),
        ComTask("com_xyz", kin, gain=1.0, rows=["x", "y", "z"]),
        BaseTask("base", kin, gain=1.0),
        BaseTask("base_height_yaw", kin, gain=1.0, rows=["height", "yaw"]),
        PostureTask("torso_arm", kin, PostureTask.joints_of(icub, ["torso", "left_arm"]), gain=1.0),
        PostureTask("legs", kin, PostureTask.joints_of(icub, ["left_leg", "right_leg"]), gain=1.0),
    ]


def test_jacobians_match_finite_differences(kin):
    """At random configurations, with the reference at the current value
    (e = 0), e(q (+) h u) - e(q (-) h u) = -2 h J u + O(h^3) for random u."""
    rng = np.random.default_rng(7)
    tasks = all_tasks(kin)
    h = 1e-6
    for _ in range(6):
        q = random_configuration(kin, rng)
        for task in tasks:
            kin.set_positions(q)
            task.hold_current(kin)
            J, e0 = task.evaluate(kin)
            assert J.shape == (task.dim, 38)
            np.testing.assert_allclose(e0, 0.0, atol=1e-9)
            for _ in range(3):
                u = rng.standard_normal(38)
                kin.set_positions(kin.integrate(q, u, h))
                e_plus = task.evaluate(kin)[1]
                kin.set_positions(kin.integrate(q, u, -h))
                e_minus = task.evaluate(kin)[1]
                fd = -(e_plus - e_minus) / (2 * h)
                Ju = J @ u
                np.testing.assert_allclose(fd, Ju, atol=1e-6 * (1 + np.abs(Ju).max()),
                                           err_msg=task.name)


def test_com_jacobian_from_the_mass_matrix_is_drakes(kin):
    rng = np.random.default_rng(13)
    for _ in range(5):
        kin.set_positions(random_configuration(kin, rng))
        np.testing.assert_allclose(kin.com_jacobian(), kin.com_jacobian_drake(), atol=1e-12)


def test_base_pose_and_jacobian_from_q_are_drakes(kin):
    """The base's pose read from q and its constant Jacobian (v's first six
    rows) equal Drake's CalcPoseInWorld and CalcJacobianSpatialVelocity at
    random configurations, and the base task's rows are that constant."""
    assert kin.base_from_q
    rng = np.random.default_rng(17)
    base = BaseTask("base", kin, gain=1.0)
    J_const = base.constant_jacobian(kin)
    for _ in range(5):
        kin.set_positions(random_configuration(kin, rng))
        R, p = kin.frame_pose(kin.base_frame)
        X = kin.base_frame.CalcPoseInWorld(kin.context)
        np.testing.assert_allclose(R, X.rotation().matrix(), rtol=0, atol=1e-15)
        np.testing.assert_array_equal(p, X.translation())
        J = kin.plant.CalcJacobianSpatialVelocity(
            kin.context, JacobianWrtVariable.kV, kin.base_frame, np.zeros(3),
            kin.world_frame, kin.world_frame).take(kin.v_columns, axis=1)
        np.testing.assert_allclose(kin.frame_jacobian(kin.base_frame), J, rtol=0, atol=1e-15)
        np.testing.assert_allclose(base.evaluate(kin)[0], J_const, rtol=0, atol=0)
        base.set_reference(np.array([0.5, 0.1, -0.2, 0.3]))
        np.testing.assert_array_equal(base.rhs(kin), base.target(kin)[1])


def test_posture_references_shared_or_own_give_the_same_rows(kin):
    """A JointReference shared by several posture tasks, a (32,) and a
    (dim,) reference of their own: the same Jacobian rows and b."""
    rng = np.random.default_rng(19)
    icub = kin.icub
    kin.set_positions(random_configuration(kin, rng))
    q_ref, qd_ref = rng.uniform(icub.q_lower, icub.q_upper), rng.uniform(-1, 1, 32)
    shared = JointReference(q_ref, qd_ref)
    a = PostureTask("a", kin, PostureTask.joints_of(icub, ["torso", "head"]), gain=3.0)
    b = PostureTask("b", kin, PostureTask.joints_of(icub, ["left_arm"]), gain=5.0)
    a.set_shared_reference(shared)
    rhs_a = a.target(kin)[1]
    for t in (a, b):
        t.set_shared_reference(shared)
        J, rhs = t.target(kin)
        idx = t.joint_indices
        t.set_reference(q_ref, qd_ref)
        np.testing.assert_array_equal(t.target(kin)[1], rhs)
        t.set_reference(q_ref[idx], qd_ref[idx])
        np.testing.assert_array_equal(t.target(kin)[1], rhs)
        np.testing.assert_array_equal(t.q_ref, q_ref[idx])
        np.testing.assert_array_equal(t.feedforward, qd_ref[idx])
        np.testing.assert_array_equal(t.constant_jacobian(kin), J)
    q_ref[:] = 0.0  # JointReference copied it
    a.set_shared_reference(shared)
    np.testing.assert_array_equal(a.target(kin)[1], rhs_a)
    with pytest.raises(ValueError, match="32 values"):
        JointReference(np.zeros(31))
    with pytest.raises(ValueError, match="expected 32 or"):
        a.set_reference(np.zeros(5))


def test_position_errors_are_exact_differences_with_any_reference(kin):
    """CoM, base height and posture errors are reference minus value, away from zero too."""
    rng = np.random.default_rng(3)
    q = random_configuration(kin, rng)
    kin.set_positions(q)
    icub = kin.icub
    com = ComTask("com", kin, gain=2.0, rows=["x", "y", "z"])
    p_ref = rng.standard_normal(3)
    com.set_reference(p_ref, [0.1, 0.2, 0.3])
    J, b = com.target(kin)
    np.testing.assert_allclose(b, 2.0 * (p_ref - kin.com_position()) + [0.1, 0.2, 0.3])
    posture = PostureTask("arm", kin, PostureTask.joints_of(icub, ["right_arm"]), gain=3.0)
    q_ref = rng.uniform(icub.q_lower, icub.q_upper)
    posture.set_reference(q_ref, np.ones(32))
    J, b = posture.target(kin)
    rows = icub.group_indices("right_arm")
    np.testing.assert_allclose(b, 3.0 * (q_ref[rows] - kin.joint_positions()[rows]) + 1.0)
    np.testing.assert_array_equal(J[:, 6 + rows], np.eye(len(rows)))
    assert np.count_nonzero(J) == len(rows)
    base = BaseTask("base", kin, gain=1.0)
    base.set_reference(np.array([0.3, 0.0, 0.0, 0.0]))
    R_WB, p_WB = kin.frame_pose(kin.base_frame)
    assert base.evaluate(kin)[1][0] == pytest.approx(0.3 - p_WB[2])


def test_base_task_reference_is_drake_roll_pitch_yaw(kin):
    rng = np.random.default_rng(5)
    q = random_configuration(kin, rng)
    kin.set_positions(q)
    R_WB, p_WB = kin.frame_pose(kin.base_frame)
    rpy = RollPitchYaw(R_WB).vector()
    base = BaseTask("base", kin, gain=1.0)
    base.set_reference(np.concatenate([[p_WB[2]], rpy]))
    np.testing.assert_allclose(base.evaluate(kin)[1], 0.0, atol=1e-9)
    # a yaw offset of 0.1 rad shows as +0.1 about world z
    base.set_reference(np.concatenate([[p_WB[2]], rpy + [0, 0, 0.1]]))
    e = base.evaluate(kin)[1]
    R_ref = RollPitchYaw(rpy + [0, 0, 0.1]).ToRotationMatrix().matrix()
    np.testing.assert_allclose(e[1:], rotation_log(R_ref @ R_WB.T), atol=1e-12)


def test_rotation_log_inverts_the_exponential_map():
    rng = np.random.default_rng(11)
    for angle in [0.0, 1e-9, 1e-4, 0.3, 2.0, np.pi - 1e-3, np.pi - 1e-6, np.pi]:
        for _ in range(5):
            axis = rng.standard_normal(3)
            r = angle * axis / np.linalg.norm(axis)
            R = quat_to_matrix(quat_exp(r), normalize=True)
            np.testing.assert_allclose(R @ R.T, np.eye(3), atol=1e-12)
            r2 = rotation_log(R)
            np.testing.assert_allclose(quat_to_matrix(quat_exp(r2), normalize=True), R, atol=1e-9)
            if angle < np.pi - 1e-3:
                np.testing.assert_allclose(r2, r, atol=1e-9)


def test_quaternion_helpers_agree_with_drake():
    rng = np.random.default_rng(2)
    for _ in range(10):
        a, b = rng.standard_normal(4), rng.standard_normal(4)
        a, b = a / np.linalg.norm(a), b / np.linalg.norm(b)
        np.testing.assert_allclose(quat_to_matrix(quat_multiply(a, b), normalize=True),
                                   quat_to_matrix(a, normalize=True) @ quat_to_matrix(b, normalize=True), atol=1e-12)
        R = quat_to_matrix(a, normalize=True)
        np.testing.assert_allclose(quat_to_matrix(matrix_to_quat(R), normalize=True), R, atol=1e-12)


def test_integrate_keeps_a_unit_quaternion_and_moves_the_base_as_asked(kin):
    rng = np.random.default_rng(4)
    q = random_configuration(kin, rng)
    v = rng.standard_normal(38)
    q1 = kin.integrate(q, v, 0.01)
    assert np.linalg.norm(q1[kin.quat_slice]) == pytest.approx(1.0, abs=1e-14)
    np.testing.assert_allclose(q1[kin.pos_slice], q[kin.pos_slice] + 0.01 * v[3:6])
    np.testing.assert_allclose(q1[kin.joint_q_index], q[kin.joint_q_index] + 0.01 * v[6:])
    R0, R1 = (quat_to_matrix(x[kin.quat_slice], normalize=True) for x in (q, q1))
    np.testing.assert_allclose(rotation_log(R1 @ R0.T), 0.01 * v[:3], atol=1e-12)


def test_joint_limit_bounds_keep_the_next_position_in_range(kin):
    icub = kin.icub
    rng = np.random.default_rng(9)
    dt = 0.004
    for gain in (0.5, 1.0):
        limits = JointLimits.from_model(icub, gain)
        for _ in range(50):
            # inside, and outside the range by up to 0.5 rad
            q = rng.uniform(icub.q_lower - 0.5, icub.q_upper + 0.5)
            lo, hi = limits.velocity_bounds(q, dt)
            assert np.all(lo <= hi)
            assert np.all(np.abs(lo) <= icub.v_limit) and np.all(np.abs(hi) <= icub.v_limit)
            inside = (q >= icub.q_lower) & (q <= icub.q_upper)
            for v in (lo, hi):
                q1 = q + v * dt
                assert np.all(q1[inside] >= icub.q_lower[inside] - 1e-12)
                assert np.all(q1[inside] <= icub.q_upper[inside] + 1e-12)
            # from outside, every allowed speed moves back towards the range
            below, above = q < icub.q_lower, q > icub.q_upper
            assert np.all(lo[below] > 0) and np.all(hi[above] < 0)


def test_task_arguments_are_checked(kin):
    with pytest.raises(ValueError, match="rows"):
        FramePoseTask("f", kin, "l_sole", gain=1.0, rows=["x", "w"])
    with pytest.raises(ValueError, match="expressed_in"):
        FramePoseTask("f", kin, "l_sole", gain=1.0, expressed_in="base")
    with pytest.raises(ValueError, match="rows"):
        ComTask("c", kin, gain=1.0, rows=["x", "x"])
    with pytest.raises(ValueError, match="gain"):
        ComTask("c", kin, gain=-1.0)
    with pytest.raises(ValueError, match="weight"):
        BaseTask("b", kin, gain=1.0, weight=0.0)
    with pytest.raises(ValueError, match="unknown joint group"):
        PostureTask.joints_of(kin.icub, ["tail"])
    with pytest.raises(ValueError, match="expected 32 or 7"):
        PostureTask("p", kin, PostureTask.joints_of(kin.icub, ["left_arm"]),
                    gain=1.0).set_reference(np.zeros(5))
    with pytest.raises(ValueError, match="(q_lower < q_upper|gain)"):
        JointLimits(np.zeros(3), np.ones(3), np.ones(3), gain=1.5)


def test_rpy_to_matrix_is_drakes_roll_pitch_yaw():
    """The closed form Rz(yaw) Ry(pitch) Rx(roll) equals Drake's
    RollPitchYaw(...).ToRotationMatrix() over the whole angle ranges."""
    from icub_teleop.geometry.rotations import rpy_to_matrix

    rng = np.random.default_rng(2)
    for rpy in [*rng.uniform(-np.pi, np.pi, (50, 3)), np.zeros(3), [0.0, np.pi / 2, 0.0]]:
        np.testing.assert_allclose(rpy_to_matrix(np.asarray(rpy)),
                                   RollPitchYaw(rpy).ToRotationMatrix().matrix(), atol=1e-15)
