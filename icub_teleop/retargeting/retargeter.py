"""The retargeter: one human sample -> one set of robot references (the
paper's §IV-A to §IV-C, eq. 2-11), as a pure step on an immutable state.

`Retargeter.step(state, frame, now)` checks the sample (checks.py: alone,
then against the last good one), takes the operator's start from it when
none is known yet (a live stream; confirmed by the next sample), and maps
it:

    joints     eq. (2)-(3)   joint_map.map_joints     q_desired (32,) [rad]
    CoM        eq. (4)-(7)   com.ComMap               p_WCoM_desired (2,) [m]
    base       eq. (8)-(11)  base.BaseMap             base_ref (4,) [m, rad]
    contact                  contact.update_contact   contact_mode

with q_desired_rate the finite difference of q_desired over the samples'
time stamps (zero on the first sample and across gaps longer than
`rate_max_gap_s`; when a stream's millisecond time codes agree with it, the
sample-counter step times the estimated sample interval is used instead).
A bad sample is rejected, counted per reason (checks.REJECTION_REASONS) and
the last good output is held; a sample seen again (same time stamp and
index) is skipped. The step never raises on data.

`RetargetingConfig` configures it and the mapper around it (mapper.py: the
per-tick update and the `RetargetingMapper` system, which also smooths the
references across interrupted input, smoother.py). `retarget_motion` runs
the step over a whole recording, offline.
"""

import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Optional, Union

import numpy as np
from pydrake.common.yaml import yaml_load_typed

from ..errors import ConfigError, RobotConfigError
from ..motion.model import SEGMENT_INDEX, HumanFrame, HumanMotion
from ..records import fast_replace
from ..robot.icub import GROUPS, JOINT_NAMES, joint_groups
from .base import BaseConfig, BaseMap
from .checks import (
    REJECTION_INDEX,
    REJECTION_REASONS,
    SampleChecks,
    sample_interval,
    sample_problem,
    step_problem,
)
from .com import ORTHOGONAL_REFERENCES, ComConfig, ComMap, foot_points
from .com_spline import push_sample
from .contact import (
    DOUBLE_SUPPORT,
    ContactConfig,
    ContactState,
    foot_lift,
    update_contact,
)
from .joint_map import NUM_HUMAN_Q, JointMap, load_joint_map, map_joints
from .targets import HUMAN_START_MODES, HumanStart, RobotTargets

__all__ = ["RetargetingConfig", "RetargetingOutput", "RetargetingState", "Retargeter",
           "load_retargeting_config", "retarget_motion"]

PathLike = Union[str, Path]

_PELVIS = SEGMENT_INDEX["Pelvis"]
_TIME_CODE_RESOLUTION_S = 1.0e-3 + 1e-9  # MVN stream header time code: ms


