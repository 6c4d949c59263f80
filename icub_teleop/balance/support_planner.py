"""The support phases on plain arrays: the robot stands on one foot when the
operator does, beyond the paper (§III-B: "in single support mode, the task
of the foot that is not the support one can be removed ...; in this paper
we only show experiments in double support").

`SupportPhasePlanner.step(state, inputs) -> state` is one tick of the
SupportPhaseManager (:mod:`.support_phase`), which adds the robot's
kinematics (sole poses, the swing leg's reach) and contact forces. The
planner sits between the RetargetingMapper and the ZmpCorrector /
controller and turns the mapper's contact mode (0 double, 1 left, 2 right
support) into safe contact transitions. Phases (`Phase`):

  DOUBLE  both feet down: the mapper's CoM passes through unchanged, the
          corrector plans on both soles with the double-support margins.
  SHIFT   a single-support request: the CoM reference moves over the stance
          sole (minimum jerk, slow enough that its LIPM ZMP leaves the CoM
          path by at most `shift_zmp_excursion_m` and its speed stays under
          `shift_speed_max_mps`, which bounds how far the capture point
          runs ahead of the CoM into the stance sole's small polygon); the corrector still plans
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
and takes the weight back gently after the touchdown. From the touch on
(LAND, RETURN) that control reads the soles' forces low-passed
(`force_filter_s`: a sole landing on a corner bounces), and the force the
sole may take is bounded by the tipping force: with the robot's CoM over
the stance sole, a few tens of newtons on the other sole put the stance
sole's CoP on its outer edge, and the robot rolls about it as one body (the
lever rule about that edge, `tipping_force`, for the measured capture point
rather than the CoM: a CoM moving outwards tips sooner). The target is at
most it, and the sole rises at once past it. In DOUBLE every
offset is released with `release_s`.

Reference moderation: on one foot the robot cannot follow the operator's
whole body as fast as on two. From SHIFT until the robot is back in DOUBLE
the references the controller tracks besides the CoM and the feet (the
mapper's q_desired with its rate, and base_ref) pass through a critically
damped second-order filter with the reference's rate fed forward and
per-joint speed and acceleration limits (`moderate_step`), the base height
held at most `base_height_max_m` above the robot's start and its roll and
pitch within `base_tilt_max_deg` of the start's. The reaction of an
accelerated body on the stance foot moves the CoP by its angular momentum
rate over m g (a torso pitched at 1 rad/s^2 moves it by several mm, an arm
at 4 rad/s^2 by ~2 mm), the stance sole is 5.4 cm wide, and a base that
rises or rolls past the start stretches the stance knee to its limit (a
straight, singular leg). Back in DOUBLE the filter runs on while its
output blends into the live references over `moderation_release_s`
(quintic weight: position and rate continuous), then they pass through
unchanged. `references` (36: q_desired, then base_ref) and its rate are
PlannerInputs; PlannerState.ref, ref_rate the references sent while
`moderating` (ref_filter, ref_filter_rate the filter's).

Units: m, s, rad, N; world frame; sole poses as (R (3, 3), p (3,)).
"""

import dataclasses
import enum
import logging
import math
from dataclasses import dataclass
from typing import Optional

import numpy as np

from ..errors import DegeneratePolygonError
from ..geometry import polygon
from ..geometry.polygon import SupportPolygon
from ..geometry.rotations import quat_exp, quat_to_matrix, rotation_log
from ..records import fast_replace

_log = logging.getLogger(__name__)

__all__ = [
    "DOUBLE_SUPPORT", "LEFT_SUPPORT", "LOG", "LOG_NAMES", "LOG_UNITS", "MAX_LOG_VERTICES",
    "NUM_OFFSETS",
    "PHASE_NAMES", "RIGHT_SUPPORT", "Phase", "PlannerInputs", "PlannerState",
    "SupportPhasePlanner", "clamp_swing_offset", "double_support_com", "minimum_jerk",
    "moderate_step", "rotation_exp", "sole_centre", "stance_com_target", "third_order_step",
    "transfer_duration", "zmp_polygon_vertices", "NUM_REFERENCES",
]

