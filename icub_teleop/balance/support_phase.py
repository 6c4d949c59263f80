"""SupportPhaseManager: the robot stands on one foot when the operator does
(issue 10; the paper's §III-B leaves single support as future work).

It sits between the RetargetingMapper and the ZmpCorrector / controller and
turns the mapper's contact mode (0 double, 1 left, 2 right support) into
safe contact transitions. Phases (`Phase`):

  DOUBLE  both feet down: the mapper's CoM passes through unchanged, the
          corrector plans on both soles with the double-support margins.
  SHIFT   a single-support request: the CoM reference moves over the stance
          sole (minimum jerk, slow enough that its LIPM ZMP leaves the CoM
          path by at most `shift_zmp_excursion_m`); the corrector still plans
          on both soles, with the single-support margins so that the CoM can
          get over one sole at all (a 5.4 cm wide sole shrunk by the 5.5 cm
          double-support margin has no area). The swing-side sole is unloaded
          by force control (below) as the weight moves off it.
  STANCE  once the corrected CoM reference (and its capture point) and the
          measured CoM are inside the stance sole shrunk by the single
          margins, and the robot's CoM has settled: the polygon shrinks to
          the stance sole. The swing foot is still on its contact task.
  SWING   `stance_hold_s` later (the CoM still inside): the controller runs
          the single-support stack; the swing sole's reference goes where the
          retargeted leg puts it: the pose of that sole relative to the
          stance sole in the robot with the mapper's q_desired (the human's
          hip, knee and ankle), relative to the start posture's, applied to
          the contact pose, at least `clearance_m` high, bounded, and then
          projected onto what the swing leg alone can reach within its joint
          limits from the controller's current base (a few bounded
          Gauss-Newton steps): a hard swing task beyond the swing ankle's
          range made the cascade take the missing motion from the base, i.e.
          the stance leg, whose knee then ran into its limit. Filtered. The
          plant's contact ends by itself as it rises.
  LAND    the request is no longer this stance: back to the double-support
          stack; the swing sole's reference goes back flat over its original
          contact pose (the anchor) to a hover height, then down slowly until
          it touches. The polygon stays on the stance sole until the foot is
          in contact (`touchdown_corners` of its sole corners loaded,
          BalanceMonitor's contact_mask, and the touch force).
  RETURN  both feet down: the polygon is both soles again (single margins),
          the CoM reference blends back to the mapper's, projected into the
          double-support capture polygon; once the CoM is back inside it,
          DOUBLE (double margins).

The landing re-anchors on the original contact pose, not where the foot
happens to be: the mapper's CoM mapping (eq. 4-7, its safe polygon) and the
controller's model are both built on the start feet, and there is no
stepping; landing on the current xy/yaw would let the feet drift with every
lift (the operator's foot noise included) while nothing else moves with them.

Safety: the lift waits for the CoM however long it takes (an operator who
lifts the foot faster than the CoM can move delays the lift: counted, logged
with its delay, a warning past `warn_delay_s`); a request that goes away
before the lift aborts the shift (counted); requests must hold
`min_request_s` before they count (on top of the mapper's hysteresis and
dwell; the filtered ones are counted).

The swing sole's offsets follow their targets through critically damped
third-order filters (no acceleration step: the swing leg does not yank the
robot off its stance sole) with speed limits. Position control is stiff and
the controller integrates its own model, which does not know the real
robot's sag under the PD actuators (a few mm and a degree on one leg), so:
the swing sole's tilt is corrected by an integral feedback of its measured
orientation; the landing hover height adds the sag estimated in the air;
and whenever the swing-side sole is on the ground outside DOUBLE its
height offset is force-controlled (the plant's contact results) to the share
of the weight the CoM reference puts on it, so it unloads before the lift
and takes the weight back gently after the touchdown. In DOUBLE every
offset is released with `release_s`.

Outputs: p_WCoM_desired (2) [m] for the corrector; support_mode (1) for the
BalanceMonitor's contact_mode (the feet of the corrector's polygon);
margin_mode (1) for the corrector (0 double, 1 single-support margins);
support_stack (1) for the controller (0 double, 1 left, 2 right);
feet_offset / feet_offset_rate (12) for the controller (per sole, left then
right: dx, dy, dz [m] and a rotation vector [rad], world, from its anchor);
support_phase (LOG_NAMES) and zmp_polygon_vertices (16, the corrector's
ZMP polygon of the tick: the planned feet shrunk by the phase's margins,
NaN-padded) for the logs.
"""

import dataclasses
import enum
import logging
import math
from dataclasses import dataclass
from typing import Optional

import numpy as np
from pydrake.common.value import AbstractValue, Value
from pydrake.multibody.plant import ContactResults, MultibodyPlant
from pydrake.multibody.tree import JacobianWrtVariable
from pydrake.systems.framework import BasicVector, Context, LeafSystem, State

from ..errors import DegeneratePolygonError
from ..geometry import polygon
from ..geometry.polygon import SupportPolygon
from ..geometry.rotations import quat_exp, quat_to_matrix, rotation_log
from ..records import fast_replace
from ..robot.icub import IcubModel
from .monitor import SLICES as BAL
from .zmp import ZmpCorrectorConfig

_log = logging.getLogger(__name__)

GRAVITY = 9.81
DOUBLE_SUPPORT, LEFT_SUPPORT, RIGHT_SUPPORT = 0, 1, 2
NUM_OFFSETS = 12  # feet_offset: per sole dx, dy, dz [m], rx, ry, rz [rad]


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
LOG = {n: i for i, n in enumerate(LOG_NAMES)}


