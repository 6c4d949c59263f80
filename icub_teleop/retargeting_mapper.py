"""RetargetingMapper: the human frame -> the references the controller tracks
(paper §IV-A to §IV-C), as a Drake LeafSystem around retargeting.Retargeter.

Input port
- `human_frame` (abstract, HumanFrame or None): from MvnSource's port of the
  same name. None (live, before the first sample) or a disconnected port:
  the outputs hold.

Output ports (all read the latched state; nothing is recomputed per Eval)
- `q_desired` (32, robot.JOINT_NAMES order) [rad]: the retargeted joints
  (eq. 2-3, clamped to the commanded range). Torso, neck and arms are for the
  stack; the legs carry their retargeted values for logs and comparison only
  (the stack retargets them through CoM and base); joints not mapped, or in
  groups the config leaves out, stay at q_start_R.
- `p_WCoM_desired` (2) [m]: CoM ground reference (eq. 4-7), inside the
  robot's support polygon shrunk by the configured margin.
- `base_ref` (4): root_link height [m] and roll, pitch, yaw [rad] in world
  (Drake RollPitchYaw; yaw near pi at the start, kept continuous).
- `contact_mode` (1): 0 double, 1 left, 2 right support (an output only).
- `clamp_counts` (32): frames in which each joint was clamped.
- `human_q` (66) [rad]: the last accepted frame's MVN joint angles
  (22 joints x (x, y, z)), for logs.
- `status` (3): [frames mapped, frames rejected, human start set (1/0)].
- `q_desired_rate` (32) [rad/s]: finite difference of q_desired over the
  frames' time stamps (the controller's posture feed-forward); zero when no
  new frame came for `config.rate_hold_s`.

The state (the Retargeter's RetargetingState, abstract) is updated by a
periodic unrestricted update every `config.period_s` (default 4 ms) and at
initialization (and on ExecuteForcedEvents); an unrestricted update because
the state holds the human start and the contact detector's memory, not only
numbers. A new frame is
mapped once (a frame seen again is skipped), a bad one is rejected and
counted, and the outputs hold the last good references.
"""

from typing import Optional

import numpy as np
from pydrake.common.value import AbstractValue
from pydrake.systems.framework import BasicVector, Context, LeafSystem, State

from .motion.model import HumanMotion
from .retargeting import (
    NUM_HUMAN_Q,
    HumanStart,
    JointMap,
    Retargeter,
    RetargetingConfig,
    RetargetingState,
    RobotTargets,
)

STATUS_FRAMES_MAPPED = 0
STATUS_FRAMES_REJECTED = 1
STATUS_STARTED = 2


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
        self.retargeter = Retargeter(robot, config, joint_map, human_start)
        self.config = self.retargeter.config
        self._frame_port = self.DeclareAbstractInputPort("human_frame", AbstractValue.Make(None))
        self._state_index = self.DeclareAbstractState(
            AbstractValue.Make(self.retargeter.initial_state()))
        ticket = {self.abstract_state_ticket(self._state_index)}
        n = len(robot.q_start)
        for name, size, calc in (
                ("q_desired", n, lambda s: s.output.q_desired),
                ("p_WCoM_desired", 2, lambda s: s.output.p_WCoM_desired),
                ("base_ref", 4, lambda s: s.output.base_ref),
                ("contact_mode", 1, lambda s: [float(s.output.contact_mode)]),
                ("clamp_counts", n, lambda s: s.clamp_counts.astype(float)),
                ("human_q", NUM_HUMAN_Q, lambda s: s.output.human_q),
                ("status", 3, lambda s: [float(s.frames_mapped), float(s.frames_rejected),
                                         0.0 if s.start is None else 1.0])):
            self.DeclareVectorOutputPort(name, size, self._reader(calc),
                                         prerequisites_of_calc=ticket)
        # sim time of the last new frame: q_desired_rate goes to zero when
        # frames stop coming (a stale stream must not keep a feed-forward)
        self._t_new = self.DeclareAbstractState(AbstractValue.Make(-np.inf))
        self.DeclareVectorOutputPort(
            "q_desired_rate", n, self._calc_rate,
            prerequisites_of_calc={self.all_state_ticket(), self.time_ticket()})
        self.DeclareInitializationUnrestrictedUpdateEvent(self._update)
        self.DeclarePeriodicUnrestrictedUpdateEvent(self.config.period_s, 0.0, self._update)
        self.DeclareForcedUnrestrictedUpdateEvent(self._update)

    @staticmethod
    def for_motion(robot: RobotTargets, motion: Optional[HumanMotion],
                   config: Optional[RetargetingConfig] = None,
                   joint_map: Optional[JointMap] = None) -> "RetargetingMapper":
        """A mapper for a recording (its start from config.human_start), or
        for a live stream when motion is None."""
        cfg = config or RetargetingConfig()
        start = None if motion is None else HumanStart.from_motion(motion, cfg.human_start)
        return RetargetingMapper(robot, cfg, start, joint_map)

    def state(self, context: Context) -> RetargetingState:
        """The latched RetargetingState (counters, last rejection reason...)."""
        return context.get_abstract_state(self._state_index).get_value()

    def _reader(self, calc):
        def output(context: Context, out: BasicVector) -> None:
            out.SetFromVector(np.asarray(calc(self.state(context)), dtype=float))
        return output

    def _calc_rate(self, context: Context, out: BasicVector) -> None:
        t_new = context.get_abstract_state(self._t_new).get_value()
        if context.get_time() - t_new > self.config.rate_hold_s:
            out.SetFromVector(np.zeros(out.size()))
        else:
            out.SetFromVector(self.state(context).output.q_desired_rate)

    def _update(self, context: Context, state: State) -> None:
        current = self.state(context)
        frame = self._frame_port.Eval(context) if self._frame_port.HasValue(context) else None
        new = self.retargeter.step(current, frame)
        if new is not current:
            state.get_mutable_abstract_state(self._state_index).set_value(new)
            if new.frames_mapped != current.frames_mapped:
                state.get_mutable_abstract_state(self._t_new).set_value(context.get_time())


__all__ = ["RetargetingMapper", "STATUS_FRAMES_MAPPED", "STATUS_FRAMES_REJECTED",
           "STATUS_STARTED"]
