"""Single support that holds, in closed loop on the paper's real takes with a
lift (the single-support windows, the take's calibration kept): N-yoga (the
operator stands on the right foot for ~4 s, the left one lifted high, arms
and pelvis moving, and comes out of the pose fast) and N-oneFoot (on the
left foot ~3 s). While the robot stands on one foot the measured ZMP stays
inside the stance foot's margin polygon, the CoP keeps 10 mm from the
sole's edge, the stance foot neither tilts past 1 deg nor slips past 2 mm,
and the swing foot lands, flat, soon after the operator's."""

import numpy as np
import pytest
from single_support_helpers import run_window, window

from icub_teleop.app.run import run_scenario
from icub_teleop.app.scenario import load_scenario
from icub_teleop.balance.support_planner import LOG, Phase

pytestmark = pytest.mark.slow

# (take, window start [s], stance side, the longest landing delay [s] held)
TAKES = {
    "N-yoga": (7.5, "right", 1.5),
    "N-oneFoot": (3.5, "left", 1.5),
}


@pytest.fixture(scope="module", params=sorted(TAKES))
def take_run(request, shared_data, tmp_path_factory):
    name = request.param
    start, stance, delay = TAKES[name]
    out = tmp_path_factory.mktemp(name)
    summary, signals = run_window(out, shared_data / "yarp" / name, start, tail_s=1.5)
    return name, stance, delay, summary, signals


def test_the_stance_foot_holds_the_robot(take_run):
    """The summary's single-support figures (the SWING phase) and its
    stance foot's, by role."""
    name, stance, _, summary, _ = take_run
    assert summary["completed"] and summary["fell"] is False, summary.get("reason")
    f = summary["single_support"]
    assert f is not None and f["single_support_s"] > 1.5, f
    assert f["zmp_inside_stance_polygon_fraction"] >= 0.999, f
    assert f["cop_min_margin_m"] >= 0.010, f
    assert f["max_stance_foot_tilt_deg"] <= 1.0, f
    assert f["max_stance_foot_slip_m"] <= 0.002, f
    assert summary["max_stance_foot_tilt_deg"] <= 1.0  # the whole run, double support too
    lift = max(summary["support_phase"]["lift_details"], key=lambda d: d["swing_s"])
    assert lift["stance"] == stance and lift["max_height_m"] > 0.05


def test_the_swing_foot_lands_flat_when_the_operators_does(take_run):
    name, _, max_delay, summary, _ = take_run
    f = summary["single_support"]
    assert f["landed"] and f["landings"], f
    for landing in f["landings"]:
        assert 0.0 < landing["landing_delay_s"] <= max_delay, f["landings"]
    assert max(summary["support_phase"]["final_foot_tilt_deg"]) < 1.0
    assert summary["support_phase"]["landings"] == summary["support_phase"]["lifts"]


@pytest.mark.parametrize("wait_s", [3.0, 0.0])
def test_a_whole_recording_runs_on_until_the_robot_lands(shared_data, tmp_path, wait_s):
    """N-yoga's operator puts the lifted foot down 0.6 s before the
    recording ends, the robot's lands up to 1.5 s after the operator's: a
    replay of the whole recording (duration_s 0) goes on past the end while
    a foot is off the ground (landing_wait_s), and ends on both feet; with
    no wait it ends with the foot still coming down."""
    sc = load_scenario("replay")
    sc.motion.source = str(shared_data / "yarp" / "N-yoga")
    sc.requires_input = False
    sc.log.replay_html = False
    sc.log.plots = False
    sc.retargeting.human_start = "calibration"  # the window starts from the take's N-pose
    sc.duration_s = 0.0
    sc.landing_wait_s = wait_s
    motion = window(shared_data / "yarp" / "N-yoga", 7.5)
    summary = run_scenario(sc, tmp_path, progress=False, motion=motion)
    assert summary["completed"] and summary["fell"] is False
    phase = np.load(tmp_path / "signals.npz")["support_phase"][LOG["phase"]]
    landed = summary["single_support"]["landed"]
    if wait_s:
        # the run stops at the first log chunk's end that finds the support
        # phases in DOUBLE, before the wait runs out; the last logged sample
        # can still be RETURN's when DOUBLE came on the chunk's last tick
        assert 0.0 < summary["landing_wait_s"] < wait_s
        assert landed and int(round(phase[-1])) in (Phase.RETURN, Phase.DOUBLE)
    else:
        assert "landing_wait_s" not in summary
        assert not landed and int(round(phase[-1])) != Phase.DOUBLE


def test_a_lift_that_never_left_the_ground_lands_at_once(shared_data, tmp_path):
    """The 240 Hz kick: the robot's lift comes as the operator's foot is
    back down, and its sole rises about a millimetre. A sole that never got
    clearance_m off the ground is down on its first loaded corner (no
    pressing on until two corners carry load, which tipped the robot over
    its stance sole's edge): it lands within a second of the operator's
    foot, and the robot does not fall. Nor does it roll about the stance
    sole's outer edge once the foot is down (the landing sole's force kept
    below the tipping force): the stance sole tilts less than 1.5 deg and
    the ZMP stays inside the polygon for 97 % of the run (5.4 deg and 85 %
    with support_phase.tipping_bound off)."""
    sc = load_scenario("replay")
    sc.motion.source = str(shared_data / "mvnx" / "inria_7x10_kicking-003.mvnx")
    sc.requires_input = False
    sc.log.replay_html = False
    sc.log.plots = False
    summary = run_scenario(sc, tmp_path, progress=False)
    assert summary["completed"] and summary["fell"] is False
    lift = max(summary["support_phase"]["lift_details"], key=lambda d: d["swing_s"])
    assert lift["max_height_m"] < sc.support_phase.clearance_m
    f = summary["single_support"]
    assert f["landed"] and all(0.0 < x["landing_delay_s"] < 1.0 for x in f["landings"]), f
    assert summary["max_stance_foot_tilt_deg"] < 1.5
    assert summary["zmp_inside_fraction"] >= 0.97
