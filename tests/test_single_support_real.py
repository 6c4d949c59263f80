"""Single support in closed loop on the paper's real take N-oneFoot (the
operator shifts onto the left foot, lifts the right one ~15 cm for ~3 s and
puts it down; the take ends with the weight still on the left foot)."""

import numpy as np
import pytest
from single_support_helpers import check_single_support, run

from icub_teleop.balance.monitor import SLICES as BAL
from icub_teleop.balance.support_planner import LOG

pytestmark = pytest.mark.slow


def test_n_one_foot_the_robot_stands_on_its_left_foot_and_lands_flat(shared_data, tmp_path):
    summary, signals = run(tmp_path, duration_s=12.0,
                           source=str(shared_data / "yarp" / "N-oneFoot"))
    check_single_support(tmp_path, summary, signals, stance="left")
    sp = summary["support_phase"]
    assert sp["lifts"] == 1 and sp["aborted"] == 0
    # The take ends on both feet with the operator's CoM still over the left
    # foot (o ~ 0.04): the robot lands, then its CoM comes back only as far as
    # the double-support ZMP polygon allows (the mapper asks for more).
    assert sp["final_phase"] == "double"
    assert np.rint(signals["support_phase"][LOG["request"], -1]) == 0
    com_y = signals["balance"].T[-1, BAL["p_WCoM"]][1]
    assert 0.02 < com_y < 0.045
