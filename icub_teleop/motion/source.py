"""MvnSource: the operator's motion as a Drake system (replay or live).

Output ports
- `human_frame` (abstract, HumanFrame): the latched sample. In live mode it
  is None until the first sample arrives (unless an `initial_frame` is given)
  and holds the last sample while the stream is stale.
- `human_frames` (abstract, tuple of HumanFrame): every sample delivered
  since the previous latch, oldest first (often one, none when nothing new
  came, several when the stream runs faster than the latch or arrives in a
  burst), so that a consumer checks each sample against the one before it
  and skips none. The mapper reads this port.
- `status` (vector, 3): [sample_age_s, fresh (1/0), sample_index].
  sample_age_s [s] is the age of the latched sample when it was latched
  (+inf before any sample); fresh is 1 when that age is at most
  `timeout_s`; sample_index is the motion index (replay) or the stream's
  sample counter (live), -1 before any sample.

The sample is latched into abstract state (a `LatchedSample`) by a periodic
unrestricted update every `period_s` (and at initialisation), so both
outputs are consistent within a tick and nothing is recomputed per Eval.
The replay latch is the plain class `ReplayLatch` (previous LatchedSample
and time in, the next one out), which the kinematic fast path
(app/kinematic.py) calls too. Live mode latches
`latch_lead_s` before each multiple of the period: a consumer ticking on the
multiples (the mapper) then maps a sample in the same tick, not one later.

Modes
- replay: simulation time t plays the motion from its first sample, with a
  zero-order hold: frame_at(t_0 + t). The age is t_0 + t minus the sample's
  time stamp, so the source goes stale `timeout_s` after the recording ends.
  The motion may be a `motion.faults.FaultyMotion` (`--fault`): its lost and
  dropped samples are never delivered (the source holds and goes stale), the
  others come out with their injected data faults.
- live: wraps an MvnReceiver and latches its latest sample. The age is
  wall-clock based (time.monotonic() - arrival time), so the simulator MUST
  be paced at real time (`Simulator.set_target_realtime_rate(1)`) in live
  mode; otherwise the age says nothing about simulated time.
"""

import math
import time
from dataclasses import dataclass
from typing import NamedTuple, Optional

import numpy as np
from pydrake.common.value import AbstractValue
from pydrake.systems.framework import BasicVector, Context, LeafSystem, State

from ..errors import ConfigError
from .model import HumanFrame, HumanMotion
from .protocol import DEFAULT_PORT
from .udp import DRAIN_MODES, MvnReceiver

__all__ = ["MODES", "STATUS_FRESH", "STATUS_SAMPLE_AGE", "STATUS_SAMPLE_INDEX", "STATUS_SIZE",
           "LatchedSample", "MvnSource", "MvnSourceConfig", "ReplayLatch"]

STATUS_SAMPLE_AGE = 0
STATUS_FRESH = 1
STATUS_SAMPLE_INDEX = 2
STATUS_SIZE = 3

MODES = ("replay", "live")


