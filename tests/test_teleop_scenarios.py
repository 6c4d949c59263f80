"""The paper's experiments in closed loop (plant with contact, SAP 1 ms):
the synthetic operator's squat, hip roll, grasp and fall-back, with and
without the ZMP correction, and the paper's own operator's recordings."""

import json

import numpy as np
import pytest

from icub_teleop.app.run import run_scenario
from icub_teleop.app.scenario import load_scenario
from icub_teleop.balance.monitor import SLICES as BAL

PAPER_SCENARIOS = ("squat", "hip_roll", "grasp", "fall_back")
REAL_TAKES = ("N-squat", "N-shift", "Ntorso", "Nhandling")


def _run(tmp_path_factory, name, *, zmp=True, source=None, duration=None):
    sc = load_scenario("replay" if source else name)
    if source:
        sc.motion.source = source
        sc.requires_input = False
        sc.name = f"replay_{name}"
    sc.zmp.enabled = zmp
    sc.log.replay_html = False
    sc.log.plots = False
    if duration:
        sc.duration_s = duration
    out = tmp_path_factory.mktemp(f"{name}_{'zmp' if zmp else 'nozmp'}")
    summary = run_scenario(sc, out, progress=False)
    return summary, dict(np.load(out / "signals.npz")), out


def _check_balanced(s):
    assert s["completed"], s.get("reason")
    assert s["fell"] is False
    assert s["zmp_inside_fraction"] == 1.0
    assert s["max_foot_tilt_deg"] < 1.0
    assert s["max_foot_slip_m"] < 5e-3
    assert np.isfinite(s["upper_body_rmse_deg"])


@pytest.mark.slow
@pytest.mark.parametrize("name", PAPER_SCENARIOS)
def test_with_the_correction_the_robot_stays_balanced(name, tmp_path_factory):
    s, sig, out = _run(tmp_path_factory, name)
    _check_balanced(s)
    assert s["zmp_correction"] is True
    summary = json.loads((out / "summary.json").read_text())
    for key in ("fell", "zmp_inside_fraction", "zmp_min_margin_m", "cop_min_margin_m",
                "max_foot_tilt_deg", "max_foot_slip_m", "upper_body_rmse_deg", "com_rmse_m",
                "controller_tick_ms", "realtime_factor", "input", "zmp_correction"):
        assert key in summary, key
    assert summary["input"]["rejected"] == 0
    # the robot really moved: the base follows the operator down (squat,
    # grasp, fall_back) or the CoM sways sideways (hip_roll)
    b = sig["balance"].T
    if name == "hip_roll":
        assert np.ptp(b[:, BAL["p_WCoM"]][:, 1]) > 0.06
    else:
        assert b[0, BAL["base_height"]][0] - b[:, BAL["base_height"]].min() > 0.08
    # the CoP is the LIPM ZMP of the measured CoM plus the angular momentum's
    # shift more nearly than the LIPM ZMP alone
    gap = s["cop_model_gap"]
    assert gap["lipm_angular_rms_m"] < gap["lipm_rms_m"]
    assert gap["lipm_angular_p99_m"] < gap["lipm_p99_m"]


@pytest.mark.slow
@pytest.mark.parametrize("name", ("hip_roll", "fall_back"))
def test_without_the_correction_the_zmp_leaves_the_polygon_and_the_robot_falls(
        name, tmp_path_factory):
    """The ablation of the paper's Fig. 5: the same motions, the corrector
    passing the retargeted CoM through."""
    s, _, _ = _run(tmp_path_factory, name, zmp=False)
    assert s["completed"] and s["zmp_correction"] is False
    assert s["zmp_inside_fraction"] < 0.9
    assert s["fell"] is True


@pytest.mark.slow
@pytest.mark.parametrize("take", REAL_TAKES)
def test_the_papers_operator_recordings(take, shared_data, tmp_path_factory):
    path = shared_data / "yarp" / take
    # Nhandling is 38 s of slow handling: its first 15 s hold every kind of
    # motion in it and keep the suite's time in bounds
    s, _, _ = _run(tmp_path_factory, take, source=str(path),
                   duration=15.0 if take == "Nhandling" else None)
    _check_balanced(s)


@pytest.mark.slow
def test_the_robot_follows_the_arms_motion_with_its_feet_flat(tmp_path_factory):
    """Both arms through their ranges (the synthetic `arms`, 38 s),
    the standing robot tracking the retargeted upper body."""
    s, _, _ = _run(tmp_path_factory, "arms", source="synthetic:arms")
    assert s["completed"] and s["fell"] is False
    assert s["max_foot_tilt_deg"] < 0.5
    assert s["upper_body_rmse_deg"] < 2.0
    # the arms really went through their ranges: the robot's clamped there
    assert s["joints_clamped"].get("l_shoulder_pitch", 0) > 0
