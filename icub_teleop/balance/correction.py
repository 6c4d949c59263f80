"""One tick of the ZMP corrector (paper §IV-D, eq. 13), pure in its state.

`ZmpCorrection.tick(state, p_WCoM_desired, com_state_measured, polygon)`
returns the next `CorrectorState`; its p_WCoM / v_WCoM are the corrected
CoM reference (world xy [m], [m/s]). The ZmpCorrector system
(:mod:`.corrector`) and the kinematic fast path (app/kinematic.py) both run
this tick; the config is a :class:`.corrector.ZmpCorrectorConfig`.

The QP of one tick (decision variable the ZMP p ∈ R², :mod:`.zmp_qp`),
with c, v the CoM reference's position and velocity before the tick, k the
LIPM gain and v⁺(p) = v + k (c − p) (:mod:`.lipm`):

    min_p  (v_des − v⁺(p))ᵀ R (v_des − v⁺(p)) + (p − p_reg)ᵀ W (p − p_reg)
    s.t.   A p ≤ b                    ZMP polygon: support shrunk by the margins
           A' ξ⁺(p) ≤ b̃'             (optional) capture constraint, below

then c⁺, v⁺ by :func:`.lipm.lipm_step`. h is the measured CoM height every
tick (DESIGN.md §5, as the paper).

Formulation choices (the config's switches):

* Regularisation target. The original pulled the ZMP to the polygon centre
  (weights 1 and 2 for x and y, DESIGN.md §5). That biases the output even
  when the desired motion is balanced. We pull instead towards the LIPM ZMP
  of the desired motion, p_unc = c − (v_des − v)/k, which is also the
  unconstrained minimiser of the velocity term: then the cost is
  (p − p_unc)ᵀ (k² R + W) (p − p_unc), so when p_unc is feasible p* = p_unc
  exactly and output = input; when it is not, W (1:2 for x:y, small against
  k² R) only shapes the metric of the projection and keeps the Hessian
  positive definite. ``regularisation_target: polygon_centre`` restores
  the original behaviour. The cost is divided by k² (same minimiser,
  Hessian O(1)).
* Capture constraint (default on). Eq. (13) alone is greedy: a CoM moving
  towards an edge is not braked in time, crosses it with the ZMP saturated,
  and then the LIPM diverges (the reference runs away although every ZMP
  was inside; tests/test_zmp.py shows it on fall_back). We also keep the
  discrete capture point ξ = c + β v inside the capture polygon P' (the ZMP
  polygon shrunk by a further capture_margin_m): ξ⁺ = λ ξ − (λ − 1) p
  (:func:`.lipm.dcm_coefficients`), so p = ξ keeps ξ still: once ξ ∈ P'
  both constraints stay feasible (for a fixed h). The extra margin matters:
  a CoM brought to rest with ξ on the edge of the ZMP polygon itself could
  never move back (that needs the ZMP beyond it). A desired motion passes
  unchanged when its ZMP stays in the ZMP polygon and its capture point in
  P' (for a motion that ends at rest, ξ_n is a convex combination of
  ξ_{n+1} and p_{n+1}, so ZMPs in P' imply it). If ξ is already outside P'
  (h changed, polygon changed, measured state) the bound is relaxed
  row-wise to what the ZMP at the projection q of ξ onto the ZMP polygon
  achieves: the QP stays feasible (p = q) and ξ gets no further out while
  it is inside the ZMP polygon (q = ξ). Further out than capture_reset_m
  (the support shrank under the CoM: a foot unloading for a moment in the
  closed loop), a LIPM reference could only diverge for ever, so the
  reference velocity is reset to put ξ back on P' (position continuous; the
  tick's LIPM ZMP is then not the QP's) and the reset is counted.
* Desired velocity. v_des is the finite difference of the desired CoM over
  the tick, plus an optional position feedback ``position_gain_per_s`` ×
  (previous desired − reference CoM): zero while the output tracks the input
  (so output = input still holds), it brings the reference back to the
  desired CoM after a correction (eq. 13 alone only tracks velocity and
  keeps any offset forever).
* Reference source. ``reference`` (default): c, v are the corrector's own
  integrated reference; ``measured_velocity``: v is the robot's measured
  CoM velocity, c the reference's position (eq. 13 as the paper writes it:
  "the last CoM velocity ... measured from the robot"); ``measured``: both
  from the robot (see :mod:`.corrector` for the trade-offs).

* Measured CoM feedback (single support). The controller integrates its
  own model, and the robot on one leg sags under the PD actuators: its CoM
  settles several millimetres from where the model puts it (further out
  over the stance sole), so the CoP of a reference planned on the sole's
  centre line runs towards its edge. With the single-support margins (the
  `single_support` argument) the command sent to the controller is the
  reference plus an offset δ that integrates the measured CoM's error,
  δ̇ = −K (c_measured − c_reference) (`com_feedback_gain_per_s`, |δ| at
  most `com_feedback_max_m` per axis); with the double-support margins δ
  decays to zero with `com_feedback_release_s`. The reference itself (its
  LIPM, the QP) is not changed: the offset only moves the robot's CoM onto
  it, slowly (a quasi-static sag, not the dynamics: K well below the CoM
  task's gain). State p_offset, v_offset; `ZmpCorrection.command(state)`.
  With `com_feedback_planned` the offset goes into the QP instead: the
  desired CoM the tick corrects is d + δ (its velocity with δ̇), so the
  reference carries the offset with its ZMP inside the polygon, the
  command is the reference, and the error integrated is the measured CoM's
  against the reference without the offset (c_measured − (c_reference − δ)).

* Angular momentum (``angular_momentum_offset``). The LIPM leaves out the
  ZMP shift of the centroidal angular momentum's rate, δ = (−L̇_y, L̇_x)/(m g)
  (:mod:`.monitor`): on flat ground the CoP is the multibody ZMP, the
  reference's LIPM ZMP p plus δ when the robot tracks it. With δ (the
  `zmp_offset` argument: the monitor's, of the plant's or the controller
  model's momentum, low-passed) the tick constrains p + δ: the ZMP
  polygon and the capture polygon are moved by −δ. Off by default: the
  evaluation is in docs/results.md ("Faster operators").

The tick holds the last safe reference (never outputs garbage) on
non-finite input, a degenerate polygon or a failed solve, and counts it in
``fallback_count``.
"""

