"""app/exports.py: the run's robot motion resampled, and the learner layouts
(motion.npz, GMR's pickle), from a real kinematic run of a real take."""

import argparse
import pickle

import numpy as np
import pytest

from icub_teleop.app.exports import (
    ExportModel,
    _angular_velocity_W,
    _continuous,
    export_run,
)
from icub_teleop.app.run import apply_cli_overrides, check_input, run_scenario
from icub_teleop.app.scenario import load_scenario
from icub_teleop.geometry.rotations import quat_about_axis, quat_to_matrix
from icub_teleop.robot.icub import JOINT_NAMES


@pytest.fixture(scope="module")
def model():
    return ExportModel.for_robot("iCubNancy01")


@pytest.fixture(scope="module")
def run(shared_data, tmp_path_factory):
    """A kinematic replay of the first 0.6 s of a real MVNX take (60 Hz)."""
    out = tmp_path_factory.mktemp("run")
    sc = load_scenario("replay")
    apply_cli_overrides(sc, argparse.Namespace(
        input=str(shared_data / "mvnx" / "andresfr_test_mocap.mvnx"), kinematic=True,
        start=None, end=0.6))
    sc.log.plots = False
    motion = check_input(sc)
    summary = run_scenario(sc, out, record_html=False, progress=False, motion=motion)
    assert summary["completed"], summary.get("reason")
    return out, {**summary, "motion_duration_s": float(motion.t[-1] - motion.t[0])}


def test_forward_kinematics_is_drakes(model):
    plant, ctx = model.plant, model.context
    rng = np.random.default_rng(3)
    q = plant.GetPositions(ctx) + 0.6 * rng.standard_normal((40, model.nq))
    q[:, model.quat_slice] /= np.linalg.norm(q[:, model.quat_slice], axis=1, keepdims=True)
    X = model.body_poses(q)
    assert model.body_names[0] == "root_link" and len(set(model.body_names)) == X.shape[1]
    for k in range(len(q)):
        plant.SetPositions(ctx, q[k])
        for j, body in enumerate(model.bodies):
            np.testing.assert_allclose(X[k, j], plant.EvalBodyPoseInWorld(ctx, body).GetAsMatrix4(),
                                       rtol=0, atol=1e-12)


def test_angular_velocity_of_a_steady_turn():
    w, dt = 0.7, 0.01
    t = np.arange(50) * dt
    q = quat_about_axis(2, w * t)
    q[1::2] *= -1.0  # the same rotations, alternate signs
    qc = _continuous(q)
    assert np.all(np.sum(qc[1:] * qc[:-1], axis=1) > 0)
    np.testing.assert_allclose(_angular_velocity_W(qc, dt)[1:-1], [[0.0, 0.0, w]] * 48,
                               atol=1e-4)


def test_trajectory_at_the_controllers_rate_is_the_logged_state(run, model):
    out, summary = run
    files = export_run(out)
    with np.load(files["trajectory"]) as tr, np.load(out / "signals.npz") as s:
        x = s["plant_state"].T
        assert float(tr["rate_hz"]) == pytest.approx(1.0 / summary["tick_s"])
        assert list(tr["joint_names"]) == list(JOINT_NAMES)
        np.testing.assert_array_equal(tr["t_s"], s["plant_state.t"])
        np.testing.assert_array_equal(tr["q_joints_rad"], x[:, summary["q_index"]])
        np.testing.assert_array_equal(tr["quat_WB_wxyz"], x[:, model.quat_slice])
        np.testing.assert_array_equal(tr["p_WB_m"], x[:, model.pos_slice])
        np.testing.assert_array_equal(tr["contact_mode"], s["contact_mode"][0].astype(int))
        units = dict(map(tuple, tr["units"]))
        assert units["q_joints_rad"] == "rad" and units["p_WCoM_m"] == "m"
        assert float(tr["motion_start_s"]) == 0.5  # the replay scenario's lead-in
        assert float(tr["motion_end_s"]) == pytest.approx(0.5 + summary["motion_duration_s"])


def test_learner_layouts(run, model):
    out, summary = run
    files = export_run(out, rate_hz=30.0)
    with np.load(files["trajectory"]) as tr, np.load(files["motion"]) as m:
        t = tr["t_s"]
        np.testing.assert_allclose(np.diff(t), 1 / 30.0, rtol=1e-12)
        window = (t >= 0.5 - 1e-9) & (t <= float(tr["motion_end_s"]) + 1e-9)
        assert float(m["fps"][0]) == 30.0 and m["joint_pos"].shape == (window.sum(), 32)
        np.testing.assert_array_equal(m["joint_pos"], tr["q_joints_rad"][window])
        np.testing.assert_allclose(m["joint_vel"], np.gradient(m["joint_pos"], 1 / 30.0, axis=0))
        assert list(m["body_names"]) == model.body_names
        np.testing.assert_allclose(m["body_pos_w"][:, 0], tr["p_WB_m"][window], atol=1e-15)
        q_root = m["body_quat_w"][:, 0]
        same = np.abs(np.sum(q_root * tr["quat_WB_wxyz"][window], axis=1))
        np.testing.assert_allclose(same, 1.0, atol=1e-12)  # the base's rotation, up to sign
        T, B = m["joint_pos"].shape[0], len(model.body_names)
        for k in ("body_pos_w", "body_lin_vel_w", "body_ang_vel_w"):
            assert m[k].shape == (T, B, 3)
        np.testing.assert_allclose(m["body_lin_vel_w"],
                                   np.gradient(m["body_pos_w"], 1 / 30.0, axis=0))
        with open(files["gmr"], "rb") as f:
            gmr = pickle.load(f)
        assert gmr["fps"] == 30.0 and gmr["dof_names"] == list(JOINT_NAMES)
        np.testing.assert_array_equal(gmr["dof_pos"], m["joint_pos"])
        np.testing.assert_array_equal(gmr["root_pos"], m["body_pos_w"][:, 0])
        np.testing.assert_array_equal(gmr["root_rot"], q_root[:, [1, 2, 3, 0]])  # x, y, z, w
        assert gmr["link_body_list"] == model.body_names
        np.testing.assert_allclose(gmr["local_body_pos"][:, 0], 0.0, atol=1e-15)
        # a body's local position, rotated and moved by the root, is its world position
        R = quat_to_matrix(q_root)
        world = np.einsum("tij,tbj->tbi", R, gmr["local_body_pos"]) + gmr["root_pos"][:, None]
        np.testing.assert_allclose(world, m["body_pos_w"], atol=1e-12)
