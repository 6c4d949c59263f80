"""SupportPhaseManager: the robot stands on one foot when the operator does
(issue 10; the paper's §III-B leaves single support as future work).

It sits between the RetargetingMapper and the ZmpCorrector / controller and
turns the mapper's contact mode (0 double, 1 left, 2 right support) into
safe contact transitions. Phases (`Phase`):

  DOUBLE  both feet down: the mapper's CoM passes through unchanged, the
          corrector plans on both soles with the double-support margins.
  SHIFT   a single-support request: the CoM reference moves over the stance
          foot (minimum jerk, slow enough that its LIPM ZMP leaves the CoM
          path by at most `shift_zmp_excursion_m`); the corrector still plans
          on both soles, with the single-support margins so that the CoM can
          get over one sole at all (a 5.4 cm wide sole shrunk by the 5.5 cm
          double-support margin has no area).
  STANCE  once the corrected CoM reference (and its capture point) and the
          measured CoM are inside the stance sole shrunk by the single
          margins, and the robot's CoM has settled: the polygon shrinks to
          the stance sole. The swing foot is still on its contact task.
  SWING   `stance_hold_s` later (the CoM still inside): the controller runs
          the single-support stack; the swing foot's reference rises to
          max(clearance_m, the lift of the retargeted leg), so the plant's
          contact ends by itself. The lift is the height of the swing sole
          above the stance sole in the robot with the mapper's q_desired
          (the human's hip/knee/ankle), minus that of the start posture.
  LAND    the request is no longer this stance: back to the double-support
          stack; the swing sole's contact task goes down flat onto its
          original pose (the anchor; see README on why not the current xy).
          The polygon stays on the stance sole until the foot is in contact
          (`touchdown_corners` of its sole corners loaded, BalanceMonitor's
          contact_mask, for `touchdown_s`).
  RETURN  both feet down: the polygon is both soles again (single margins),
          the CoM reference blends back to the mapper's, projected into the
          double-support capture polygon; once the CoM is back inside it,
          DOUBLE (double margins).

Safety: the lift waits for the CoM however long it takes (an operator who
lifts the foot faster than the CoM can move delays the lift, counted and
logged with its delay); a request that goes away before the lift aborts the
shift (counted); requests must hold `min_request_s` before they count (on
top of the mapper's own hysteresis and dwell; filtered ones are counted).

Outputs: p_WCoM_desired (2) [m] for the corrector; support_mode (1) for the
BalanceMonitor's contact_mode (the feet of the corrector's polygon);
margin_mode (1) for the corrector (0 double, 1 single-support margins);
support_stack (1) for the controller (0 double, 1 left, 2 right);
feet_offset / feet_offset_rate (12) for the controller (per sole, left then
right: dx, dy, dz [m] and a rotation vector [rad], world, from its anchor);
support_phase (LOG_NAMES) for the logs.

The swing sole's offset: its height follows the target through a critically
damped third-order filter (no acceleration step at the lift, so the swing
leg does not yank the robot off its stance sole) with a speed limit; its
tilt is corrected by an integral feedback on the measured sole orientation
(the controller integrates its own model, and the real swing leg and stance
hip sag under the PD actuators by a degree or two: a foot landing on an
edge pushes the robot over its stance sole), released slowly once down.
"""

import dataclasses
import enum
import logging
import math
from dataclasses import dataclass
from typing import Optional

import numpy as np
from pydrake.common.value import AbstractValue
from pydrake.common.value import Value
from pydrake.multibody.plant import ContactResults, MultibodyPlant
from pydrake.systems.framework import BasicVector, Context, LeafSystem, State

from . import polygon
from .polygon import DegeneratePolygonError, SupportPolygon
from .robot import IcubModel
from .tasks import rotation_log as rotation_vector
from .zmp import ZmpCorrectorConfig

_log = logging.getLogger(__name__)

GRAVITY = 9.81
DOUBLE_SUPPORT, LEFT_SUPPORT, RIGHT_SUPPORT = 0, 1, 2


class Phase(enum.IntEnum):
    DOUBLE = 0
    SHIFT = 1
    STANCE = 2
    SWING = 3
    LAND = 4
    RETURN = 5


PHASE_NAMES = tuple(p.name.lower() for p in Phase)

# the support_phase output vector
LOG_NAMES = (
    "phase", "stance", "request", "request_raw", "support_mode", "margin_mode",
    "support_stack", "swing_dz", "swing_dz_target", "leg_lift", "transfer_s",
    "waiting_s", "last_lift_delay_s", "lifts", "landings", "aborted", "filtered",
    "single_support_s", "com_margin_m", "swing_tilt_deg", "tilt_offset_deg",
    "swing_force_target_n", "swing_force_n", "swing_height_m", "sag_m",
)
NUM_OFFSETS = 12  # feet_offset: per sole dx, dy, dz [m], rx, ry, rz [rad]
LOG = {n: i for i, n in enumerate(LOG_NAMES)}