import enum
import logging
import math
import time
from dataclasses import dataclass, field

import numpy as np

from ..errors import DegeneratePolygonError
from ..geometry.polygon import (
    SupportPolygon,
    centroid,
    project,
    shrink,
    signed_distance,
    translate,
)
from .lipm import dcm_coefficients, lipm_gain, lipm_step, lipm_zmp
from .zmp_qp import ZmpQp

_log = logging.getLogger(__name__)

_ZERO2 = np.zeros(2)
_ZERO2.flags.writeable = False

__all__ = ["CorrectorState", "ReferenceSource", "RegularisationTarget", "ZmpCorrection"]


class ReferenceSource(str, enum.Enum):
    """Where v and c of eq. (13) come from each tick."""

    REFERENCE = "reference"  # the corrector's own integrated reference
    MEASURED_VELOCITY = "measured_velocity"  # the robot's velocity, the reference's position
    MEASURED = "measured"  # the robot's measured CoM position and velocity


class RegularisationTarget(str, enum.Enum):
    """What the small ZMP regularisation pulls towards."""

    DESIRED_ZMP = "desired_zmp"  # LIPM ZMP of the desired motion (exact pass)
    POLYGON_CENTRE = "polygon_centre"  # the original implementation's


@dataclass
class CorrectorState:
    """What the corrector carries between ticks (the LeafSystem's discrete
    state). Positions [m], velocities [m/s], world xy."""

    p_WCoM: np.ndarray = field(default_factory=lambda: np.zeros(2))  # corrected
    v_WCoM: np.ndarray = field(default_factory=lambda: np.zeros(2))  # corrected
    p_WCoM_desired_prev: np.ndarray = field(default_factory=lambda: np.zeros(2))
    p_WZmp: np.ndarray = field(default_factory=lambda: np.zeros(2))
    initialized: bool = False
    constraint_active: bool = False
    solve_ok: bool = True
    fallback_count: int = 0
    solve_time_ms: float = 0.0
    zmp_constraint_active: bool = False
    capture_constraint_active: bool = False
    tick_count: int = 0
    capture_reset_count: int = 0
    # the measured CoM feedback's offset (zero: one shared read-only array)
    p_offset: np.ndarray = field(default_factory=lambda: _ZERO2)
    v_offset: np.ndarray = field(default_factory=lambda: _ZERO2)

    SIZE = 21


    def to_vector(self) -> np.ndarray:
        """(SIZE,) the state as the LeafSystem's discrete state (from_vector's layout)."""
        return np.concatenate((
            self.p_WCoM, self.v_WCoM, self.p_WCoM_desired_prev, self.p_WZmp,
            (float(self.initialized), float(self.constraint_active), float(self.solve_ok),
             float(self.fallback_count), float(self.solve_time_ms),
             float(self.zmp_constraint_active), float(self.capture_constraint_active),
             float(self.tick_count), float(self.capture_reset_count)),
            self.p_offset, self.v_offset))

    @classmethod
    def from_vector(cls, x: np.ndarray) -> "CorrectorState":
        x = np.asarray(x, dtype=float)
        return cls(p_WCoM=x[0:2].copy(), v_WCoM=x[2:4].copy(),
                   p_WCoM_desired_prev=x[4:6].copy(), p_WZmp=x[6:8].copy(),
                   initialized=bool(x[8]), constraint_active=bool(x[9]), solve_ok=bool(x[10]),
                   fallback_count=int(x[11]), solve_time_ms=float(x[12]),
                   zmp_constraint_active=bool(x[13]), capture_constraint_active=bool(x[14]),
                   tick_count=int(x[15]), capture_reset_count=int(x[16]),
                   p_offset=x[17:19].copy(), v_offset=x[19:21].copy())


