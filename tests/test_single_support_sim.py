"""Single support in closed loop: the synthetic operator's one_foot, and a
hostile operator who lifts the foot without shifting the weight (the CoM
shift removed from the stream): the robot delays the lift, stays up, and
the log says so."""

import logging

import numpy as np
import pytest
from single_support_helpers import check_single_support, run

from icub_teleop.balance.corrector import ZmpCorrectorConfig
from icub_teleop.balance.monitor import SLICES as BAL
from icub_teleop.balance.support_planner import LOG, Phase
from icub_teleop.geometry import polygon
from icub_teleop.robot.station import MakeKinematicPlant

pytestmark = pytest.mark.slow


@pytest.fixture(scope="module")
def nominal(tmp_path_factory):
    out = tmp_path_factory.mktemp("one_foot")
    return (out, *run(out, duration_s=10.5))


def test_one_foot_the_robot_lifts_its_right_foot_and_puts_it_back(nominal):
    out, summary, signals = nominal
    lift = check_single_support(out, summary, signals, stance="left")
    assert summary["zmp_inside_fraction"] == 1.0  # the whole run, double support too
    assert summary["support_phase"]["final_phase"] == "double"
    assert lift["delay_s"] < 1.5


def test_hostile_operator_lift_is_delayed_not_lost(nominal, tmp_path, caplog):
    caplog.set_level(logging.WARNING, logger="icub_teleop.balance.support_planner")
    summary, signals = run(tmp_path, duration_s=10.0, variant="no_com_shift")
    lift = check_single_support(tmp_path, summary, signals, stance="left")
    nominal_lift = nominal[1]["support_phase"]["lift_details"][0]
    assert lift["delay_s"] > nominal_lift["delay_s"] + 0.5
    assert any("lift delayed" in r.getMessage() for r in caplog.records)
    # while it waited: the operator on one foot, the robot on two, its CoM moving over
    sp, t = signals["support_phase"], signals["support_phase.t"]
    phase = np.rint(sp[LOG["phase"]]).astype(int)
    i_lift = int(np.flatnonzero(phase == Phase.SWING)[0])
    waiting = (t > t[i_lift] - lift["delay_s"] + 0.15) & (t < t[i_lift])
    assert np.all(sp[LOG["request"], waiting] == 1)
    assert np.all(sp[LOG["support_stack"], waiting] == 0)
    assert np.all(sp[LOG["swing_height_m"], waiting] < 0.005)
    assert sp[LOG["waiting_s"], i_lift - 1] == pytest.approx(lift["delay_s"], abs=0.01)
    # at the lift the measured CoM is over the stance sole, inside the margins
    tb = signals["balance.t"]
    com = signals["balance"].T[np.searchsorted(tb, t[i_lift]), BAL["p_WCoM"]][:2]
    zmp = ZmpCorrectorConfig()
    plant, icub = MakeKinematicPlant()  # the start posture: the left sole never moved
    X = plant.GetFrameByName("l_sole").CalcPoseInWorld(plant.CreateDefaultContext())
    sole = polygon.convex_hull((icub.p_SC @ X.rotation().matrix().T + X.translation())[:, :2])
    inner = polygon.shrink(sole, (zmp.single_support_margin_m, zmp.single_support_margin_y_m))
    assert polygon.signed_distance(inner, com) >= 0.0
