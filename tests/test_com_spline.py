"""The CoM reference between samples (retargeting/com_spline.py): a source
slower than the ticks gives the ZMP corrector a reference whose LIPM ZMP is
the samples' own, not a ZMP that jumps by v/k whenever a tick sees no new
sample."""

import numpy as np
import pytest

from icub_teleop.app.kinematic import retarget_kinematic
from icub_teleop.app.scenario import load_scenario, load_scenario_motion
from icub_teleop.geometry import polygon
from icub_teleop.retargeting.com_spline import com_delay, com_on_spline, push_sample
from icub_teleop.retargeting.retargeter import (
    HumanStart,
    Retargeter,
    RobotTargets,
    retarget_motion,
)
from icub_teleop.robot.icub import load_robot_config
from icub_teleop.robot.start_posture import load_start_posture
from icub_teleop.robot.station import MakeKinematicPlant

T_TICK = 0.004


def test_the_curve_has_the_samples_acceleration_and_no_velocity_step():
    rng = np.random.default_rng(3)
    dt = 1 / 102.4  # N-yoga's rate
    ts = np.arange(40) * dt
    xs = np.cumsum(rng.normal(0, 1e-3, (40, 2)), axis=0)
    # inside an interval [t_i, t_i+1] the acceleration is the second difference
    # (x_{i+1} - 2 x_i + x_{i-1}) / dt^2 of the samples around it
    for i in range(3, 35):
        acc = (xs[i + 1] - 2 * xs[i] + xs[i - 1]) / dt**2
        u = ts[i] + np.array([0.2, 0.5, 0.8]) * dt
        h = 1e-4
        c = [com_on_spline(ts[i - 1:i + 2], xs[i - 1:i + 2], v) for v in (u[1] - h, u[1], u[1] + h)]
        assert (c[2] - 2 * c[1] + c[0]) / h**2 == pytest.approx(acc, rel=1e-5, abs=1e-6)
        # at the knots: on the midpoints, the velocity continuous
        assert com_on_spline(ts[i - 1:i + 2], xs[i - 1:i + 2], ts[i]) == pytest.approx(
            0.5 * (xs[i - 1] + xs[i]), abs=1e-15)
        e = 1e-7
        v_end = (com_on_spline(ts[i - 2:i + 1], xs[i - 2:i + 1], ts[i])
                 - com_on_spline(ts[i - 2:i + 1], xs[i - 2:i + 1], ts[i] - e)) / e
        v_start = (com_on_spline(ts[i - 1:i + 2], xs[i - 1:i + 2], ts[i] + e)
                   - com_on_spline(ts[i - 1:i + 2], xs[i - 1:i + 2], ts[i])) / e
        slope = (xs[i] - xs[i - 1]) / dt
        assert v_end == pytest.approx(slope, abs=1e-5)
        assert v_start == pytest.approx(slope, abs=1e-5)


def test_the_curve_stays_between_its_samples_and_waits_or_continues_at_the_ends():
    t = np.array([0.0, 0.01, 0.02])
    x = np.array([[0.0, 0.0], [0.01, 0.0], [0.01, 0.01]])
    hull = polygon.convex_hull(np.vstack([x, [[0.0, 0.01]]]))
    for u in np.linspace(0.01, 0.02, 11):
        assert polygon.signed_distance(hull, com_on_spline(t, x, u)) >= -1e-15
    assert com_on_spline(t, x, -1.0) == pytest.approx(0.5 * (x[0] + x[1]))
    # past the last interval: on at the end velocity for one interval, then held
    end = 0.5 * (x[1] + x[2])
    assert com_on_spline(t, x, 0.025) == pytest.approx(end + 0.5 * (x[2] - x[1]))
    assert com_on_spline(t, x, 0.05) == pytest.approx(end + (x[2] - x[1]))
    # one sample (repeated stamps): held
    one_t, one_x = push_sample((), (), 1.0, [0.3, 0.4])
    assert com_on_spline(one_t, one_x, 5.0) == pytest.approx([0.3, 0.4])
    t2, x2 = push_sample(one_t, one_x, 1.01, [0.5, 0.6])
    assert t2 == (1.0, 1.0, 1.01) and x2[-1] == (0.5, 0.6)


