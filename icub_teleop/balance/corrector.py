"""ZmpCorrector: the LeafSystem that keeps the retargeted CoM balanced
(paper §IV-D, eq. 12-13), and ZmpCorrectorConfig, its configuration.

Ticks with a periodic discrete update at config.period_s (default 4 ms):
each tick runs :meth:`.correction.ZmpCorrection.tick` once, which solves
the eq. (13) QP of :mod:`.zmp_qp` at most once; the outputs only read the
discrete state (no direct feedthrough, no solve per Eval).

Reference source (config.reference_source), i.e. where the velocity and
the CoM of eq. (13) come from:

* ``reference`` (default): the corrector's own integrated reference (its
  previous output). Then a balanced desired motion passes through unchanged
  (output = input, exactly), the corrected trajectory is itself a LIPM
  trajectory whose every ZMP is in the polygon, nothing measured (noisy CoM
  velocity, PD tracking lag) is fed back through a one-step unstable model,
  and the reference cannot drift away from the desired CoM because of the
  robot's tracking error. The measured CoM height still sets h every tick,
  as in the paper.
* ``measured_velocity``: eq. (13) as the paper writes it, the robot's
  measured CoM velocity as v^{t−1} (and h), the reference's own position
  as p_CoM. The QP's unconstrained minimiser still gives v⁺ = v_des, but
  the ZMP it needs to take the measured velocity to the desired one in one
  tick lies (v_des − v)/k from the CoM (1/k = h/(g T) ≈ 12 m per m/s): a
  robot a few mm/s off its reference saturates the QP, and then the
  reference's velocity is re-based on the robot's, which the controller
  feeds forward and the robot follows: a loop of gain one around a robot
  that lags its references. With the PD-driven simulated iCub and the
  open-loop controller it diverges (the robot falls on the real takes:
  benchmarks/eval_balance.py).
* ``measured``: the robot's measured CoM position and velocity. It corrects
  against what the robot actually does, at the price of the properties above
  (the output is then measured + T v, never the input itself). With the
  PD-driven simulated iCub it does not hold the ZMP: each tick re-bases the
  reference on the lagging robot, one tick ahead of it, so a settling
  transient is never braked; the constraint binds on every tick and the
  CoP reaches the sole's edge.

What the measured state is good for here is the robot's quasi-static sag
on one leg, not the LIPM's state: the single-support CoM feedback of
:mod:`.correction` (`com_feedback_gain_per_s`) moves the robot's measured
CoM onto the reference slowly, without re-basing the reference.

Before the first tick an initialization event puts the reference at rest on
the desired CoM (or the measured one if the desired is not finite yet:
ZmpCorrection.initialize). Non-finite inputs, an unusable polygon or a
failed solve hold the last safe reference and increment the fallback
counter.
"""

import math
from dataclasses import dataclass, field
from typing import Union

import numpy as np
from pydrake.common.value import Value
from pydrake.systems.framework import (
    BasicVector,
    Context,
    DiscreteValues,
    EventStatus,
    LeafSystem,
)

from ..errors import BalanceConfigError
from ..geometry.polygon import SupportPolygon
from .correction import (
    CorrectorState,
    ReferenceSource,
    RegularisationTarget,
    ZmpCorrection,
)
from .zmp_qp import SOLVERS

__all__ = ["ZmpCorrector", "ZmpCorrectorConfig"]


