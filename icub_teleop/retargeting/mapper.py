"""RetargetingMapper: the human frame -> the references the controller tracks
(paper §IV-A to §IV-C), as a Drake LeafSystem around `MapperTick`: the
Retargeter (retargeter.py) on every new sample, then the ReferenceSmoother
(smoother.py). The kinematic fast path (app/kinematic.py) calls the same
MapperTick, so the two cannot drift apart.

Input ports
- `human_frames` (abstract, tuple of HumanFrame): every sample the source
  delivered since its previous latch, oldest first (MvnSource's port of the
  same name). When connected, each one is checked and mapped in order, so
  no sample escapes the checks and the per-reason counts are exact.
- `human_frame` (abstract, HumanFrame or None): the latest sample only
  (MvnSource's port of the same name); read when `human_frames` is not
  connected. None (live, before the first sample) or a disconnected port:
  the outputs hold.

Output ports (all read the latched state; nothing is recomputed per Eval)
- `q_desired` (32, robot.JOINT_NAMES order) [rad]: the retargeted joints
  (eq. 2-3, clamped to the commanded range). Torso, neck and arms are for the
  stack; the legs carry their retargeted values for logs and comparison only
  (the stack retargets them through CoM and base); joints not mapped, or in
  groups the config leaves out, stay at q_start_R.
- `q_desired_rate` (32) [rad/s]: finite difference of q_desired over the
  frames' time stamps (the controller's posture feed-forward).
- `p_WCoM_desired` (2) [m]: CoM ground reference (eq. 4-7), inside the
  robot's support polygon shrunk by the configured margin.
- `base_ref` (4): root_link height [m] and roll, pitch, yaw [rad] in world
  (Drake RollPitchYaw; yaw near pi at the start, kept continuous).
- `contact_mode` (1): 0 double, 1 left, 2 right support.
- `clamp_counts` (32): frames in which each joint was clamped.
- `human_q` (66) [rad]: the last accepted frame's MVN joint angles
  (22 joints x (x, y, z)), for logs.
- `status` (3): [frames mapped, frames rejected, human start set (1/0)].
- `rejections` (len(REJECTION_REASONS)): rejected frames per reason
  (checks.REJECTION_REASONS order).
- `input_status` (5): [smoother mode (0 track, 1 hold, 2 blend, 3 wait),
  weight of the held references (1 holding, 1 -> 0 blending, 0 tracking),
  time since the last good sample [s] (inf before one), interruptions,
  blends].

The four references (q_desired, q_desired_rate, p_WCoM_desired, base_ref)
go through the ReferenceSmoother: between samples q_desired moves on at its
rate (first-order hold) and p_WCoM_desired follows a C1 curve through its
latest samples whose acceleration is theirs (retargeting/com_spline.py: the
ZMP corrector reads the CoM's acceleration over one tick; a CoM held between
the samples of a slower source made its ZMP jump by v/k on every tick
without a new one); when no good sample came for the longer of
`rate_hold_s` and `hold_after_frames` sample intervals, they hold (q_desired
coasting to rest while its rate ramps to zero over `rate_decay_s`); when
good samples return, or after rejected ones, they blend back in over
`blend_s` (slower if the joint speed limits require). Nothing jumps. A live
mapper (no human start given) also blends its first sample in and scales
the rates by the measured stream-to-simulation clock ratio; a recording's
first sample blends in too when its references are not the start
posture's (a start that is not the first frame: targets.py).

The states (the Retargeter's RetargetingState and the SmootherState,
abstract) are updated by `MapperTick.tick` (map the new samples in order,
then smooth) in a periodic unrestricted update every
`config.period_s` (default 4 ms) and at initialization (and on
ExecuteForcedEvents); unrestricted because they hold the human start and the
contact detector's memory, not only numbers. A new frame is mapped once (a
frame seen again is skipped), a bad one is rejected and counted with its
reason, and the outputs hold the last good references.
"""

import math
from typing import Optional

import numpy as np
from pydrake.common.value import AbstractValue
from pydrake.systems.framework import BasicVector, Context, LeafSystem, State

from ..motion.model import HumanMotion
from .checks import REJECTION_REASONS
from .joint_map import NUM_HUMAN_Q, JointMap
from .retargeter import Retargeter, RetargetingConfig, RetargetingState
from .smoother import WAIT, ReferenceSmoother, SmootherState
from .targets import HumanStart, RobotTargets

__all__ = ["MapperTick", "RetargetingMapper", "STATUS_FRAMES_MAPPED", "STATUS_FRAMES_REJECTED",
           "STATUS_STARTED", "INPUT_MODE", "INPUT_HELD_WEIGHT", "INPUT_SINCE_GOOD_S",
           "INPUT_HOLDS", "INPUT_BLENDS", "INPUT_STATUS_SIZE"]

STATUS_FRAMES_MAPPED = 0
STATUS_FRAMES_REJECTED = 1
STATUS_STARTED = 2
# input_status layout
INPUT_MODE, INPUT_HELD_WEIGHT, INPUT_SINCE_GOOD_S, INPUT_HOLDS, INPUT_BLENDS = range(5)
INPUT_STATUS_SIZE = 5