@dataclass
class SupportPhaseConfig:
    """SupportPhaseManager settings (yaml_load_typed). Units: m, s, Hz.

    enabled: false keeps the robot in double support whatever the operator
      does (single-support requests are counted as filtered).
    min_request_s: a requested contact mode must hold this long.
    shift_zmp_excursion_m: a CoM transfer of length D lasts
      T = sqrt(5.77 D h / (g e)) (at least min_transfer_s): the peak
      acceleration of a minimum-jerk move is 5.77 D / T^2, so its LIPM ZMP
      leaves the CoM path by at most e.
    com_target_margin_m: the single-support CoM target (on the stance sole's
      centre line, fore-aft from the mapper) stays this much further inside
      the single-support ZMP polygon fore-aft.
    settle_speed_mps, settle_s: the measured CoM must be slower than this,
      and the CoM criteria hold this long, before the polygon changes.
    stance_hold_s: the polygon is on the stance sole this long before the lift.
    clearance_m / max_lift_m: the swing sole's height above its contact pose
      is kept within [clearance_m, max_lift_m] while it swings.
    swing_bandwidth_hz, swing_speed_mps: the swing height follows its target
      through a critically damped third-order filter of this bandwidth and
      speed limit (touchdown slows down by itself).
    tilt_gain_per_s, max_tilt_offset_deg: integral feedback of the measured
      swing-sole tilt into its reference while it swings, lands and the
      weight comes back onto it (gain [1/s], bound).
    release_s: once the foot is down, its height offset (and, back in double
      support, its tilt offset) is released with this time constant.
    landing_hover_m, landing_speed_mps: the landing foot first goes down until
      the real sole is this high above its contact pose, then on at this
      constant speed until it touches (a stiff position-controlled leg must
      not hit the ground). The real sole hangs lower than the controller's
      model by the robot's sag under the PD actuators (a few mm on one leg):
      it is estimated in the air while the foot moves slowly (sag_filter_s
      low-pass of commanded minus measured height) and added to the hover
      height.
    touchdown_corners, touchdown_s: the swing foot is down when this many of
      its sole corners carry load (and, with contact results, half of
      touch_force_n) for touchdown_s: an edge at least, it flattens as the
      weight comes back onto it.
    force_gain_mps_per_n, force_speed_mps, force_range_m, touch_force_n:
      foot force control (with the plant's contact results) of the swing-side
      sole whenever it is on the ground outside DOUBLE: its height offset
      moves at gain x (measured - target normal force) [m/s per N], at most
      force_speed_mps, within +-force_range_m (below) / max_lift_m. The
      target: the share of the weight the CoM reference puts on it (lever rule
      between the sole centres) while the weight moves off (SHIFT, STANCE)
      and back onto it (RETURN); touch_force_n between the first contact and
      touchdown. A position-controlled leg is stiff (a millimetre is ~100 N):
      without it the stance leg's sag under the PD makes the foot leave the
      ground with a jolt and land with one.
    warn_delay_s: a lift waiting longer than this is logged as a warning.
    """

    enabled: bool = True
    period_s: float = 0.004
    min_request_s: float = 0.1
    shift_zmp_excursion_m: float = 0.008
    min_transfer_s: float = 0.5
    com_target_margin_m: float = 0.01
    settle_speed_mps: float = 0.03
    settle_s: float = 0.1
    stance_hold_s: float = 0.1
    clearance_m: float = 0.03
    max_lift_m: float = 0.12
    swing_bandwidth_hz: float = 1.0
    swing_speed_mps: float = 0.12
    tilt_gain_per_s: float = 4.0
    max_tilt_offset_deg: float = 5.0
    release_s: float = 1.0
    landing_hover_m: float = 0.006
    landing_speed_mps: float = 0.01
    sag_filter_s: float = 0.2
    touchdown_corners: int = 2
    touchdown_s: float = 0.02
    force_gain_mps_per_n: float = 2.0e-4
    force_speed_mps: float = 0.02
    force_range_m: float = 0.01
    touch_force_n: float = 20.0
    warn_delay_s: float = 1.0

    def validate(self) -> None:
        """Raise ValueError naming the first bad field."""
        def bad(name: str, why: str) -> ValueError:
            return ValueError(f"SupportPhaseConfig.{name}: {why}")
        for name in ("period_s", "shift_zmp_excursion_m", "min_transfer_s",
                     "swing_bandwidth_hz", "swing_speed_mps", "settle_speed_mps",
                     "landing_speed_mps", "sag_filter_s",
                     "release_s"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v > 0):
                raise bad(name, f"must be finite and > 0, got {v}")
        for name in ("min_request_s", "com_target_margin_m", "settle_s", "stance_hold_s",
                     "clearance_m", "landing_hover_m", "touchdown_s", "force_gain_mps_per_n",
                     "force_speed_mps", "force_range_m", "touch_force_n",
                     "warn_delay_s", "tilt_gain_per_s", "max_tilt_offset_deg"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v >= 0):
                raise bad(name, f"must be finite and >= 0, got {v}")
        if not self.max_lift_m >= self.clearance_m:
            raise bad("max_lift_m", f"must be >= clearance_m, got {self.max_lift_m}")
        if not 1 <= int(self.touchdown_corners) <= 4:
            raise bad("touchdown_corners", f"must be in 1..4, got {self.touchdown_corners}")


# ---------------------------------------------------------------- plain math
def minimum_jerk(tau: float) -> tuple[float, float]:
    """(s, ds/dtau) of the minimum-jerk 0 -> 1 profile at tau (clipped to [0, 1])."""
    tau = min(max(tau, 0.0), 1.0)
    return tau ** 3 * (10 - 15 * tau + 6 * tau ** 2), 30 * tau ** 2 * (1 - tau) ** 2


