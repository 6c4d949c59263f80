"""The kinematic fast path (icub_teleop.app.kinematic) against the kinematic
teleop diagram it replaces: the same signals, tick for tick, on a short
synthetic squat; and `icub-teleop run ... --kinematic` going through it."""

import json

import numpy as np
import pytest
from pydrake.systems.analysis import Simulator

from icub_teleop.app.diagrams import MakeTeleopDiagram
from icub_teleop.app.kinematic import (
    KinematicSetup,
    balance_signals,
    retarget_kinematic,
    to_signals,
    with_periods,
)
from icub_teleop.app.run import collect_signals, run_scenario
from icub_teleop.app.scenario import load_scenario, load_scenario_motion

RATE_HZ = 256.0  # 1/256 s is exact in binary: every tick reads the next frame
T = 1.0 / RATE_HZ


def _scenario(duration_s: float = 2.0):
    sc = load_scenario("squat")
    sc.motion.rate_hz = RATE_HZ
    sc.duration_s = duration_s
    sc.log.replay_html = False
    sc.log.plots = False
    return with_periods(sc, T)


@pytest.fixture(scope="module")
def both():
    """(fast path signals, diagram signals, number of levels) on one squat."""
    sc = _scenario()
    setup = KinematicSetup.make(sc)
    res = retarget_kinematic(load_scenario_motion(sc), sc, period_s=T, setup=setup)
    ours = to_signals(res, setup)
    ours.update(balance_signals(res, sc, setup))
    sc.kinematic = True
    built = MakeTeleopDiagram(sc)
    sim = Simulator(built.diagram)
    sim.Initialize()
    sim.AdvanceTo(float(res["t"][-1]))
    theirs = collect_signals(built, sim.get_context())
    built.close()
    return ours, theirs, setup.controller.num_levels, res


def test_with_periods_sets_every_period():
    sc = with_periods(load_scenario("squat"), 0.01)
    assert {sc.controller.period_s, sc.retargeting.period_s, sc.zmp.period_s,
            sc.mvn_source.period_s, sc.support_phase.period_s, sc.balance.period_s,
            sc.log.period_s} == {0.01}
    assert load_scenario("squat").controller.period_s != 0.01  # a copy
    with pytest.raises(ValueError):
        with_periods(sc, 0.0)


def test_one_row_per_tick_as_the_diagram_logs(both):
    ours, theirs, _, res = both
    n = int(round(2.0 / T)) + 1
    assert len(res["t"]) == n and res["tick_ms"].shape == (n - 1,)
    for name in ("q_cmd", "balance", "com_corrected", "source_status"):
        np.testing.assert_array_equal(ours[f"{name}.t"], theirs[f"{name}.t"])
    # each tick latched the next frame of the recording (none skipped or
    # repeated); row 0 is the initialization's latch of the same first frame
    index = ours["source_status"][2]
    assert index[0] == index[1] == 0
    np.testing.assert_array_equal(np.diff(index[1:]), 1.0)
    # the operator's segments at the skeleton's period (32 Hz), not every tick
    np.testing.assert_array_equal(ours["human_segments.t"], theirs["human_segments.t"])
    assert ours["human_segments.t"].size == int(round(2.0 * 32)) + 1


@pytest.mark.parametrize("name, atol", [
    ("q_cmd", 1e-9), ("plant_state", 1e-9), ("q_desired", 1e-12), ("base_ref", 1e-12),
    ("human_q", 0.0), ("contact_mode", 0.0), ("mapper_status", 0.0), ("clamp_counts", 0.0),
    ("mapper_rejections", 0.0), ("mapper_input", 1e-12),
    ("com_desired", 1e-12), ("com_planned", 1e-12), ("com_corrected", 1e-9), ("com_velocity_corrected", 1e-7),
    ("zmp_corrector", 1e-7), ("source_status", 0.0), ("balance", 1e-7),
    ("contact_mask", 0.0), ("support_polygon", 1e-9), ("human_segments", 0.0),
])
def test_signals_equal_the_kinematic_diagram(both, name, atol):
    ours, theirs, _, _ = both
    a, b = ours[name], theirs[name]
    assert a.shape == b.shape
    np.testing.assert_allclose(a, b, rtol=0, atol=atol, equal_nan=True)


def test_statuses_equal_but_for_the_timers(both):
    ours, theirs, L, _ = both
    keep = [i for i in range(2 * L + 3) if i != 2 * L]  # tick_ms is a wall-clock time
    np.testing.assert_allclose(ours["controller_status"][keep], theirs["controller_status"][keep],
                               rtol=0, atol=1e-9, equal_nan=True)
    np.testing.assert_array_equal(ours["zmp_status"][:3], theirs["zmp_status"][:3])
    assert theirs["controller_status"][2 * L + 1, -1] == 0  # no held tick: a real comparison


def test_the_robot_moves_and_tracks(both):
    """Not a trivial comparison: the squat moved the robot, both paths alike."""
    ours, _, _, res = both
    q_cmd = ours["q_cmd"][:32]
    assert np.ptp(q_cmd, axis=1).max() > np.radians(2)
    assert np.all(np.isfinite(res["q"]))


def test_run_kinematic_goes_through_the_fast_path(tmp_path):
    sc = load_scenario("squat")
    sc.duration_s = 0.6
    sc.log.replay_html = False
    sc.log.plots = False
    sc.kinematic = True
    summary = run_scenario(sc, tmp_path / "run", progress=False)
    assert summary["completed"], summary.get("reason")
    assert summary["kinematic_fast_path"] and summary["kinematic"]
    assert summary["tick_s"] == pytest.approx(1.0 / 240.0)
    assert summary["ticks"] == int(0.6 * 240)
    on_disk = json.loads((tmp_path / "run" / "summary.json").read_text())
    assert on_disk["completed"] and on_disk["frames_per_s"] > 0
    with np.load(tmp_path / "run" / "signals.npz") as z:
        for name in ("q_cmd", "plant_state", "balance", "controller_status", "q_desired"):
            assert name in z.files and f"{name}.t" in z.files
    assert (tmp_path / "run" / "scenario.yaml").read_text().count("0.004166666666666667") >= 4