@dataclass
class RetargetingConfig:
    """The retargeting settings (yaml_load_typed; the scenario's
    `retargeting`): the Retargeter's, and the period and hold / blend times
    of the mapper that runs it (mapper.py, smoother.py).

    human_start: "auto" (q_start_H from the motion's calibration frame when
      it carries joint angles and is the operator's pose where the take
      begins, else its first frame: targets.start_frame), "calibration"
      (the calibration frame whenever it carries joint angles: a window of
      a take started mid-motion from the take's N-pose) or "first_frame"
      (the first frame the mapper receives). Live streams have no
      calibration: the first received frame is the start either way.
    period_s: update period [s].
    joint_map: path of the joint map YAML ("" = models/joint_map.yaml).
    groups: robot joint groups retargeted (robot.GROUPS names); the others
      stay at q_start_R. The legs are retargeted for logs only (the joint
      map's `stack: false`).
    max_position_m: frames with a segment or CoM farther than this from the
      world origin are rejected [m].
    rate_max_gap_s: q_desired_rate is the finite difference across samples
      at most this far apart [s]; zero across a longer gap.
    rate_hold_s, hold_after_frames: no new good sample for the longer of
      rate_hold_s [s] and hold_after_frames sample intervals (estimated from
      the samples): the input counts as interrupted and the references hold.
    rate_decay_s: q_desired_rate then ramps smoothly to zero over this [s]
      (q_desired coasts to rest with it); 0: at once (a velocity step).
    blend_s: when good samples return after an interruption or rejected
      samples, the references blend from the held ones to the live ones over
      this [s]; 0: they jump.
    com, base, contact, checks: ComConfig (eq. 4-7), BaseConfig (eq. 8-11),
      ContactConfig, SampleChecks.
    """

    human_start: str = "auto"
    period_s: float = 0.004
    rate_max_gap_s: float = 0.05  # q_desired_rate only across frames this close [s]
    rate_hold_s: float = 0.03  # no new good sample for this long: hold [s]
    hold_after_frames: float = 2.5  # ... or this many sample intervals [-]
    rate_decay_s: float = 0.2  # [s]
    blend_s: float = 0.5  # [s]
    joint_map: str = ""
    groups: list[str] = field(default_factory=lambda: list(GROUPS))
    max_position_m: float = 1000.0
    com: ComConfig = field(default_factory=ComConfig)
    base: BaseConfig = field(default_factory=BaseConfig)
    contact: ContactConfig = field(default_factory=ContactConfig)
    checks: SampleChecks = field(default_factory=SampleChecks)

    def validate(self) -> None:
        """Raise ConfigError naming the first bad field."""
        def bad(msg: str):
            raise ConfigError(f"RetargetingConfig: {msg}")

        if self.human_start not in HUMAN_START_MODES:
            bad(f"human_start must be one of {HUMAN_START_MODES}, got {self.human_start!r}")
        if not (math.isfinite(self.period_s) and self.period_s > 0):
            bad(f"period_s must be > 0, got {self.period_s}")
        unknown = [g for g in self.groups if g not in GROUPS]
        if unknown:
            bad(f"unknown groups {unknown}; valid: {list(GROUPS)}")
        if not self.max_position_m > 0:
            bad("max_position_m must be > 0")
        for name in ("rate_max_gap_s", "rate_hold_s", "hold_after_frames", "rate_decay_s",
                     "blend_s"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v >= 0):
                bad(f"{name} must be >= 0, got {v}")
        k = self.checks
        for name in ("max_joint_step_deg", "max_position_step_m", "reference_rate_hz",
                     "max_quaternion_norm_error", "max_segment_distance_m"):
            v = getattr(k, name)
            if not (math.isfinite(v) and v > 0):
                bad(f"checks.{name} must be > 0, got {v}")
        c = self.com
        if not (c.human_heel_back_m + c.human_toe_front_m > 0):
            bad("com: the human back/forward range must have a positive length")
        if not c.human_reference_pelvis_height_m > 0:
            bad("com.human_reference_pelvis_height_m must be > 0")
        if not (math.isfinite(c.robot_margin_m) and c.robot_margin_m >= 0):
            bad("com.robot_margin_m must be >= 0")
        if not math.isfinite(c.robot_margin_y_m):
            bad("com.robot_margin_y_m must be finite")
        if len(c.offset_range) != 2 or not c.offset_range[0] < c.offset_range[1]:
            bad("com.offset_range must be [min, max] with min < max")
        if c.orthogonal_reference not in ORTHOGONAL_REFERENCES:
            bad(f"com.orthogonal_reference must be one of {ORTHOGONAL_REFERENCES}")
        b = self.base
        if len(b.height_range_m) != 2 or not b.height_range_m[0] <= 0.0 <= b.height_range_m[1]:
            bad("base.height_range_m must be [min <= 0, max >= 0]")
        if not (0 <= b.max_roll_deg <= 180 and 0 <= b.max_pitch_deg < 90
                and 0 <= b.max_yaw_deg <= 180):
            bad("base: max_roll_deg and max_yaw_deg must be in [0, 180], max_pitch_deg"
                " in [0, 90) (roll-pitch-yaw angles)")
        k = self.contact
        if not (0 < k.touch_height_m <= k.lift_height_m):
            bad("contact: need 0 < touch_height_m <= lift_height_m")
        if not (k.touch_speed_m_s > 0 and k.min_dwell_s >= 0):
            bad("contact: touch_speed_m_s must be > 0 and min_dwell_s >= 0")


def load_retargeting_config(path: PathLike) -> RetargetingConfig:
    """Read and validate a RetargetingConfig YAML file; ConfigError naming
    the file when it cannot be read."""
    try:
        cfg = yaml_load_typed(schema=RetargetingConfig, filename=str(path))
    except Exception as e:  # yaml_load_typed raises several kinds
        raise ConfigError(f"{path}: {type(e).__name__}: {e}") from None
    cfg.validate()
    return cfg