# first references of a recording this close to the start posture's are
# taken at once; farther, they blend in as a live start's [rad, m]
START_BLEND_TOL = 1e-6


def _off_start(out, refs) -> bool:
    """Whether the retargeter's output (RetargetingOutput) is farther than
    START_BLEND_TOL from the references `refs` (CommandedReferences)."""
    return bool(np.max(np.abs(out.q_desired - refs.q_desired)) > START_BLEND_TOL
                or np.max(np.abs(out.p_WCoM_desired - refs.p_WCoM_desired)) > START_BLEND_TOL
                or np.max(np.abs(out.base_ref - refs.base_ref)) > START_BLEND_TOL)


def _human_start(motion: Optional[HumanMotion], config: RetargetingConfig
                 ) -> Optional[HumanStart]:
    """A recording's start (config.human_start); None for a live stream."""
    return None if motion is None else HumanStart.from_motion(motion, config.human_start)


class MapperTick:
    """The mapper's update, one tick: `tick(state, smoother_state, frames,
    now)` maps the samples new since the last tick in order
    (Retargeter.step: each checked against the one before, counted when
    rejected), then smooths the latest references (ReferenceSmoother.tick:
    first-order hold, hold on interrupted input, blend back in).
    RetargetingMapper runs it in its periodic update; the kinematic fast path
    calls it directly.

    robot, config, human_start, joint_map: as RetargetingMapper. A live
    mapper (human_start None) blends its first sample in and scales the
    rates by the measured stream-to-simulation clock ratio. A recording's
    first references are taken at once when they are the start posture's
    (its start is the first frame, or a calibration in the same pose: to
    START_BLEND_TOL), else they blend in from the start posture as a live
    start's.
    """

    def __init__(self, robot: RobotTargets, config: Optional[RetargetingConfig] = None,
                 human_start: Optional[HumanStart] = None,
                 joint_map: Optional[JointMap] = None) -> None:
        self.retargeter = Retargeter(robot, config, joint_map, human_start)
        self.config = cfg = self.retargeter.config
        self._live = live = human_start is None  # a stream: no calibration, its own clock
        self.smoother = ReferenceSmoother(robot.q_lower, robot.q_upper, cfg.rate_decay_s,
                                          cfg.blend_s, math.radians(cfg.checks.max_joint_step_deg),
                                          clock_compensation=live, v_limit=robot.v_limit,
                                          com_polygon=self.retargeter.safe_polygon)

    @staticmethod
    def for_motion(robot: RobotTargets, motion: Optional[HumanMotion],
                   config: Optional[RetargetingConfig] = None,
                   joint_map: Optional[JointMap] = None) -> "MapperTick":
        """The tick for a recording (its start from config.human_start), or
        for a live stream when motion is None."""
        cfg = config or RetargetingConfig()
        return MapperTick(robot, cfg, _human_start(motion, cfg), joint_map)

    def initial_state(self) -> tuple[RetargetingState, SmootherState]:
        """The states before the first tick (the robot's start references)."""
        initial = self.retargeter.initial_state()
        return initial, self.smoother.initial_state(initial.output)

    def hold_after_s(self, state: RetargetingState) -> float:
        """No good sample for this long [s]: the references hold."""
        cfg = self.config
        interval = state.frame_interval_s
        return max(cfg.rate_hold_s,
                   cfg.hold_after_frames * interval if math.isfinite(interval) else 0.0)

    def tick(self, state: RetargetingState, smoother_state: SmootherState, frames,
             now: float) -> tuple[RetargetingState, SmootherState]:
        """One tick at time now [s] on the samples new since the last one
        (oldest first): (the RetargetingState after mapping them, the
        SmootherState with the references to send). The RetargetingState
        returned is `state` itself when no sample was new."""
        new = state
        resumed = False
        for frame in frames:
            before = new
            new = self.retargeter.step(new, frame, now)
            if new.frames_mapped != before.frames_mapped and before.rejected_since_good > 0:
                resumed = True
        t_good = new.good_now if math.isfinite(new.good_now) else -math.inf
        frame_t = float(new.last_good.t) if new.last_good is not None else math.nan
        blend_first = self._live or (smoother_state.mode == WAIT
                                     and _off_start(new.output, smoother_state.refs))
        smoothed = self.smoother.tick(smoother_state, now, new.output, t_good,
                                      self.hold_after_s(new), resumed,
                                      blend_first=blend_first, frame_t=frame_t)
        return new, smoothed


