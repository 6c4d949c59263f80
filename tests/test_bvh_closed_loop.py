"""Closed loop: the CMU squats (a BVH of the CMU database) on the
simulated robot."""

import numpy as np
import pytest

from icub_teleop.app.run import run_scenario
from icub_teleop.app.scenario import load_scenario
from icub_teleop.motion.edit import crop_motion
from icub_teleop.motion.synthetic import make_motion


def test_crop_motion_keeps_the_window_and_restarts_there():
    m = make_motion("squat", rate_hz=60.0)
    c = crop_motion(m, 1.0, 2.0)
    assert c.t[0] == 0.0 and c.duration == pytest.approx(1.0, abs=1 / 60)
    i0 = m.index_at(1.0)
    assert np.array_equal(c.joint_angles[0], m.joint_angles[i0 + (m.t[i0] < 1.0)])
    assert c.calibration is None  # the window's first sample is the start
    with pytest.raises(ValueError, match="no samples"):
        crop_motion(m, 100.0, 200.0)


@pytest.mark.slow
def test_cmu_squats_are_followed_without_falling(shared_data, tmp_path):
    sc = load_scenario("replay")
    sc.motion.source = str(shared_data / "bvh" / "cmu_13_29_squats.bvh")
    sc.motion.start_s, sc.motion.end_s = 31.6, 37.5  # the squats
    sc.requires_input = False
    sc.log.replay_html = False
    sc.log.plots = False
    s = run_scenario(sc, tmp_path, progress=False)
    assert s["completed"] and s["fell"] is False
    assert s["max_foot_tilt_deg"] < 1.0
    # the centre of pressure of the contact forces stays inside the polygon;
    # the LIPM estimate of the ZMP (finite differences of the CoM) grazes the
    # polygon for a tick or two when the subject rises from the last squat
    # (0.8 mm, 4 ms, while the CoP is 22 mm inside; its least margin over the
    # run is ~5 mm): not a balance loss
    assert s["cop_min_margin_m"] > 0.0
    assert s["zmp_inside_fraction"] > 0.99
    assert s["input"]["rejected"] == 0
    # the robot squats with the subject (as deep as its knees and ankles let it)
    assert s["base_height_drop_m"] > 0.05
    sig = np.load(tmp_path / "signals.npz")
    base_ref = sig["base_ref"][0]
    assert base_ref.max() - base_ref.min() > 0.2  # the retargeted squats are deep
