"""The summary's figures added for the paper's claims: the legs against the
operator's (leg_joint_rmse_deg, leg_joint_correlation), stance and swing
feet apart, single support, the corrector ZMP's jumps, the tracking lag."""

import math

import numpy as np
import pytest
from pydrake.multibody.plant import MultibodyPlant

from icub_teleop.app.run import run_scenario
from icub_teleop.app.scenario import load_scenario
from icub_teleop.app.summary import (
    LEG_JOINTS,
    cop_model_gap,
    corrector_zmp_jumps,
    foot_role_summary,
    foot_roles,
    leg_joint_summary,
    single_support_figures,
    tracking_lag_s,
)
from icub_teleop.balance.monitor import SLICES, STATE_SIZE
from icub_teleop.balance.support_planner import LOG, LOG_NAMES, Phase
from icub_teleop.geometry import polygon
from icub_teleop.robot.icub import JOINT_NAMES, AddIcub, IcubModel, load_robot_config

DT = 0.004


def _signals(n=100):
    t = np.arange(n) * DT
    return {"balance": np.zeros((STATE_SIZE, n)), "balance.t": t}


def _phases(sig, spans, stance=1):
    """support_phase log with the given (phase, i0, i1) spans."""
    n = sig["balance.t"].size
    sp = np.zeros((len(LOG_NAMES), n))
    for phase, i0, i1 in spans:
        sp[LOG["phase"], i0:i1] = phase
        sp[LOG["stance"], i0:i1] = stance
    sig["support_phase"], sig["support_phase.t"] = sp, sig["balance.t"].copy()
    return sig


def test_cop_model_gap_against_the_lipm_and_the_angular_shift():
    sig = _signals()
    b = sig["balance"]
    rng = np.random.default_rng(0)
    lipm = rng.uniform(-0.05, 0.05, (2, 100))
    shift = np.array([[0.003], [-0.004]])  # 5 mm
    b[SLICES["p_WZmp_lipm"]] = lipm
    b[SLICES["zmp_angular_offset"]] = shift
    b[SLICES["p_WCoP"]] = lipm + shift
    b[SLICES["num_contacts"]] = 4
    b[SLICES["p_WCoP"].start, 10] += 1.0  # a sample on fewer corners: not counted
    b[SLICES["num_contacts"], 10] = 2
    active = np.ones(100, bool)
    active[:5] = False  # the lead-in: not counted
    b[SLICES["p_WCoP"].start, 2] += 1.0
    gap = cop_model_gap(sig, active)["cop_model_gap"]
    assert gap["lipm_rms_m"] == pytest.approx(0.005) and gap["lipm_p99_m"] == pytest.approx(0.005)
    assert gap["lipm_angular_rms_m"] == pytest.approx(0.0, abs=1e-12)
    # a log without the shift (an older monitor) has no figure
    old = {"balance": b[:SLICES["zmp_angular_offset"].start], "balance.t": sig["balance.t"]}
    assert cop_model_gap(old, active) == {}


def test_feet_by_role_stance_and_swing_apart():
    sig = _signals()
    b = sig["balance"]
    tl, tr = SLICES["foot_tilt"].start, SLICES["foot_tilt"].start + 1
    sl, sr = SLICES["foot_slip"].start, SLICES["foot_slip"].start + 1
    b[tl] = math.radians(0.5)
    b[tr] = math.radians(0.2)
    b[tr, 30:70] = math.radians(10.0)  # the right foot in the air, tilted
    b[sr, 30:70] = 0.03
    b[sl] = 0.001
    b[sr, 70:] = 0.0015  # landed 1.5 mm from where it took off
    # without support phases every foot stands: the old mixed figures
    mixed = foot_role_summary(sig)
    assert mixed["max_stance_foot_tilt_deg"] == pytest.approx(10.0)
    assert mixed["max_swing_foot_tilt_deg"] is None
    # on the left foot from 30 to 70 (SWING then LAND)
    _phases(sig, [(Phase.SHIFT, 10, 25), (Phase.STANCE, 25, 30), (Phase.SWING, 30, 60),
                  (Phase.LAND, 60, 70), (Phase.RETURN, 70, 80)], stance=1)
    roles = foot_roles(sig)
    assert roles[:, 0].sum() == 0 and roles[30:70, 1].all() and roles[:, 1].sum() == 40
    s = foot_role_summary(sig)
    assert s["max_stance_foot_tilt_deg"] == pytest.approx(0.5)
    assert s["max_stance_foot_slip_m"] == pytest.approx(0.0015)
    assert s["max_swing_foot_tilt_deg"] == pytest.approx(10.0)
    assert s["max_swing_foot_slip_m"] == pytest.approx(0.03)
    # the right foot standing (stance 2): the roles swap
    _phases(sig, [(Phase.SWING, 30, 70)], stance=2)
    assert foot_roles(sig)[30:70, 0].all() and not foot_roles(sig)[:, 1].any()