@dataclass
class SupportPhaseConfig:
    """SupportPhaseManager settings (yaml_load_typed). Units: m, s, rad/s, N.

    enabled: false keeps the robot in double support whatever the operator
      does (single-support requests are then counted as filtered).
    min_request_s: a requested contact mode must hold this long.
    shift_zmp_excursion_m, min_transfer_s: a CoM transfer of length D lasts
      T = sqrt(5.77 D h / (g e)), at least min_transfer_s: the peak
      acceleration of a minimum-jerk move is 5.77 D / T^2, so its LIPM ZMP
      leaves the CoM path by at most e.
    com_target_margin_m: the single-support CoM target (on the stance sole's
      centre line, fore-aft where the mapper wants it) stays this much
      further inside the single-support ZMP polygon fore-aft.
    settle_speed_mps, settle_s: the measured CoM must be slower than this,
      and the CoM criteria hold this long, before the polygon changes.
    stance_hold_s: the polygon is on the stance sole this long before the lift.
    clearance_m, max_lift_m: the swing sole's height above its contact pose
      is kept in [clearance_m, max_lift_m] while it swings.
    max_reach_m, max_outward_m, max_inward_m, max_swing_rotation_deg: bounds
      of the retargeted swing sole's offset: fore-aft, away from and towards
      the stance sole (the feet must not touch), and its rotation.
    swing_joint_margin_deg: the swing-leg projection keeps its joints this far
      inside their commanded range.
    swing_bandwidth_hz, swing_speed_mps, swing_rotation_speed_rps: the swing
      offsets follow their targets through critically damped third-order
      filters of this bandwidth and these speed limits.
    tilt_gain_per_s, max_tilt_offset_deg, max_shift_offset_m: integral
      feedback of the measured swing sole's tilt and horizontal position
      (from the intended ones) into its reference while it swings and lands
      (gain [1/s], bounds): the real foot lands flat on its original xy.
    landing_hover_m, landing_speed_mps, landing_align_m, landing_align_deg,
      sag_filter_s: the landing sole goes back over its contact pose to
      landing_hover_m above it (plus the sag, estimated in the air while it
      moves slowly: sag_filter_s low-pass of commanded minus measured
      height), and once within landing_align_m / landing_align_deg of the
      contact pose's xy and orientation, on down at landing_speed_mps until
      it touches (a stiff position-controlled leg must not hit the ground).
      The sag estimate is bounded by max_sag_m.
    touchdown_corners, touchdown_s: the foot is down when this many of its
      sole corners carry load (and, with contact results, half of
      touch_force_n) for touchdown_s: an edge at least, it flattens as the
      weight comes back onto it.
    force_gain_mps_per_n, force_speed_mps, force_range_m, touch_force_n:
      force control of the swing-side sole on the ground outside DOUBLE: its
      height offset moves at gain x (measured - target normal force), at most
      force_speed_mps, within [-force_range_m, max_lift_m]; the target is
      the share of the weight the CoM reference puts on it (lever rule
      between the sole centres), at least touch_force_n once it touched.
    release_s: in DOUBLE every offset is released with this time constant.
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
    max_lift_m: float = 0.10
    max_reach_m: float = 0.06
    max_outward_m: float = 0.04
    max_inward_m: float = 0.015
    max_swing_rotation_deg: float = 12.0
    swing_joint_margin_deg: float = 4.0
    swing_bandwidth_hz: float = 1.0
    swing_speed_mps: float = 0.1
    swing_rotation_speed_rps: float = 0.5
    tilt_gain_per_s: float = 4.0
    max_tilt_offset_deg: float = 5.0
    max_shift_offset_m: float = 0.02
    landing_hover_m: float = 0.006
    landing_speed_mps: float = 0.01
    landing_align_m: float = 0.002
    landing_align_deg: float = 0.5
    sag_filter_s: float = 0.2
    max_sag_m: float = 0.01
    touchdown_corners: int = 2
    touchdown_s: float = 0.02
    force_gain_mps_per_n: float = 2.0e-4
    force_speed_mps: float = 0.02
    force_range_m: float = 0.01
    touch_force_n: float = 20.0
    release_s: float = 1.0
    warn_delay_s: float = 1.0

    def validate(self) -> None:
        """Raise ValueError naming the first bad field."""
        def bad(name: str, why: str) -> ValueError:
            return ValueError(f"SupportPhaseConfig.{name}: {why}")
        positive = ("period_s", "shift_zmp_excursion_m", "min_transfer_s", "settle_speed_mps",
                    "swing_bandwidth_hz", "swing_speed_mps", "swing_rotation_speed_rps",
                    "landing_speed_mps", "sag_filter_s", "force_speed_mps", "release_s")
        for name in positive:
            v = getattr(self, name)
            if not (math.isfinite(v) and v > 0):
                raise bad(name, f"must be finite and > 0, got {v}")
        for f in dataclasses.fields(self):
            v = getattr(self, f.name)
            if f.type is float and f.name not in positive and not (math.isfinite(v) and v >= 0):
                raise bad(f.name, f"must be finite and >= 0, got {v}")
        if not self.max_lift_m >= self.clearance_m:
            raise bad("max_lift_m", f"must be >= clearance_m, got {self.max_lift_m}")
        if not 1 <= int(self.touchdown_corners) <= 4:
            raise bad("touchdown_corners", f"must be in 1..4, got {self.touchdown_corners}")


# ---------------------------------------------------------------- plain math
def minimum_jerk(tau: float) -> float:
    """The minimum-jerk 0 -> 1 profile at tau (clipped to [0, 1])."""
    tau = min(max(tau, 0.0), 1.0)
    return tau ** 3 * (10 - 15 * tau + 6 * tau ** 2)


def transfer_duration(distance_m: float, com_height_m: float, excursion_m: float,
                      min_s: float) -> float:
    """Duration [s] of a minimum-jerk CoM move whose LIPM ZMP leaves the CoM
    path by at most excursion_m (peak acceleration 5.77 D / T^2)."""
    return max(min_s, math.sqrt(5.7735 * max(distance_m, 0.0) * com_height_m
                                / (GRAVITY * excursion_m)))


def third_order_step(x: np.ndarray, v: np.ndarray, a: np.ndarray, target: np.ndarray,
                     omega: float, v_max: np.ndarray, dt: float
                     ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """One step (per component) of a critically damped tracker with a triple
    pole at omega [rad/s], jerk = w^3 e - 3 w^2 v - 3 w a, e = target - x
    (semi-implicit Euler). A step of the target starts with zero
    acceleration; its peak acceleration is 0.23 w^2 times the step. Speed
    limit, smoothly: e is saturated at 3 v_max / w, the error whose steady
    speed is v_max (reached with < 1 % overshoot, the acceleration stays
    continuous); |v| <= 1.02 v_max is enforced as a last resort."""
    e_max = 3.0 * v_max / omega
    e = np.clip(target - x, -e_max, e_max)
    j = omega ** 3 * e - 3.0 * omega ** 2 * v - 3.0 * omega * a
    a = a + j * dt
    v_new = v + a * dt
    over = np.abs(v_new) > 1.02 * v_max
    v_new = np.where(over, np.sign(v_new) * 1.02 * v_max, v_new)
    a = np.where(over, 0.0, a)
    return x + v_new * dt, v_new, a


def sole_centre(X: tuple[np.ndarray, np.ndarray], p_SC: np.ndarray) -> np.ndarray:
    """xy [m] of the centre of the sole rectangle (corners p_SC in the sole frame)."""
    R, p = X
    c = 0.5 * (p_SC[:, :2].min(axis=0) + p_SC[:, :2].max(axis=0))
    return p[:2] + R[:2, :2] @ c


def stance_com_target(X_WS: tuple[np.ndarray, np.ndarray], p_SC: np.ndarray,
                      p_WCoM_desired: np.ndarray, margin_x_m: float) -> np.ndarray:
    """The single-support CoM target (2,) [m]: on the stance sole's centre
    line, fore-aft where the mapper wants it, clamped margin_x_m inside the
    sole's ends (flat sole)."""
    R, p = X_WS
    lo, hi = p_SC[:, 0].min() + margin_x_m, p_SC[:, 0].max() - margin_x_m
    yc = 0.5 * (p_SC[:, 1].min() + p_SC[:, 1].max())
    d = R[:2, :2].T @ (np.asarray(p_WCoM_desired, float)[:2] - p[:2])
    x = float(np.clip(d[0], lo, hi)) if lo <= hi else 0.5 * (lo + hi)
    return p[:2] + R[:2, :2] @ np.array([x, yc])