class ZmpCorrection:
    """The corrector's tick on plain arrays (no Drake system).

    config: a ZmpCorrectorConfig (:mod:`.corrector`; validated here).
    ``initialize(state, p_WCoM_desired, com_state_measured)`` is the state
    before the first tick; ``tick(state, p_WCoM_desired,
    com_state_measured, polygon)`` returns the next state (module
    docstring). The QP object (``qp``) and the polygon caches are a
    workspace: the result depends on the arguments only.
    """

    def __init__(self, config) -> None:
        config.validate()
        self.config = config
        self.qp = ZmpQp(config.solver, config.max_polygon_edges, config.solver_options)
        self._R = np.diag(np.asarray(config.R_weights, dtype=float))
        self._W = np.diag(np.asarray(config.regularisation_weights, dtype=float))
        self._source = ReferenceSource(config.reference_source)
        self._target = RegularisationTarget(config.regularisation_target)
        # capture polygons by content (the margin halving, and its warning,
        # once per polygon); the last (polygon, margin, result): the same
        # polygon object tick after tick skips the content key
        self._capture: dict[tuple[bytes, float], SupportPolygon] = {}
        self._last_capture: tuple | None = None
        self.last_error: str = ""

    def command(self, s: CorrectorState) -> tuple[np.ndarray, np.ndarray]:
        """(p, v): the CoM command for the controller [m, m/s]: the
        corrected reference, plus the measured CoM feedback's offset unless
        the QP plans with it (config.com_feedback_planned)."""
        if self.config.com_feedback_planned:
            return s.p_WCoM, s.v_WCoM
        return s.p_WCoM + s.p_offset, s.v_WCoM + s.v_offset

    # -- helpers ----------------------------------------------------------
    def margin_xy(self, single_support: bool = False):
        """margin_m (a disc: every edge in by it) or, with margin_y_m >= 0,
        (margin_m, margin_y_m) (a box, see polygon.shrink); with
        single_support, (single_support_margin_m, single_support_margin_y_m)."""
        c = self.config
        if single_support:
            return (c.single_support_margin_m, c.single_support_margin_y_m)
        return c.margin_m if c.margin_y_m < 0 else (c.margin_m, c.margin_y_m)

    def shrunk_polygon(self, polygon: SupportPolygon,
                       single_support: bool = False) -> SupportPolygon:
        """polygon shrunk by the (double or single support) margins
        (polygon.shrink: memoised on the polygon object, then by content)."""
        return shrink(polygon, self.margin_xy(single_support))

    def capture_polygon(self, zmp_polygon: SupportPolygon) -> SupportPolygon:
        """The ZMP polygon shrunk by capture_margin_m; by a half, a quarter...
        of it (down to 0.5 mm) when that leaves no area (a narrow single
        support), the ZMP polygon itself as a last resort."""
        last = self._last_capture
        if (last is not None and last[0] is zmp_polygon
                and last[1] == self.config.capture_margin_m):
            return last[2]
        key = (zmp_polygon.vertices.tobytes(), self.config.capture_margin_m)
        s = self._capture.get(key)
        if s is None:
            m = self.config.capture_margin_m
            s = zmp_polygon
            while m >= 5e-4:
                try:
                    s = shrink(zmp_polygon, m)
                    break
                except DegeneratePolygonError:
                    m *= 0.5
            if m < self.config.capture_margin_m:
                _log.warning("capture_margin_m %.4g m leaves no area of the ZMP polygon; "
                             "using %.4g m", self.config.capture_margin_m,
                             m if s is not zmp_polygon else 0.0)
            if len(self._capture) > 16:
                self._capture.clear()
            self._capture[key] = s
        self._last_capture = (zmp_polygon, self.config.capture_margin_m, s)
        return s

    def initial_state(self, p_WCoM_desired: np.ndarray) -> CorrectorState:
        """At rest on the desired CoM (the state before the first tick)."""
        d = np.asarray(p_WCoM_desired, dtype=float)[:2].copy()
        return CorrectorState(p_WCoM=d.copy(), v_WCoM=np.zeros(2), p_WCoM_desired_prev=d.copy(),
                              p_WZmp=d.copy(), initialized=True)

    def initialize(self, state: CorrectorState, p_WCoM_desired: np.ndarray,
                   com_state_measured: np.ndarray) -> CorrectorState:
        """The state before the first tick: at rest on the desired CoM (2),
        or on the measured one (com_state_measured[:2]) while the desired is
        not finite; `state` itself when neither is."""
        d = np.asarray(p_WCoM_desired, dtype=float).reshape(-1)[:2]
        if np.isfinite(d).all():
            return self.initial_state(d)
        m = np.asarray(com_state_measured, dtype=float).reshape(-1)[:2]
        if np.isfinite(m).all():
            return self.initial_state(m)
        return state

    def _hold(self, s: CorrectorState, reason: str) -> CorrectorState:
        if reason != self.last_error:
            _log.warning("ZMP corrector holds the last safe CoM reference: %s", reason)
        self.last_error = reason
        return CorrectorState(p_WCoM=s.p_WCoM.copy(), v_WCoM=s.v_WCoM.copy(),
                              p_WCoM_desired_prev=s.p_WCoM_desired_prev.copy(),
                              p_WZmp=s.p_WZmp.copy(), initialized=s.initialized,
                              constraint_active=False, solve_ok=False,
                              fallback_count=s.fallback_count + 1, solve_time_ms=0.0,
                              tick_count=s.tick_count + 1,
                              capture_reset_count=s.capture_reset_count,
                              p_offset=s.p_offset)

    # -- the tick ---------------------------------------------------------
    def tick(self, state: CorrectorState, p_WCoM_desired: np.ndarray,
             com_state_measured: np.ndarray, polygon: SupportPolygon | None,
             single_support: bool = False,
             zmp_offset: np.ndarray | None = None) -> CorrectorState:
        """One controller period (module docstring): p_WCoM_desired (2) [m];
        com_state_measured (6): p_WCoM [m], v_WCoM [m/s], its z the LIPM
        height h; polygon: the support polygon, unshrunk (None: hold);
        single_support: shrink it by the single-support margins;
        zmp_offset (2) [m]: the angular momentum's ZMP shift δ,
        used with config.angular_momentum_offset (None or non-finite: 0)."""
        cfg = self.config
        T, g = cfg.period_s, cfg.gravity_mps2
        d = np.asarray(p_WCoM_desired, dtype=float).reshape(-1)[:2]
        m = np.asarray(com_state_measured, dtype=float).reshape(-1)
        if m.shape[0] != 6:
            raise ValueError(f"com_state_measured must have 6 entries, got {m.shape[0]}")
        s = state
        if not s.initialized:
            s = self.initialize(s, d, m)
            if not s.initialized:
                return self._hold(s, "no finite desired or measured CoM yet")
        if not np.isfinite(d).all():
            return self._hold(s, f"non-finite desired CoM {d}")
        h = float(m[2])
        h_ok = math.isfinite(h) and h >= cfg.min_com_height_m

        if cfg.enabled and cfg.com_feedback_planned:
            d = d + s.p_offset  # the feedback's offset planned with (module docstring)
        v_fd = (d - s.p_WCoM_desired_prev) / T
        if not cfg.enabled:
            # Pass-through; the reported ZMP is the desired motion's LIPM ZMP.
            p_zmp = lipm_zmp(s.p_WCoM_desired_prev, s.v_WCoM, v_fd, lipm_gain(T, g, h)) \
                if h_ok else s.p_WZmp.copy()
            return CorrectorState(p_WCoM=d.copy(), v_WCoM=v_fd, p_WCoM_desired_prev=d.copy(),
                                  p_WZmp=p_zmp, initialized=True, solve_ok=True,
                                  fallback_count=s.fallback_count, tick_count=s.tick_count + 1,
                                  capture_reset_count=s.capture_reset_count)

        if not h_ok:
            return self._hold(s, f"invalid measured CoM height {h} m "
                                 f"(min {cfg.min_com_height_m} m)")
        if self._source is ReferenceSource.MEASURED:
            if not np.isfinite(m[[0, 1, 3, 4]]).all():
                return self._hold(s, f"non-finite measured CoM state {m}")
            c, v = m[0:2].copy(), m[3:5].copy()
        elif self._source is ReferenceSource.MEASURED_VELOCITY:
            if not np.isfinite(m[[3, 4]]).all():
                return self._hold(s, f"non-finite measured CoM velocity {m[3:5]}")
            c, v = s.p_WCoM, m[3:5].copy()
        else:
            c, v = s.p_WCoM, s.v_WCoM
        if polygon is None:
            return self._hold(s, "no support polygon")
        try:
            P = self.shrunk_polygon(polygon, single_support)
        except DegeneratePolygonError as e:
            return self._hold(s, f"support polygon unusable: {e}")

        t0 = time.perf_counter()
        k = lipm_gain(T, g, h)
        resets = s.capture_reset_count
        delta = None
        if cfg.angular_momentum_offset and zmp_offset is not None:
            delta = np.asarray(zmp_offset, dtype=float).reshape(-1)[:2]
            delta = (np.clip(delta, -cfg.angular_offset_max_m, cfg.angular_offset_max_m)
                     if np.isfinite(delta).all() else None)
        Pc = self.capture_polygon(P) if cfg.capture_constraint else None
        if delta is not None:  # constrain p + δ: both polygons moved by −δ
            P = translate(P, -delta)
            Pc = translate(Pc, -delta) if Pc is not None else None
        if cfg.capture_constraint:
            beta, lam = dcm_coefficients(T, k)
            xi = c + beta * v
            if signed_distance(Pc, xi) < -cfg.capture_reset_m:
                # Not capturable (the support shrank under the CoM, e.g. a
                # foot unloaded): a LIPM reference would diverge for ever.
                # Reset its velocity so the capture point is back on P'.
                xi = project(Pc, xi)
                v = (xi - c) / beta
                resets += 1
        v_des = v_fd + cfg.position_gain_per_s * (s.p_WCoM_desired_prev - c)
        p_unc = lipm_zmp(c, v, v_des, k)
        p_reg = p_unc if self._target is RegularisationTarget.DESIRED_ZMP else centroid(P)
        # Cost / k²: ‖p − p_unc‖²_R + ‖p − p_reg‖²_{W/k²}, as ½pᵀQp + qᵀp.
        Wk = self._W / (k * k)
        Q = 2.0 * (self._R + Wk)
        q = -2.0 * (self._R @ p_unc + Wk @ p_reg)
        A_cap = b_cap = None
        if cfg.capture_constraint:
            # The ZMP at the projection of ξ onto the ZMP polygon keeps ξ
            # where it is if it can (ξ ∈ P), else lets it diverge the least.
            xi_next_at = lam * xi - (lam - 1.0) * project(P, xi)
            b_tilde = np.maximum(Pc.b, Pc.A @ xi_next_at)
            # A' (λ ξ − (λ−1) p) ≤ b̃'  ⇔  −A' p ≤ (b̃' − λ A' ξ)/(λ − 1)
            A_cap = -Pc.A
            b_cap = (b_tilde - lam * (Pc.A @ xi)) / (lam - 1.0)
        try:
            sol = self.qp.solve(Q, q, P.A, P.b, A_cap, b_cap)
        except ValueError as e:  # too many edges, non-finite coefficients
            return self._hold(s, str(e))
        dt_ms = 1e3 * (time.perf_counter() - t0)
        if not sol.ok:
            held = self._hold(s, f"QP solve failed ({sol.status})")
            held.solve_time_ms = dt_ms
            return held
        p = sol.p_WZmp
        c_next, v_next = lipm_step(c, v, p, k, T)
        if not (np.isfinite(c_next).all() and np.isfinite(v_next).all()):
            return self._hold(s, "non-finite corrected CoM")
        self.last_error = ""
        p_off, v_off = self._feedback(s, m, single_support)
        return CorrectorState(p_WCoM=c_next, v_WCoM=v_next, p_WCoM_desired_prev=d.copy(),
                              p_WZmp=p.copy(), initialized=True,
                              constraint_active=sol.constraint_active, solve_ok=True,
                              fallback_count=s.fallback_count, solve_time_ms=dt_ms,
                              zmp_constraint_active=sol.zmp_active,
                              capture_constraint_active=sol.capture_active,
                              tick_count=s.tick_count + 1, capture_reset_count=resets,
                              p_offset=p_off, v_offset=v_off)

    def _feedback(self, s: CorrectorState, m: np.ndarray, single_support: bool
                  ) -> tuple[np.ndarray, np.ndarray]:
        """The measured CoM feedback's offset after this tick, and its rate
        (module docstring): integrating the measured CoM's error against
        the reference the robot was sent (s) in single support, decaying
        otherwise."""
        cfg = self.config
        T = cfg.period_s
        off = s.p_offset
        if single_support and cfg.com_feedback_gain_per_s > 0.0:
            e = m[0:2] - (s.p_WCoM - off if cfg.com_feedback_planned else s.p_WCoM)
            if not np.isfinite(e).all():
                return off.copy(), np.zeros(2)
            new = np.clip(off - cfg.com_feedback_gain_per_s * T * e,
                          -cfg.com_feedback_max_m, cfg.com_feedback_max_m)
        elif off[0] != 0.0 or off[1] != 0.0:
            new = off * max(0.0, 1.0 - T / cfg.com_feedback_release_s)
            if float(np.max(np.abs(new))) < 1e-9:
                new = np.zeros(2)
        else:
            return off, _ZERO2
        return new, (new - off) / T
