"""A faster operator (the speed=K time-warp): the robot stays up, and where
the joint-speed limits do not let it follow, it lags behind the references
instead of exceeding them. N-squat's first 3 s (the way down, the arms at up
to 0.7 of their speed limits) played 3 times faster."""

import numpy as np
import pytest
from pydrake.multibody.plant import MultibodyPlant

from icub_teleop.app.run import run_scenario
from icub_teleop.app.scenario import load_scenario
from icub_teleop.robot.icub import AddIcub, IcubModel, load_robot_config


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


def _v_limit():
    cfg = load_robot_config()
    plant = MultibodyPlant(0.0)
    inst = AddIcub(plant, None, cfg)
    plant.Finalize()
    return IcubModel.from_plant(plant, inst, cfg).v_limit


def test_faster_operator_is_followed_within_the_limits_and_lags(shared_data, tmp_path):
    runs = {k: run_scenario(_scenario(shared_data, k, True), tmp_path / f"x{k:g}",
                            progress=False) for k in (1.0, 3.0)}
    slow, fast = runs[1.0], runs[3.0]
    assert slow["completed"] and fast["completed"]
    # the references ask for more than the limits allow only when faster
    assert slow["reference_speed_fraction_of_limit"]["max"] < 1.0
    assert fast["reference_speed_fraction_of_limit"]["max"] > 1.5
    # the command as logged (float32: LogConfig.float32_signals) against the
    # limits rounded the same way (monotonic: a command at a limit stays at it)
    v_limit = np.asarray(_v_limit(), np.float32).astype(float)
    for k in (1.0, 3.0):
        v_cmd = np.load(tmp_path / f"x{k:g}" / "signals.npz")["q_cmd"][32:64]
        fraction = np.abs(v_cmd).max(axis=1) / v_limit
        assert fraction.max() <= 1.0 + 1e-9  # never past a joint's limit
        if k == 3.0:
            assert fraction.max() > 0.95  # ... but at it
    # ... so the robot falls behind the operator: later and further off
    assert fast["upper_body_lag_s"] > slow["upper_body_lag_s"]
    assert fast["upper_body_rmse_deg"] > 1.5 * slow["upper_body_rmse_deg"]


@pytest.fixture(scope="module")
def physics_x3(shared_data, tmp_path_factory):
    return run_scenario(_scenario(shared_data, 3.0, False), tmp_path_factory.mktemp("x3"),
                        progress=False)


@pytest.mark.slow
def test_faster_operator_stays_up_within_the_limits(physics_x3):
    s = physics_x3
    assert s["completed"] and s["fell"] is False
    assert s["max_stance_foot_tilt_deg"] < 1.0 and s["max_stance_foot_slip_m"] < 0.002
    assert s["command"]["velocities_inside_limits"]
    assert s["command"]["positions_inside_range"]
    assert s["reference_speed_fraction_of_limit"]["max"] > 1.5


@pytest.mark.slow
@pytest.mark.xfail(strict=True, reason="at 3x the way down the measured ZMP leaves the "
                   "polygon for ~1 % of the run (the LIPM corrector plans on its own "
                   "reference, not on the lagging measured CoM)")
def test_faster_operator_keeps_the_zmp_inside(physics_x3):
    assert physics_x3["zmp_inside_fraction"] == 1.0