def test_the_delay_is_the_latest_samples_largest_age_and_shrinks_only_when_allowed():
    t = np.array([0.98, 0.99, 1.0])
    d = com_delay(np.nan, 1.004, t)
    assert d == pytest.approx(0.004)
    assert com_delay(d, 1.012, t) == pytest.approx(0.012)  # older: the delay grows
    t2 = np.array([0.99, 1.0, 1.01])
    assert com_delay(0.012, 1.014, t2) == pytest.approx(0.012)  # younger: kept
    assert com_delay(0.012, 1.014, t2, shrink_per_s=1e-3, since_s=1.0) == pytest.approx(0.011)
    # a fresh start (one sample repeated, e.g. a restarted clock): its own age
    fresh = np.array([50.0, 50.0, 50.0])
    assert com_delay(0.012, 50.004, fresh) == pytest.approx(0.004)


def _sample_level_zmp(scenario, motion, h_m: float, t0: float, t1: float) -> np.ndarray:
    """LIPM ZMP (N, 2) [m] of the retargeted CoM at the samples' own stamps
    (second differences over the samples' intervals), the samples in
    [t0, t1] of the run's time (the lead-in included)."""
    cfg = load_robot_config(robot=scenario.robot)
    plant, icub = MakeKinematicPlant(cfg)
    targets = RobotTargets.from_plant(plant, icub, load_start_posture(cfg.robot))
    rc = scenario.retargeting
    r = Retargeter(targets, rc, None, HumanStart.from_motion(motion, rc.human_start))
    xs = retarget_motion(r, motion)["p_WCoM_desired"]
    ts = motion.t - motion.t[0] + scenario.motion.hold_start_s
    acc = (xs[2:] - 2 * xs[1:-1] + xs[:-2]) / np.diff(ts)[:-1, None] ** 2
    z = xs[1:-1] - h_m / 9.81 * acc
    return z[(ts[1:-1] >= t0) & (ts[1:-1] <= t1)]


@pytest.mark.parametrize("take", ["N-squat", "N-yoga"])
def test_a_100_hz_recordings_corrector_zmp_jumps_no_more_than_its_samples_zmp(
        shared_data, take):
    """The 100 Hz take latched at the 250 Hz ticks (the mapper, the
    corrector, the controller of the kinematic fast path at 4 ms: the
    diagram's code): from one tick to the next the corrector's ZMP moves no
    more than the LIPM ZMP of the retargeted CoM moves from one of the
    recording's samples to the next, at every percentile. With the CoM held
    between samples it moved by v/k on every tick without a new sample:
    p50 66 mm on N-squat's first 3 s against the samples' 9 mm."""
    sc = load_scenario("replay")
    sc.motion.source = str(shared_data / "yarp" / take)
    motion = load_scenario_motion(sc)
    rate = 1.0 / float(np.median(np.diff(motion.t)))
    assert 95.0 < rate < 110.0
    t0, t1 = 0.6, 3.0
    r = retarget_kinematic(motion, sc, period_s=T_TICK, end_s=t1)
    t = r["t"]
    on = (t >= t0) & (t <= t1)
    z = r["p_WZmp"][on]
    assert np.isfinite(z).all()
    tick_jumps = np.linalg.norm(np.diff(z, axis=0), axis=1)
    h = float(np.median(r["p_WCoM"][on, 2]))
    zs = _sample_level_zmp(sc, motion, h, t0, t1)
    sample_jumps = np.linalg.norm(np.diff(zs, axis=0), axis=1)
    for q in (50, 90, 99, 100):
        assert np.percentile(tick_jumps, q) <= np.percentile(sample_jumps, q), q
    # the reference is not held: it moves on every tick while the operator moves
    c = r["p_WCoM_desired"][on]
    moving = np.linalg.norm(np.diff(c, axis=0), axis=1) > 0.0
    assert moving.mean() > 0.95
