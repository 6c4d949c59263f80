"""Eq. (13) on the robot's measured CoM state (ZmpCorrectorConfig's
reference_source "measured_velocity", the paper's: the last measured CoM
velocity in the LIPM's constraint), and the single-support CoM feedback
(com_feedback_gain_per_s): what each does with the measured state, on
plain arrays; and in closed loop on a real take why the reference mode is
the default."""

import numpy as np
import pytest
from zmp_test_helpers import (
    H_COM,
    POLYGONS,
    G,
    T,
    hip_roll_reference,
    run,
    zmp_test_config,
)

from icub_teleop.app.run import run_scenario
from icub_teleop.app.scenario import load_scenario
from icub_teleop.balance.correction import ZmpCorrection
from icub_teleop.balance.lipm import lipm_gain
from icub_teleop.balance.monitor import SLICES as BAL
from icub_teleop.geometry.polygon import signed_distance


def _run_measured_v(cfg, D, poly, v_meas):
    """Tick along D with the measured velocity v_meas (N, 2) (position and
    height those of a robot at the origin, 0.48 m up)."""
    corr = ZmpCorrection(cfg)
    s = corr.initial_state(D[0])
    out = []
    for d, v in zip(D, v_meas):
        s = corr.tick(s, d, np.r_[0.0, 0.0, H_COM, v, 0.0], poly)
        out.append(s)
    return out


def test_measured_velocity_passes_a_balanced_motion_only_on_a_robot_that_tracks_it():
    """Unconstrained, the QP's minimiser gives v+ = v_des: with the robot's
    velocity within a fraction of a mm/s of the reference's the output is
    the input, exactly, as in the reference mode. But the ZMP that takes the
    measured velocity to the desired one in one tick is (v_des - v)/k from
    the CoM, 12 cm per cm/s: a robot 1 cm/s off its reference saturates the
    QP on most ticks."""
    poly = POLYGONS["double_aligned"]
    D = hip_roll_reference(0.01, duration_s=1.0)  # well inside the feet
    v_ref = np.vstack([np.zeros((1, 2)), np.diff(D, axis=0) / T])
    rng = np.random.default_rng(0)
    cfg = zmp_test_config(reference_source="measured_velocity")
    close = _run_measured_v(cfg, D, poly, v_ref + rng.normal(0.0, 1e-4, D.shape))
    assert not any(s.constraint_active for s in close)
    np.testing.assert_allclose(np.array([s.p_WCoM for s in close]), D, atol=1e-12)
    off = _run_measured_v(cfg, D, poly, v_ref + rng.normal(0.0, 0.01, D.shape))
    assert np.mean([s.constraint_active for s in off]) > 0.5
    assert np.abs(np.array([s.p_WCoM for s in off]) - D).max() > 1e-4


def test_measured_velocity_is_the_lipm_velocity_before_the_tick_when_constrained():
    """A desired CoM far outside the feet: the ZMP saturates, and the next
    velocity is the measured one plus k (c − p) (eq. 13), not the
    reference's own plus k (c − p)."""
    poly = POLYGONS["double_aligned"]
    D = hip_roll_reference(0.2, duration_s=0.6)
    v_meas = np.tile([0.03, -0.05], (len(D), 1))
    cfg = zmp_test_config(reference_source="measured_velocity")
    out = _run_measured_v(cfg, D, poly, v_meas)
    active = [n for n, s in enumerate(out) if s.constraint_active and n > 0]
    assert active
    k = lipm_gain(T, G, H_COM)
    for n in active[:20]:
        prev, s = out[n - 1], out[n]
        if s.capture_reset_count != prev.capture_reset_count:
            continue  # the capture reset rewrote the velocity first
        np.testing.assert_allclose(s.v_WCoM, v_meas[n] + k * (prev.p_WCoM - s.p_WZmp),
                                   atol=1e-12)
        np.testing.assert_allclose(s.p_WCoM, prev.p_WCoM + T * s.v_WCoM, atol=1e-12)
    # the reference mode integrates its own velocity instead
    _, ref = run(zmp_test_config(), D, poly)
    assert not np.allclose(np.array([s.v_WCoM for s in ref])[active],
                           np.array([s.v_WCoM for s in out])[active])


def _sagging_robot(cfg, D, poly, sag: np.ndarray, ticks: int, single_support: bool):
    """The corrector driving a robot whose CoM settles `sag` [m] away from
    what it is commanded (a quasi-static offset, first order at 10/s)."""
    corr = ZmpCorrection(cfg)
    s = corr.initial_state(D)
    c = D.copy()
    hist = []
    for _ in range(ticks):
        p_cmd, v_cmd = corr.command(s)
        c = c + (p_cmd + sag - c) * min(10.0 * T, 1.0)
        s = corr.tick(s, D, np.r_[c, H_COM, 0.0, 0.0, 0.0], poly, single_support=single_support)
        hist.append((s, c.copy()))
    return hist