def clamp_swing_offset(d: np.ndarray, outward: np.ndarray, cfg: SupportPhaseConfig
                       ) -> np.ndarray:
    """The retargeted swing-sole offset (6: dx, dy, dz [m], rotation [rad])
    within the config's bounds; outward (2,): unit xy from the stance sole
    towards the swing sole."""
    d = np.array(d, dtype=float)
    fwd = np.array([-outward[1], outward[0]])
    lat = float(np.clip(d[:2] @ outward, -cfg.max_inward_m, cfg.max_outward_m))
    lon = float(np.clip(d[:2] @ fwd, -cfg.max_reach_m, cfg.max_reach_m))
    d[:2] = lat * outward + lon * fwd
    d[2] = min(max(d[2], cfg.clearance_m), cfg.max_lift_m)
    r = np.linalg.norm(d[3:])
    r_max = math.radians(cfg.max_swing_rotation_deg)
    if r > r_max:
        d[3:] *= r_max / r
    return d


def inside(poly: Optional[SupportPolygon], p: np.ndarray) -> bool:
    return poly is not None and polygon.signed_distance(poly, np.asarray(p)[:2]) >= 0.0


def shrink_or_none(poly: Optional[SupportPolygon], margin) -> Optional[SupportPolygon]:
    if poly is None:
        return None
    try:
        return polygon.shrink(poly, margin)
    except DegeneratePolygonError:
        return None


def _zeros(*shape):
    return dataclasses.field(default_factory=lambda: np.zeros(shape))


# ---------------------------------------------------------------- planner
@dataclass(frozen=True)
class PlannerState:
    """Everything the manager remembers (immutable; times [s], lengths [m])."""

    phase: Phase = Phase.DOUBLE
    stance: int = DOUBLE_SUPPORT  # 1 left, 2 right while not DOUBLE
    swing_side: int = -1  # the sole that swings (0 left, 1 right), from SHIFT on
    since: float = 0.0  # phase start
    request: int = DOUBLE_SUPPORT  # filtered request
    candidate: int = DOUBLE_SUPPORT
    candidate_since: float = 0.0
    t_request: float = -math.inf  # when the pending single-support request began
    settled_since: float = math.inf  # the current phase's CoM criterion holds since
    touch_since: float = math.inf
    touched: bool = False  # LAND: the swing sole touched the ground
    # CoM reference blend: from p_from at t_from over T_blend to the phase's target
    p_from: np.ndarray = _zeros(2)
    t_from: float = -math.inf
    T_blend: float = 1.0
    p_out: np.ndarray = _zeros(2)
    # the soles' anchors (start poses) and offsets (dx, dy, dz, rx, ry, rz) with rates
    R_anchor: tuple = ()
    p_anchor: tuple = ()
    z_anchor: np.ndarray = _zeros(2)
    off: np.ndarray = _zeros(2, 6)
    off_v: np.ndarray = _zeros(2, 6)
    off_a: np.ndarray = _zeros(6)  # the swing filter's accelerations
    tilt: np.ndarray = _zeros(2, 2)  # tilt feedback rx, ry [rad]
    tilt_rate: np.ndarray = _zeros(2, 2)
    shift: np.ndarray = _zeros(2, 2)  # horizontal position feedback x, y [m]
    shift_rate: np.ndarray = _zeros(2, 2)
    sag: float = 0.0  # commanded minus measured swing-sole height, low-passed
    # diagnostics
    dz_target: float = 0.0
    leg_lift: float = 0.0
    force_target: float = math.nan
    swing_force: float = math.nan
    swing_height: float = 0.0
    swing_tilt: float = 0.0
    com_margin: float = math.nan
    zmp_polygon: Optional[SupportPolygon] = None  # the corrector's ZMP polygon (for logs)
    # counters
    lifts: int = 0
    landings: int = 0
    aborted: int = 0
    filtered: int = 0
    last_delay: float = math.nan
    single_support_s: float = 0.0
    warned: bool = False
    initialized: bool = False

    def __deepcopy__(self, memo) -> "PlannerState":
        """Immutable (never changed in place): Drake deep-copies abstract
        state on every unrestricted update, so a copy may share this one."""
        return self


class _SolePolygons:
    """One tick's polygons of the measured soles (X_soles), each hull made
    once, on demand, for the planner's several uses of it."""

    def __init__(self, planner: "SupportPhasePlanner", X_soles: tuple) -> None:
        self._planner, self._X = planner, X_soles
        self._double: Optional[SupportPolygon] = None
        self._have_double = False
        self._soles: dict = {}

    def double(self) -> Optional[SupportPolygon]:
        """Hull of both soles (double_polygon); None if degenerate."""
        if not self._have_double:
            try:
                self._double = self._planner.double_polygon(self._X)
            except DegeneratePolygonError:
                self._double = None
            self._have_double = True
        return self._double

    def sole(self, side: int) -> SupportPolygon:
        """The polygon of sole `side` (1 left, 2 right; sole_polygon: raises
        DegeneratePolygonError)."""
        P = self._soles.get(side)
        if P is None:
            P = self._soles[side] = self._planner.sole_polygon(self._X[side - 1])
        return P