GRAVITY = 9.81
DOUBLE_SUPPORT, LEFT_SUPPORT, RIGHT_SUPPORT = 0, 1, 2
NUM_OFFSETS = 12  # feet_offset: per sole dx, dy, dz [m], rx, ry, rz [rad]
NUM_REFERENCES = 36  # moderated references: q_desired (32) [rad], base_ref (4) [m, rad]
BASE_HEIGHT, BASE_ROLL, BASE_PITCH = 32, 33, 34  # their rows in the references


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
LOG_UNITS = (  # of LOG_NAMES' rows; "" for flags, counters and enums
    "", "", "", "", "", "",
    "", "m", "m", "m", "s",
    "s", "s", "", "", "", "",
    "s", "m", "deg", "deg",
    "N", "N", "m", "m",
)
assert len(LOG_UNITS) == len(LOG_NAMES)
LOG = {n: i for i, n in enumerate(LOG_NAMES)}


# ---------------------------------------------------------------- plain math
def minimum_jerk(tau: float) -> float:
    """The minimum-jerk 0 -> 1 profile at tau (clipped to [0, 1])."""
    tau = min(max(tau, 0.0), 1.0)
    return tau ** 3 * (10 - 15 * tau + 6 * tau ** 2)


def transfer_duration(distance_m: float, com_height_m: float, excursion_m: float,
                      min_s: float, speed_max_mps: float = math.inf) -> float:
    """Duration [s] of a minimum-jerk CoM move whose LIPM ZMP leaves the CoM
    path by at most excursion_m (peak acceleration 5.77 D / T^2) and whose
    speed stays under speed_max_mps (peak speed 1.875 D / T), at least min_s."""
    D = max(distance_m, 0.0)
    return max(min_s, math.sqrt(5.7735 * D * com_height_m / (GRAVITY * excursion_m)),
               1.875 * D / speed_max_mps)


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


def moderate_step(y: np.ndarray, yd: np.ndarray, r: np.ndarray, rd: np.ndarray,
                  omega: float, v_max: np.ndarray, a_max: np.ndarray, dt: float
                  ) -> tuple[np.ndarray, np.ndarray]:
    """One step (per component) of the reference moderation: a critically
    damped tracker of r with its rate rd fed forward, a = w^2 (r - y) +
    2 w (rd - yd) saturated at a_max, the speed at v_max (semi-implicit
    Euler). Follows a ramp without lag; a step of r starts at a_max."""
    a = np.clip(omega * omega * (r - y) + 2.0 * omega * (rd - yd), -a_max, a_max)
    yd_new = np.clip(yd + a * dt, -v_max, v_max)
    return y + yd_new * dt, yd_new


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


def clamp_swing_offset(d: np.ndarray, outward: np.ndarray, cfg) -> np.ndarray:
    """The retargeted swing-sole offset (6: dx, dy, dz [m], rotation [rad])
    within the bounds of cfg (a SupportPhaseConfig); outward (2,): unit xy
    from the stance sole towards the swing sole."""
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


def double_support_com(p_WCoM_desired: np.ndarray) -> np.ndarray:
    """The planned CoM (2,) [m] in DOUBLE once no blend runs (the phase the
    robot stands in while the operator does not ask for single support): the
    mapper's CoM, passed through."""
    return np.asarray(p_WCoM_desired, float)[:2]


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
    lift_height: float = 0.0  # SWING, LAND: the swing sole's highest since the lift [m]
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
    # (2,) the soles' normal forces low-passed with force_filter_s [N]; NaN unknown
    foot_force: np.ndarray = dataclasses.field(default_factory=lambda: np.full(2, np.nan))
    # diagnostics
    dz_target: float = 0.0
    leg_lift: float = 0.0
    force_target: float = math.nan
    swing_force: float = math.nan
    swing_height: float = 0.0
    swing_tilt: float = 0.0
    com_margin: float = math.nan
    zmp_polygon: Optional[SupportPolygon] = None  # the corrector's ZMP polygon (for logs)
    # reference moderation (module docstring): the moderated references and rates
    moderating: bool = False
    ref: np.ndarray = _zeros(NUM_REFERENCES)
    ref_rate: np.ndarray = _zeros(NUM_REFERENCES)
    ref_filter: np.ndarray = _zeros(NUM_REFERENCES)
    ref_filter_rate: np.ndarray = _zeros(NUM_REFERENCES)
    ref_release_from: float = math.inf  # DOUBLE: when the blend back to the live ones began
    base_start: np.ndarray = dataclasses.field(  # the base reference at the start
        default_factory=lambda: np.full(4, np.nan))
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
    # (NUM_REFERENCES,) the mapper's q_desired then base_ref, and their rates
    # (the base's 0); None: nothing to moderate
    references: Optional[np.ndarray] = None
    reference_rates: Optional[np.ndarray] = None


