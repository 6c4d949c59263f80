"""A faster operator (the speed=K time-warp): the robot keeps its balance,
and where the joint-speed limits do not let it follow, it lags behind the
references instead of exceeding them. N-squat's first 3 s (the way down,
the arms at up to 0.7 of their speed limits) played 3 times faster."""

import numpy as np
import pytest

from icub_teleop.app.run import run_scenario
from icub_teleop.app.scenario import load_scenario


def _scenario(shared_data, speed: float, kinematic: bool):
    sc = load_scenario("replay")
    sc.motion.source = str(shared_data / "yarp" / "N-squat")
    sc.requires_input = False
    sc.motion.end_s = 3.0
    sc.motion.variant = f"speed={speed:g}" if speed != 1.0 else ""
    sc.kinematic = kinematic
    sc.log.replay_html = False
    sc.log.plots = False
    return sc


def test_faster_operator_is_followed_within_the_limits_and_lags(shared_data, tmp_path):
    runs = {k: run_scenario(_scenario(shared_data, k, True), tmp_path / f"x{k:g}",
                            progress=False) for k in (1.0, 3.0)}
    slow, fast = runs[1.0], runs[3.0]
    assert slow["completed"] and fast["completed"]
    # the references ask for more than the limits allow only when faster
    assert slow["reference_speed_fraction_of_limit"]["max"] < 1.0
    assert fast["reference_speed_fraction_of_limit"]["max"] > 1.5
    for s in (slow, fast):
        assert s["command"]["velocities_inside_limits"]
        assert s["command"]["positions_inside_range"]
    assert fast["command"]["max_speed_fraction_of_limit"] > 0.95  # at the limit
    # ... so the robot falls behind the operator: later and further off
    assert fast["upper_body_lag_s"] > slow["upper_body_lag_s"]
    assert fast["upper_body_rmse_deg"] > 2 * slow["upper_body_rmse_deg"]


@pytest.mark.slow
def test_faster_operator_keeps_the_robot_balanced(shared_data, tmp_path):
    s = run_scenario(_scenario(shared_data, 3.0, False), tmp_path, progress=False)
    assert s["completed"] and s["fell"] is False
    assert s["zmp_inside_fraction"] == 1.0
    assert s["cop_min_margin_m"] > 0.01
    assert s["max_stance_foot_tilt_deg"] < 1.0 and s["max_stance_foot_slip_m"] < 0.002
    assert s["command"]["velocities_inside_limits"]
    assert s["reference_speed_fraction_of_limit"]["max"] > 1.5