@dataclass
class PlannerInputs:
    """One tick's inputs. X_soles: measured (R (3, 3), p (3,)) of the soles."""

    t: float
    mode: int  # the mapper's contact mode
    p_WCoM_desired: np.ndarray  # (2,) mapper [m]
    com_measured: np.ndarray  # (6,) p_WCoM, v_WCoM [m, m/s]
    p_ref: np.ndarray  # (2,) corrected CoM reference [m]
    v_ref: np.ndarray  # (2,) [m/s]
    X_soles: tuple  # ((R, p) left, (R, p) right)
    contact_mask: np.ndarray  # (8,) sole corners in contact, left then right
    swing_target: np.ndarray = _zeros(6)  # retargeted swing-sole offset (SWING)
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
        self.double_margin = ((zmp.margin_m, zmp.margin_m) if zmp.margin_y_m < 0
                              else (zmp.margin_m, zmp.margin_y_m))
        self.single_margin = (zmp.single_support_margin_m, zmp.single_support_margin_y_m)
        self.capture_margin = zmp.capture_margin_m
        self.can_lift = bool(config.enabled and single_support_available)
        c = config
        self._v_max = np.array([c.swing_speed_mps] * 3 + [c.swing_rotation_speed_rps] * 3)

    # -- geometry
    def sole_polygon(self, X) -> SupportPolygon:
        """Hull of the sole's corners at X = (R, p), rounded to 0.1 mm [m]."""
        R, p = X
        return polygon.convex_hull((self.p_SC @ R.T + p)[:, :2].round(4))

    def double_polygon(self, Xs) -> SupportPolygon:
        """Hull of both soles' corners, rounded to 0.1 mm [m]."""
        pts = np.concatenate([(self.p_SC @ R.T + p)[:, :2] for R, p in Xs])
        return polygon.convex_hull(pts.round(4))

    @staticmethod
    def _grow(m: tuple, extra: float) -> tuple:
        return (m[0] + extra, m[1] + extra)

    def weight_share(self, u: PlannerInputs, swing: int) -> float:
        """The share of the weight on the `swing` sole for the corrected CoM
        reference (lever rule along the line between the sole centres), in [0, 1]."""
        c = [sole_centre(X, self.p_SC) for X in u.X_soles]
        d = c[swing] - c[1 - swing]
        return float(np.clip((np.asarray(u.p_ref) - c[1 - swing]) @ d / (d @ d), 0.0, 1.0))

    def blend(self, s: PlannerState, t: float) -> float:
        """The current CoM blend's s in [0, 1] (1: done)."""
        if not math.isfinite(s.t_from):
            return 1.0
        tau = (t - s.t_from) / s.T_blend
        return 1.0 if tau >= 1.0 else minimum_jerk(tau)

    # -- the step
    def step(self, s: PlannerState, u: PlannerInputs) -> PlannerState:
        cfg = self.config
        t = u.t
        if not s.initialized:
            p0 = np.asarray(u.p_WCoM_desired, float)[:2]
            s = fast_replace(
                s, initialized=True, p_out=p0.copy(), p_from=p0.copy(), since=t,
                candidate_since=t, R_anchor=tuple(np.array(X[0]) for X in u.X_soles),
                p_anchor=tuple(np.array(X[1]) for X in u.X_soles),
                z_anchor=np.array([X[1][2] for X in u.X_soles]))
        s = self._filter_request(s, u)
        soles = _SolePolygons(self, u.X_soles)
        s = self._transitions(s, u, soles)
        p_out = self._com_reference(s, u, soles)
        s = self._feet(s, u)
        plan = self.zmp_polygon(s, u, soles)
        margin = (float(polygon.signed_distance(plan, np.asarray(u.com_measured[:2])))
                  if plan is not None else math.nan)
        return fast_replace(
            s, p_out=p_out, com_margin=margin, zmp_polygon=plan,
            single_support_s=s.single_support_s + (cfg.period_s if s.phase == Phase.SWING
                                                   else 0.0))

    def _filter_request(self, s: PlannerState, u: PlannerInputs) -> PlannerState:
        """Chatter filter: a mode counts once it held min_request_s."""
        t = u.t
        raw = int(u.mode) if u.mode in (0, 1, 2) else s.candidate
        cand, since, req, filtered = s.candidate, s.candidate_since, s.request, s.filtered
        if raw != cand:
            if cand != req:  # the previous candidate never became the request
                filtered += 1
            cand, since = raw, t
        if cand != req and t - since >= self.config.min_request_s - 1e-9:
            req = cand
        if not self.can_lift:  # refused: counted as filtered when it goes away
            req = DOUBLE_SUPPORT
        t_request = since if (req != DOUBLE_SUPPORT and s.request != req) else s.t_request
        if (cand == s.candidate and since is s.candidate_since and req == s.request
                and filtered == s.filtered and t_request is s.t_request):
            return s  # nothing changed (the common case)
        return fast_replace(s, candidate=cand, candidate_since=since, request=req,
                            filtered=filtered, t_request=t_request)

    def _transitions(self, s: PlannerState, u: PlannerInputs,
                     soles: Optional[_SolePolygons] = None) -> PlannerState:
        cfg = self.config
        t, req, phase, stance = u.t, s.request, s.phase, s.stance
        if phase == Phase.DOUBLE and req == DOUBLE_SUPPORT:
            return s  # standing, nothing requested: no transition to check
        soles = soles or _SolePolygons(self, u.X_soles)
        h = max(float(u.com_measured[2]), 0.1)
        c_meas = np.asarray(u.com_measured[:2], float)
        v_meas = np.asarray(u.com_measured[3:5], float)
        xi_ref = np.asarray(u.p_ref, float) + np.asarray(u.v_ref, float) * math.sqrt(h / GRAVITY)
        P_double = soles.double()
        P_double_zmp = shrink_or_none(P_double, self.double_margin)
        P_double_cap = shrink_or_none(P_double, self._grow(self.double_margin,
                                                           self.capture_margin + 1e-3))
        P_single_zmp = P_single_cap = None
        if stance in (LEFT_SUPPORT, RIGHT_SUPPORT):
            P_st = soles.sole(stance)
            P_single_zmp = shrink_or_none(P_st, self.single_margin)
            P_single_cap = shrink_or_none(P_st, self._grow(self.single_margin,
                                                           self.capture_margin))
        blend_done = self.blend(s, t) >= 1.0
        new: dict = {}

        def enter(ph: Phase, side: int, target: Optional[np.ndarray]) -> None:
            """Change phase; a new CoM target starts a blend from the current output."""
            new.update(phase=ph, stance=side, since=t, settled_since=math.inf,
                       touch_since=math.inf)
            if target is not None:
                D = float(np.linalg.norm(np.asarray(target) - s.p_out))
                new.update(p_from=s.p_out.copy(), t_from=t, T_blend=transfer_duration(
                    D, h, cfg.shift_zmp_excursion_m, cfg.min_transfer_s))

        def shift_to(side: int) -> None:
            enter(Phase.SHIFT, side, self.stance_target(u, side))
            new["swing_side"] = 2 - side

        def settled(ok: bool) -> bool:
            """The criterion held settle_s (kept in settled_since)."""
            since = s.settled_since if ok and s.settled_since < math.inf else (
                t if ok else math.inf)
            new["settled_since"] = since
            return ok and t - since >= cfg.settle_s - 1e-9

        if phase == Phase.DOUBLE:
            if req != DOUBLE_SUPPORT:
                shift_to(req)
        elif phase in (Phase.SHIFT, Phase.STANCE):
            if req != stance:
                if req == DOUBLE_SUPPORT:
                    enter(Phase.RETURN, stance, self.return_target(u, P_double_cap))
                else:
                    shift_to(req)
                new["aborted"] = s.aborted + 1
                _log.info("single support aborted at t = %.2f s: the request went away "
                          "before the robot could lift", t)
            elif phase == Phase.SHIFT:
                ok = (blend_done and inside(P_single_cap, u.p_ref) and inside(P_single_cap, xi_ref)
                      and inside(P_single_zmp, c_meas)
                      and float(np.linalg.norm(v_meas)) < cfg.settle_speed_mps)
                if settled(ok):
                    enter(Phase.STANCE, stance, None)
            elif t - s.since >= cfg.stance_hold_s - 1e-9 and inside(P_single_zmp, c_meas):
                enter(Phase.SWING, stance, None)
                delay = t - s.t_request
                new.update(lifts=s.lifts + 1, last_delay=delay, warned=False)
                _log.info("lift %d at t = %.2f s, %.2f s after the request", s.lifts + 1,
                          t, delay)
            if (new.get("phase", phase) in (Phase.SHIFT, Phase.STANCE)
                    and t - s.t_request > cfg.warn_delay_s and not s.warned):
                new["warned"] = True
                _log.warning("lift delayed %.2f s at t = %.2f s: the robot's CoM is not yet "
                             "over its stance foot", t - s.t_request, t)
        elif phase == Phase.SWING:
            if req != stance:
                enter(Phase.LAND, stance, None)
                new["touched"] = False
        elif phase == Phase.LAND:
            sw = 2 - stance
            down = int(np.sum(np.asarray(u.contact_mask)[4 * sw:4 * sw + 4] > 0.5))
            f = float(u.foot_force[sw])
            touched = s.touched or down > 0 or (math.isfinite(f)
                                                and f > 0.25 * cfg.touch_force_n)
            new["touched"] = touched
            ok = down >= cfg.touchdown_corners and (not math.isfinite(f)
                                                    or f >= 0.5 * cfg.touch_force_n)
            since = s.touch_since if ok and s.touch_since < math.inf else (t if ok else math.inf)
            new["touch_since"] = since
            if ok and t - since >= cfg.touchdown_s - 1e-9:
                enter(Phase.RETURN, stance, self.return_target(u, P_double_cap))
                new["landings"] = s.landings + 1
            elif req == stance and not touched:  # lifted again before touching down
                enter(Phase.SWING, stance, None)
        elif phase == Phase.RETURN:
            if req != DOUBLE_SUPPORT:
                shift_to(req)
            else:
                ok = (blend_done and inside(P_double_cap, u.p_ref)
                      and inside(P_double_cap, xi_ref) and inside(P_double_zmp, c_meas))
                if settled(ok):
                    enter(Phase.DOUBLE, DOUBLE_SUPPORT, np.asarray(u.p_WCoM_desired, float))
        return fast_replace(s, **new)

    def stance_target(self, u: PlannerInputs, side: int) -> np.ndarray:
        return stance_com_target(u.X_soles[side - 1], self.p_SC, u.p_WCoM_desired,
                                 self.single_margin[0] + self.config.com_target_margin_m)

    def return_target(self, u: PlannerInputs, P_double_cap: Optional[SupportPolygon]
                      ) -> np.ndarray:
        """The mapper's CoM, projected into the double-support capture polygon."""
        d = np.asarray(u.p_WCoM_desired, float)[:2]
        return polygon.project(P_double_cap, d) if P_double_cap is not None else d.copy()

    def _com_reference(self, s: PlannerState, u: PlannerInputs,
                       soles: Optional[_SolePolygons] = None) -> np.ndarray:
        if s.phase == Phase.DOUBLE:
            target = np.asarray(u.p_WCoM_desired, float)[:2]
        elif s.phase == Phase.RETURN:
            soles = soles or _SolePolygons(self, u.X_soles)
            cap = shrink_or_none(soles.double(),
                                 self._grow(self.double_margin, self.capture_margin + 1e-3))
            target = self.return_target(u, cap)
        else:
            target = self.stance_target(u, s.stance)
        b = self.blend(s, u.t)
        return target.copy() if b >= 1.0 else s.p_from + b * (target - s.p_from)

    def _feet(self, s: PlannerState, u: PlannerInputs) -> PlannerState:
        """The soles' offsets: the swing sole's retargeted pose (filtered), its
        landing, its force control on the ground, the release in DOUBLE, and
        the tilt feedback while it swings and lands."""
        cfg, dt = self.config, self.config.period_s
        off, off_v, off_a = s.off.copy(), np.zeros((2, 6)), s.off_a.copy()
        tilt, tilt_rate = s.tilt.copy(), np.zeros((2, 2))
        shift, shift_rate = s.shift.copy(), np.zeros((2, 2))
        sw = s.swing_side
        omega = 2 * math.pi * cfg.swing_bandwidth_hz
        sag, dz_target, f_target, swing_tilt = s.sag, 0.0, math.nan, 0.0
        flying = sw >= 0 and (s.phase == Phase.SWING or (s.phase == Phase.LAND and not s.touched))
        grounded = sw >= 0 and not flying and s.phase != Phase.DOUBLE
        released = []
        for k in range(2):
            if k == sw and flying:
                if abs(s.off_v[k, 2]) < 0.5 * cfg.landing_speed_mps:  # slow: no tracking lag
                    z_real = float(u.X_soles[k][1][2] - s.z_anchor[k])
                    sag += (s.off[k, 2] - z_real - sag) * min(dt / cfg.sag_filter_s, 1.0)
                    sag = min(max(sag, 0.0), cfg.max_sag_m)
                hover = cfg.landing_hover_m + sag
                if s.phase == Phase.SWING:
                    c = [sole_centre(X, self.p_SC) for X in u.X_soles]
                    out = (c[k] - c[1 - k]) / max(float(np.linalg.norm(c[k] - c[1 - k])), 1e-9)
                    target = clamp_swing_offset(u.swing_target, out, cfg)
                else:
                    target = np.array([0.0, 0.0, hover, 0.0, 0.0, 0.0])
                off[k], off_v[k], off_a = third_order_step(s.off[k], s.off_v[k], s.off_a,
                                                           target, omega, self._v_max, dt)
                aligned = (float(np.linalg.norm(s.off[k, :2])) <= cfg.landing_align_m
                           and float(np.linalg.norm(s.off[k, 3:])) <= math.radians(
                               cfg.landing_align_deg))
                if (s.phase == Phase.LAND and aligned and s.off[k, 2] <= hover + 1e-3
                        and abs(s.off_v[k, 2]) <= 1.5 * cfg.landing_speed_mps):
                    # the last millimetres at constant speed, until it touches
                    off_v[k, 2], off_a[2] = -cfg.landing_speed_mps, 0.0
                    off[k, 2] = max(s.off[k, 2] - cfg.landing_speed_mps * dt, -cfg.force_range_m)
                dz_target = float(target[2])
                # feedback: the real sole to its intended orientation and xy
                R_int = _exp(off[k, 3:]) @ s.R_anchor[k]
                e = rotation_log(R_int @ u.X_soles[k][0].T)[:2]
                swing_tilt = float(np.linalg.norm(e))
                lim = math.radians(cfg.max_tilt_offset_deg)
                tilt_rate[k] = cfg.tilt_gain_per_s * e
                tilt[k] = np.clip(tilt[k] + tilt_rate[k] * dt, -lim, lim)
                e_xy = s.p_anchor[k][:2] + off[k, :2] - u.X_soles[k][1][:2]
                shift_rate[k] = cfg.tilt_gain_per_s * e_xy
                shift[k] = np.clip(shift[k] + shift_rate[k] * dt, -cfg.max_shift_offset_m,
                                   cfg.max_shift_offset_m)
            elif k == sw and grounded:
                off_a[:] = 0.0
                f_target = self.weight_share(u, k) * float(np.nansum(u.foot_force))
                if s.phase in (Phase.LAND, Phase.RETURN):  # keep it down once it touched
                    f_target = max(f_target, cfg.touch_force_n)
                f = float(u.foot_force[k])
                vz = 0.0
                if math.isfinite(f):
                    vz = float(np.clip(cfg.force_gain_mps_per_n * (f - f_target),
                                       -cfg.force_speed_mps, cfg.force_speed_mps))
                z = min(max(s.off[k, 2] + vz * dt, -cfg.force_range_m), cfg.max_lift_m)
                off_v[k] = -s.off[k] / cfg.release_s  # the rest (tiny once down) released
                off[k] = s.off[k] + off_v[k] * dt
                off[k, 2], off_v[k, 2] = z, (z - s.off[k, 2]) / dt
            else:  # double support: release everything
                released.append(k)
        if released:  # the rows released (both at once in DOUBLE: elementwise, the same)
            k = released[0] if len(released) == 1 else slice(None)
            off_v[k] = -s.off[k] / cfg.release_s
            off[k] = s.off[k] + off_v[k] * dt
            tilt_rate[k] = -tilt[k] / cfg.release_s
            tilt[k] = tilt[k] + tilt_rate[k] * dt
            shift_rate[k] = -shift[k] / cfg.release_s
            shift[k] = shift[k] + shift_rate[k] * dt
        swing_height = float(u.X_soles[sw][1][2] - s.z_anchor[sw]) if sw >= 0 else 0.0
        return fast_replace(
            s, off=off, off_v=off_v, off_a=off_a, tilt=tilt, tilt_rate=tilt_rate, sag=sag,
            shift=shift, shift_rate=shift_rate,
            dz_target=dz_target, leg_lift=float(u.swing_target[2]), force_target=f_target,
            swing_force=float(u.foot_force[sw]) if sw >= 0 else math.nan,
            swing_height=swing_height, swing_tilt=swing_tilt)

    def zmp_polygon(self, s: PlannerState, u: PlannerInputs,
                    soles: Optional[_SolePolygons] = None) -> Optional[SupportPolygon]:
        """The ZMP polygon of the corrector this tick: the planned feet shrunk
        by the margins of the phase (None if degenerate)."""
        soles = soles or _SolePolygons(self, u.X_soles)
        try:
            if s.phase == Phase.DOUBLE:
                plan = shrink_or_none(soles.double(), self.double_margin)
            elif s.phase in (Phase.SHIFT, Phase.RETURN):
                plan = shrink_or_none(soles.double(), self.single_margin)
            else:
                plan = shrink_or_none(soles.sole(s.stance), self.single_margin)
        except DegeneratePolygonError:
            plan = None
        return plan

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
        """(offset (12), rate (12)): per sole dx, dy, dz, rx, ry, rz, the
        feedback added to dx, dy and rx, ry."""
        off, rate = s.off.copy(), s.off_v.copy()
        off[:, 3:5] += s.tilt
        rate[:, 3:5] += s.tilt_rate
        off[:, :2] += s.shift
        rate[:, :2] += s.shift_rate
        return off.reshape(-1), rate.reshape(-1)

    def log_vector(self, s: PlannerState, t: float) -> np.ndarray:
        waiting = (t - s.t_request) if s.phase in (Phase.SHIFT, Phase.STANCE) else 0.0
        sw = s.swing_side
        return np.array([
            int(s.phase), s.stance, s.request, s.candidate, self.support_mode(s),
            self.margin_mode(s), self.support_stack(s), s.off[sw, 2] if sw >= 0 else 0.0,
            s.dz_target, s.leg_lift, self.blend(s, t), waiting, s.last_delay, s.lifts,
            s.landings, s.aborted, s.filtered, s.single_support_s, s.com_margin,
            math.degrees(s.swing_tilt), math.degrees(_max_row_norm(s.tilt)),
            s.force_target, s.swing_force, s.swing_height, s.sag], dtype=float)