class SupportPhasePlanner:
    """The state machine of the module docstring on plain arrays:
    `step(state, inputs) -> state`. config: a SupportPhaseConfig
    (:mod:`.support_phase`; validated here); zmp: the corrector's
    ZmpCorrectorConfig (its margins); p_SC (4, 3): sole corners in the sole
    frame [m]; single_support_available: the controller has both
    single-support stacks (else every request is refused); v_max, a_max
    (NUM_REFERENCES,): the moderation's speed and acceleration limits per
    reference [rad/s, rad/s^2; m/s, m/s^2] (None: from the config's limb
    values for every joint, its base values for the base)."""

    def __init__(self, config, zmp, p_SC: np.ndarray,
                 single_support_available: bool = True,
                 v_max: Optional[np.ndarray] = None,
                 a_max: Optional[np.ndarray] = None) -> None:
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
        self._v_max_land = np.array([c.landing_approach_speed_mps] * 3
                                    + [c.swing_rotation_speed_rps] * 3)
        base_v = [c.base_height_speed_mps] + [c.base_rotation_speed_rps] * 3
        base_a = [c.base_height_accel_mps2] + [c.base_rotation_accel_rps2] * 3
        self.ref_v_max = (np.asarray(v_max, float) if v_max is not None
                          else np.array([c.limb_speed_rps] * 32 + base_v))
        self.ref_a_max = (np.asarray(a_max, float) if a_max is not None
                          else np.array([c.limb_accel_rps2] * 32 + base_a))
        if self.ref_v_max.shape != (NUM_REFERENCES,) or self.ref_a_max.shape != (NUM_REFERENCES,):
            raise ValueError(f"v_max and a_max need {NUM_REFERENCES} entries")
        self._ref_omega = 2.0 * math.pi * c.moderation_bandwidth_hz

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

    def tipping_force(self, u: PlannerInputs, swing: int, margin_m: float) -> float:
        """The largest normal force [N] the `swing` sole can take before the
        robot tips about its stance sole's outer edge (module docstring): with
        every coordinate along the line from the stance sole's centre to the
        swing sole's, W (s_xi - e) / (D - e) clipped at 0, W the soles' total
        normal force, s_xi the measured capture point c + v sqrt(h / g), e the
        stance sole's outer edge moved margin_m inwards, D the swing
        sole's centre. (The static balance of the two normal forces about the
        stance CoP at e, for a CoM at the capture point.)"""
        c = [sole_centre(X, self.p_SC) for X in u.X_soles]
        d = c[swing] - c[1 - swing]
        D = float(np.linalg.norm(d))
        n = d / max(D, 1e-9)
        R, p = u.X_soles[1 - swing]
        corners = (self.p_SC @ R.T + p)[:, :2]
        e = float(((corners - c[1 - swing]) @ n).min()) + margin_m
        com = np.asarray(u.com_measured, float)
        xi = com[:2] + com[3:5] * math.sqrt(max(com[2], 0.1) / GRAVITY)
        s_xi = float((xi - c[1 - swing]) @ n)
        W = float(np.nansum(u.foot_force))
        return W * max(s_xi - e, 0.0) / max(D - e, 1e-9)

    def blend(self, s: PlannerState, t: float) -> float:
        """The current CoM blend's s in [0, 1] (1: done)."""
        if not math.isfinite(s.t_from):
            return 1.0
        tau = (t - s.t_from) / s.T_blend
        return 1.0 if tau >= 1.0 else minimum_jerk(tau)

    def filter_forces(self, f_prev: np.ndarray, f: np.ndarray) -> np.ndarray:
        """The soles' normal forces (2,) [N] low-passed (first order,
        force_filter_s); NaN where unknown, restarting from the raw value."""
        f = np.asarray(f, float)
        T = self.config.force_filter_s
        if T <= 0.0:
            return f.copy()
        a = min(self.config.period_s / T, 1.0)
        return np.where(np.isfinite(f_prev), f_prev + a * (f - f_prev), f)

    # -- the step
    def step(self, s: PlannerState, u: PlannerInputs) -> PlannerState:
        cfg = self.config
        t = u.t
        if not s.initialized:
            p0 = double_support_com(u.p_WCoM_desired)
            s = fast_replace(
                s, initialized=True, p_out=p0.copy(), p_from=p0.copy(), since=t,
                candidate_since=t, R_anchor=tuple(np.array(X[0]) for X in u.X_soles),
                p_anchor=tuple(np.array(X[1]) for X in u.X_soles),
                z_anchor=np.array([X[1][2] for X in u.X_soles]),
                base_start=(np.array(u.references[32:], float) if u.references is not None
                            else np.full(4, np.nan)))
        s = fast_replace(s, foot_force=self.filter_forces(s.foot_force, u.foot_force))
        if s.phase in (Phase.LAND, Phase.RETURN):  # from the touch on: the filtered forces
            u = fast_replace(u, foot_force=s.foot_force)
        s = self._filter_request(s, u)
        soles = _SolePolygons(self, u.X_soles)
        s = self._transitions(s, u, soles)
        p_out = self._com_reference(s, u, soles)
        s = self._feet(s, u)
        if u.references is not None and (s.moderating or s.phase != Phase.DOUBLE
                                         or cfg.moderate_double):
            s = self._moderate(s, u)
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
                    D, h, cfg.shift_zmp_excursion_m, cfg.min_transfer_s,
                    cfg.shift_speed_max_mps))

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
            # a sole that never left the ground by the clearance (the operator's
            # foot back down as the robot's lifts) is down on its first loaded corner
            corners = 1 if s.lift_height < cfg.clearance_m else cfg.touchdown_corners
            ok = down >= corners and (not math.isfinite(f) or f >= 0.5 * cfg.touch_force_n)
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
            target = double_support_com(u.p_WCoM_desired)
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
                if s.phase == Phase.SWING:
                    w_k, v_k = omega, self._v_max
                else:  # the landing's approach: back over the contact pose, briskly
                    w_k, v_k = 2 * math.pi * cfg.landing_bandwidth_hz, self._v_max_land
                off[k], off_v[k], off_a = third_order_step(s.off[k], s.off_v[k], s.off_a,
                                                           target, w_k, v_k, dt)
                aligned = (float(np.linalg.norm(s.off[k, :2])) <= cfg.landing_align_m
                           and float(np.linalg.norm(s.off[k, 3:])) <= math.radians(
                               cfg.landing_align_deg)
                           and s.swing_tilt <= math.radians(cfg.landing_align_deg))
                if (s.phase == Phase.LAND and aligned and s.off[k, 2] <= hover + 1e-3
                        and abs(s.off_v[k, 2]) <= 1.5 * cfg.landing_speed_mps):
                    # the last millimetres at constant speed, until it touches
                    off_v[k, 2], off_a[2] = -cfg.landing_speed_mps, 0.0
                    off[k, 2] = max(s.off[k, 2] - cfg.landing_speed_mps * dt, -cfg.force_range_m)
                dz_target = float(target[2])
                # feedback: the real sole to its intended orientation and xy
                R_int = rotation_exp(off[k, 3:]) @ s.R_anchor[k]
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
                vz, f_tip = 0.0, math.inf
                if math.isfinite(f):
                    # from the touch on, never more than the robot can take
                    # without tipping over its stance sole (module docstring)
                    if cfg.tipping_bound and s.phase in (Phase.LAND, Phase.RETURN):
                        f_tip = self.tipping_force(u, k, cfg.tipping_margin_m)
                        f_target = min(f_target, f_tip)
                    vz = float(np.clip(cfg.force_gain_mps_per_n * (f - f_target),
                                       -cfg.force_speed_mps, cfg.force_speed_mps))
                    if f > f_tip:  # tipping: off it at once
                        vz = cfg.force_speed_mps
                if s.phase == Phase.LAND and int(np.sum(
                        np.asarray(u.contact_mask)[4 * k:4 * k + 4] > 0.5)) < cfg.touchdown_corners:
                    # a corner touched, the sole is not down yet: on at
                    # touch_press_speed_mps while below its target, and the
                    # tilt feedback turns it flat
                    if not f >= f_target:
                        vz = min(vz, -cfg.touch_press_speed_mps)
                    R_int = rotation_exp(s.off[k, 3:]) @ s.R_anchor[k]
                    e = rotation_log(R_int @ u.X_soles[k][0].T)[:2]
                    lim = math.radians(cfg.max_tilt_offset_deg)
                    tilt_rate[k] = cfg.tilt_gain_per_s * e
                    tilt[k] = np.clip(tilt[k] + tilt_rate[k] * dt, -lim, lim)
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
        lift_height = (max(s.lift_height, swing_height) if s.phase in (Phase.SWING, Phase.LAND)
                       else 0.0)
        return fast_replace(
            s, off=off, off_v=off_v, off_a=off_a, tilt=tilt, tilt_rate=tilt_rate, sag=sag,
            lift_height=lift_height,
            shift=shift, shift_rate=shift_rate,
            dz_target=dz_target, leg_lift=float(u.swing_target[2]), force_target=f_target,
            swing_force=float(u.foot_force[sw]) if sw >= 0 else math.nan,
            swing_height=swing_height, swing_tilt=swing_tilt)

    def moderated_target(self, s: PlannerState, r: np.ndarray) -> np.ndarray:
        """The references (NUM_REFERENCES,) the moderation tracks: r, outside
        DOUBLE with the base height at most base_height_max_m above the
        start and roll, pitch within base_tilt_max_deg of the start's."""
        if s.phase == Phase.DOUBLE or not np.isfinite(s.base_start).all():
            return r
        cfg = self.config
        r = np.array(r, float)
        h0, roll0, pitch0 = s.base_start[0], s.base_start[1], s.base_start[2]
        r[BASE_HEIGHT] = min(r[BASE_HEIGHT], h0 + cfg.base_height_max_m)
        tilt = math.radians(cfg.base_tilt_max_deg)
        r[BASE_ROLL] = min(max(r[BASE_ROLL], roll0 - tilt), roll0 + tilt)
        r[BASE_PITCH] = min(max(r[BASE_PITCH], pitch0 - tilt), pitch0 + tilt)
        return r

    def _moderate(self, s: PlannerState, u: PlannerInputs) -> PlannerState:
        """The reference moderation's tick (module docstring): from the live
        references (their rate predicted one tick on: the controller reads
        them a tick later) when it starts; in DOUBLE blended back into the
        live ones over moderation_release_s."""
        cfg, dt, t = self.config, self.config.period_s, u.t
        r = np.asarray(u.references, float)
        rd = (np.asarray(u.reference_rates, float) if u.reference_rates is not None
              else np.zeros(NUM_REFERENCES))
        if not (np.isfinite(r).all() and np.isfinite(rd).all()):
            return s  # hold (the mapper holds its references too)
        ahead, ahead_rate = r + rd * dt, rd
        if not s.moderating:
            return fast_replace(s, moderating=True, ref=ahead.copy(), ref_rate=rd.copy(),
                                ref_filter=ahead.copy(), ref_filter_rate=rd.copy(),
                                ref_release_from=math.inf)
        y0, yd0 = s.ref_filter, s.ref_filter_rate
        if s.phase != Phase.DOUBLE and math.isfinite(s.ref_release_from):
            y0, yd0 = s.ref, s.ref_rate  # off again while blending back: from what is sent
        y, yd = moderate_step(y0, yd0, self.moderated_target(s, r), rd,
                              self._ref_omega, self.ref_v_max, self.ref_a_max, dt)
        if s.phase != Phase.DOUBLE or cfg.moderate_double:
            return fast_replace(s, ref=y, ref_rate=yd, ref_filter=y, ref_filter_rate=yd,
                                ref_release_from=math.inf)
        t0 = s.ref_release_from if math.isfinite(s.ref_release_from) else t
        T = cfg.moderation_release_s
        tau = (t + dt - t0) / T if T > 0 else 1.0  # as read a tick later
        if tau >= 1.0:
            return fast_replace(s, moderating=False, ref=ahead.copy(), ref_rate=rd.copy(),
                                ref_release_from=math.inf)
        w = 1.0 - minimum_jerk(tau)
        dw = -30.0 * tau * tau * (1.0 - tau) * (1.0 - tau) / T  # d(minimum_jerk)/dt, negated
        out = w * y + (1.0 - w) * ahead
        out_rate = w * yd + (1.0 - w) * ahead_rate + dw * (y - ahead)
        return fast_replace(s, ref=out, ref_rate=out_rate, ref_filter=y, ref_filter_rate=yd,
                            ref_release_from=t0)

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


def zmp_polygon_vertices(s: PlannerState, t: float) -> np.ndarray:
    """The ZMP polygon's vertices x0 y0 x1 y1 ... (CCW), NaN-padded, for logs."""
    v = np.full(2 * MAX_LOG_VERTICES, np.nan)
    if s.zmp_polygon is not None:
        V = np.asarray(s.zmp_polygon.vertices)[:MAX_LOG_VERTICES]
        v[:V.size] = V.ravel()
    return v


def rotation_exp(r: np.ndarray) -> np.ndarray:
    """Rotation matrix of the rotation vector r [rad]."""
    return quat_to_matrix(quat_exp(np.asarray(r, float)), normalize=True)

