"""SupportPhasePlanner (balance.support_planner) on plain arrays: the phase
sequence, the CoM moved over the stance sole before the polygon shrinks and
the lift, a lift delayed while the robot's CoM is not there, chatter
filtered, aborted shifts, the landing waiting for contact, the pass-through
in double support; and its math (minimum-jerk transfer, filters, targets,
bounds)."""

import math

import numpy as np
import pytest

from icub_teleop.balance.corrector import ZmpCorrectorConfig
from icub_teleop.balance.support_phase import SupportPhaseConfig
from icub_teleop.balance.support_planner import (
    LOG,
    Phase,
    PlannerInputs,
    PlannerState,
    SupportPhasePlanner,
    clamp_swing_offset,
    double_support_com,
    minimum_jerk,
    stance_com_target,
    third_order_step,
    transfer_duration,
)
from icub_teleop.errors import BalanceConfigError, MotionDataError
from icub_teleop.geometry import polygon
from icub_teleop.motion.synthetic import make_motion
from icub_teleop.motion.variants import apply_variant
from icub_teleop.robot.icub import load_robot_config, sole_corners

P_SC = sole_corners(load_robot_config().feet)
SOLES = ((np.eye(3), np.array([0.0, 0.068, 0.0])), (np.eye(3), np.array([0.0, -0.068, 0.0])))
DT = 0.004
H = 0.48  # CoM height [m]


class Robot:
    """A perfect robot for the planner: the corrected CoM reference is the
    planned one (a balanced plan passes the corrector unchanged) and the
    measured CoM follows it `lag_s` late (or stays put when `stuck`)."""

    def __init__(self, cfg=None, zmp=None, available=True, lag_s=0.05):
        self.zmp = zmp or ZmpCorrectorConfig()
        self.planner = SupportPhasePlanner(cfg or SupportPhaseConfig(), self.zmp, P_SC, available)
        self.s = PlannerState()
        self.t = 0.0
        self.com = np.zeros(2)
        self.v = np.zeros(2)
        self.lag = lag_s
        self.stuck = False
        self.mask = np.ones(8)
        self.log = []

    def soles(self):
        """The soles where the planner's offsets put them (perfect tracking),
        not below the ground."""
        if not self.s.initialized:
            return SOLES
        out = []
        for k, (R, p) in enumerate(SOLES):
            q = p + self.s.off[k, :3]
            q[2] = max(q[2], 0.0)
            out.append((R, q))
        return tuple(out)

    def tick(self, mode: int, desired=(0.0, 0.0), swing_z: float = 0.06) -> PlannerState:
        ref = self.s.p_out.copy() if self.s.initialized else np.asarray(desired, float)
        if not self.stuck:
            new = self.com + (ref - self.com) * min(DT / self.lag, 1.0)
            self.v = (new - self.com) / DT
            self.com = new
        else:
            self.v = np.zeros(2)
        u = PlannerInputs(
            t=self.t, mode=mode, p_WCoM_desired=np.asarray(desired, float),
            com_measured=np.array([*self.com, H, *self.v, 0.0]), p_ref=ref,
            v_ref=np.zeros(2), X_soles=self.soles(), contact_mask=self.mask,
            swing_target=np.array([0.0, 0.0, swing_z, 0.0, 0.0, 0.0]))
        self.s = self.planner.step(self.s, u)
        self.log.append((self.t, self.s.phase, self.s.p_out.copy(), self.planner.support_mode(self.s),
                         self.planner.support_stack(self.s), self.s.off.copy()))
        self.t += DT
        return self.s

    def run(self, mode: int, seconds: float, **kw) -> PlannerState:
        for _ in range(int(round(seconds / DT))):
            self.tick(mode, **kw)
        return self.s

    def phases(self) -> list:
        out = []
        for _, ph, *_ in self.log:
            if not out or out[-1] != ph:
                out.append(ph)
        return out


def stance_zmp_polygon(robot: Robot, side: int):
    m = (robot.zmp.single_support_margin_m, robot.zmp.single_support_margin_y_m)
    return polygon.shrink(robot.planner.sole_polygon(SOLES[side - 1]), m)