@dataclass(frozen=True)
class RetargetingOutput:
    """One set of references.

    q_desired: (32,) [rad]. p_WCoM_desired: (2,) [m]. base_ref: (4,) root_link
    height [m], roll, pitch, yaw [rad] in world. contact_mode: 0 double,
    1 left, 2 right. human_q: (66,) the human's MVN angles [rad].
    o, o_orthogonal: eq. (4) (clamped) and eq. (6) offsets (diagnostics).
    base_rpy_delta: (3,) the clamped pelvis rotation since the start, roll,
    pitch, yaw about the heading axes [rad].
    com_t, com_x: the three latest mapped CoMs ((x, y) [m], oldest first) at
    their stamps [s], tuples of floats (spaced by the rate's sample intervals; a fresh
    start, after a gap or a restarted clock, repeats the one sample). The
    smoother sends the CoM on the curve through them (com_spline), not the
    latest sample held.
    """

    q_desired: np.ndarray
    p_WCoM_desired: np.ndarray
    base_ref: np.ndarray
    contact_mode: int
    human_q: np.ndarray
    o: float = 0.5
    o_orthogonal: float = 0.5
    base_rpy_delta: np.ndarray = field(default_factory=lambda: np.zeros(3))
    q_desired_rate: np.ndarray = field(default_factory=lambda: np.zeros(32))  # [rad/s]
    com_t: tuple = ()  # [s]
    com_x: tuple = ()  # ((x, y) [m], ...)


@dataclass(frozen=True)
class RetargetingState:
    """Everything the retargeter remembers between frames (immutable).

    start: the human start (None until the first good frame in live mode).
    clamp_counts: (32,) frames in which each joint was clamped.
    frames_mapped / frames_rejected: counters. last_problem: why the last
    rejected frame was rejected. last_key: (t, index) of the last processed
    frame (a frame seen again is not processed twice).
    rejections: (len(REJECTION_REASONS),) rejected frames per reason.
    last_good: the last mapped frame (the step checks' reference), with
      good_now: the mapper's time [s] when it was mapped.
    candidate: a live start waiting for the next sample to confirm it.
    rejected_since_good: frames rejected since the last mapped one.
    frame_interval_s: estimate of the source's sample interval [s].
    """

    start: Optional[HumanStart]
    output: RetargetingOutput
    contact: ContactState
    clamp_counts: np.ndarray
    frames_mapped: int = 0
    frames_rejected: int = 0
    last_problem: str = ""
    last_key: Optional[tuple] = None
    rejections: np.ndarray = field(
        default_factory=lambda: np.zeros(len(REJECTION_REASONS), dtype=np.int64))
    last_good: Optional[HumanFrame] = None
    good_now: float = math.nan
    candidate: Optional[HumanFrame] = None
    rejected_since_good: int = 0
    frame_interval_s: float = math.nan

    def rejections_by_reason(self) -> dict[str, int]:
        """{reason: count} of the reasons that occurred."""
        return {r: int(n) for r, n in zip(REJECTION_REASONS, self.rejections) if n}

    def __deepcopy__(self, memo) -> "RetargetingState":
        """Immutable (never changed in place): Drake deep-copies abstract
        state on every unrestricted update, so a copy may share this one."""
        return self


