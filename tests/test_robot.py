"""The iCub model in the plant: joints, actuators, limits, contact, posture."""

import numpy as np
import pytest
from pydrake.multibody.plant import MultibodyPlant
from pydrake.systems.framework import DiagramBuilder

from icub_teleop.app.scenario import _default_plant_config
from icub_teleop.errors import UnknownRobotError
from icub_teleop.robot.icub import (
    JOINT_NAMES,
    AddIcub,
    IcubModel,
    config_key,
    joint_groups,
    load_robot_config,
)
from icub_teleop.robot.mesh_cache import (
    fix_inertias,
    prepared_urdf,
    robot_names,
    source_urdf,
)
from icub_teleop.robot.start_posture import (
    compute_start_posture,
    load_start_posture,
    set_start_posture,
)
from icub_teleop.robot.station import AddIcubStation


@pytest.fixture(scope="module")
def station():
    builder = DiagramBuilder()
    st = AddIcubStation(builder, _default_plant_config())
    return st


def test_all_32_joints_actuated_with_urdf_efforts_and_configured_gains(station):
    plant, icub = station.plant, station.icub
    assert len(JOINT_NAMES) == 32 and plant.num_actuators() == 32
    import xml.etree.ElementTree as ET
    urdf = {j.get("name"): j for j in ET.parse(source_urdf("iCubNancy01")).getroot().iter("joint")}
    cfg = icub.config
    for idx in plant.GetJointActuatorIndices(icub.model_instance):
        act = plant.get_joint_actuator(idx)
        name = act.joint().name()
        assert act.effort_limit() == float(urdf[name].find("limit").get("effort"))
        gains = act.get_controller_gains()
        jc = cfg.joints[config_key(name)]
        assert gains.p == jc.kp and gains.d == jc.kd
    assert sorted(sum(joint_groups().values(), [])) == sorted(JOINT_NAMES)


def test_commanded_range_is_robot_software_range_within_plant_limits(station):
    plant, icub = station.plant, station.icub
    for i, name in enumerate(icub.joint_names):
        jc = icub.config.joints[config_key(name)]
        joint = plant.GetJointByName(name)
        lo, hi = np.radians(jc.limits_deg)
        assert icub.q_lower[i] == pytest.approx(max(lo, joint.position_lower_limits()[0]))
        assert icub.q_upper[i] == pytest.approx(min(hi, joint.position_upper_limits()[0]))
        assert icub.q_lower[i] < icub.q_upper[i]
    # hip_roll: the URDF's mirrored range is replaced by the mechanical one,
    # so the robot-software range [-15, 90] deg is commanded whole.
    k = icub.joint_index("l_hip_roll")
    assert np.degrees([icub.q_lower[k], icub.q_upper[k]]) == pytest.approx([-15, 90])
    # elbow: the URDF allows 5.5 deg, the robot software 15 deg.
    k = icub.joint_index("r_elbow")
    assert np.degrees(icub.q_lower[k]) == pytest.approx(15)


def _moved(plant, ctx, joint, angle, frame, p_F=np.zeros(3)):
    """World displacement of point p_F of `frame` when `joint` goes 0 -> angle,
    expressed in the robot's forward/left/up axes (root_link faces -x)."""
    q0 = plant.GetPositions(ctx).copy()
    j = plant.GetJointByName(joint)
    j.set_angle(ctx, 0.0)
    p0 = plant.CalcPointsPositions(ctx, plant.GetFrameByName(frame), p_F, plant.GetFrameByName("root_link"))
    j.set_angle(ctx, angle)
    p1 = plant.CalcPointsPositions(ctx, plant.GetFrameByName(frame), p_F, plant.GetFrameByName("root_link"))
    plant.SetPositions(ctx, q0)
    d = (p1 - p0).ravel()
    return np.array([-d[0], -d[1], d[2]])  # root_link: x back, y right, z up


def test_joint_directions_match_the_robot_software_convention(station):
    """Signs behind models/icub.yaml's urdf_sign = +1 for every joint."""
    plant = station.plant
    ctx = plant.CreateDefaultContext()
    fwd, left, up = 0, 1, 2
    # hip_roll positive = abduction (foot outward) on both sides
    assert _moved(plant, ctx, "l_hip_roll", 0.3, "l_sole")[left] > 0.1
    assert _moved(plant, ctx, "r_hip_roll", 0.3, "r_sole")[left] < -0.1
    # hip_pitch positive = flexion (foot forward)
    assert _moved(plant, ctx, "l_hip_pitch", 0.3, "l_sole")[fwd] > 0.1
    assert _moved(plant, ctx, "r_hip_pitch", 0.3, "r_sole")[fwd] > 0.1
    # knee negative = flexion (foot backward)
    assert _moved(plant, ctx, "l_knee", -0.3, "l_sole")[fwd] < -0.05
    # torso_pitch positive = bend forward; shoulder_pitch negative = arm forward
    assert _moved(plant, ctx, "torso_pitch", 0.3, "head")[fwd] > 0.05
    assert _moved(plant, ctx, "l_shoulder_pitch", -0.3, "l_hand")[fwd] > 0.05
    # shoulder_roll positive = abduction (arm outward)
    assert _moved(plant, ctx, "l_shoulder_roll", 0.3, "l_hand")[left] > 0.05
    assert _moved(plant, ctx, "r_shoulder_roll", 0.3, "r_hand")[left] < -0.05