# ---------------------------------------------------------------- math
def test_transfer_duration_bounds_the_lipm_zmp_excursion():
    D, e = 0.068, 0.008
    T = transfer_duration(D, H, e, 0.1)
    tau = np.linspace(0, 1, 20001)
    s = np.array([minimum_jerk(x) for x in tau])
    acc = np.gradient(np.gradient(s * D, tau * T), tau * T)
    assert np.max(np.abs(acc)) * H / 9.81 == pytest.approx(e, rel=1e-3)
    assert transfer_duration(0.0, H, e, 0.5) == 0.5


def test_third_order_filter_starts_without_an_acceleration_step_and_respects_its_speed():
    x, v, a = np.zeros(1), np.zeros(1), np.zeros(1)
    xs, vs, acc = [], [], []
    for _ in range(1500):
        x, v, a = third_order_step(x, v, a, np.array([0.08]), 2 * np.pi, np.array([0.1]), DT)
        xs.append(x[0]), vs.append(v[0]), acc.append(a[0])
    w, step = 2 * np.pi, min(0.08, 3 * 0.1 / (2 * np.pi))  # the error saturates for the speed
    assert acc[0] == pytest.approx(w ** 3 * step * DT)  # from zero, by one tick of jerk
    assert max(np.abs(np.diff(acc))) <= w ** 3 * step * DT * (1 + 1e-9)
    assert max(np.abs(acc)) <= 0.24 * w ** 2 * 0.08  # a second-order filter: w^2 step at once
    assert 0.099 < max(vs) <= 0.1 * 1.01  # limited, smoothly
    assert xs[-1] == pytest.approx(0.08, abs=1e-4) and max(xs) <= 0.08 + 1e-3


def test_stance_target_is_on_the_sole_centre_line_inside_the_margins():
    for desired in ([0.3, -0.2], [-0.3, 0.0], [0.02, 0.0]):
        p = stance_com_target(SOLES[0], P_SC, np.array(desired), 0.04)
        assert p[1] == pytest.approx(0.068)
        assert P_SC[:, 0].min() + 0.04 - 1e-12 <= p[0] <= P_SC[:, 0].max() - 0.04 + 1e-12
    assert stance_com_target(SOLES[0], P_SC, np.array([0.02, 0.0]), 0.04)[0] == pytest.approx(0.02)


def test_swing_offset_is_bounded_and_keeps_the_feet_apart():
    cfg = SupportPhaseConfig()
    outward = np.array([0.0, -1.0])  # the right foot swings, the left stands
    d = clamp_swing_offset(np.array([0.3, 0.2, -0.05, 0.0, 1.0, 0.0]), outward, cfg)
    assert d[0] == pytest.approx(cfg.max_reach_m)
    assert d[1] == pytest.approx(cfg.max_inward_m)  # +y is towards the stance foot
    assert d[2] == pytest.approx(cfg.clearance_m)
    assert np.linalg.norm(d[3:]) == pytest.approx(math.radians(cfg.max_swing_rotation_deg))
    assert clamp_swing_offset(np.array([0, 0, 0.5, 0, 0, 0]), outward, cfg)[2] == cfg.max_lift_m


def test_config_errors_name_the_field():
    with pytest.raises(BalanceConfigError, match="clearance_m"):
        SupportPhaseConfig(clearance_m=-0.01).validate()
    with pytest.raises(BalanceConfigError, match="max_lift_m"):
        SupportPhaseConfig(max_lift_m=0.01).validate()
    with pytest.raises(BalanceConfigError, match="touchdown_corners"):
        SupportPhaseConfig(touchdown_corners=5).validate()


# ---------------------------------------------------------------- phases
def test_double_support_passes_the_mapper_com_through_exactly():
    r = Robot()
    for k in range(500):
        d = (0.01 * np.sin(0.01 * k), 0.03 * np.sin(0.02 * k))
        s = r.tick(0, desired=d)
        assert np.array_equal(s.p_out, np.asarray(d)) and s.phase == Phase.DOUBLE
        # what the kinematic fast path plans with in double support
        assert np.array_equal(double_support_com(d), s.p_out)
    assert r.planner.support_mode(s) == 0 and r.planner.margin_mode(s) == 0
    assert not np.any(r.planner.feet_offset(s)[0])