MAX_LOG_VERTICES = 8


def _max_row_norm(M: np.ndarray) -> float:
    """np.max(np.linalg.norm(M, axis=1)) of an (n, 2) array on Python floats
    (the same sqrt(a*a + b*b) per row; a NaN row gives NaN)."""
    norms = [math.sqrt(a * a + b * b) for a, b in M.tolist()]
    return math.nan if any(n != n for n in norms) else max(norms)


def _vertices(s: PlannerState, t: float) -> np.ndarray:
    """The ZMP polygon's vertices x0 y0 x1 y1 ... (CCW), NaN-padded, for logs."""
    v = np.full(2 * MAX_LOG_VERTICES, np.nan)
    if s.zmp_polygon is not None:
        V = np.asarray(s.zmp_polygon.vertices)[:MAX_LOG_VERTICES]
        v[:V.size] = V.ravel()
    return v


def _exp(r: np.ndarray) -> np.ndarray:
    """Rotation matrix of the rotation vector r [rad]."""
    return quat_to_matrix(quat_exp(np.asarray(r, float)), normalize=True)


# ---------------------------------------------------------------- the system
class SupportPhaseManager(LeafSystem):
    """See the module docstring.

    Inputs: contact_mode (1), p_WCoM_desired (2), q_desired (32) from the
    mapper; plant_state (nq + nv); com_state (6) and contact_mask (8) from
    the BalanceMonitor; p_WCoM_corrected (2), v_WCoM_corrected (2) from the
    ZmpCorrector; contact_results (abstract, optional: the soles' normal
    forces for the foot force control; unconnected, e.g. in kinematic mode,
    the swing-side offset holds while on the ground); controller_configuration
    (nq, optional: the DifferentialIkController's integrated configuration,
    the base the swing leg's reach is computed from; unconnected: measured).
    plant: the simulated plant (kinematics only, in an own context); q_start
    (32): the robot's start joints (the swing pose is relative to theirs);
    single_support_available: the controller has both single-support stacks.
    Ticks every config.period_s (unrestricted update); the outputs read the
    state.
    """

    def __init__(self, plant: MultibodyPlant, icub: IcubModel, q_start: np.ndarray,
                 config: Optional[SupportPhaseConfig] = None,
                 zmp: Optional[ZmpCorrectorConfig] = None,
                 single_support_available: bool = True) -> None:
        super().__init__()
        self.set_name("support_phase_manager")
        self.config = cfg = config or SupportPhaseConfig()
        self.planner = P = SupportPhasePlanner(cfg, zmp or ZmpCorrectorConfig(), icub.p_SC,
                                               single_support_available)
        if cfg.enabled and not single_support_available:
            _log.warning("support phase manager: the controller has no single-support "
                         "stacks; the robot stays in double support")
        self._plant = plant
        self._ctx = plant.CreateDefaultContext()
        self._soles = [plant.GetFrameByName(n, icub.model_instance)
                       for n in icub.sole_frame_names]
        self._foot_bodies = [f.body().index() for f in self._soles]
        self._foot_of = {int(b): k for k, b in enumerate(self._foot_bodies)}  # body -> sole
        self._q_index = np.asarray(icub.q_index)
        self._q_start = np.asarray(q_start, float)
        self._nq = plant.num_positions()
        self._rel0: Optional[list] = None
        nx = plant.num_positions() + plant.num_velocities()
        self._mode = self.DeclareVectorInputPort("contact_mode", 1)
        self._desired = self.DeclareVectorInputPort("p_WCoM_desired", 2)
        self._q_desired = self.DeclareVectorInputPort("q_desired", 32)
        self._state = self.DeclareVectorInputPort("plant_state", nx)
        self._com = self.DeclareVectorInputPort("com_state", 6)
        self._mask = self.DeclareVectorInputPort("contact_mask", 8)
        self._p_ref = self.DeclareVectorInputPort("p_WCoM_corrected", 2)
        self._v_ref = self.DeclareVectorInputPort("v_WCoM_corrected", 2)
        self._contacts = self.DeclareAbstractInputPort("contact_results", Value(ContactResults()))
        self._q_ctrl = self.DeclareVectorInputPort("controller_configuration", self._nq)
        legs = {1: "left_leg", 2: "right_leg"}  # the swing leg of each stance: the other one
        self._swing_joints = {st: icub.group_indices(legs[3 - st]) for st in (1, 2)}
        m = np.radians(cfg.swing_joint_margin_deg)
        self._q_lo, self._q_hi = icub.q_lower + m, icub.q_upper - m
        self._v_index = np.asarray(icub.v_index)
        self._q_sw: Optional[np.ndarray] = None  # the last projection's swing-leg joints
        self._s = self.DeclareAbstractState(AbstractValue.Make(PlannerState()))
        ticket = {self.abstract_state_ticket(self._s)}
        offsets = self._feet_offset_of
        outputs = (
            ("p_WCoM_desired", 2, lambda s, t: s.p_out),
            ("support_mode", 1, lambda s, t: [P.support_mode(s)]),
            ("margin_mode", 1, lambda s, t: [P.margin_mode(s)]),
            ("support_stack", 1, lambda s, t: [P.support_stack(s)]),
            ("feet_offset", NUM_OFFSETS, lambda s, t: offsets(s)[0]),
            ("feet_offset_rate", NUM_OFFSETS, lambda s, t: offsets(s)[1]),
        )
        for name, n, f in outputs:
            self.DeclareVectorOutputPort(name, n, self._reader(f), prerequisites_of_calc=ticket)
        self.DeclareVectorOutputPort(
            "support_phase", len(LOG_NAMES), self._reader(P.log_vector),
            prerequisites_of_calc={self.abstract_state_ticket(self._s), self.time_ticket()})
        self.DeclareVectorOutputPort(
            "zmp_polygon_vertices", 2 * MAX_LOG_VERTICES, self._reader(_vertices),
            prerequisites_of_calc=ticket)
        self.DeclareInitializationUnrestrictedUpdateEvent(self._update)
        self.DeclarePeriodicUnrestrictedUpdateEvent(cfg.period_s, 0.0, self._update)

    def state(self, context: Context) -> PlannerState:
        return context.get_abstract_state(self._s).get_value()

    def _feet_offset_of(self, s: PlannerState) -> tuple[np.ndarray, np.ndarray]:
        """P.feet_offset(s), made once per state for its two outputs (the
        state is immutable: the last one is remembered by identity)."""
        last = getattr(self, "_last_offsets", None)
        if last is None or last[0] is not s:
            last = self._last_offsets = (s, self.planner.feet_offset(s))
        return last[1]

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

    def _relative_soles(self, q: np.ndarray, joints: np.ndarray) -> list:
        """Per sole (left, right): its (R, p) in the other sole's frame with the given joints."""
        q = np.array(q, float)
        q[self._q_index] = joints
        (Rl, pl), (Rr, pr) = self._sole_poses(q)
        return [(Rr.T @ Rl, Rr.T @ (pl - pr)), (Rl.T @ Rr, Rl.T @ (pr - pl))]

    def swing_target(self, q: np.ndarray, q_desired: np.ndarray, stance: int,
                     R_stance_anchor: np.ndarray) -> np.ndarray:
        """The retargeted swing-sole offset (6: dx, dy, dz [m], rotation vector
        [rad], world) from its start pose: its pose relative to the stance sole
        with the mapper's q_desired, minus that with the start joints,
        expressed along the stance sole's start orientation."""
        if stance not in (LEFT_SUPPORT, RIGHT_SUPPORT) or not np.isfinite(q_desired).all():
            return np.zeros(6)
        if self._rel0 is None:
            self._rel0 = self._relative_soles(q, self._q_start)
        k = 2 - stance  # the swing sole's index
        R_rel, p_rel = self._relative_soles(q, q_desired)[k]
        R0, p0 = self._rel0[k]
        Ra = R_stance_anchor
        return np.concatenate([Ra @ (p_rel - p0), rotation_log(Ra @ R_rel @ R0.T @ Ra.T)])

    def reachable(self, q: np.ndarray, stance: int, offset: np.ndarray,
                  R_anchor: np.ndarray, p_anchor: np.ndarray, iterations: int = 3) -> np.ndarray:
        """The swing-sole offset (6) closest to `offset` that the swing leg
        reaches within its joint limits (margin included) with the rest of the
        robot at q: weighted bounded Gauss-Newton on the leg's 6 joints (rows
        rotation x 0.1, x y 1, z 3), warm-started from the last solution."""
        from scipy.optimize import lsq_linear

        k = 2 - stance
        idx = self._swing_joints[stance]
        frame = self._soles[k]
        qi, vi = self._q_index[idx], self._v_index[idx]
        R_t = _exp(offset[3:]) @ R_anchor
        p_t = p_anchor + offset[:3]
        q = np.array(q, float)
        q_sw = q[qi] if self._q_sw is None or self._q_sw.shape != qi.shape else self._q_sw
        q_sw = np.clip(q_sw, self._q_lo[idx], self._q_hi[idx])
        w = np.array([0.1, 0.1, 0.1, 1.0, 1.0, 3.0])
        world = self._plant.world_frame()
        for _ in range(iterations):
            q[qi] = q_sw
            self._plant.SetPositions(self._ctx, q)
            X = frame.CalcPoseInWorld(self._ctx)
            R, p = X.rotation().matrix(), X.translation()
            e = np.concatenate([rotation_log(R_t @ R.T), p_t - p])
            J = self._plant.CalcJacobianSpatialVelocity(
                self._ctx, JacobianWrtVariable.kV, frame, np.zeros(3), world, world)[:, vi]
            A = np.vstack([w[:, None] * J, 1e-2 * np.eye(len(idx))])
            b = np.concatenate([w * e, np.zeros(len(idx))])
            dq = lsq_linear(A, b, bounds=(self._q_lo[idx] - q_sw, self._q_hi[idx] - q_sw)).x
            q_sw = np.clip(q_sw + dq, self._q_lo[idx], self._q_hi[idx])
        self._q_sw = q_sw
        q[qi] = q_sw
        self._plant.SetPositions(self._ctx, q)
        X = frame.CalcPoseInWorld(self._ctx)
        return np.concatenate([X.translation() - p_anchor,
                               rotation_log(X.rotation().matrix() @ R_anchor.T)])

    def _foot_forces(self, context: Context) -> np.ndarray:
        """(2,) normal force [N] on each sole (NaN without contact results)."""
        if not self._contacts.HasValue(context):
            return np.full(2, np.nan)
        results = self._contacts.Eval(context)
        f = [0.0, 0.0]
        for i in range(results.num_point_pair_contacts()):
            info = results.point_pair_contact_info(i)
            k_B = self._foot_of.get(int(info.bodyB_index()))
            k_A = self._foot_of.get(int(info.bodyA_index()))
            if k_B is None and k_A is None:
                continue
            fz = info.contact_force()[2]  # on body B
            if k_B is not None:
                f[k_B] += max(fz, 0.0)
            if k_A is not None and k_A != k_B:
                f[k_A] += max(-fz, 0.0)
        return np.array(f)

    # -- update
    def _update(self, context: Context, state: State) -> None:
        s = self.state(context)
        x = np.asarray(self._state.Eval(context), float)
        q = x[:self._nq]
        if not np.isfinite(q).all():
            return  # hold: no pose to plan on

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
        X = self._sole_poses(q)
        target = np.zeros(6)
        if s.phase == Phase.SWING and s.initialized:
            target = self.swing_target(q, get(self._q_desired, self._q_start), s.stance,
                                       s.R_anchor[s.stance - 1])
            k = 2 - s.stance
            c = [sole_centre(Xk, self.planner.p_SC) for Xk in X]
            out = (c[k] - c[1 - k]) / max(float(np.linalg.norm(c[k] - c[1 - k])), 1e-9)
            target = clamp_swing_offset(target, out, self.config)
            q_base = get(self._q_ctrl, q)
            if not np.isfinite(q_base).all():
                q_base = q
            target = self.reachable(q_base, s.stance, target, s.R_anchor[k], s.p_anchor[k])
        else:
            self._q_sw = None
        u = PlannerInputs(
            t=context.get_time(), mode=int(round(mode)) if np.isfinite(mode) else -1,
            p_WCoM_desired=d, com_measured=com, p_ref=p_ref, v_ref=v_ref, X_soles=tuple(X),
            contact_mask=get(self._mask, np.ones(8)), swing_target=target,
            foot_force=self._foot_forces(context))
        state.get_mutable_abstract_state(self._s).set_value(self.planner.step(s, u))


