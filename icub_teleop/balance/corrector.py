"""ZmpCorrector: the LeafSystem that keeps the retargeted CoM balanced.

Ticks with a periodic discrete update at config.period_s (default 4 ms):
each tick solves the eq. (13) QP of :mod:`icub_teleop.balance.zmp` exactly once, in
the update; the outputs only read the discrete state (no direct
feedthrough, no solve per Eval).

Reference source (config.reference_source), i.e. where ṗ_prev and p_CoM of
eq. (13) come from:

* ``reference`` (default): the corrector's own integrated reference (its
  previous output). Then a balanced desired motion passes through unchanged
  (output = input, exactly), the corrected trajectory is itself a LIPM
  trajectory whose every ZMP is in the polygon, nothing measured (noisy CoM
  velocity, PD tracking lag) is fed back through a one-step unstable model,
  and the reference cannot drift away from the desired CoM because of the
  robot's tracking error. The measured CoM height still sets h every tick,
  as in the paper.
* ``measured``: the robot's measured CoM position and velocity, as in the
  paper ("the last CoM velocity ... measured from the robot"). It corrects
  against what the robot actually does, at the price of the properties above
  (the output is then measured + T ṗ, never the input itself). With the
  PD-driven simulated iCub it is unstable: in the closed-loop fall_back run a
  5 mm/s settling transient at the start was never braked (each tick re-bases
  the reference on the lagging robot, one tick ahead of it) and the robot
  walked its CoM off its feet within 1.2 s.

Before the first tick an initialization event puts the reference at rest on
the desired CoM (or the measured one if the desired is not finite yet).
Non-finite inputs, an unusable polygon or a failed solve hold the last safe
reference and increment the fallback counter.
"""

from __future__ import annotations

import numpy as np
from pydrake.common.value import Value
from pydrake.systems.framework import (
    BasicVector,
    Context,
    DiscreteValues,
    EventStatus,
    LeafSystem,
)

from ..geometry.polygon import SupportPolygon
from .zmp import CorrectorState, ZmpCorrection, ZmpCorrectorConfig

__all__ = ["ZmpCorrector"]


class ZmpCorrector(LeafSystem):
    """LIPM/ZMP correction of the desired CoM (paper §IV-D).

    Inputs:
      p_WCoM_desired (2): desired CoM xy [m] (retargeting mapper).
      com_state_measured (6): robot p_WCoM (3) [m], v_WCoM (3) [m/s]; its z
        is the LIPM height h.
      support_polygon (abstract SupportPolygon): feet in contact, unshrunk;
        when unconnected, default_polygon is used.
      margin_mode (1, optional): 0 (or unconnected) shrinks the polygon by the
        double-support margins, 1 by the single-support ones (config).
    Outputs:
      p_WCoM_corrected (2) [m], v_WCoM_corrected (2) [m/s],
      p_WZmp (2) [m]: the ZMP of the tick (the desired motion's LIPM ZMP in
        pass-through),
      status (4): [constraint_active, solve_ok, fallback_count, solve_time_ms],
      diagnostics (4): [zmp_polygon_active, capture_point_active,
        capture_reset_count, tick_count].
    """

    def __init__(self, config: ZmpCorrectorConfig | None = None,
                 default_polygon: SupportPolygon | None = None) -> None:
        super().__init__()
        self.config = config if config is not None else ZmpCorrectorConfig()
        self._core = ZmpCorrection(self.config)
        self._default_polygon = default_polygon
        self._desired = self.DeclareVectorInputPort("p_WCoM_desired", 2)
        self._measured = self.DeclareVectorInputPort("com_state_measured", 6)
        self._polygon = self.DeclareAbstractInputPort(
            "support_polygon", Value[object](default_polygon))
        self._margin_mode = self.DeclareVectorInputPort("margin_mode", 1)
        self._xd = self.DeclareDiscreteState(CorrectorState().to_vector())
        self.DeclareInitializationDiscreteUpdateEvent(self._initialize)
        self.DeclarePeriodicDiscreteUpdateEvent(self.config.period_s, 0.0, self._tick)
        state_only = {self.discrete_state_ticket(self._xd)}
        for name, sl in (("p_WCoM_corrected", slice(0, 2)),
                         ("v_WCoM_corrected", slice(2, 4)),
                         ("p_WZmp", slice(6, 8))):
            self.DeclareVectorOutputPort(
                name, sl.stop - sl.start, self._copier(sl), prerequisites_of_calc=state_only)
        self.DeclareVectorOutputPort("status", 4, self._calc_status,
                                     prerequisites_of_calc=state_only)
        self.DeclareVectorOutputPort("diagnostics", 4, self._calc_diagnostics,
                                     prerequisites_of_calc=state_only)

    # -- ports / introspection -------------------------------------------
    @property
    def num_solves(self) -> int:
        """QP solves so far (all contexts of this system)."""
        return self._core.qp.num_solves

    def get_state(self, context: Context) -> CorrectorState:
        """The corrector state in a context of this system."""
        return CorrectorState.from_vector(context.get_discrete_state(self._xd).get_value())

    def _copier(self, sl: slice):
        def calc(context: Context, out: BasicVector) -> None:
            out.SetFromVector(context.get_discrete_state(self._xd).get_value()[sl])
        return calc

    def _calc_status(self, context: Context, out: BasicVector) -> None:
        x = context.get_discrete_state(self._xd).get_value()
        out.SetFromVector(x[[9, 10, 11, 12]])

    def _calc_diagnostics(self, context: Context, out: BasicVector) -> None:
        x = context.get_discrete_state(self._xd).get_value()
        out.SetFromVector(x[[13, 14, 16, 15]])

    # -- events -----------------------------------------------------------
    def _read(self, context: Context) -> tuple[np.ndarray, np.ndarray, SupportPolygon | None]:
        d = self._desired.Eval(context)
        m = self._measured.Eval(context)
        poly = self._polygon.Eval(context) if self._polygon.HasValue(context) else None
        if poly is None:
            poly = self._default_polygon
        if poly is not None and not isinstance(poly, SupportPolygon):
            raise TypeError(f"ZmpCorrector.support_polygon must carry a SupportPolygon, "
                            f"got {type(poly).__name__}")
        return np.asarray(d, float), np.asarray(m, float), poly

    def _initialize(self, context: Context, discrete_state: DiscreteValues) -> EventStatus:
        d = np.asarray(self._desired.Eval(context), float)
        m = np.asarray(self._measured.Eval(context), float)
        s = self.get_state(context)
        if np.all(np.isfinite(d)):
            s = self._core.initial_state(d)
        elif np.all(np.isfinite(m[:2])):
            s = self._core.initial_state(m[:2])
        discrete_state.get_mutable_vector(self._xd).SetFromVector(s.to_vector())
        return EventStatus.Succeeded()

    def _tick(self, context: Context, discrete_state: DiscreteValues) -> EventStatus:
        d, m, poly = self._read(context)
        single = (self._margin_mode.HasValue(context)
                  and float(self._margin_mode.Eval(context)[0]) > 0.5)
        s = self._core.tick(self.get_state(context), d, m, poly, single_support=single)
        discrete_state.get_mutable_vector(self._xd).SetFromVector(s.to_vector())
        return EventStatus.Succeeded()