def test_inertia_repairs_are_explained_and_leave_a_valid_model():
    text = source_urdf("iCubNancy01").read_text()
    fixed, notes = fix_inertias(text)
    assert any("l_ankle_1" in n for n in notes) and any("torso_1" in n for n in notes)
    # applying it again finds nothing left to repair
    assert fix_inertias(fixed)[1] == []


def test_unknown_robot_name_lists_the_valid_ones():
    with pytest.raises(UnknownRobotError) as e:
        prepared_urdf("iCubNowhere99")
    assert "iCubNancy01" in str(e.value) and "iCubGenova04" in str(e.value)
    assert "iCubNancy01" in robot_names()


def test_another_robot_of_the_package_loads():
    cfg = load_robot_config(robot="iCubGenova04")
    plant = MultibodyPlant(0.001)
    instance = AddIcub(plant, None, cfg)
    plant.Finalize()
    assert IcubModel.from_plant(plant, instance, cfg).q_lower.shape == (32,)


def test_mesh_cache_is_keyed_by_icub_models_version_and_reused():
    a = prepared_urdf("iCubNancy01")
    b = prepared_urdf("iCubNancy01")
    assert b.converted_meshes == 0 and a.urdf == b.urdf
    assert f"icub-models-{b.icub_models_version}" in str(b.package_root)
    assert "package://iCub/" in b.urdf.read_text() and ".dae" not in b.urdf.read_text()


def test_start_posture_meets_its_requirements(station):
    plant, icub = station.plant, station.icub
    ctx = plant.CreateDefaultContext()
    sp = load_start_posture()
    set_start_posture(plant, ctx, icub, sp)
    c = np.array([(icub.config.feet.x_back + icub.config.feet.x_front) / 2, 0, 0])
    soles = []
    for name in icub.sole_frame_names:
        X = plant.GetFrameByName(name).CalcPoseInWorld(ctx)
        assert X.rotation().matrix() == pytest.approx(np.eye(3), abs=1e-5)  # flat, facing +x
        soles.append(X.multiply(c))
    assert soles[0][2] == pytest.approx(0, abs=1e-6) and soles[1][2] == pytest.approx(0, abs=1e-6)
    assert soles[0][1] - soles[1][1] == pytest.approx(sp.foot_separation_m, abs=1e-6)
    com = plant.CalcCenterOfMassPositionInWorld(ctx)
    assert com[:2] == pytest.approx((soles[0][:2] + soles[1][:2]) / 2, abs=1e-4)
    q = sp.joint_vector()
    assert np.all(q >= icub.q_lower - 1e-9) and np.all(q <= icub.q_upper + 1e-9)
    assert np.degrees(q[icub.joint_index("l_knee")]) < -10  # knees bent
    # N-pose arms: hands below the shoulders, beside the body
    for side in "lr":
        hand = plant.GetFrameByName(f"{side}_hand").CalcPoseInWorld(ctx).translation()
        sh = plant.GetFrameByName(f"{side}_shoulder_1").CalcPoseInWorld(ctx).translation()
        assert hand[2] < sh[2] - 0.15 and abs(hand[0] - sh[0]) < 0.08  # elbow at its 15 deg minimum


def test_stored_start_posture_is_what_the_ik_computes():
    stored = load_start_posture()
    fresh = compute_start_posture()
    assert np.degrees(fresh.joint_vector()) == pytest.approx(np.degrees(stored.joint_vector()), abs=0.05)
    assert fresh.p_WB == pytest.approx(stored.p_WB, abs=1e-4)


def test_configured_joint_damping_replaces_the_urdf_placeholder(station):
    plant, icub = station.plant, station.icub
    for name in icub.joint_names:
        jc = icub.config.joints[config_key(name)]
        d = plant.GetJointByName(name).default_damping()
        assert d == (jc.damping if jc.damping >= 0 else 1.0)  # the URDF says 1 everywhere