def test_single_support_figures_against_the_stance_polygon():
    n = 120
    sig = _phases(_signals(n), [(Phase.SWING, 30, 60), (Phase.LAND, 60, 70)], stance=1)
    b = sig["balance"]
    sole = polygon.rect_polygon(np.array([0.0, 0.07]), (0.15, 0.054))
    stance_poly = polygon.shrink(sole, 0.01)
    V = np.full((16, n), np.nan)
    V[:2 * len(stance_poly.vertices)] = np.asarray(stance_poly.vertices).ravel()[:, None]
    sig["zmp_polygon"], sig["zmp_polygon.t"] = V, sig["balance.t"].copy()
    zmp = np.tile([[0.0], [0.07]], n)
    zmp[1, 40:43] = 0.07 + 0.017 + 0.002  # 2 mm past the shrunk polygon, 3 ticks
    b[SLICES["p_WZmp_lipm"]] = zmp
    b[SLICES["polygon_margin_cop"]] = 0.02
    b[SLICES["polygon_margin_cop"], 45] = 0.004
    b[SLICES["foot_tilt"].start, 30:60] = math.radians(0.3)  # the stance (left) foot
    b[SLICES["foot_tilt"].start + 1, 30:60] = math.radians(8.0)  # the swing foot
    b[SLICES["foot_slip"].start, 50] = 0.0007
    mode = np.zeros((1, n))
    mode[0, 25:55] = 1  # the operator on the left foot until 55
    sig["contact_mode"], sig["contact_mode.t"] = mode, sig["balance.t"].copy()
    s = single_support_figures(sig)
    assert s["single_support_s"] == pytest.approx(30 * DT)
    assert s["zmp_inside_stance_polygon_fraction"] == pytest.approx(27 / 30)
    assert s["zmp_min_margin_stance_polygon_m"] == pytest.approx(-0.002, abs=1e-9)
    assert s["cop_min_margin_m"] == pytest.approx(0.004)
    assert s["max_stance_foot_tilt_deg"] == pytest.approx(0.3)
    assert s["max_stance_foot_slip_m"] == pytest.approx(0.0007)
    (landing,) = s["landings"]
    assert landing["landed"] and s["landed"]
    assert landing["t_robot_down_s"] == pytest.approx(70 * DT)
    assert landing["t_operator_down_s"] == pytest.approx(55 * DT)
    assert landing["landing_delay_s"] == pytest.approx(15 * DT)
    # still in the air at the end: not landed
    sig = _phases(sig, [(Phase.SWING, 30, n)], stance=1)
    assert single_support_figures(sig)["landed"] is False
    # never on one foot
    assert single_support_figures(_phases(_signals(), [(Phase.SHIFT, 10, 20)])) is None
    assert single_support_figures(_signals()) is None


def test_tracking_lag_finds_the_delay():
    t = np.arange(0, 3, DT)
    ref = np.vstack([np.sin(2 * np.pi * 0.7 * t), 0.3 * np.cos(2 * np.pi * 1.3 * t)])
    for lag in (0.0, 0.04, 0.2):
        k = int(round(lag / DT))
        q = np.hstack([np.repeat(ref[:, :1], k, axis=1), ref[:, :ref.shape[1] - k]])
        assert tracking_lag_s(ref, q, DT) == pytest.approx(lag)
    assert tracking_lag_s(np.zeros((2, 50)), np.zeros((2, 50)), DT) is None