@dataclass
class MvnSourceConfig:
    """MvnSource settings (yaml_load_typed; this module keeps real, not
    postponed, annotations because Drake's YAML reads the field types).

    mode: "replay" (a loaded motion) or "live" (UDP stream).
    timeout_s: a sample older than this [s] is stale.
    period_s: latch period [s].
    host, port: UDP address to listen on (live); port 0 = ephemeral.
    character_id: the suit to accept (live); None = the first one seen.
    latch_lead_s: live mode latches this long [s] before each multiple of
      period_s, so that the mapper ticking on those multiples reads a sample
      at most this old instead of up to a period old (the latch at the tick
      itself is only seen by the mapper's next tick: +1 period of latency);
      0: on the multiples. Replay always latches on them.
    receiver_drain: how the receiver this source makes (live) drains its
      socket: "reader" (at each latch, in the simulation's thread; default:
      no thread woken per datagram taking the GIL from the simulation) or
      "thread" (a receiver thread decodes each datagram as it comes); see
      icub_teleop.motion.udp.
    """

    mode: str = "replay"
    timeout_s: float = 0.1
    period_s: float = 0.004
    host: str = "127.0.0.1"
    port: int = DEFAULT_PORT
    character_id: Optional[int] = None
    latch_lead_s: float = 0.0005
    receiver_drain: str = "reader"

    def validate(self) -> None:
        """Raise ConfigError naming the first bad field."""
        if self.mode not in MODES:
            raise ConfigError(f"MvnSourceConfig.mode must be one of {MODES}, got {self.mode!r}")
        if not (self.timeout_s > 0 and math.isfinite(self.timeout_s)):
            raise ConfigError(f"MvnSourceConfig.timeout_s must be > 0, got {self.timeout_s}")
        if not (self.period_s > 0 and math.isfinite(self.period_s)):
            raise ConfigError(f"MvnSourceConfig.period_s must be > 0, got {self.period_s}")
        if not (0.0 <= self.latch_lead_s < self.period_s):
            raise ConfigError(f"MvnSourceConfig.latch_lead_s must be in [0, period_s), got "
                              f"{self.latch_lead_s}")
        if self.receiver_drain not in DRAIN_MODES:
            raise ConfigError(f"MvnSourceConfig.receiver_drain must be one of {DRAIN_MODES}, "
                              f"got {self.receiver_drain!r}")


class LatchedSample(NamedTuple):
    """What a latch holds (immutable: a named tuple, made once per latch).

    frame: the latched sample (None before any, live). age_s: its age when
    latched [s] (+inf before any sample). index: its motion index (replay)
    or the stream's sample counter (live), -1 before any. fresh: age_s <=
    the source's timeout_s. frames: the samples new at this latch, oldest
    first. cursor: replay, the last motion index delivered; live, the
    receiver's sequence number.
    """

    frame: Optional[HumanFrame]
    age_s: float
    index: int
    fresh: bool
    frames: tuple = ()
    cursor: int = -1

    def __deepcopy__(self, memo) -> "LatchedSample":
        # immutable: Drake's per-update copy of the abstract state may share it
        return self


class ReplayLatch:
    """The replay latch: a zero-order hold on simulation time.

    `latch(t, previous)` at simulation time t [s] latches the motion's
    sample at t_0 + t (t_0 its first time stamp), aged t_0 + t minus its
    time stamp (so the source goes stale timeout_s [s] after the recording
    ends), with the samples new since `previous` (the indices after its
    cursor up to the latched one; those a `motion.faults.FaultyMotion` lost
    or dropped are never delivered). The same index again delivers nothing
    new and keeps the frame. `initial(frame)` is the state before the first
    latch.
    """

    def __init__(self, motion: HumanMotion, timeout_s: float) -> None:
        self.motion = motion
        self.timeout_s = timeout_s
        self._t0 = float(motion.t[0])
        self._delivered = getattr(motion, "delivered", None)  # a FaultyMotion's

    def initial(self, frame: Optional[HumanFrame] = None) -> LatchedSample:
        """Before any latch: `frame` (default: the motion's first sample),
        never fresh, nothing delivered."""
        return LatchedSample(self.motion.frame(0) if frame is None else frame, math.inf, -1,
                             False)

    def latch(self, t: float, previous: LatchedSample) -> LatchedSample:
        """The latch at simulation time t [s] after `previous`."""
        m = self.motion
        timeout = self.timeout_s
        tm = self._t0 + t
        i = m.index_at(tm)
        age = max(0.0, tm - float(m.t[i]))
        if i == previous.index and previous.frame is not None:
            return LatchedSample(previous.frame, age, i, age <= timeout, (), previous.cursor)
        delivered = self._delivered
        new = [k for k in range(previous.cursor + 1, i + 1)
               if delivered is None or delivered[k]]
        frames = tuple(m.frame(k) for k in new)
        frame = frames[-1] if new and new[-1] == i else m.frame(i)
        return LatchedSample(frame, age, i, age <= timeout, frames, max(i, previous.cursor))


