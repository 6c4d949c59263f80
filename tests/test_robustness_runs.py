"""Robustness in closed loop, replayed recordings on the simulated
iCub: each data fault injected into the replay (`--fault`) is rejected with
its reason, counted exactly, and the robot goes on as in the clean run; a
dropout holds and blends back in without a velocity step (and without the
ramp and the blend it would step)."""

from __future__ import annotations

import json

import numpy as np
import pytest

from icub_teleop.app.run import run_scenario
from icub_teleop.app.scenario import Scenario, load_scenario

pytestmark = pytest.mark.slow


def replay(name: str, start_s: float, end_s: float, fault: str = "", **retargeting) -> Scenario:
    """A closed-loop replay of a window of a synthetic operator's motion
    (0.5 s lead-in, the whole window, 0.5 s after it), with `fault` injected."""
    sc = load_scenario("squat")
    sc.motion.source = f"synthetic:{name}"
    sc.motion.start_s, sc.motion.end_s = start_s, end_s
    sc.motion.fault = fault
    sc.duration_s = 0.0
    sc.log.replay_html = False
    sc.log.plots = False
    for k, v in retargeting.items():
        setattr(sc.retargeting, k, v)
    return sc


def run(sc: Scenario, out) -> tuple[dict, dict]:
    summary = run_scenario(sc, out, progress=False)
    assert json.loads((out / "summary.json").read_text())["completed"] == summary["completed"]
    return summary, dict(np.load(out / "signals.npz"))


def assert_safe(summary: dict) -> None:
    assert summary["completed"], summary["reason"]
    assert summary["fell"] is False
    c = summary["command"]
    assert c["finite"] and c["positions_inside_range"] and c["velocities_inside_limits"]
    assert summary["controller_fallbacks"] == 0


SQUAT = ("squat", 0.0, 2.0)  # at rest, then down: arms and torso moving


@pytest.fixture(scope="module")
def clean_squat(tmp_path_factory):
    return run(replay(*SQUAT), tmp_path_factory.mktemp("clean") / "run")


@pytest.mark.parametrize("fault, reason", [("nan", "non_finite"), ("inf", "non_finite"),
                                           ("jump", "joint_jump"), ("quat", "quaternion_norm"),
                                           ("far", "segment_far")])
def test_a_data_fault_is_rejected_counted_and_the_run_goes_on_with_the_last_good_sample(
        tmp_path, clean_squat, fault, reason):
    summary, signals = run(replay(*SQUAT, fault=f"{fault}=0.02,seed=7"), tmp_path / "run")
    assert_safe(summary)
    injected = summary["input"]["injected"][f"{fault}_samples"]
    assert injected >= 5
    assert summary["input"]["rejected_by_reason"] == {reason: injected}
    assert summary["input"]["rejected"] == injected
    # the robot did what it does without the faults (to a fraction of a degree)
    _, clean = clean_squat
    n = min(clean["q_cmd"].shape[1], signals["q_cmd"].shape[1])
    dq = np.degrees(np.abs(signals["q_cmd"][:32, :n] - clean["q_cmd"][:32, :n]))
    assert dq.max() < 1.0


ARMS = ("arms", 1.0, 3.0)  # at rest, then the arms rise at up to 1.3 rad/s


@pytest.mark.parametrize("smooth", [True, False])
def test_a_replay_dropout_holds_and_blends_back_without_a_velocity_step(tmp_path, smooth):
    """loss 5 %, a 0.5 s dropout while the arms rise, a restart of the time
    base: the references hold (the commanded velocities ramp to zero) and
    blend back in; no commanded velocity step above safety.max_velocity_step
    at the dropout and at the resume. Without the ramp and the blend
    (rate_decay_s = blend_s = 0) the same run steps far above it."""
    extra = {} if smooth else {"rate_decay_s": 0.0, "blend_s": 0.0}
    sc = replay(*ARMS, fault="loss=0.05,dropout=0.5@1.2,restart@2.0,seed=2", **extra)
    summary, signals = run(sc, tmp_path / "run")
    assert_safe(summary)
    inp = summary["input"]
    assert inp["injected"]["dropout_samples"] == 120 and inp["injected"]["restarts"] == 1
    assert inp["injected"]["lost"] > 0 and inp["rejected"] == 0
    events = summary["command"]["input_events"]
    kinds = [e["kind"] for e in events]
    assert kinds[:2] == ["interruption", "resume"]  # the dropout, then the recording's end
    dropout, resume = events[0], events[1]
    # the hold starts rate_hold_s after the last sample before the dropout
    assert dropout["start_s"] == pytest.approx(0.5 + 1.2 + 0.03, abs=0.02)
    assert resume["start_s"] == pytest.approx(0.5 + 1.7, abs=0.02)
    limit = sc.safety.max_velocity_step_rad_s
    steps = (dropout["max_velocity_step_rad_s"], resume["max_velocity_step_rad_s"])
    if smooth:
        assert max(steps) <= limit, steps
    else:
        assert min(steps) > 2 * limit, steps
