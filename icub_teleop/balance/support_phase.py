"""SupportPhaseManager: the LeafSystem that runs the support phases of
:mod:`.support_planner` (single support when the operator stands on one
foot), and SupportPhaseConfig, its configuration.

Each tick (an unrestricted update every config.period_s) it reads the
robot's state, computes what the planner needs from the plant (the soles'
poses, their normal forces from the contact results, and in SWING the
retargeted swing-sole target projected onto what the swing leg can reach)
and steps `SupportPhasePlanner` once; the outputs read the planner's state.

Outputs: p_WCoM_desired (2) [m] for the corrector; q_desired (32),
q_desired_rate (32), base_ref (4) for the controller: the mapper's, moderated
outside DOUBLE (support_planner: the reference moderation), passed through
unchanged (direct feedthrough) otherwise; support_mode (1) for the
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
import logging
import math
from dataclasses import dataclass
from typing import Optional

import numpy as np
from pydrake.common.value import AbstractValue, Value
from pydrake.multibody.plant import ContactResults, MultibodyPlant
from pydrake.multibody.tree import JacobianWrtVariable
from pydrake.systems.framework import BasicVector, Context, LeafSystem, State
from scipy.optimize import lsq_linear

from ..errors import BalanceConfigError
from ..geometry.rotations import rotation_log
from ..robot.icub import IcubModel
from .corrector import ZmpCorrectorConfig
from .support_planner import (
    LEFT_SUPPORT,
    LOG_NAMES,
    MAX_LOG_VERTICES,
    NUM_OFFSETS,
    NUM_REFERENCES,
    RIGHT_SUPPORT,
    Phase,
    PlannerInputs,
    PlannerState,
    SupportPhasePlanner,
    clamp_swing_offset,
    rotation_exp,
    sole_centre,
    zmp_polygon_vertices,
)

_log = logging.getLogger(__name__)

__all__ = ["SupportPhaseConfig", "SupportPhaseManager"]


@dataclass
class SupportPhaseConfig:
    """SupportPhaseManager settings (yaml_load_typed). Units: m, s, rad/s, N.

    enabled: false keeps the robot in double support whatever the operator
      does (single-support requests are then counted as filtered).
    min_request_s: a requested contact mode must hold this long.
    shift_zmp_excursion_m, min_transfer_s, shift_speed_max_mps: a CoM
      transfer of length D lasts T = sqrt(5.77 D h / (g e)), at least
      min_transfer_s and 1.875 D / shift_speed_max_mps: the peak
      acceleration of a minimum-jerk move is 5.77 D / T^2, so its LIPM ZMP
      leaves the CoM path by at most e, and its peak speed 1.875 D / T, so
      its capture point runs at most sqrt(h/g) times that ahead of the CoM.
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
      The sag estimate is bounded by max_sag_m. The approach to the hover
      pose is filtered at landing_bandwidth_hz with its speed limited to
      landing_approach_speed_mps (the swing filter's are for following the
      operator's leg; the landing follows the operator's foot down).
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
    touch_press_speed_mps: a sole that touched but is not down yet (fewer
      than touchdown_corners loaded) goes on down at this speed [m/s] while
      its force is below the force control's target (the force control
      alone would take it on at its gain).
    force_filter_s: from the touch on (LAND, RETURN) the touchdown test and
      the force control use the soles' normal forces low-passed with this
      time constant [s] (a stiff sole touching on a corner bounces: its
      instantaneous force flickers between 0 and several times its mean);
      0 uses them raw.
    tipping_bound, tipping_margin_m: from the touch on (with
      tipping_bound), the swing-side sole's force target is at most the
      tipping force (the force on it that puts the stance sole's CoP
      tipping_margin_m [m] inside its outer edge, for the robot's measured
      capture point: SupportPhasePlanner.tipping_force), and above it the
      sole rises at force_speed_mps.
    release_s: in DOUBLE every offset is released with this time constant.
    warn_delay_s: a lift waiting longer than this is logged as a warning.
    moderate: outside DOUBLE (and until they are met again) the references
      of the controller's posture and base tasks are moderated (the
      planner's module docstring); false passes them through.
    moderate_double: the moderation runs in DOUBLE too, all the time (with
      moderate; off as shipped: docs/results.md, "Faster operators").
    moderation_bandwidth_hz: the moderation's tracking bandwidth [Hz].
    base_height_max_m, base_tilt_max_deg: outside DOUBLE the base height at
      most this above the robot's start [m], its roll and pitch within this
      of the start's [deg].
    base_height_speed_mps, base_height_accel_mps2, base_rotation_speed_rps,
      base_rotation_accel_rps2, torso_speed_rps, torso_accel_rps2,
      limb_speed_rps, limb_accel_rps2: the moderation's speed and
      acceleration limits: the base height [m/s, m/s^2], the base roll,
      pitch and yaw, the torso's joints, the arms', the head's and the legs'
      [rad/s, rad/s^2].
    moderation_release_s: back in DOUBLE the moderated references blend
      into the live ones over this [s] (quintic weight), then pass through.
    """

    enabled: bool = True
    period_s: float = 0.004
    min_request_s: float = 0.1
    shift_zmp_excursion_m: float = 0.008
    min_transfer_s: float = 0.5
    shift_speed_max_mps: float = 0.08
    com_target_margin_m: float = 0.01
    settle_speed_mps: float = 0.03
    settle_s: float = 0.1
    stance_hold_s: float = 0.2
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
    landing_hover_m: float = 0.003
    landing_speed_mps: float = 0.03
    landing_bandwidth_hz: float = 2.0
    landing_approach_speed_mps: float = 0.15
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
    touch_press_speed_mps: float = 0.01
    force_filter_s: float = 0.02
    tipping_bound: bool = True
    tipping_margin_m: float = 0.01
    release_s: float = 1.0
    warn_delay_s: float = 1.0
    moderate: bool = True
    moderate_double: bool = False
    moderation_bandwidth_hz: float = 1.5
    base_height_max_m: float = 0.0
    base_tilt_max_deg: float = 5.0
    base_height_speed_mps: float = 0.05
    base_height_accel_mps2: float = 0.3
    base_rotation_speed_rps: float = 0.2
    base_rotation_accel_rps2: float = 0.5
    torso_speed_rps: float = 0.3
    torso_accel_rps2: float = 1.0
    limb_speed_rps: float = 1.0
    limb_accel_rps2: float = 4.0
    moderation_release_s: float = 0.5

    def validate(self) -> None:
        """Raise BalanceConfigError naming the first bad field."""
        def bad(name: str, why: str) -> BalanceConfigError:
            return BalanceConfigError(f"SupportPhaseConfig.{name}: {why}")
        positive = ("period_s", "shift_zmp_excursion_m", "min_transfer_s", "settle_speed_mps",
                    "shift_speed_max_mps",
                    "swing_bandwidth_hz", "swing_speed_mps", "swing_rotation_speed_rps",
                    "landing_speed_mps", "sag_filter_s", "force_speed_mps", "release_s",
                    "landing_bandwidth_hz", "landing_approach_speed_mps",
                    "moderation_bandwidth_hz", "base_height_speed_mps", "base_height_accel_mps2",
                    "base_rotation_speed_rps", "base_rotation_accel_rps2", "torso_speed_rps",
                    "torso_accel_rps2", "limb_speed_rps", "limb_accel_rps2")
        for name in positive:
            v = getattr(self, name)
            if not (math.isfinite(v) and v > 0):
                raise bad(name, f"must be finite and > 0, got {v}")
        for f in dataclasses.fields(self):
            v = getattr(self, f.name)
            if f.name == "base_height_max_m":
                if not math.isfinite(v):
                    raise bad(f.name, f"must be finite, got {v}")
            elif f.type is float and f.name not in positive and not (math.isfinite(v) and v >= 0):
                raise bad(f.name, f"must be finite and >= 0, got {v}")
        if not self.max_lift_m >= self.clearance_m:
            raise bad("max_lift_m", f"must be >= clearance_m, got {self.max_lift_m}")
        if not 1 <= int(self.touchdown_corners) <= 4:
            raise bad("touchdown_corners", f"must be in 1..4, got {self.touchdown_corners}")


class SupportPhaseManager(LeafSystem):
    """See the module docstring.

    Inputs: contact_mode (1), p_WCoM_desired (2), q_desired (32),
    q_desired_rate (32), base_ref (4) from the mapper; plant_state (nq + nv); com_state (6) and contact_mask (8) from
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
        v_max, a_max = self.moderation_limits(cfg, icub)
        self.planner = P = SupportPhasePlanner(cfg, zmp or ZmpCorrectorConfig(), icub.p_SC,
                                               single_support_available, v_max, a_max)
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
        self._q_desired_rate = self.DeclareVectorInputPort("q_desired_rate", 32)
        self._base_ref = self.DeclareVectorInputPort("base_ref", 4)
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
        # the controller's references: the mapper's, moderated outside DOUBLE
        moderated = {self.abstract_state_ticket(self._s)}
        for name, port, sl in (("q_desired", self._q_desired, slice(0, 32)),
                               ("q_desired_rate", self._q_desired_rate, slice(0, 32)),
                               ("base_ref", self._base_ref, slice(32, NUM_REFERENCES))):
            self.DeclareVectorOutputPort(
                name, sl.stop - sl.start, self._moderated(port, sl, name == "q_desired_rate"),
                prerequisites_of_calc=moderated | {port.ticket()})
        self.DeclareVectorOutputPort(
            "support_phase", len(LOG_NAMES), self._reader(P.log_vector),
            prerequisites_of_calc={self.abstract_state_ticket(self._s), self.time_ticket()})
        self.DeclareVectorOutputPort(
            "zmp_polygon_vertices", 2 * MAX_LOG_VERTICES, self._reader(zmp_polygon_vertices),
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

    @staticmethod
    def moderation_limits(cfg: SupportPhaseConfig, icub: IcubModel
                          ) -> tuple[np.ndarray, np.ndarray]:
        """(v_max, a_max) (NUM_REFERENCES,) of the reference moderation: the
        torso's joints, the other joints (limbs, head), the base height and
        its three angles."""
        v = np.full(NUM_REFERENCES, cfg.limb_speed_rps)
        a = np.full(NUM_REFERENCES, cfg.limb_accel_rps2)
        torso = icub.group_indices("torso")
        v[torso], a[torso] = cfg.torso_speed_rps, cfg.torso_accel_rps2
        v[32], a[32] = cfg.base_height_speed_mps, cfg.base_height_accel_mps2
        v[33:], a[33:] = cfg.base_rotation_speed_rps, cfg.base_rotation_accel_rps2
        return v, a

    def _moderated(self, port, sl: slice, rate: bool):
        """An output: the port's value, or while the state moderates, its
        moderated reference (rate: the moderated rate)."""
        def calc(context: Context, out: BasicVector) -> None:
            s = self.state(context)
            if s.moderating:
                out.SetFromVector((s.ref_rate if rate else s.ref)[sl])
            else:
                out.SetFromVector(port.Eval(context))
        return calc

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
        k = 2 - stance
        idx = self._swing_joints[stance]
        frame = self._soles[k]
        qi, vi = self._q_index[idx], self._v_index[idx]
        R_t = rotation_exp(offset[3:]) @ R_anchor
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
        refs = rates = None
        if self.config.moderate and self._q_desired.HasValue(context) \
                and self._base_ref.HasValue(context):
            refs = np.concatenate([self._q_desired.Eval(context), self._base_ref.Eval(context)])
            rates = np.zeros(NUM_REFERENCES)
            if self._q_desired_rate.HasValue(context):
                rates[:32] = self._q_desired_rate.Eval(context)
        u = PlannerInputs(
            t=context.get_time(), mode=int(round(mode)) if np.isfinite(mode) else -1,
            p_WCoM_desired=d, com_measured=com, p_ref=p_ref, v_ref=v_ref, X_soles=tuple(X),
            contact_mask=get(self._mask, np.ones(8)), swing_target=target,
            foot_force=self._foot_forces(context), references=refs, reference_rates=rates)
        state.get_mutable_abstract_state(self._s).set_value(self.planner.step(s, u))