def test_planned_com_feedback_puts_the_offset_into_the_reference_with_its_zmp_inside():
    """com_feedback_planned: the robot's CoM ends on the desired one as
    without planning, but the offset is in the corrected reference (the
    command is the reference) and every tick's ZMP of it is inside the
    single-support polygon; a sag larger than the polygons leave room for
    stops the reference at the capture polygon's edge."""
    poly = POLYGONS["single_left"]
    centre = np.array([0.0, 0.07])
    sag = np.array([0.003, 0.001])
    cfg = zmp_test_config(com_feedback_gain_per_s=2.0, com_feedback_planned=True,
                          single_support_margin_m=0.03, single_support_margin_y_m=0.012)
    corr = ZmpCorrection(cfg)
    P = corr.shrunk_polygon(poly, single_support=True)
    hist = _sagging_robot(cfg, centre, poly, sag, 1500, single_support=True)
    s, c = hist[-1]
    np.testing.assert_allclose(c, centre, atol=1e-5)  # the robot's CoM on the desired
    np.testing.assert_allclose(s.p_offset, -sag, atol=1e-5)
    np.testing.assert_allclose(s.p_WCoM, centre - sag, atol=1e-5)  # the reference carries it
    p_cmd, v_cmd = corr.command(s)
    assert np.array_equal(p_cmd, s.p_WCoM) and np.array_equal(v_cmd, s.v_WCoM)
    assert min(signed_distance(P, st.p_WZmp) for st, _ in hist) >= -1e-9
    # 6 mm sideways: centre + 6 mm is beyond the capture polygon
    Pc = corr.capture_polygon(P)
    assert signed_distance(Pc, centre + np.array([-0.002, 0.006])) < 0
    big = _sagging_robot(cfg, centre, poly, np.array([0.002, -0.006]), 1500, single_support=True)
    assert min(signed_distance(P, st.p_WZmp) for st, _ in big) >= -1e-9
    assert min(signed_distance(Pc, st.p_WCoM) for st, _ in big) >= -1e-9
    assert abs(signed_distance(Pc, big[-1][0].p_WCoM)) < 1e-4  # on its edge
    assert np.linalg.norm(big[-1][1] - centre) > 2e-3  # the robot short of the desired


def test_single_support_com_feedback_moves_the_sagging_robot_onto_the_reference():
    poly = POLYGONS["single_left"]
    centre = np.array([0.0, 0.07])
    sag = np.array([0.002, -0.006])
    cfg = zmp_test_config(com_feedback_gain_per_s=2.0, single_support_margin_m=0.03,
                          single_support_margin_y_m=0.012)
    hist = _sagging_robot(cfg, centre, poly, sag, 1500, single_support=True)
    s, c = hist[-1]
    np.testing.assert_allclose(c, centre, atol=1e-5)  # the robot's CoM on the reference
    np.testing.assert_allclose(s.p_offset, -sag, atol=1e-5)
    np.testing.assert_allclose(s.p_WCoM, centre, atol=1e-12)  # the reference untouched
    # bounded per axis by com_feedback_max_m
    big = _sagging_robot(cfg, centre, poly, np.array([0.0, -0.03]), 1500, single_support=True)
    assert abs(big[-1][0].p_offset[1]) == pytest.approx(cfg.com_feedback_max_m)
    # off in double support: no offset, the command is the reference
    dbl = _sagging_robot(cfg, centre, POLYGONS["double_aligned"], sag, 200, single_support=False)
    assert all(not st.p_offset.any() and not st.v_offset.any() for st, _ in dbl)
    # back in double support the offset decays with com_feedback_release_s
    corr = ZmpCorrection(cfg)
    st = s
    n = int(round(cfg.com_feedback_release_s / T))
    for _ in range(n):
        st = corr.tick(st, centre, np.r_[centre, H_COM, 0, 0, 0], POLYGONS["double_aligned"])
    np.testing.assert_allclose(st.p_offset, s.p_offset * (1.0 - T / cfg.com_feedback_release_s) ** n,
                               rtol=1e-9)
    np.testing.assert_allclose(corr.command(st)[0], st.p_WCoM + st.p_offset)


def _n_squat(shared_data, source: str):
    """The replay scenario on the whole of N-squat (6 s, the lead-in and a
    0.5 s tail) with reference_source `source`, no plots."""
    sc = load_scenario("replay")
    sc.motion.source = str(shared_data / "yarp" / "N-squat")
    sc.requires_input = False
    sc.log.replay_html = False
    sc.log.plots = False
    sc.duration_s = 7.0
    sc.zmp.reference_source = source
    return sc


@pytest.fixture(scope="module")
def n_squat_reference(shared_data, tmp_path_factory):
    """(summary, balance signals (N, rows)) of N-squat in the default mode."""
    sc = load_scenario("replay")
    assert sc.zmp.reference_source == "reference"  # the default
    out = tmp_path_factory.mktemp("reference")
    summary = run_scenario(_n_squat(shared_data, "reference"), out, progress=False)
    return summary, dict(np.load(out / "signals.npz"))["balance"].T


@pytest.mark.slow
@pytest.mark.parametrize("source", ["measured_velocity", "measured"])
def test_on_n_squat_the_measured_state_modes_lose_the_zmp_the_reference_mode_keeps(
        shared_data, tmp_path, n_squat_reference, source):
    """N-squat in closed loop: with the measured state in eq. (13) the robot
    leaves the support polygon or falls; the reference mode (the default)
    keeps every measured ZMP sample inside, and the CoP inside the soles."""
    base, b = n_squat_reference
    other = run_scenario(_n_squat(shared_data, source), tmp_path / source, progress=False)
    assert base["fell"] is False and base["zmp_inside_fraction"] == 1.0
    assert other["fell"] is True or other["zmp_inside_fraction"] < 1.0
    assert np.all(b[b[:, BAL["num_contacts"]][:, 0] >= 3, BAL["polygon_margin_cop"]] > 0.0)