def transfer_duration(distance_m: float, com_height_m: float, excursion_m: float,
                      min_s: float) -> float:
    """Duration [s] of a minimum-jerk CoM move whose LIPM ZMP leaves the CoM
    path by at most excursion_m (peak acceleration 5.77 D / T^2)."""
    return max(min_s, math.sqrt(5.7735 * max(distance_m, 0.0) * com_height_m
                                / (GRAVITY * excursion_m)))


def third_order_step(x: float, v: float, a: float, target: float, omega: float,
                     v_max: float, dt: float) -> tuple[float, float, float]:
    """One step of a critically damped tracker with a triple pole at omega
    [rad/s], jerk = w^3 (target - x) - 3 w^2 v - 3 w a, and |v| <= v_max
    (semi-implicit Euler). A step of the target starts with zero
    acceleration; its peak acceleration is 0.23 w^2 times the step. Returns
    (x, v, a) [m, m/s, m/s^2]."""
    j = omega ** 3 * (target - x) - 3.0 * omega ** 2 * v - 3.0 * omega * a
    a = a + j * dt
    v_new = v + a * dt
    if abs(v_new) > v_max:
        v_new = math.copysign(v_max, v_new)
        a = 0.0
    return x + v_new * dt, v_new, a


def sole_frame_point(X: tuple[np.ndarray, np.ndarray], p_W: np.ndarray) -> np.ndarray:
    """xy [m] of the world point p_W (xy) in the sole frame (R, p) (flat sole)."""
    R, p = X
    return R[:2, :2].T @ (np.asarray(p_W, float)[:2] - p[:2])


def stance_com_target(X_WS: tuple[np.ndarray, np.ndarray], p_SC: np.ndarray,
                      p_WCoM_desired: np.ndarray, margin_x_m: float) -> np.ndarray:
    """The single-support CoM target (2,) [m]: on the stance sole's centre
    line, fore-aft where the mapper wants it, clamped margin_x_m inside the
    sole's ends."""
    R, p = X_WS
    lo, hi = p_SC[:, 0].min() + margin_x_m, p_SC[:, 0].max() - margin_x_m
    yc = 0.5 * (p_SC[:, 1].min() + p_SC[:, 1].max())
    d = sole_frame_point(X_WS, p_WCoM_desired)
    x = float(np.clip(d[0], lo, hi)) if lo <= hi else 0.5 * (lo + hi)
    return p[:2] + R[:2, :2] @ np.array([x, yc])


def inside(poly: Optional[SupportPolygon], p: np.ndarray) -> bool:
    return poly is not None and polygon.signed_distance(poly, np.asarray(p)[:2]) >= 0.0


def shrink_or_none(poly: Optional[SupportPolygon], margin) -> Optional[SupportPolygon]:
    if poly is None:
        return None
    try:
        return polygon.shrink(poly, margin)
    except DegeneratePolygonError:
        return None


# ---------------------------------------------------------------- planner
@dataclass(frozen=True)
class PlannerState:
    """Everything the manager remembers (immutable; times [s], lengths [m])."""

    phase: Phase = Phase.DOUBLE
    stance: int = DOUBLE_SUPPORT  # 1 left, 2 right while not DOUBLE
    swing_side: int = -1  # sole whose feet_offset is dz: 0 left, 1 right, -1 none
    R_anchor: tuple = ()  # the soles' orientations at the start (R_WS (3, 3) left, right)
    z_anchor: np.ndarray = dataclasses.field(default_factory=lambda: np.zeros(2))  # their heights [m]
    sag: float = 0.0  # swing sole: commanded minus measured height offset, low-passed [m]
    tilt: np.ndarray = dataclasses.field(default_factory=lambda: np.zeros((2, 2)))  # rx, ry [rad]
    tilt_rate: np.ndarray = dataclasses.field(default_factory=lambda: np.zeros((2, 2)))
    swing_tilt: float = 0.0  # measured tilt of the swing sole from its anchor [rad]
    since: float = 0.0  # phase start
    request: int = DOUBLE_SUPPORT  # filtered request
    candidate: int = DOUBLE_SUPPORT
    candidate_since: float = 0.0
    t_request: float = -math.inf  # when the pending single-support request began
    settled_since: float = math.inf  # the current phase's CoM criterion holds since
    touch_since: float = math.inf
    # CoM reference blend: from p_from at t_from over duration T to the phase's target
    p_from: np.ndarray = dataclasses.field(default_factory=lambda: np.zeros(2))
    t_from: float = -math.inf
    T_blend: float = 1.0
    p_out: np.ndarray = dataclasses.field(default_factory=lambda: np.zeros(2))
    # height offsets of the soles' references [m], their rates [m/s]; the
    # swing trajectory's acceleration [m/s^2]; LAND: the swing foot touched
    dz: np.ndarray = dataclasses.field(default_factory=lambda: np.zeros(2))
    vz: np.ndarray = dataclasses.field(default_factory=lambda: np.zeros(2))
    az: float = 0.0
    touched: bool = False
    dz_target: float = 0.0
    force_target: float = math.nan  # the swing-side sole's normal force target [N]
    swing_force: float = math.nan  # its measured normal force [N]
    swing_height: float = 0.0  # its measured height above its anchor [m]
    leg_lift: float = 0.0
    # counters
    lifts: int = 0
    landings: int = 0
    aborted: int = 0
    filtered: int = 0
    last_delay: float = math.nan
    single_support_s: float = 0.0
    warned: bool = False
    com_margin: float = math.nan  # measured CoM margin in the planning polygon [m]
    initialized: bool = False