def test_corrector_zmp_jumps_against_the_com_steps():
    n = 50
    com = np.zeros((2, n))
    com[0] = np.repeat(np.arange(n // 2) * 1e-4, 2)  # held every other sample
    z = com.copy()
    z[0, 21] += 0.05  # a 5 cm jump and back
    sig = {"zmp_corrector": z, "com_desired": com}
    out = corrector_zmp_jumps(sig, np.ones(n, dtype=bool))
    assert out["corrector_zmp_max_jump_m"] == pytest.approx(0.05)  # z[20] = z[21] - 5 cm
    assert out["com_desired_max_step_m"] == pytest.approx(1e-4)
    assert out["com_desired_held_fraction"] == pytest.approx(25 / 49)


@pytest.fixture(scope="module")
def kinematic_run(tmp_path_factory, shared_data):
    """N-squat's first 2 s, kinematic (the fast path): summary, signals."""
    sc = load_scenario("replay")
    sc.motion.source = str(shared_data / "yarp" / "N-squat")
    sc.requires_input = False
    sc.motion.end_s = 2.0
    sc.kinematic = True
    sc.log.replay_html = False
    sc.log.plots = False
    out = tmp_path_factory.mktemp("legs")
    summary = run_scenario(sc, out, progress=False)
    return summary, dict(np.load(out / "signals.npz")), sc


@pytest.fixture(scope="module")
def icub():
    cfg = load_robot_config()
    plant = MultibodyPlant(0.0)
    inst = AddIcub(plant, None, cfg)
    plant.Finalize()
    return IcubModel.from_plant(plant, inst, cfg)


def test_run_summary_reports_the_legs_and_the_roles(kinematic_run):
    s, _, _ = kinematic_run
    assert s["completed"]
    assert set(s["leg_joint_rmse_deg_per_joint"]) == set(LEG_JOINTS)
    assert len(LEG_JOINTS) == 12
    assert all(j.split("_", 1)[1] in ("hip_pitch", "hip_roll", "hip_yaw", "knee",
                                      "ankle_pitch", "ankle_roll") for j in LEG_JOINTS)
    assert 0 <= s["leg_joint_rmse_deg"] < 45
    assert -1 <= s["leg_joint_correlation"] <= 1
    # the squat's knees follow the operator's: the base height retargeted
    assert s["leg_joint_correlation_per_joint"]["l_knee"] > 0.8
    for key in ("max_stance_foot_tilt_deg", "max_stance_foot_slip_m", "upper_body_lag_s",
                "corrector_zmp_max_jump_m", "reference_speed_fraction_of_limit"):
        assert s[key] is not None, key
    assert s["max_swing_foot_tilt_deg"] is None  # never on one foot
    assert s["max_stance_foot_tilt_deg"] == pytest.approx(s["max_foot_tilt_deg"])


def test_leg_figures_measure_what_they_say(kinematic_run, icub):
    _, sig, _ = kinematic_run
    idx = [JOINT_NAMES.index(j) for j in LEG_JOINTS]
    rows = np.asarray(icub.q_index)[idx]
    n = min(sig["q_desired"].shape[1], sig["plant_state"].shape[1])
    active = np.ones(n, dtype=bool)
    qd = sig["q_desired"][idx, :n]

    def with_legs(q):
        s = dict(sig)
        x = sig["plant_state"][:, :n].copy()
        x[rows] = q
        s["plant_state"] = x
        return leg_joint_summary(s, icub, active)

    same = with_legs(qd)
    assert same["leg_joint_rmse_deg"] == pytest.approx(0.0, abs=1e-9)
    assert same["leg_joint_correlation"] == pytest.approx(1.0)
    off = with_legs(qd + math.radians(5.0))
    assert off["leg_joint_rmse_deg"] == pytest.approx(5.0)
    assert off["leg_joint_correlation"] == pytest.approx(1.0)
    mirrored = with_legs(2 * qd.mean(axis=1, keepdims=True) - qd)
    assert mirrored["leg_joint_correlation"] == pytest.approx(-1.0)
    assert mirrored["leg_joint_correlation_per_joint"]["l_knee"] == pytest.approx(-1.0)