class MvnSource(LeafSystem):
    """Human motion source (see the module docstring).

    config: MvnSourceConfig.
    motion: the recording to replay (replay mode).
    receiver: an MvnReceiver to read (live mode); without one, the source
      makes one from config.host/port/character_id, starts it, and owns it
      (`close()` stops it).
    initial_frame: output before the first sample (default: the first
      sample of the motion in replay, None in live).
    """

    def __init__(self, config: MvnSourceConfig, motion: Optional[HumanMotion] = None,
                 receiver=None, initial_frame: Optional[HumanFrame] = None):
        LeafSystem.__init__(self)
        config.validate()
        self.config = config
        self._motion = motion
        self._receiver = receiver
        self._owns_receiver = False
        self._replay: Optional[ReplayLatch] = None
        if config.mode == "replay":
            if motion is None:
                raise ValueError("MvnSource in replay mode needs a motion")
            self._replay = ReplayLatch(motion, config.timeout_s)
            if initial_frame is None:
                initial_frame = motion.frame(0)
        else:
            if receiver is None:
                self._receiver = MvnReceiver(config.host, config.port, config.character_id,
                                             drain=config.receiver_drain)
                self._owns_receiver = True
                self._receiver.start()
        self._initial = LatchedSample(initial_frame, math.inf, -1, False,
                                      cursor=-1 if config.mode == "replay" else 0)
        self._state_index = self.DeclareAbstractState(AbstractValue.Make(self._initial))
        ticket = {self.abstract_state_ticket(self._state_index)}
        self.DeclareAbstractOutputPort(
            "human_frame", lambda: AbstractValue.Make(initial_frame),
            self._calc_frame, prerequisites_of_calc=ticket)
        self.DeclareAbstractOutputPort(
            "human_frames", lambda: AbstractValue.Make(()),
            self._calc_frames, prerequisites_of_calc=ticket)
        self.DeclareVectorOutputPort("status", STATUS_SIZE, self._calc_status,
                                     prerequisites_of_calc=ticket)
        self.DeclareInitializationUnrestrictedUpdateEvent(self._latch)
        lead = config.latch_lead_s if config.mode == "live" else 0.0
        self.DeclarePeriodicUnrestrictedUpdateEvent(
            config.period_s, config.period_s - lead if lead > 0 else 0.0, self._latch)

    @property
    def receiver(self):
        """The MvnReceiver in live mode (None in replay)."""
        return self._receiver

    def close(self) -> None:
        """Stop the receiver if this source made it."""
        if self._owns_receiver and self._receiver is not None:
            self._receiver.stop()

    # -- the latch
    def _sample(self, t: float, previous: LatchedSample) -> LatchedSample:
        if self._replay is not None:
            return self._replay.latch(t, previous)
        new, cursor = self._receiver.samples_after(previous.cursor)
        sample = self._receiver.latest()
        if sample is None:
            return self._initial
        age = time.monotonic() - sample.arrival_time
        return LatchedSample(sample.frame, age, sample.sample_counter,
                             age <= self.config.timeout_s, tuple(s.frame for s in new), cursor)

    def _latch(self, context: Context, state: State) -> None:
        state.get_mutable_abstract_state(self._state_index).set_value(
            self._sample(context.get_time(), self._latched(context)))

    def _latched(self, context: Context) -> LatchedSample:
        return context.get_abstract_state(self._state_index).get_value()

    def _calc_frame(self, context: Context, output: AbstractValue) -> None:
        output.set_value(self._latched(context).frame)

    def _calc_frames(self, context: Context, output: AbstractValue) -> None:
        output.set_value(self._latched(context).frames)

    def _calc_status(self, context: Context, output: BasicVector) -> None:
        s = self._latched(context)
        output.SetFromVector(np.array([s.age_s, 1.0 if s.fresh else 0.0, float(s.index)]))