@dataclass
class PlannerInputs:
    """One tick's inputs. Poses of the soles (R (3, 3), p (3,)) measured."""

    t: float
    mode: int  # the mapper's contact mode
    p_WCoM_desired: np.ndarray  # (2,) mapper [m]
    com_measured: np.ndarray  # (6,) p_WCoM, v_WCoM [m, m/s]
    p_ref: np.ndarray  # (2,) corrected CoM reference [m]
    v_ref: np.ndarray  # (2,) [m/s]
    X_soles: tuple  # ((R, p) left, (R, p) right)
    contact_mask: np.ndarray  # (8,) sole corners in contact, left then right
    leg_lift: float = 0.0  # retargeted swing-leg lift [m] (for the current stance)
    foot_force: np.ndarray = dataclasses.field(  # (2,) soles' normal forces [N]; NaN unknown
        default_factory=lambda: np.full(2, np.nan))


class SupportPhasePlanner:
    """The state machine of the module docstring on plain arrays:
    `step(state, inputs) -> state`. p_SC (4, 3): sole corners in the sole
    frame [m]; zmp: the corrector's config (margins)."""

    def __init__(self, config: SupportPhaseConfig, zmp: ZmpCorrectorConfig,
                 p_SC: np.ndarray, single_support_available: bool = True) -> None:
        config.validate()
        self.config = config
        self.p_SC = np.asarray(p_SC, float)
        self.double_margin = (zmp.margin_m if zmp.margin_y_m < 0
                              else (zmp.margin_m, zmp.margin_y_m))
        self.single_margin = (zmp.single_support_margin_m, zmp.single_support_margin_y_m)
        self.capture_margin = zmp.capture_margin_m
        self.can_lift = bool(config.enabled and single_support_available)

    # -- geometry of one tick
    def _sole_polygon(self, X) -> SupportPolygon:
        R, p = X
        return polygon.convex_hull(np.round((self.p_SC @ R.T + p)[:, :2], 4))

    def _double_polygon(self, Xs) -> SupportPolygon:
        pts = np.vstack([(self.p_SC @ R.T + p)[:, :2] for R, p in Xs])
        return polygon.convex_hull(np.round(pts, 4))

    def _grow(self, m, extra: float):
        m = np.atleast_1d(np.asarray(m, float))
        return tuple(float(x) + extra for x in (m if m.size == 2 else (m[0], m[0])))

    # -- the step
    def step(self, s: PlannerState, u: PlannerInputs) -> PlannerState:
        cfg = self.config
        t = u.t
        if not s.initialized:
            p0 = np.asarray(u.p_WCoM_desired, float)[:2]
            s = dataclasses.replace(s, initialized=True, p_out=p0.copy(), p_from=p0.copy(),
                                    since=t, candidate_since=t,
                                    R_anchor=tuple(np.array(X[0]) for X in u.X_soles),
                                    z_anchor=np.array([X[1][2] for X in u.X_soles]))
        # ---- chatter filter on the requested mode
        raw = int(u.mode) if u.mode in (0, 1, 2) else s.candidate
        cand, cand_since, req, filtered = s.candidate, s.candidate_since, s.request, s.filtered
        if raw != cand:
            if cand != req:  # the previous candidate never became a request
                filtered += 1
            cand, cand_since = raw, t
        if cand != req and t - cand_since >= cfg.min_request_s - 1e-9:
            req = cand
        if not self.can_lift:  # refused: counted as filtered when it goes away
            req = DOUBLE_SUPPORT
        t_request = s.t_request
        if req != DOUBLE_SUPPORT and s.request != req:
            t_request = cand_since  # the mapper reported it then
        s = dataclasses.replace(s, candidate=cand, candidate_since=cand_since, request=req,
                                filtered=filtered, t_request=t_request)

        # ---- geometry
        h = max(float(u.com_measured[2]), 0.1)
        omega = math.sqrt(GRAVITY / h)
        c_meas, v_meas = np.asarray(u.com_measured[:2], float), np.asarray(u.com_measured[3:5])
        xi_ref = np.asarray(u.p_ref, float) + np.asarray(u.v_ref, float) / omega
        try:
            P_double = self._double_polygon(u.X_soles)
        except DegeneratePolygonError:
            P_double = None

        phase, stance = s.phase, s.stance
        new = dict()

        def enter(ph: Phase, stance_side: int, target: Optional[np.ndarray]) -> None:
            """Change phase; a new CoM target starts a blend from the current output."""
            new.update(phase=ph, stance=stance_side, since=t, settled_since=math.inf,
                       touch_since=math.inf)
            if target is not None:
                D = float(np.linalg.norm(np.asarray(target) - s.p_out))
                new.update(p_from=s.p_out.copy(), t_from=t, T_blend=transfer_duration(
                    D, h, cfg.shift_zmp_excursion_m, cfg.min_transfer_s))

        def shift_to(side: int) -> None:
            enter(Phase.SHIFT, side, stance_target(side))
            new["swing_side"] = 2 - side

        def stance_target(side: int) -> np.ndarray:
            return stance_com_target(u.X_soles[side - 1], self.p_SC, u.p_WCoM_desired,
                                     self.single_margin[0] + cfg.com_target_margin_m)

        P_single_zmp = P_single_cap = None
        if stance in (LEFT_SUPPORT, RIGHT_SUPPORT):
            P_st = self._sole_polygon(u.X_soles[stance - 1])
            P_single_zmp = shrink_or_none(P_st, self.single_margin)
            P_single_cap = shrink_or_none(P_st, self._grow(self.single_margin,
                                                           self.capture_margin))
        P_double_zmp = shrink_or_none(P_double, self.double_margin)
        P_double_cap = shrink_or_none(P_double, self._grow(self.double_margin,
                                                           self.capture_margin + 1e-3))
        _, blend_s = self._blend_s(s, t)
        blend_done = blend_s >= 1.0

        # ---- transitions
        if phase == Phase.DOUBLE:
            if req != DOUBLE_SUPPORT:
                shift_to(req)
        elif phase in (Phase.SHIFT, Phase.STANCE):
            if req != stance:
                if req == DOUBLE_SUPPORT:
                    enter(Phase.RETURN, stance, self._return_target(u, P_double_cap))
                else:
                    shift_to(req)
                new["aborted"] = s.aborted + 1
                _log.info("single support aborted at t = %.2f s: the operator is back on "
                          "both feet before the robot could lift", t)
            elif phase == Phase.SHIFT:
                ok = (blend_done and inside(P_single_cap, u.p_ref) and inside(P_single_cap, xi_ref)
                      and inside(P_single_zmp, c_meas)
                      and float(np.linalg.norm(v_meas)) < cfg.settle_speed_mps)
                settled = (s.settled_since if ok and s.settled_since < math.inf
                           else (t if ok else math.inf))
                new["settled_since"] = settled
                if ok and t - settled >= cfg.settle_s - 1e-9:
                    enter(Phase.STANCE, stance, None)
            elif t - s.since >= cfg.stance_hold_s - 1e-9 and inside(P_single_zmp, c_meas):
                enter(Phase.SWING, stance, None)
                delay = t - s.t_request
                new.update(lifts=s.lifts + 1, last_delay=delay, warned=False)
                _log.info("lift %d at t = %.2f s, %.2f s after the request", s.lifts + 1,
                          t, delay)
            waiting = t - s.t_request
            if (new.get("phase", phase) in (Phase.SHIFT, Phase.STANCE)
                    and waiting > cfg.warn_delay_s and not s.warned):
                new["warned"] = True
                _log.warning("lift delayed %.2f s at t = %.2f s: the robot's CoM is not yet "
                             "over its stance foot", waiting, t)
        elif phase == Phase.SWING:
            if req != stance:
                enter(Phase.LAND, stance, None)
                new["touched"] = False
        elif phase == Phase.LAND:
            swing = 2 - stance  # 0 left, 1 right
            down = int(np.sum(np.asarray(u.contact_mask)[4 * swing:4 * swing + 4] > 0.5))
            f = float(u.foot_force[swing])
            new["touched"] = s.touched or down > 0 or (math.isfinite(f) and f > 0.25 * cfg.touch_force_n)
            ok = down >= cfg.touchdown_corners and (not math.isfinite(f)
                                                    or f >= 0.5 * cfg.touch_force_n)
            touch = s.touch_since if ok and s.touch_since < math.inf else (t if ok else math.inf)
            new["touch_since"] = touch
            if ok and t - touch >= cfg.touchdown_s - 1e-9:
                enter(Phase.RETURN, stance, self._return_target(u, P_double_cap))
                new["landings"] = s.landings + 1
            elif req == stance and not new["touched"]:  # lifted again before touching down
                enter(Phase.SWING, stance, None)
        elif phase == Phase.RETURN:
            if req != DOUBLE_SUPPORT:
                shift_to(req)
            else:
                ok = (blend_done and inside(P_double_cap, u.p_ref) and inside(P_double_cap, xi_ref)
                      and inside(P_double_zmp, c_meas))
                settled = (s.settled_since if ok and s.settled_since < math.inf
                           else (t if ok else math.inf))
                new["settled_since"] = settled
                if ok and t - settled >= cfg.settle_s - 1e-9:
                    enter(Phase.DOUBLE, DOUBLE_SUPPORT, np.asarray(u.p_WCoM_desired, float))
        s = dataclasses.replace(s, **new)

        # ---- the CoM reference of the (new) phase
        if s.phase == Phase.DOUBLE:
            target = np.asarray(u.p_WCoM_desired, float)[:2]
        elif s.phase == Phase.RETURN:
            target = self._return_target(u, P_double_cap)
        else:
            target = stance_target(s.stance)
        _, b = self._blend_s(s, t)
        p_out = target.copy() if b >= 1.0 else s.p_from + b * (target - s.p_from)

        # ---- the soles' offsets: the swing trajectory, force control on the
        # ground, release in DOUBLE; tilt feedback while it swings and lands
        dz, vz, az = s.dz.copy(), np.zeros(2), s.az
        dz_target, f_target = 0.0, math.nan
        k_sw = s.swing_side
        lim_tilt = math.radians(cfg.max_tilt_offset_deg)
        tilt, tilt_rate, swing_tilt = s.tilt.copy(), np.zeros((2, 2)), 0.0
        sag = s.sag
        for k in range(2):
            own = k == k_sw and s.phase != Phase.DOUBLE
            flying = own and (s.phase == Phase.SWING or (s.phase == Phase.LAND and not s.touched))
            if flying and abs(s.vz[k]) < 0.5 * cfg.landing_speed_mps:  # slow: no tracking lag
                z_real = float(u.X_soles[k][1][2] - s.z_anchor[k])
                sag += (s.dz[k] - z_real - sag) * min(cfg.period_s / cfg.sag_filter_s, 1.0)
            hover = cfg.landing_hover_m + max(sag, 0.0)
            final = (flying and s.phase == Phase.LAND
                     and s.dz[k] <= hover + 1e-3 and abs(s.vz[k]) <= 1.5 * cfg.landing_speed_mps)
            if final:  # the last centimetre at constant speed, until it touches
                dz_target = -cfg.force_range_m
                vz[k], az = -cfg.landing_speed_mps, 0.0
                dz[k] = max(s.dz[k] + vz[k] * cfg.period_s, dz_target)
            elif flying:
                dz_target = (min(max(cfg.clearance_m, u.leg_lift), cfg.max_lift_m)
                             if s.phase == Phase.SWING else hover)
                dz[k], vz[k], az = third_order_step(
                    s.dz[k], s.vz[k], s.az, dz_target, 2 * math.pi * cfg.swing_bandwidth_hz,
                    cfg.swing_speed_mps, cfg.period_s)
            elif own:  # on the ground: force control, or hold without forces
                az = 0.0
                f_target = self._weight_share(u, s) * float(np.nansum(u.foot_force))
                if s.phase in (Phase.LAND, Phase.RETURN):  # keep it down once it touched
                    f_target = max(f_target, cfg.touch_force_n)
                f = float(u.foot_force[k])
                if math.isfinite(f):
                    vz[k] = float(np.clip(cfg.force_gain_mps_per_n * (f - f_target),
                                          -cfg.force_speed_mps, cfg.force_speed_mps))
                dz[k] = min(max(s.dz[k] + vz[k] * cfg.period_s, -cfg.force_range_m),
                            cfg.max_lift_m)
                vz[k] = (dz[k] - s.dz[k]) / cfg.period_s
            else:  # double support: release
                vz[k] = -s.dz[k] / cfg.release_s
                dz[k] = s.dz[k] + vz[k] * cfg.period_s
            if own and s.phase in (Phase.SWING, Phase.LAND):
                e = rotation_vector(s.R_anchor[k] @ u.X_soles[k][0].T)[:2]
                swing_tilt = float(np.linalg.norm(e))
                tilt_rate[k] = cfg.tilt_gain_per_s * e
                tilt[k] = np.clip(tilt[k] + tilt_rate[k] * cfg.period_s, -lim_tilt, lim_tilt)
            elif not own:
                tilt_rate[k] = -tilt[k] / cfg.release_s
                tilt[k] = tilt[k] + tilt_rate[k] * cfg.period_s
        single = s.single_support_s + (cfg.period_s if s.phase == Phase.SWING else 0.0)

        # ---- diagnostics: measured CoM margin in the polygon the corrector plans on
        if s.phase == Phase.DOUBLE:
            plan = P_double_zmp
        elif s.phase in (Phase.SHIFT, Phase.RETURN):
            plan = shrink_or_none(P_double, self.single_margin)
        else:
            plan = shrink_or_none(self._sole_polygon(u.X_soles[s.stance - 1]),
                                  self.single_margin)
        margin = float(polygon.signed_distance(plan, c_meas)) if plan is not None else math.nan
        return dataclasses.replace(s, p_out=p_out, dz=dz, vz=vz, az=az, dz_target=dz_target,
                                   force_target=f_target, sag=sag,
                                   swing_height=(float(u.X_soles[k_sw][1][2] - s.z_anchor[k_sw])
                                                 if k_sw >= 0 else 0.0),
                                   swing_force=(float(u.foot_force[k_sw]) if k_sw >= 0
                                                else math.nan),
                                   tilt=tilt, tilt_rate=tilt_rate, swing_tilt=swing_tilt,
                                   leg_lift=float(u.leg_lift), single_support_s=single,
                                   com_margin=margin)

    def _weight_share(self, u: PlannerInputs, s: PlannerState) -> float:
        """The share of the weight on the swing-side sole for the corrected CoM
        reference (lever rule along the line between the sole centres), in [0, 1]."""
        c = [X[1][:2] + X[0][:2, :2] @ (0.5 * (self.p_SC[:, :2].min(0) + self.p_SC[:, :2].max(0)))
             for X in u.X_soles]
        sw = s.swing_side
        d = c[sw] - c[1 - sw]
        return float(np.clip((np.asarray(u.p_ref) - c[1 - sw]) @ d / (d @ d), 0.0, 1.0))

    def _blend_s(self, s: PlannerState, t: float) -> tuple[float, float]:
        """(tau, s) of the current CoM blend."""
        tau = (t - s.t_from) / s.T_blend if math.isfinite(s.t_from) else 1.0
        return tau, minimum_jerk(tau)[0] if tau < 1.0 else 1.0

    def _return_target(self, u: PlannerInputs, P_double_cap: Optional[SupportPolygon]
                       ) -> np.ndarray:
        """The mapper's CoM, projected into the double-support capture polygon."""
        d = np.asarray(u.p_WCoM_desired, float)[:2]
        return polygon.project(P_double_cap, d) if P_double_cap is not None else d.copy()

    # -- what the outputs read
    @staticmethod
    def support_mode(s: PlannerState) -> int:
        """The feet of the corrector's polygon: the stance side in STANCE, SWING, LAND."""
        return s.stance if s.phase in (Phase.STANCE, Phase.SWING, Phase.LAND) else DOUBLE_SUPPORT

    @staticmethod
    def margin_mode(s: PlannerState) -> int:
        return 0 if s.phase == Phase.DOUBLE else 1

    @staticmethod
    def support_stack(s: PlannerState) -> int:
        return s.stance if s.phase == Phase.SWING else DOUBLE_SUPPORT

    @staticmethod
    def feet_offset(s: PlannerState) -> tuple[np.ndarray, np.ndarray]:
        """(offset (12), rate (12)): per sole dx, dy, dz, rx, ry, rz: the
        swing sole's height and both soles' tilt corrections."""
        off, rate = np.zeros(NUM_OFFSETS), np.zeros(NUM_OFFSETS)
        for k in range(2):
            off[6 * k + 3:6 * k + 5], rate[6 * k + 3:6 * k + 5] = s.tilt[k], s.tilt_rate[k]
        off[[2, 8]], rate[[2, 8]] = s.dz, s.vz
        return off, rate

    def log_vector(self, s: PlannerState, t: float) -> np.ndarray:
        tau, b = self._blend_s(s, t)
        waiting = (t - s.t_request) if s.phase in (Phase.SHIFT, Phase.STANCE) else 0.0
        v = np.zeros(len(LOG_NAMES))
        v[:] = [int(s.phase), s.stance, s.request, s.candidate, self.support_mode(s),
                self.margin_mode(s), self.support_stack(s),
                s.dz[s.swing_side] if s.swing_side >= 0 else 0.0, s.dz_target, s.leg_lift,
                b, waiting, s.last_delay, s.lifts, s.landings, s.aborted, s.filtered,
                s.single_support_s, s.com_margin, math.degrees(s.swing_tilt),
                math.degrees(float(np.max(np.linalg.norm(s.tilt, axis=1)))), s.force_target,
                s.swing_force, s.swing_height, s.sag]
        return v