class Retargeter:
    """The pure retargeting step: `step(state, frame) -> state`.

    robot: RobotTargets; config: RetargetingConfig; joint_map: a compiled
    JointMap (default: config.joint_map or models/joint_map.yaml);
    human_start: the start when known in advance, for a recording
    `HumanStart.from_motion(motion, config.human_start)`; None (live) starts
    from the first good frame received.
    """

    def __init__(self, robot: RobotTargets, config: Optional[RetargetingConfig] = None,
                 joint_map: Optional[JointMap] = None,
                 human_start: Optional[HumanStart] = None) -> None:
        self.config = cfg = config or RetargetingConfig()
        cfg.validate()
        self.robot = robot
        self.joint_map = joint_map or load_joint_map(cfg.joint_map or None)
        self.human_start = human_start
        groups = joint_groups()
        active = np.zeros(len(JOINT_NAMES), dtype=bool)
        for g in cfg.groups:
            active[[JOINT_NAMES.index(n) for n in groups[g]]] = True
        self.retargeted = active & self.joint_map.mapped
        self._A = self.joint_map.A * self.retargeted[:, None]
        if np.any(robot.q_start < robot.q_lower - 1e-9) \
                or np.any(robot.q_start > robot.q_upper + 1e-9):
            raise RobotConfigError("the robot's start posture is outside its commanded joint "
                                   "range")
        self.com = ComMap(robot, cfg.com)  # eq. (4)-(7)
        self.safe_polygon = self.com.safe_polygon
        self.base = BaseMap(robot, cfg.base)  # eq. (8)-(11)

    # -- initial state and outputs --------------------------------------
    def initial_output(self) -> RetargetingOutput:
        """The references of the robot's start posture (before any sample)."""
        p0, o0 = self.com.initial()
        return RetargetingOutput(
            q_desired=self.robot.q_start.copy(), p_WCoM_desired=p0,
            base_ref=self.base.initial(), contact_mode=DOUBLE_SUPPORT,
            human_q=np.zeros(NUM_HUMAN_Q), o=o0)

    def initial_state(self) -> RetargetingState:
        return RetargetingState(start=self.human_start, output=self.initial_output(),
                                contact=ContactState(),
                                clamp_counts=np.zeros(len(JOINT_NAMES), dtype=np.int64))

    def alpha(self, start: HumanStart) -> float:
        """Eq. (10): robot base height / human N-pose pelvis height."""
        return self.base.alpha(start)

    def human_com_range(self, start: HumanStart) -> tuple[float, float]:
        """(back, forward) [m] of the human CoM relative to its feet line."""
        return self.com.human_range(start)

    # -- the step --------------------------------------------------------
    def step(self, state: RetargetingState, frame, now: Optional[float] = None
             ) -> RetargetingState:
        """Map one frame; a repeated frame is ignored, a bad one rejected
        (frames_rejected + 1, its reason counted, outputs held). now: the
        caller's clock [s] (the mapper's simulation time), used when the
        frames' time stamps do not advance. Never raises on data."""
        if frame is None:
            return state
        key = _frame_key(frame)
        if key is not None and key == state.last_key:
            return state
        seen = dict(last_key=key)
        checks = self.config.checks
        reason, problem = sample_problem(frame, self.config.max_position_m, checks)
        reference = state.last_good if state.last_good is not None else state.candidate
        if not reason and reference is not None:
            ref_now = state.good_now if state.last_good is not None else math.nan
            dt = sample_interval(float(frame.t), float(reference.t), now, ref_now, checks)
            reason, problem = step_problem(frame.joint_angles, frame.p_WS,
                                           reference.joint_angles, reference.p_WS, dt, checks)
            if reason and state.last_good is None:  # the candidate was the odd one
                return self._reject(fast_replace(state, candidate=frame, **seen),
                                    "start_unconfirmed", f"live start not confirmed: {problem}")
        start = state.start
        if not reason and start is None:
            if checks.confirm_start and state.candidate is None:
                return fast_replace(state, candidate=frame, **seen)
            try:
                start = HumanStart.from_frame(state.candidate or frame,
                                              source="first received frame")
            except ValueError as e:
                reason, problem = "bad_start", str(e)
        if not reason:
            try:
                with np.errstate(over="raise", invalid="raise", divide="raise", under="ignore"):
                    out, clamped, contact = self._map(start, state, frame)
                if not _finite_output(out):
                    reason, problem = "mapping_failed", "non-finite result"
            except (ValueError, ArithmeticError, np.linalg.LinAlgError) as e:
                reason, problem = "mapping_failed", f"mapping failed: {e}"
        if reason:
            return self._reject(fast_replace(state, **seen), reason, problem)
        interval = state.frame_interval_s
        if state.last_good is not None:
            dt = float(frame.t) - float(state.last_good.t)
            di = _index_step(frame, state.last_good)
            if di > 0 and 0.0 < dt <= self.config.rate_max_gap_s:  # per sample, no gaps
                dt = dt / di
                interval = dt if not math.isfinite(interval) else 0.95 * interval + 0.05 * dt
        return fast_replace(
            state, start=start, output=out, contact=contact,
            clamp_counts=state.clamp_counts + clamped, frames_mapped=state.frames_mapped + 1,
            last_good=frame, good_now=math.nan if now is None else float(now), candidate=None,
            rejected_since_good=0, frame_interval_s=interval, **seen)

    @staticmethod
    def _reject(state: RetargetingState, reason: str, problem: str) -> RetargetingState:
        counts = state.rejections.copy()
        counts[REJECTION_INDEX[reason]] += 1
        return fast_replace(state, frames_rejected=state.frames_rejected + 1,
                            last_problem=f"{reason}: {problem}", rejections=counts,
                            rejected_since_good=state.rejected_since_good + 1)

    def _map(self, start: HumanStart, state: RetargetingState, frame: HumanFrame):
        cfg, r = self.config, self.robot
        ja = np.asarray(frame.joint_angles, dtype=float)
        p_WS = np.asarray(frame.p_WS, dtype=float)
        # eq. (2)-(3), clamped
        q_c, clamped = map_joints(self._A, r.q_start, r.q_lower, r.q_upper, ja,
                                  start.joint_angles)
        # eq. (4)-(7)
        feet = foot_points(p_WS)
        p_com, o_c, o2 = self.com.map(start, frame.p_WCoM, feet)
        # eq. (8)-(11)
        base_ref, rpy = self.base.map(start, p_WS[_PELVIS, 2],
                                      np.asarray(frame.quat_WS, dtype=float)[_PELVIS])
        # contact mode
        contact = update_contact(state.contact, cfg.contact, float(frame.t), feet,
                                 foot_lift(p_WS, start.foot_z), frame.foot_contacts)
        # q_desired_rate: the finite difference since the last mapped frame
        # over the frames' time stamps (zero on the first frame and after a
        # gap; kept when the time stamps restart, e.g. the sender did). A
        # stream's time codes have 1 ms resolution (4 or 5 ms apart at 240 Hz):
        # when they agree with it, the sample-counter step times the estimated
        # sample interval is used instead (no +-12 % rate jitter).
        rate = np.zeros(q_c.shape)
        prev = state.last_good
        dt = None if prev is None else float(frame.t) - float(prev.t)
        if state.frames_mapped > 0 and dt is not None:
            di = _index_step(frame, prev)
            T = state.frame_interval_s
            if di > 0 and math.isfinite(T) and abs(dt - di * T) <= _TIME_CODE_RESOLUTION_S:
                dt = di * T
            if 0.0 < dt <= cfg.rate_max_gap_s:
                rate = (q_c - state.output.q_desired) / dt
            elif dt <= 0.0:
                rate = state.output.q_desired_rate
        # the CoM's samples for the smoother's curve, stamped at the rate's
        # sample intervals; a new curve after a gap or a restarted clock
        com_t, com_x = state.output.com_t, state.output.com_x
        if (state.frames_mapped > 0 and dt is not None and 0.0 < dt <= cfg.rate_max_gap_s
                and len(com_t) == 3):
            com_t, com_x = push_sample(com_t, com_x, com_t[2] + dt, p_com)
        else:
            com_t, com_x = push_sample((), com_x, float(frame.t), p_com)
        out = RetargetingOutput(
            q_desired=q_c, p_WCoM_desired=p_com, base_ref=base_ref,
            contact_mode=int(contact.mode), human_q=ja.reshape(-1).copy(), o=o_c,
            o_orthogonal=o2, base_rpy_delta=rpy, q_desired_rate=rate,
            com_t=com_t, com_x=com_x)
        return out, clamped, contact


