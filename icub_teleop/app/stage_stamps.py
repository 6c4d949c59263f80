"""StageStamps: when each stage of the pipeline handled the operator's
sample, on the wall clock, so that the run log shows where latency comes
from (the `stage_stamps` signal).

Added to the teleoperation diagram after every other system, it ticks with
them and reads the wall clock (time.monotonic() [s], one clock for every
process of the machine) right after each stage's update pass:
- latched: after the pass in which the MvnSource latches (its period and
  offset: live mode latches `latch_lead_s` before the mapper's tick);
- mapped: after the pass in which the RetargetingMapper maps (its period);
- commanded: after the pass in which the DifferentialIkController computes
  its command (its period; the command's first use of the sample).
Drake calls the systems' handlers of one pass in the order they were added
to the diagram, this one last: each stamp is taken after the stage's own
handler (and any other handler of that pass), within the pass's duration.
received = latched - the sample's age when it was latched (the source's
status), which is its arrival time in live mode (kernel receive stamp);
a replay has no arrival (NaN).

Output `stamps` (7), its discrete state, updated at the controller's ticks:
  [sample_index, age_at_latch_s, received_s, latched_s, mapped_s,
   commanded_s, received_to_commanded_ms]
(a logger sampling it at time t, as every logger, sees the tick before t:
Drake publishes before the updates due at the same time).
"""

import math
import time
from typing import Callable

import numpy as np
from pydrake.common.value import AbstractValue
from pydrake.systems.framework import LeafSystem

__all__ = ["STAMP_NAMES", "STAMP_UNITS", "StageStamps"]

STAMP_NAMES = ("sample_index", "age_at_latch_s", "received_s", "latched_s", "mapped_s",
               "commanded_s", "received_to_commanded_ms")
STAMP_UNITS = ("", "s", "s", "s", "s", "s", "ms")


class StageStamps(LeafSystem):
    """Input `source_status` (3: MvnSource status [age_s, fresh, index]);
    output `stamps` (see the module docstring). live: whether the age is a
    wall-clock age (received is NaN otherwise)."""

    def __init__(self, *, source_period_s: float, source_offset_s: float,
                 mapper_period_s: float, controller_period_s: float, live: bool,
                 clock: Callable[[], float] = time.monotonic):
        super().__init__()
        self.set_name("stage_stamps")
        self._clock = clock
        self._live = live
        self._status = self.DeclareVectorInputPort("source_status", 3)
        # [latched_s, mapped_s] of the latest passes
        self._walls = self.DeclareAbstractState(AbstractValue.Make((math.nan, math.nan)))
        self._stamps = self.DeclareDiscreteState(np.full(len(STAMP_NAMES), np.nan))
        self.DeclareStateOutputPort("stamps", self._stamps)
        self.DeclarePeriodicUnrestrictedUpdateEvent(source_period_s, source_offset_s,
                                                    self._on_latch)
        self.DeclarePeriodicUnrestrictedUpdateEvent(mapper_period_s, 0.0, self._on_map)
        self.DeclarePeriodicDiscreteUpdateEvent(controller_period_s, 0.0, self._on_command)

    def _on_latch(self, context, state) -> None:
        walls = state.get_mutable_abstract_state(self._walls)
        walls.set_value((self._clock(), walls.get_value()[1]))

    def _on_map(self, context, state) -> None:
        walls = state.get_mutable_abstract_state(self._walls)
        walls.set_value((walls.get_value()[0], self._clock()))

    def _on_command(self, context, discrete_state) -> None:
        now = self._clock()
        age, _, index = self._status.Eval(context)
        latched, mapped = context.get_abstract_state(self._walls).get_value()
        received = latched - age if self._live and math.isfinite(age) else math.nan
        latency = (now - received) * 1e3 if math.isfinite(received) else math.nan
        discrete_state.get_mutable_vector(self._stamps).SetFromVector(
            [index, age, received, latched, mapped, now, latency])