class RetargetingMapper(LeafSystem):
    """See the module docstring.

    robot: RobotTargets (RobotTargets.from_plant(plant, icub, posture)): the
      commanded range, q_start_R, root_link's start pose, the sole centres
      and support polygon of the start posture.
    config: RetargetingConfig.
    human_start: the operator's start (HumanStart.from_motion(motion,
      config.human_start) for a recording); None: the first frame received
      (live streams have no calibration).
    joint_map: a compiled JointMap (default: config.joint_map or
      models/joint_map.yaml).
    """

    def __init__(self, robot: RobotTargets, config: Optional[RetargetingConfig] = None,
                 human_start: Optional[HumanStart] = None,
                 joint_map: Optional[JointMap] = None) -> None:
        LeafSystem.__init__(self)
        self.mapper_tick = MapperTick(robot, config, human_start, joint_map)
        self.retargeter = self.mapper_tick.retargeter
        self.smoother = self.mapper_tick.smoother
        self.config = cfg = self.mapper_tick.config
        self._frame_port = self.DeclareAbstractInputPort("human_frame", AbstractValue.Make(None))
        self._frames_port = self.DeclareAbstractInputPort("human_frames", AbstractValue.Make(()))
        initial, initial_smoother = self.mapper_tick.initial_state()
        self._state_index = self.DeclareAbstractState(AbstractValue.Make(initial))
        self._smoother_index = self.DeclareAbstractState(AbstractValue.Make(initial_smoother))
        n = len(robot.q_start)
        ticket = {self.abstract_state_ticket(self._state_index)}
        for name, size, calc in (
                ("contact_mode", 1, lambda s: [float(s.output.contact_mode)]),
                ("clamp_counts", n, lambda s: s.clamp_counts.astype(float)),
                ("human_q", NUM_HUMAN_Q, lambda s: s.output.human_q),
                ("status", 3, lambda s: [float(s.frames_mapped), float(s.frames_rejected),
                                         0.0 if s.start is None else 1.0]),
                ("rejections", len(REJECTION_REASONS), lambda s: s.rejections.astype(float))):
            self.DeclareVectorOutputPort(name, size, self._reader(calc, self.state),
                                         prerequisites_of_calc=ticket)
        ticket = {self.abstract_state_ticket(self._smoother_index)}
        for name, size, calc in (
                ("q_desired", n, lambda m: m.refs.q_desired),
                ("q_desired_rate", n, lambda m: m.refs.q_desired_rate),
                ("p_WCoM_desired", 2, lambda m: m.refs.p_WCoM_desired),
                ("base_ref", 4, lambda m: m.refs.base_ref)):
            self.DeclareVectorOutputPort(name, size, self._reader(calc, self.smoother_state),
                                         prerequisites_of_calc=ticket)
        self.DeclareVectorOutputPort(
            "input_status", INPUT_STATUS_SIZE, self._calc_input_status,
            prerequisites_of_calc={self.all_state_ticket()})
        self.DeclareInitializationUnrestrictedUpdateEvent(self._update)
        self.DeclarePeriodicUnrestrictedUpdateEvent(cfg.period_s, 0.0, self._update)
        self.DeclareForcedUnrestrictedUpdateEvent(self._update)

    @staticmethod
    def for_motion(robot: RobotTargets, motion: Optional[HumanMotion],
                   config: Optional[RetargetingConfig] = None,
                   joint_map: Optional[JointMap] = None) -> "RetargetingMapper":
        """A mapper for a recording (its start from config.human_start), or
        for a live stream when motion is None."""
        cfg = config or RetargetingConfig()
        return RetargetingMapper(robot, cfg, _human_start(motion, cfg), joint_map)

    def state(self, context: Context) -> RetargetingState:
        """The latched RetargetingState (counters, last rejection reason...)."""
        return context.get_abstract_state(self._state_index).get_value()

    def smoother_state(self, context: Context) -> SmootherState:
        """The latched SmootherState (the references sent, hold/blend mode)."""
        return context.get_abstract_state(self._smoother_index).get_value()

    @staticmethod
    def _reader(calc, read):
        def output(context: Context, out: BasicVector) -> None:
            out.SetFromVector(np.asarray(calc(read(context)), dtype=float))
        return output

    def _calc_input_status(self, context: Context, out: BasicVector) -> None:
        s, m = self.state(context), self.smoother_state(context)
        since = (context.get_time() - s.good_now) if math.isfinite(s.good_now) else math.inf
        out.SetFromVector(np.array([float(m.mode), m.weight, since, float(m.holds),
                                    float(m.blends)]))

    def hold_after_s(self, state: RetargetingState) -> float:
        """No good sample for this long [s]: the references hold."""
        return self.mapper_tick.hold_after_s(state)

    def _frames(self, context: Context) -> tuple:
        if self._frames_port.HasValue(context):
            frames = self._frames_port.Eval(context)
            return tuple(frames) if isinstance(frames, (tuple, list)) else (frames,)
        if self._frame_port.HasValue(context):
            return (self._frame_port.Eval(context),)
        return ()

    def _update(self, context: Context, state: State) -> None:
        current = self.state(context)
        new, smoothed = self.mapper_tick.tick(current, self.smoother_state(context),
                                              self._frames(context), context.get_time())
        if new is not current:
            state.get_mutable_abstract_state(self._state_index).set_value(new)
        state.get_mutable_abstract_state(self._smoother_index).set_value(smoothed)