def test_lift_waits_for_the_com_over_the_stance_sole_then_lands_on_contact():
    r = Robot()
    r.run(0, 0.2)
    r.run(1, 4.0)  # the operator stands on the left foot
    assert r.phases() == [Phase.DOUBLE, Phase.SHIFT, Phase.STANCE, Phase.SWING]
    P = stance_zmp_polygon(r, 1)
    t_stance = next(t for t, ph, *_ in r.log if ph == Phase.STANCE)
    t_lift = next(t for t, ph, *_ in r.log if ph == Phase.SWING)
    for t, ph, p, mode, stack, off in r.log:
        if t < t_stance:  # the polygon stays double until the CoM is over the sole
            assert mode == 0 and stack == 0
        if t >= t_stance:
            assert polygon.signed_distance(P, p) > 0 and mode == 1
        if t < t_lift:
            assert stack == 0 and not np.any(off)
    assert t_lift - t_stance == pytest.approx(r.planner.config.stance_hold_s, abs=2 * DT)
    assert r.s.off[1, 2] == pytest.approx(0.06, abs=1e-3)  # the right sole lifted
    assert r.s.lifts == 1 and r.s.last_delay == pytest.approx(t_lift - 0.2, abs=2 * DT)
    # the CoM reference moves smoothly (no step)
    steps = np.linalg.norm(np.diff([p for _, _, p, *_ in r.log], axis=0), axis=1)
    assert steps.max() < 0.1 * DT * 0.2 / DT  # < 0.1 m/s
    # back on both feet: lands, keeps the stance polygon until the foot touches
    r.mask = np.array([1, 1, 1, 1, 0, 0, 0, 0], float)
    r.run(0, 3.0)
    assert r.s.phase == Phase.LAND and r.planner.support_mode(r.s) == 1
    assert r.s.off[1, 2] < 0.01  # down to the hover height and below
    r.mask = np.ones(8)
    r.run(0, 4.0)
    assert r.phases()[-3:] == [Phase.LAND, Phase.RETURN, Phase.DOUBLE]
    assert r.s.landings == 1 and r.planner.support_mode(r.s) == 0
    assert np.allclose(r.s.p_out, 0.0, atol=1e-6)


def test_a_robot_whose_com_cannot_follow_delays_the_lift_for_as_long_as_it_takes():
    r = Robot()
    r.run(0, 0.2)
    r.stuck = True  # the measured CoM stays between the feet
    r.run(1, 5.0)
    assert r.s.phase == Phase.SHIFT and r.s.lifts == 0
    assert r.planner.support_mode(r.s) == 0 and r.planner.support_stack(r.s) == 0
    log = r.planner.log_vector(r.s, r.t)
    assert log[LOG["waiting_s"]] == pytest.approx(5.0, abs=0.01)
    r.stuck = False
    r.run(1, 2.0)
    assert r.s.phase == Phase.SWING and r.s.last_delay > 5.0


def test_chatter_is_filtered_and_a_short_request_aborts_the_shift():
    r = Robot()
    for _ in range(20):  # 40 ms on, 40 ms off
        r.run(1, 0.04)
        r.run(0, 0.04)
    assert r.phases() == [Phase.DOUBLE] and r.s.filtered >= 19
    r.run(1, 0.3)  # long enough to count, too short for the CoM
    assert r.s.phase == Phase.SHIFT
    r.run(0, 3.0)
    assert r.s.aborted == 1 and r.s.lifts == 0 and r.s.phase == Phase.DOUBLE


def test_without_single_support_stacks_the_robot_never_lifts():
    r = Robot(available=False)
    r.run(1, 3.0)
    assert r.phases() == [Phase.DOUBLE] and r.s.lifts == 0
    r = Robot(SupportPhaseConfig(enabled=False))
    r.run(2, 3.0)
    assert r.phases() == [Phase.DOUBLE]


# ---------------------------------------------------------------- variants
def test_motion_variants():
    m = make_motion("one_foot", rate_hz=60.0)
    v = apply_variant(m, "no_com_shift")
    assert np.all(v.p_WCoM == m.p_WCoM[0]) and np.array_equal(v.p_WS, m.p_WS)
    c = apply_variant(m, "compress=1.0:3.0:4")
    assert c.t[-1] == pytest.approx(m.t[-1] - 1.5, abs=1e-9) and np.all(np.diff(c.t) > 0)
    with pytest.raises(MotionDataError, match="unknown motion variant"):
        apply_variant(m, "teleport")