@dataclass
class ZmpCorrectorConfig:
    """Configuration of the ZMP corrector (yaml_load_typed-able; the
    scenario's `zmp:`). The formulation is :mod:`.correction`'s.

    R_weights: diag of R on (v_des − v⁺) [s²/m²], (x, y).
    regularisation_weights: diag of W on (p − p_reg) [1/m²], (x, y); the
      original's 1:2 ratio, small against k² R ≈ 6e-3 (T = 4 ms, h = 0.5 m).
    regularisation_target: "desired_zmp" | "polygon_centre".
    reference_source: "reference" | "measured_velocity" | "measured"
      (module docstring).
    margin_m: safety margin the support polygon is shrunk by [m] (the ZMP
      polygon), fore-aft. The real CoP runs past the LIPM ZMP of the
      reference (pelvis and trunk angular momentum, vertical CoM
      acceleration, PD lag), so the margins are what keeps the measured ZMP
      inside the feet in closed loop; the defaults do so in the paper's
      scenarios (tests/test_teleop_scenarios.py).
    margin_y_m: a different margin across (world y) than along (x) [m]:
      the polygon minus the box [±margin_m] x [±margin_y_m] (Minkowski
      difference); < 0 uses margin_m (a disc: every edge in by it).
      Sideways the whole-body motion (pelvis and trunk roll) drives the real
      ZMP further past the LIPM's than fore-aft, and iCub's soles are only
      6 cm wide.
    single_support_margin_m, single_support_margin_y_m: the margins
      (fore-aft, sideways [m]) used instead when the `margin_mode` input of
      the ZmpCorrector says single support (:mod:`.support_phase`: the
      stance sole and the weight transfers onto it). A 5.4 cm wide sole
      shrunk by the double-support sideways margin has no area; single
      support is only entered once the CoM is over the stance foot and moves
      slowly, so a smaller sideways margin holds there.
    capture_constraint: also keep the discrete capture point inside the ZMP
      polygon shrunk by a further capture_margin_m [m] (> 0 so that a CoM
      brought to rest by the constraint can start back inwards).
    capture_reset_m: a capture point further than this [m] outside the
      capture polygon at the start of a tick gets its velocity reset onto it
      (counted) instead of the reference diverging.
    position_gain_per_s: feedback of (desired − reference) CoM into v_des
      [1/s]; 0 gives the paper's pure velocity tracking.
    period_s: controller period T [s]; gravity_mps2: g [m/s²].
    min_com_height_m: a measured CoM height below this is invalid input.
    solver: the first QP solver tried, a name in zmp_qp.SOLVERS ("daqp",
      with Clarabel as its fallback, or "clarabel" alone); solver_options:
      that solver's settings.
    max_polygon_edges: rows reserved in the program for the polygon.
    com_feedback_gain_per_s, com_feedback_max_m, com_feedback_release_s: the
      measured CoM feedback of single support (:mod:`.correction`): the
      integral gain [1/s] of the offset added to the command, its bound per
      axis [m], and its decay time constant in double support [s]; a gain
      of 0 turns it off. com_feedback_planned: the offset goes into the
      QP's desired CoM (the reference carries it, its ZMP inside the
      polygon) instead of onto the command after the QP.
    angular_momentum_offset: constrain the LIPM ZMP plus the angular
      momentum's ZMP shift δ = (−L̇_y, L̇_x)/(m g) (the monitor's
      `zmp_angular_offset`, the `zmp_offset` input) to the polygon, i.e.
      the ZMP polygon and the capture polygon moved by −δ (:mod:`.correction`);
      |δ| is clipped to angular_offset_max_m [m] per axis.
    """

    enabled: bool = True
    margin_m: float = 0.04
    margin_y_m: float = 0.055  # lateral (world y) margin [m]; < 0: margin_m
    single_support_margin_m: float = 0.03  # fore-aft margin in single support [m]
    single_support_margin_y_m: float = 0.012  # sideways margin in single support [m]
    R_weights: list[float] = field(default_factory=lambda: [1.0, 1.0])
    regularisation_weights: list[float] = field(default_factory=lambda: [1e-4, 2e-4])
    regularisation_target: str = RegularisationTarget.DESIRED_ZMP.value
    reference_source: str = ReferenceSource.REFERENCE.value
    capture_constraint: bool = True
    capture_margin_m: float = 0.005
    capture_reset_m: float = 0.002
    position_gain_per_s: float = 2.0
    period_s: float = 0.004
    gravity_mps2: float = 9.81
    min_com_height_m: float = 0.1
    solver: str = "daqp"
    solver_options: dict[str, Union[int, float, str]] = field(default_factory=dict)
    max_polygon_edges: int = 16
    com_feedback_gain_per_s: float = 0.0
    com_feedback_max_m: float = 0.01
    com_feedback_release_s: float = 1.0
    com_feedback_planned: bool = False
    angular_momentum_offset: bool = False
    angular_offset_max_m: float = 0.03

    def validate(self) -> None:
        """Raises BalanceConfigError naming the first bad field."""
        def bad(name: str, why: str) -> BalanceConfigError:
            return BalanceConfigError(f"ZmpCorrectorConfig.{name}: {why}")
        for name in ("R_weights", "regularisation_weights"):
            w = np.asarray(getattr(self, name), dtype=float)
            if w.shape != (2,) or not np.all(np.isfinite(w)) or np.any(w < 0):
                raise bad(name, f"need 2 finite weights >= 0, got {getattr(self, name)}")
        R = np.asarray(self.R_weights, float)
        W = np.asarray(self.regularisation_weights, float)
        if np.any(R + W <= 0):
            raise bad("R_weights", "R + W must be positive on both axes (strictly convex QP)")
        try:
            ReferenceSource(self.reference_source)
        except ValueError:
            raise bad("reference_source", f"{self.reference_source!r} not in "
                      f"{[e.value for e in ReferenceSource]}") from None
        try:
            RegularisationTarget(self.regularisation_target)
        except ValueError:
            raise bad("regularisation_target", f"{self.regularisation_target!r} not in "
                      f"{[e.value for e in RegularisationTarget]}") from None
        for name in ("period_s", "gravity_mps2", "min_com_height_m"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v > 0):
                raise bad(name, f"must be finite and > 0, got {v}")
        if not math.isfinite(self.margin_y_m):
            raise bad("margin_y_m", f"must be finite, got {self.margin_y_m}")
        for name in ("margin_m", "capture_margin_m", "capture_reset_m",
                     "single_support_margin_m", "single_support_margin_y_m"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v >= 0):
                raise bad(name, f"must be finite and >= 0, got {v}")
        if not (math.isfinite(self.position_gain_per_s) and self.position_gain_per_s >= 0):
            raise bad("position_gain_per_s", f"must be finite and >= 0, got {self.position_gain_per_s}")
        if self.solver not in SOLVERS:
            raise bad("solver", f"{self.solver!r} not in {list(SOLVERS)}")
        for name in ("com_feedback_gain_per_s", "com_feedback_max_m", "angular_offset_max_m"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v >= 0):
                raise bad(name, f"must be finite and >= 0, got {v}")
        if not (math.isfinite(self.com_feedback_release_s) and self.com_feedback_release_s > 0):
            raise bad("com_feedback_release_s", f"must be finite and > 0, got "
                      f"{self.com_feedback_release_s}")
        if int(self.max_polygon_edges) < 3:
            raise bad("max_polygon_edges", f"must be >= 3, got {self.max_polygon_edges}")

    @property
    def reference_source_enum(self) -> ReferenceSource:
        return ReferenceSource(self.reference_source)

    @property
    def regularisation_target_enum(self) -> RegularisationTarget:
        return RegularisationTarget(self.regularisation_target)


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
      zmp_offset (2, optional) [m]: the angular momentum's ZMP
        shift (BalanceMonitor's `zmp_angular_offset`), used with
        config.angular_momentum_offset; unconnected: none.
    Outputs:
      p_WCoM_corrected (2) [m], v_WCoM_corrected (2) [m/s]: the corrected
        reference,
      p_WCoM_command (2) [m], v_WCoM_command (2) [m/s]: what the controller
        tracks, the reference plus the measured CoM feedback's offset
        (single support, :mod:`.correction`),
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
        self._zmp_offset = self.DeclareVectorInputPort("zmp_offset", 2)
        self._xd = self.DeclareDiscreteState(CorrectorState().to_vector())
        self.DeclareInitializationDiscreteUpdateEvent(self._initialize)
        self.DeclarePeriodicDiscreteUpdateEvent(self.config.period_s, 0.0, self._tick)
        state_only = {self.discrete_state_ticket(self._xd)}
        for name, sl in (("p_WCoM_corrected", slice(0, 2)),
                         ("v_WCoM_corrected", slice(2, 4)),
                         ("p_WZmp", slice(6, 8))):
            self.DeclareVectorOutputPort(
                name, sl.stop - sl.start, self._copier(sl), prerequisites_of_calc=state_only)
        for name, a, b in (("p_WCoM_command", 0, 17), ("v_WCoM_command", 2, 19)):
            # ZmpCorrection.command: the reference, plus the offset unless planned with
            calc = (self._copier(slice(a, a + 2)) if self.config.com_feedback_planned
                    else self._adder(a, b))
            self.DeclareVectorOutputPort(name, 2, calc, prerequisites_of_calc=state_only)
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

    def _adder(self, a: int, b: int):
        def calc(context: Context, out: BasicVector) -> None:
            x = context.get_discrete_state(self._xd).get_value()
            out.SetFromVector(x[a:a + 2] + x[b:b + 2])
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
        s = self._core.initialize(self.get_state(context), self._desired.Eval(context),
                                  self._measured.Eval(context))
        discrete_state.get_mutable_vector(self._xd).SetFromVector(s.to_vector())
        return EventStatus.Succeeded()

    def _tick(self, context: Context, discrete_state: DiscreteValues) -> EventStatus:
        d, m, poly = self._read(context)
        single = (self._margin_mode.HasValue(context)
                  and float(self._margin_mode.Eval(context)[0]) > 0.5)
        offset = (self._zmp_offset.Eval(context) if self.config.angular_momentum_offset
                  and self._zmp_offset.HasValue(context) else None)
        s = self._core.tick(self.get_state(context), d, m, poly, single_support=single,
                            zmp_offset=offset)
        discrete_state.get_mutable_vector(self._xd).SetFromVector(s.to_vector())
        return EventStatus.Succeeded()