def _index_step(frame: HumanFrame, prev: HumanFrame) -> int:
    """Sample-counter (index) step from prev to frame; <= 0 when unknown."""
    try:
        return int(frame.index) - int(prev.index)
    except (TypeError, ValueError, OverflowError):
        return 0


def _frame_key(frame) -> Optional[tuple]:
    """(time stamp, index) identifying a sample (repr so that NaN == NaN)."""
    try:
        return (repr(float(frame.t)), int(frame.index))
    except (AttributeError, TypeError, ValueError, OverflowError):
        return None


def _finite_output(out: RetargetingOutput) -> bool:
    return bool(np.isfinite(out.q_desired).all() and np.isfinite(out.p_WCoM_desired).all()
                and np.isfinite(out.base_ref).all() and np.isfinite(out.human_q).all())


def retarget_motion(retargeter: Retargeter, motion: HumanMotion) -> dict[str, np.ndarray]:
    """Run the retargeter over every frame of a motion (offline). Returns
    arrays over the frames: q_desired (N, 32), p_WCoM_desired (N, 2),
    base_ref (N, 4), contact_mode (N,), o (N,), o_orthogonal (N,),
    clamp_counts (32,), frames_rejected (scalar)."""
    state = retargeter.initial_state()
    rows: dict[str, list] = {k: [] for k in ("q_desired", "p_WCoM_desired", "base_ref",
                                               "contact_mode", "o", "o_orthogonal")}
    for i in range(motion.num_samples):
        state = retargeter.step(state, motion.frame(i))
        for k in rows:
            rows[k].append(getattr(state.output, k))
    out = {k: np.array(v) for k, v in rows.items()}
    out["clamp_counts"] = state.clamp_counts.copy()
    out["frames_rejected"] = np.array(state.frames_rejected)
    return out