def test_a_long_transfer_is_slowed_to_the_shift_speed_limit():
    """Past ~4 cm the speed limit sets a transfer's length (peak speed
    1.875 D / T), not the ZMP excursion: the capture point runs at most
    sqrt(h/g) v_max ahead of the CoM into the stance sole."""
    e, v_max = 0.008, 0.08
    for D in (0.033, 0.068, 0.12):
        T = transfer_duration(D, H, e, 0.5, v_max)
        assert T == pytest.approx(max(transfer_duration(D, H, e, 0.5), 1.875 * D / v_max))
        tau = np.linspace(0, 1, 20001)
        s = np.array([minimum_jerk(x) for x in tau])
        v = np.gradient(s * D, tau * T)
        assert np.max(np.abs(v)) <= v_max * (1 + 1e-3)
    assert transfer_duration(0.033, H, e, 0.5, v_max) == transfer_duration(0.033, H, e, 0.5)
    assert transfer_duration(0.068, H, e, 0.5, v_max) > transfer_duration(0.068, H, e, 0.5)


def _inputs(com_xy, v_xy=(0.0, 0.0), forces=(300.0, 20.0)) -> PlannerInputs:
    return PlannerInputs(
        t=0.0, mode=1, p_WCoM_desired=np.zeros(2),
        com_measured=np.array([*com_xy, H, *v_xy, 0.0]), p_ref=np.zeros(2),
        v_ref=np.zeros(2), X_soles=SOLES, contact_mask=np.ones(8),
        foot_force=np.array(forces, float))


def test_tipping_force_is_the_lever_rule_about_the_stance_soles_outer_edge():
    """On the left sole (y = 0.068) with the right one 0.136 m away: the
    right sole may carry W (s - e) / (D - e), s the capture point and e the
    left sole's outer edge (moved tipping_margin_m in) along the line between
    them: about 35 N of 320 with the CoM over the left sole's centre, less
    for a CoM further out or moving outwards, none past the edge."""
    cfg = SupportPhaseConfig()
    planner = SupportPhasePlanner(cfg, ZmpCorrectorConfig(), P_SC)
    y_out = P_SC[:, 1].max() + 0.068  # the left sole's outer edge
    e = -(y_out - 0.068 - cfg.tipping_margin_m)  # along the line towards the right sole
    D, W = 0.136, 320.0
    def tip(com_xy, v_xy=(0.0, 0.0), swing=1):
        return planner.tipping_force(_inputs(com_xy, v_xy), swing, cfg.tipping_margin_m)

    f_centre = tip((0.0, 0.068))
    assert f_centre == pytest.approx(W * (0.0 - e) / (D - e))
    assert 20.0 < f_centre < 60.0
    f_out = tip((0.0, 0.072))
    v_out = 0.02  # [m/s] outwards: its capture point 4.4 mm further out
    f_moving = tip((0.0, 0.068), (0.0, v_out))
    assert f_moving == pytest.approx(W * (-v_out * math.sqrt(H / 9.81) - e) / (D - e))
    assert f_out < f_centre and f_moving < f_centre
    assert tip((0.0, y_out)) == 0.0
    # the right sole's stance mirrors it
    assert tip((0.0, -0.068), swing=0) == pytest.approx(f_centre)


def test_the_soles_forces_filter_is_a_first_order_low_pass():
    """force_filter_s (what the planner reads from the touch on): a
    first-order low-pass, starting from the raw value where it was unknown
    (NaN); 0 passes the raw forces."""
    cfg = SupportPhaseConfig()
    planner = SupportPhasePlanner(cfg, ZmpCorrectorConfig(), P_SC)
    f = np.full(2, np.nan)
    f = planner.filter_forces(f, np.array([100.0, np.nan]))
    assert f[0] == 100.0 and np.isnan(f[1])
    for _ in range(int(round(cfg.force_filter_s / DT))):  # one time constant of 0 N
        f = planner.filter_forces(f, np.array([0.0, 50.0]))
    assert f[0] == pytest.approx(100.0 * (1 - DT / cfg.force_filter_s) ** 5)
    assert 30.0 < f[0] < 40.0 and f[1] == 50.0
    raw = SupportPhasePlanner(SupportPhaseConfig(force_filter_s=0.0), ZmpCorrectorConfig(), P_SC)
    assert (raw.filter_forces(f, np.array([1.0, 2.0])) == [1.0, 2.0]).all()