# ---------------------------------------------------------------- the system
class SupportPhaseManager(LeafSystem):
    """See the module docstring.

    Inputs: contact_mode (1), p_WCoM_desired (2), q_desired (32) from the
    mapper; plant_state (nq + nv); com_state (6) and contact_mask (8) from
    the BalanceMonitor; p_WCoM_corrected (2), v_WCoM_corrected (2) from the
    ZmpCorrector; contact_results (abstract, optional: the soles' normal
    forces for the foot force control; unconnected, e.g. kinematic mode,
    the swing-side offset holds while on the ground). plant: the simulated plant (kinematics only, own context);
    q_start (32): the robot's start joints (the swing lift is measured from
    them); single_support_available: the controller has both stacks.
    """

    def __init__(self, plant: MultibodyPlant, icub: IcubModel, q_start: np.ndarray,
                 config: Optional[SupportPhaseConfig] = None,
                 zmp: Optional[ZmpCorrectorConfig] = None,
                 single_support_available: bool = True) -> None:
        super().__init__()
        self.set_name("support_phase_manager")
        self.config = cfg = config or SupportPhaseConfig()
        self.planner = SupportPhasePlanner(cfg, zmp or ZmpCorrectorConfig(), icub.p_SC,
                                           single_support_available)
        if cfg.enabled and not single_support_available:
            _log.warning("support phase manager: the controller has no single-support "
                         "stacks; the robot stays in double support")
        self._plant, self._icub = plant, icub
        self._ctx = plant.CreateDefaultContext()
        self._soles = [plant.GetFrameByName(n, icub.model_instance)
                       for n in icub.sole_frame_names]
        self._q_index = np.asarray(icub.q_index)
        self._q_start = np.asarray(q_start, float)
        self._nq = plant.num_positions()
        self._rel0: Optional[list[np.ndarray]] = None
        nx = plant.num_positions() + plant.num_velocities()
        self._mode = self.DeclareVectorInputPort("contact_mode", 1)
        self._desired = self.DeclareVectorInputPort("p_WCoM_desired", 2)
        self._q_desired = self.DeclareVectorInputPort("q_desired", 32)
        self._state = self.DeclareVectorInputPort("plant_state", nx)
        self._com = self.DeclareVectorInputPort("com_state", 6)
        self._mask = self.DeclareVectorInputPort("contact_mask", 8)
        self._p_ref = self.DeclareVectorInputPort("p_WCoM_corrected", 2)
        self._v_ref = self.DeclareVectorInputPort("v_WCoM_corrected", 2)
        self._contacts = self.DeclareAbstractInputPort("contact_results",
                                                       Value(ContactResults()))
        self._foot_bodies = [f.body().index() for f in self._soles]
        self._s = self.DeclareAbstractState(AbstractValue.Make(PlannerState()))
        ticket = {self.abstract_state_ticket(self._s)}
        P = self.planner
        outputs = (
            ("p_WCoM_desired", 2, lambda s, t: s.p_out),
            ("support_mode", 1, lambda s, t: [P.support_mode(s)]),
            ("margin_mode", 1, lambda s, t: [P.margin_mode(s)]),
            ("support_stack", 1, lambda s, t: [P.support_stack(s)]),
            ("feet_offset", NUM_OFFSETS, lambda s, t: P.feet_offset(s)[0]),
            ("feet_offset_rate", NUM_OFFSETS, lambda s, t: P.feet_offset(s)[1]),
        )
        for name, n, f in outputs:
            self.DeclareVectorOutputPort(name, n, self._reader(f), prerequisites_of_calc=ticket)
        self.DeclareVectorOutputPort(
            "support_phase", len(LOG_NAMES), self._reader(P.log_vector),
            prerequisites_of_calc={self.abstract_state_ticket(self._s), self.time_ticket()})
        self.DeclareInitializationUnrestrictedUpdateEvent(self._update)
        self.DeclarePeriodicUnrestrictedUpdateEvent(cfg.period_s, 0.0, self._update)

    def state(self, context: Context) -> PlannerState:
        return context.get_abstract_state(self._s).get_value()

    def _reader(self, f):
        def calc(context: Context, out: BasicVector) -> None:
            out.SetFromVector(np.asarray(f(self.state(context), context.get_time()), float))
        return calc

    # -- kinematics
    def _sole_poses(self, q: np.ndarray) -> list[tuple[np.ndarray, np.ndarray]]:
        self._plant.SetPositions(self._ctx, q)
        out = []
        for f in self._soles:
            X = f.CalcPoseInWorld(self._ctx)
            out.append((X.rotation().matrix(), X.translation().copy()))
        return out

    def _relative_soles(self, q: np.ndarray, joints: np.ndarray) -> list[np.ndarray]:
        """p of each sole in the other sole's frame [m] with the given joints."""
        q = np.array(q, float)
        q[self._q_index] = joints
        (Rl, pl), (Rr, pr) = self._sole_poses(q)
        return [Rr.T @ (pl - pr), Rl.T @ (pr - pl)]  # left in right's, right in left's

    def leg_lift(self, q: np.ndarray, q_desired: np.ndarray, stance: int) -> float:
        """Height [m] of the swing sole above the stance sole with the
        retargeted joints q_desired, minus that of the start posture."""
        if stance not in (LEFT_SUPPORT, RIGHT_SUPPORT) or not np.isfinite(q_desired).all():
            return 0.0
        if self._rel0 is None:
            self._rel0 = self._relative_soles(q, self._q_start)
        rel = self._relative_soles(q, q_desired)
        k = 2 - stance  # the swing sole's index
        return float(rel[k][2] - self._rel0[k][2])

    def _foot_forces(self, context: Context) -> np.ndarray:
        """(2,) normal force [N] on each sole (NaN without contact results)."""
        if not self._contacts.HasValue(context):
            return np.full(2, np.nan)
        results = self._contacts.Eval(context)
        f = np.zeros(2)
        for i in range(results.num_point_pair_contacts()):
            info = results.point_pair_contact_info(i)
            for k, b in enumerate(self._foot_bodies):
                if info.bodyB_index() == b:
                    f[k] += max(info.contact_force()[2], 0.0)
                elif info.bodyA_index() == b:
                    f[k] += max(-info.contact_force()[2], 0.0)
        return f

    # -- update
    def _update(self, context: Context, state: State) -> None:
        s = self.state(context)
        x = np.asarray(self._state.Eval(context), float)
        q = x[:self._nq]
        if not np.isfinite(q).all():
            return  # hold: no pose to plan on
        X = self._sole_poses(q)

        def get(port, default):
            return np.asarray(port.Eval(context), float) if port.HasValue(context) else default

        d = get(self._desired, np.zeros(2))
        com = get(self._com, np.full(6, np.nan))
        if not (np.isfinite(d).all() and np.isfinite(com).all()):
            return  # hold the last references (the mapper and monitor hold too)
        mode = get(self._mode, np.zeros(1))[0]
        p_ref = get(self._p_ref, d)
        v_ref = get(self._v_ref, np.zeros(2))
        if not (np.isfinite(p_ref).all() and np.isfinite(v_ref).all()):
            p_ref, v_ref = d, np.zeros(2)
        lift = 0.0
        if s.phase == Phase.SWING:
            lift = self.leg_lift(q, get(self._q_desired, self._q_start), s.stance)
        u = PlannerInputs(
            t=context.get_time(), mode=int(round(mode)) if np.isfinite(mode) else -1,
            p_WCoM_desired=d, com_measured=com, p_ref=p_ref, v_ref=v_ref, X_soles=tuple(X),
            contact_mask=get(self._mask, np.ones(8)), leg_lift=lift,
            foot_force=self._foot_forces(context))
        state.get_mutable_abstract_state(self._s).set_value(self.planner.step(s, u))


__all__ = [
    "LOG", "LOG_NAMES", "PHASE_NAMES", "Phase", "PlannerInputs", "PlannerState",
    "SupportPhaseConfig", "SupportPhaseManager", "SupportPhasePlanner", "minimum_jerk",
    "third_order_step", "stance_com_target", "transfer_duration", "NUM_OFFSETS",
]