# ---------------------------------------------------------------- summary
def _longest_run(mask: np.ndarray, dt: float) -> float:
    """Longest run of True in mask, in seconds (samples dt apart)."""
    best = run = 0
    for m in mask:
        run = run + 1 if m else 0
        best = max(best, run)
    return best * dt


def support_phase_summary(signals: dict, lift_threshold_m: float = 0.02) -> dict:
    """Single-support figures of a run from its logs (support_phase,
    balance): counts, lift delays [s] (the mapper's request to the lift),
    time per phase [s]; per lift its stance side, the swing sole's measured
    height above its contact pose (max [m], longest time above
    lift_threshold_m [s]) and the measured ZMP's least margin in the contact
    polygon while it swung [m]; the feet's tilt at the end [deg]."""
    sp, t = signals["support_phase"], signals["support_phase.t"]
    phase = np.rint(sp[LOG["phase"]]).astype(int)
    dt = float(np.median(np.diff(t))) if t.size > 1 else 0.0
    lifts = np.rint(sp[LOG["lifts"]]).astype(int)
    starts = np.flatnonzero(np.diff(lifts) > 0) + 1
    b, tb = signals["balance"].T, signals["balance.t"]
    zm = b[:, BAL["polygon_margin_zmp"]][:, 0]
    swing = phase == Phase.SWING
    out: dict = {
        "lifts": int(lifts[-1]) if t.size else 0,
        "landings": int(sp[LOG["landings"], -1]) if t.size else 0,
        "aborted": int(sp[LOG["aborted"], -1]) if t.size else 0,
        "filtered_requests": int(sp[LOG["filtered"], -1]) if t.size else 0,
        "lift_delays_s": [float(sp[LOG["last_lift_delay_s"], i]) for i in starts],
        "max_wait_s": float(np.max(sp[LOG["waiting_s"]])) if t.size else 0.0,
        "single_support_s": float(sp[LOG["single_support_s"], -1]) if t.size else 0.0,
        "phase_s": {name: float(np.sum(phase == k) * dt) for k, name in enumerate(PHASE_NAMES)},
        "final_phase": PHASE_NAMES[phase[-1]] if t.size else None,
    }
    details = []
    for n, i0 in enumerate(starts):
        ends = np.flatnonzero(phase[i0:] != Phase.SWING)
        i_land = i0 + (int(ends[0]) if ends.size else len(phase) - i0)
        later = np.flatnonzero(np.isin(phase[i_land:], (Phase.RETURN, Phase.DOUBLE, Phase.SHIFT)))
        i_down = i_land + (int(later[0]) if later.size else len(phase) - i_land)
        h = sp[LOG["swing_height_m"], i0:i_down]
        sel = (tb >= t[i0]) & (tb < t[min(i_land, len(t) - 1)])
        details.append({
            "stance": ("left", "right")[int(sp[LOG["stance"], i0]) - 1],
            "t_lift_s": float(t[i0]), "delay_s": float(sp[LOG["last_lift_delay_s"], i0]),
            "swing_s": float((i_land - i0) * dt),
            "landed": bool(later.size), "t_down_s": float(t[i_down]) if later.size else None,
            "max_height_m": float(np.max(h)) if h.size else 0.0,
            "above_threshold_s": _longest_run(h >= lift_threshold_m, dt),
            "zmp_min_margin_m": float(np.min(zm[sel])) if sel.any() else None,
        })
    out["lift_details"] = details
    single = np.interp(tb, t, swing.astype(float)) > 0.5 if t.size else np.zeros(0, bool)
    out["zmp_min_margin_single_m"] = float(np.min(zm[single])) if single.any() else None
    out["zmp_inside_fraction_single"] = (float(np.mean(zm[single] >= 0.0))
                                         if single.any() else None)
    out["final_foot_tilt_deg"] = [float(v) for v in np.degrees(b[-1, BAL["foot_tilt"]])]
    return out


__all__ = [
    "LOG", "LOG_NAMES", "support_phase_summary", "NUM_OFFSETS", "PHASE_NAMES", "Phase", "PlannerInputs", "PlannerState",
    "SupportPhaseConfig", "SupportPhaseManager", "SupportPhasePlanner", "clamp_swing_offset",
    "minimum_jerk", "stance_com_target", "third_order_step", "transfer_duration",
]