def test_lumping_composes_poses_along_a_chain_of_massless_links():
    """A massless link under a massless link under a body: both become
    frames on the body, with the composed poses; a joint below them is
    re-attached to the body at the composed origin."""
    from pydrake.math import RigidTransform, RollPitchYaw

    from icub_teleop.robot.mesh_cache import lump_massless_links

    inertial = ('<inertial><mass value="1"/><inertia ixx="1" iyy="1" izz="1" ixy="0" '
                'ixz="0" iyz="0"/></inertial>')
    urdf = f"""<robot name="chain">
      <link name="a">{inertial}</link>
      <link name="m1"/>
      <link name="m2"><inertial><mass value="0"/></inertial></link>
      <link name="b">{inertial}</link>
      <link name="seen"><visual><geometry><box size="1 1 1"/></geometry></visual></link>
      <joint name="w1" type="fixed"><parent link="a"/><child link="m1"/>
        <origin xyz="0.1 0.2 0.3" rpy="0.3 -0.2 0.1"/></joint>
      <joint name="w2" type="fixed"><parent link="m1"/><child link="m2"/>
        <origin xyz="-0.4 0.5 0.0" rpy="0.0 0.7 -0.5"/></joint>
      <joint name="hinge" type="revolute"><parent link="m2"/><child link="b"/>
        <origin xyz="0.0 0.0 0.2" rpy="0.1 0.0 0.0"/><axis xyz="0 0 1"/>
        <limit lower="-1" upper="1" effort="1" velocity="1"/></joint>
      <joint name="w3" type="fixed"><parent link="a"/><child link="seen"/></joint>
    </robot>"""
    text, names = lump_massless_links(urdf)
    assert names == ["m1", "m2"]  # `seen` has geometry: it stays a body

    def plant_of(s):
        p = MultibodyPlant(0.0)
        from pydrake.multibody.parsing import Parser
        Parser(p).AddModelsFromString(s, "urdf")
        p.Finalize()
        return p

    before, after = plant_of(urdf), plant_of(text)
    assert after.num_bodies() == before.num_bodies() - 2
    assert after.num_positions() == before.num_positions()
    X_am1 = RigidTransform(RollPitchYaw(0.3, -0.2, 0.1), [0.1, 0.2, 0.3])
    X_m1m2 = RigidTransform(RollPitchYaw(0.0, 0.7, -0.5), [-0.4, 0.5, 0.0])
    for name, X_expected in (("m1", X_am1), ("m2", X_am1.multiply(X_m1m2))):
        f = after.GetFrameByName(name)
        assert f.body().name() == "a"
        assert np.allclose(f.GetFixedPoseInBodyFrame().GetAsMatrix4(),
                           X_expected.GetAsMatrix4(), atol=1e-12)
    rng = np.random.default_rng(3)
    cb, ca = before.CreateDefaultContext(), after.CreateDefaultContext()
    for _ in range(5):
        q = rng.uniform(-1, 1, before.num_positions())
        before.SetPositions(cb, q)
        after.SetPositions(ca, q)
        for name in ("b", "m2", "seen"):
            Xb = before.GetFrameByName(name).CalcPoseInWorld(cb).GetAsMatrix4()
            Xa = after.GetFrameByName(name).CalcPoseInWorld(ca).GetAsMatrix4()
            assert np.allclose(Xa, Xb, atol=1e-12)


def test_lumped_icub_has_the_same_dynamics_and_frames_with_fewer_bodies():
    """iCub with its massless welded links as frames (the default) against
    the URDF's bodies: same joints, mass, mass matrix, bias, CoM and frame
    poses at random states."""
    import dataclasses

    def plant_with(lump: bool):
        builder = DiagramBuilder()
        cfg = dataclasses.replace(load_robot_config(), lump_massless_links=lump)
        return AddIcubStation(builder, _default_plant_config(), cfg).plant

    bodies, lumped = plant_with(False), plant_with(True)
    assert lumped.num_bodies() < bodies.num_bodies() - 15
    assert lumped.num_positions() == bodies.num_positions() == 39
    assert ([lumped.get_joint(j).name() for j in lumped.GetJointIndices()
             if lumped.get_joint(j).num_velocities()]
            == [bodies.get_joint(j).name() for j in bodies.GetJointIndices()
                if bodies.get_joint(j).num_velocities()])
    frames = ["l_sole", "r_sole", "imu_frame", "l_hand_dh_frame", "r_gripper", "chest_skin_frame"]
    cb, cl = bodies.CreateDefaultContext(), lumped.CreateDefaultContext()
    assert lumped.CalcTotalMass(cl) == pytest.approx(bodies.CalcTotalMass(cb), rel=1e-14)
    rng = np.random.default_rng(11)
    for _ in range(5):
        q = bodies.GetPositions(cb).copy()
        q[4:7] = rng.uniform(-0.5, 0.5, 3)
        q[7:] = rng.uniform(-0.6, 0.6, q.size - 7)
        v = rng.uniform(-1, 1, bodies.num_velocities())
        for p, c in ((bodies, cb), (lumped, cl)):
            p.SetPositions(c, q)
            p.SetVelocities(c, v)
        assert np.allclose(lumped.CalcMassMatrix(cl), bodies.CalcMassMatrix(cb), atol=1e-12)
        assert np.allclose(lumped.CalcBiasTerm(cl), bodies.CalcBiasTerm(cb), atol=1e-10)
        assert np.allclose(lumped.CalcCenterOfMassPositionInWorld(cl),
                           bodies.CalcCenterOfMassPositionInWorld(cb), atol=1e-14)
        for name in frames:
            assert np.allclose(lumped.GetFrameByName(name).CalcPoseInWorld(cl).GetAsMatrix4(),
                               bodies.GetFrameByName(name).CalcPoseInWorld(cb).GetAsMatrix4(),
                               atol=1e-12), name
