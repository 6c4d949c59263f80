"""The ZMP / LIPM correction of the desired CoM (paper §IV-D, eq. 12-13).

Model and discretisation (period T [s], LIPM gain k = T g / h [1/s]):

    v⁺ = v + k (c − p)          eq. (13) dynamics, p the ZMP
    c⁺ = c + T v⁺                semi-implicit Euler (the position uses v⁺)

so the LIPM ZMP of any sampled CoM trajectory is the centred second
difference  p_n = c_{n−1} − (h/g)(c_n − 2 c_{n−1} + c_{n−2}) / T²
(:func:`lipm_zmp_from_positions`), which is exactly what the corrector
solved for on tick n.

The QP of one tick (decision variable the ZMP p ∈ R², xy, world):

    min_p  (v_des − v⁺(p))ᵀ R (v_des − v⁺(p)) + (p − p_reg)ᵀ W (p − p_reg)
    s.t.   A p ≤ b                    ZMP polygon: support shrunk by margin_m
           A' ξ⁺(p) ≤ b̃'             (optional) capture constraint, below

Formulation choices (see ZmpCorrectorConfig for the switches):

* Regularisation target. The original pulled the ZMP to the polygon centre
  (weights 1 and 2 for x and y, DESIGN.md §5). That biases the output even
  when the desired motion is balanced. We pull instead towards the LIPM ZMP
  of the desired motion, p_unc = c − (v_des − v)/k, which is also the
  unconstrained minimiser of the velocity term: then the cost is
  (p − p_unc)ᵀ (k² R + W) (p − p_unc), so when p_unc is feasible p* = p_unc
  exactly and output = input; when it is not, W (1:2 for x:y, small against
  k² R) only shapes the metric of the projection and keeps the Hessian
  positive definite. ``regularisation_target: polygon_centre`` restores
  the original behaviour.
* Capture constraint (default on). Eq. (13) alone is greedy: a CoM moving
  towards an edge is not braked in time, crosses it with the ZMP saturated,
  and then the LIPM diverges (the reference runs away to kilometres although
  every ZMP was inside; tests/test_zmp.py shows it on fall_back). We also
  keep the discrete divergent component of motion (DCM, capture point)
  ξ = c + β v inside the capture polygon P' (the ZMP polygon shrunk by a
  further capture_margin_m): for the scheme above ξ⁺ = λ ξ − (λ − 1) p with
  β, λ from :func:`dcm_coefficients` (β → sqrt(h/g), λ → 1 + Tω as T → 0),
  so p = ξ keeps ξ still: once ξ ∈ P' both constraints stay feasible (for a
  fixed h). The extra margin matters: a CoM brought to rest with ξ on the
  edge of the ZMP polygon itself could never move back (that needs the ZMP
  beyond it). A desired motion passes unchanged when its ZMP stays in the ZMP
  polygon and its capture point in P' (for a motion that ends at rest, ξ_n is
  a convex combination of ξ_{n+1} and p_{n+1}, so ZMPs in P' imply it). If ξ
  is already outside P' (h changed, polygon changed, measured state) the
  bound is relaxed row-wise to what the ZMP at the projection q of ξ onto
  the ZMP polygon achieves: the QP stays feasible (p = q) and ξ gets no
  further out while it is inside the ZMP polygon (q = ξ). Further out than
  capture_reset_m (the support shrank under the CoM: a foot unloading for a
  moment in the closed loop), a LIPM reference could only diverge for ever
  (seen: the reference ran off sideways and pulled the robot over), so the
  reference velocity is reset to put ξ back on P' (position continuous; the
  tick's LIPM ZMP is then not the QP's) and the reset is counted.
* Desired velocity. ṗ_des is the finite difference of the desired CoM over
  the tick, plus an optional position feedback ``position_gain_per_s`` ×
  (previous desired − reference CoM): zero while the output tracks the input
  (so output = input still holds), it brings the reference back to the
  desired CoM after a correction (eq. 13 alone only tracks velocity and
  keeps any offset forever).
* Solver. The program is built once (one QuadraticCost, one LinearConstraint
  with a fixed number of rows, unused rows 0 p ≤ 1) and updated in place
  every tick with UpdateCoefficients. The cost is divided by k² (same
  minimiser, Hessian O(1)). After the numerical solve, the active set the
  solver found is polished by solving its KKT system exactly (2 variables,
  ≤ 2 active rows, checked for feasibility and multiplier signs), so the
  solution is exact to rounding: the balanced case passes through to
  ~1e-18 m and a saturated ZMP lies on the boundary. Should the solver's point
  be too loose to tell the active set, the same problem is solved exactly by
  enumerating the active sets (:func:`solve_qp2_exact`); a solver failure
  (status not success) is a failed solve. Among Drake's solvers Clarabel
  (interior point) was chosen by measurement (benchmarks/bench_zmp.py):
  OSQP is ~20 µs faster per tick but hits its iteration limit when the
  capture constraint leaves a sliver of feasible ZMPs (seen with a varying
  CoM height), which would make the corrector hold; Clarabel never failed.
  The default, ``daqp``, solves the same program's rows (the arrays written
  into its bindings that tick) with DAQP (dual active set, C), then polishes
  the same way: for a 2-variable QP, MathematicalProgram.Solve's own
  overhead is most of Clarabel's time (bench_zmp.py has both).
"""

import enum
import itertools
import logging
import math
import time
from dataclasses import dataclass, field
from typing import Union

import daqp
import numpy as np
from pydrake.solvers import (
    ClarabelSolver,
    MathematicalProgram,
    NloptSolver,
    OsqpSolver,
    ScsSolver,
    SnoptSolver,
    SolverOptions,
)

from ..errors import DegeneratePolygonError
from ..geometry.polygon import (
    SupportPolygon,
    centroid,
    project,
    shrink,
    signed_distance,
)

_log = logging.getLogger(__name__)

__all__ = [
    "ReferenceSource",
    "RegularisationTarget",
    "ZmpCorrectorConfig",
    "ZmpQp",
    "ZmpQpSolution",
    "ZmpCorrection",
    "CorrectorState",
    "dcm_coefficients",
    "lipm_gain",
    "lipm_step",
    "lipm_zmp",
    "lipm_zmp_from_positions",
    "solve_qp2_exact",
    "SOLVERS",
]


class ReferenceSource(str, enum.Enum):
    """Where ṗ_prev and p_CoM of eq. (13) come from each tick."""

    REFERENCE = "reference"  # the corrector's own integrated reference
    MEASURED = "measured"  # the robot's measured CoM state (the paper's)


class RegularisationTarget(str, enum.Enum):
    """What the small ZMP regularisation pulls towards."""

    DESIRED_ZMP = "desired_zmp"  # LIPM ZMP of the desired motion (exact pass)
    POLYGON_CENTRE = "polygon_centre"  # the original implementation's


SOLVERS = {
    "daqp": None,  # the program's rows solved by DAQP (see the module docstring)
    "osqp": OsqpSolver,
    "clarabel": ClarabelSolver,
    "scs": ScsSolver,
    "nlopt": NloptSolver,
    "snopt": SnoptSolver,
}


@dataclass
class ZmpCorrectorConfig:
    """Configuration of the ZMP corrector (yaml_load_typed-able).

    R_weights: diag of R on (ṗ_des − ṗ) [s²/m²], (x, y).
    regularisation_weights: diag of W on (p − p_reg) [1/m²], (x, y); the
      original's 1:2 ratio, small against k² R ≈ 6e-3 (T = 4 ms, h = 0.5 m).
    regularisation_target: "desired_zmp" | "polygon_centre".
    reference_source: "reference" | "measured" (see zmp_corrector.py).
    margin_m: safety margin the support polygon is shrunk by [m] (the ZMP
      polygon). Default 4 cm fore-aft and 5.5 cm sideways (margin_y_m), from
      the closed-loop runs on iCub with SAP contact: the real CoP runs
      2-5 cm past the LIPM ZMP of the reference (pelvis/trunk angular
      momentum, vertical CoM acceleration, PD lag), and with 1-3 cm the
      robot rolled over a sole edge in hip_roll and over its heels in
      fall_back; with 4 / 5.5 cm all four paper scenarios keep the measured
      ZMP inside (README, "The paper's experiments").
    margin_y_m: a different margin across (world y) than along (x) [m]:
      the polygon minus the box [±margin_m] x [±margin_y_m] (Minkowski
      difference); < 0 uses margin_m. Sideways the whole-body motion (pelvis
      and trunk roll) drives the real ZMP further past the LIPM's than fore-
      aft, and iCub's soles are only 6 cm wide.
    single_support_margin_m, single_support_margin_y_m: the margins
      (fore-aft, sideways [m]) used instead when the `margin_mode` input of
      the ZmpCorrector says single support (icub_teleop.balance.support_phase: the
      stance sole and the weight transfers onto it). A 5.4 cm wide sole
      shrunk by 5.5 cm sideways has no area; single support is only entered
      once the CoM is over the stance foot and moves slowly, so the smaller
      sideways margin holds there (README, "Single support").
    capture_constraint: also keep the discrete capture point inside the ZMP
      polygon shrunk by a further capture_margin_m [m] (> 0 so that a CoM
      brought to rest by the constraint can start back inwards).
    capture_reset_m: a capture point further than this [m] outside the
      capture polygon at the start of a tick gets its velocity reset onto it
      (counted) instead of the reference diverging.
    position_gain_per_s: feedback of (desired − reference) CoM into ṗ_des
      [1/s]; 0 gives the paper's pure velocity tracking.
    period_s: controller period T [s]; gravity_mps2: g [m/s²].
    min_com_height_m: a measured CoM height below this is invalid input.
    solver: a key of SOLVERS; solver_options: passed to that solver.
    max_polygon_edges: rows reserved in the program for the polygon.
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

    def validate(self) -> None:
        """Raises ValueError naming the first bad field."""
        def bad(name: str, why: str) -> ValueError:
            return ValueError(f"ZmpCorrectorConfig.{name}: {why}")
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
            raise bad("solver", f"{self.solver!r} not in {sorted(SOLVERS)}")
        if int(self.max_polygon_edges) < 3:
            raise bad("max_polygon_edges", f"must be >= 3, got {self.max_polygon_edges}")

    @property
    def reference_source_enum(self) -> ReferenceSource:
        return ReferenceSource(self.reference_source)

    @property
    def regularisation_target_enum(self) -> RegularisationTarget:
        return RegularisationTarget(self.regularisation_target)


# --------------------------------------------------------------------------
# LIPM helpers (plain functions, the discretisation documented above).

def lipm_gain(period_s: float, gravity_mps2: float, h_m: float) -> float:
    """k = T g / h [1/s]."""
    return period_s * gravity_mps2 / h_m


def lipm_step(p_CoM: np.ndarray, v_CoM: np.ndarray, p_Zmp: np.ndarray,
              k: float, period_s: float) -> tuple[np.ndarray, np.ndarray]:
    """One tick: v⁺ = v + k (c − p), c⁺ = c + T v⁺. Returns (c⁺, v⁺) [m, m/s]."""
    v_next = v_CoM + k * (p_CoM - p_Zmp)
    return p_CoM + period_s * v_next, v_next


def lipm_zmp(p_CoM: np.ndarray, v_CoM: np.ndarray, v_next: np.ndarray, k: float) -> np.ndarray:
    """The ZMP [m] that takes velocity v_CoM to v_next in one tick."""
    return p_CoM - (v_next - v_CoM) / k


def lipm_zmp_from_positions(p_CoM: np.ndarray, period_s: float, gravity_mps2: float,
                            h_m: float | np.ndarray) -> np.ndarray:
    """LIPM ZMP (N−2, 2) [m] of sampled CoM positions (N, 2) [m].

    Row n is the ZMP acting between samples n and n+2 (centred at n+1):
    c_{n+1} − (h/g)(c_{n+2} − 2 c_{n+1} + c_n)/T². h (scalar or (N−2,)) [m].
    """
    c = np.asarray(p_CoM, dtype=float)
    acc = (c[2:] - 2.0 * c[1:-1] + c[:-2]) / period_s**2
    h = np.asarray(h_m, dtype=float).reshape(-1, 1) if np.ndim(h_m) else h_m
    return c[1:-1] - h / gravity_mps2 * acc


def dcm_coefficients(period_s: float, k: float) -> tuple[float, float]:
    """(β [s], λ) of the discrete capture point ξ = c + β v, ξ⁺ = λ ξ − (λ−1) p.

    β solves k β² + k T β − T = 0 (β → sqrt(h/g) as T → 0); λ = 1 + (T + β) k.
    """
    T = period_s
    beta = (-k * T + math.sqrt(k * k * T * T + 4.0 * k * T)) / (2.0 * k)
    return beta, 1.0 + (T + beta) * k


# --------------------------------------------------------------------------
# Exact 2-variable QP pieces (the polish and the oracle).

def _solve2(Q: np.ndarray, b: np.ndarray) -> np.ndarray:
    """np.linalg.solve(Q, b) for a (2, 2) Q. A diagonal Q (the corrector's:
    R and W are diagonal) by b / diag(Q), which is what LAPACK's LU computes
    for it (no pivoting, no off-diagonal terms; checked bit for bit), without
    the call overhead; a zero on the diagonal raises LinAlgError as it does."""
    if Q[0, 1] == 0.0 and Q[1, 0] == 0.0:
        d = Q.diagonal()
        if d[0] == 0.0 or d[1] == 0.0:
            raise np.linalg.LinAlgError("Singular matrix")
        return b / d
    return np.linalg.solve(Q, b)


def _kkt_single(Q: np.ndarray, q: np.ndarray, g: np.ndarray, h: float) -> tuple[np.ndarray, float]:
    """Minimiser of ½xᵀQx + qᵀx on g·x = h and its multiplier (≥ 0 if g·x ≤ h binds)."""
    Qi_g = _solve2(Q, g)
    x_unc = _solve2(Q, -q)
    mu = (g @ x_unc - h) / (g @ Qi_g)
    return x_unc - mu * Qi_g, float(mu)


def _kkt_pair(Q: np.ndarray, q: np.ndarray, G2: np.ndarray, h2: np.ndarray
              ) -> tuple[np.ndarray, np.ndarray] | None:
    """Vertex of two active rows and its multipliers; None if parallel."""
    if abs(np.linalg.det(G2)) < 1e-12:
        return None
    x = np.linalg.solve(G2, h2)
    mu = -np.linalg.solve(G2.T, Q @ x + q)
    return x, mu


def solve_qp2_exact(Q: np.ndarray, q: np.ndarray, G: np.ndarray, h: np.ndarray,
                    feas_tol: float = 1e-12) -> tuple[np.ndarray, tuple[int, ...]]:
    """Oracle: exact min ½xᵀQx + qᵀx s.t. G x ≤ h for x ∈ R², Q ≻ 0.

    Enumerates every active set of size 0, 1, 2 (vectorised) and returns the
    feasible candidate of least cost (the optimum is one of them) and its
    active rows. Raises ValueError if no candidate is feasible.
    """
    Q = np.asarray(Q, float)
    q = np.asarray(q, float)
    G = np.asarray(G, float)
    h = np.asarray(h, float)
    keep = np.linalg.norm(G, axis=1) > 0
    idx = np.flatnonzero(keep)
    G, h = G[keep], h[keep]
    m = G.shape[0]
    Qi = np.linalg.inv(Q)
    x_unc = -Qi @ q
    # Singles: x = x_unc − Q⁻¹g (g·x_unc − h)/(gᵀQ⁻¹g).
    QiG = G @ Qi.T  # rows Q⁻¹ g_i
    mu = (G @ x_unc - h) / np.einsum("ij,ij->i", G, QiG)
    X1 = x_unc[None, :] - mu[:, None] * QiG
    # Pairs: the vertex of rows i, j (Cramer), skipping parallel rows.
    i, j = np.triu_indices(m, k=1)
    det = G[i, 0] * G[j, 1] - G[i, 1] * G[j, 0]
    ok = np.abs(det) > 1e-12
    i, j, det = i[ok], j[ok], det[ok]
    X2 = np.column_stack([(h[i] * G[j, 1] - G[i, 1] * h[j]) / det,
                          (G[i, 0] * h[j] - h[i] * G[j, 0]) / det])
    X = np.vstack([x_unc[None, :], X1, X2])
    sets: list[tuple[int, ...]] = [()] + [(int(idx[k]),) for k in range(m)] + \
        [(int(idx[a]), int(idx[b])) for a, b in zip(i, j)]
    scale = 1.0 + (np.max(np.abs(h)) if m else 0.0)
    feas = np.all(X @ G.T <= h[None, :] + feas_tol * scale, axis=1)
    if not np.any(feas):
        raise ValueError("QP infeasible: no point satisfies G x <= h")
    cost = 0.5 * np.einsum("ij,jk,ik->i", X, Q, X) + X @ q
    cost[~feas] = np.inf
    k = int(np.argmin(cost))
    return X[k].copy(), sets[k]


def _polish(Q: np.ndarray, q: np.ndarray, G: np.ndarray, h: np.ndarray, x0: np.ndarray,
            act_tol: float, feas_tol: float, mu_tol: float
            ) -> tuple[np.ndarray, tuple[int, ...]] | None:
    """Exact KKT point for the active set suggested by x0 (None if not found).
    Feasible means inside every row by feas_tol [m], absolute: the ZMP the
    corrector outputs is inside its polygon to that, whatever the offsets."""
    ftol = feas_tol

    def feasible(x: np.ndarray) -> bool:
        return bool((G @ x <= h + ftol).all())

    x_unc = _solve2(Q, -q)
    if feasible(x_unc):
        return x_unc, ()
    slack = h - G @ x0
    order = np.argsort(slack)
    cand = [int(i) for i in order[:6] if slack[i] <= act_tol]
    for i in cand:
        x, mu = _kkt_single(Q, q, G[i], h[i])
        if mu >= -mu_tol and feasible(x):
            return x, (i,)
    for i, j in itertools.combinations(cand, 2):
        r = _kkt_pair(Q, q, G[[i, j]], h[[i, j]])
        if r is not None and (r[1] >= -mu_tol).all() and feasible(r[0]):
            return r[0], (i, j)
    return None


# --------------------------------------------------------------------------

@dataclass
class ZmpQpSolution:
    """Result of one QP solve. p_WZmp [m] (NaN when not ok)."""

    ok: bool
    p_WZmp: np.ndarray
    zmp_active: bool
    capture_active: bool
    status: str
    polished: bool  # False: the solver's point was too loose, enumerated

    @property
    def constraint_active(self) -> bool:
        return self.zmp_active or self.capture_active


class ZmpQp:
    """Eq. (13) as a MathematicalProgram, built once, updated in place.

    Variables: p_WZmp (2). One QuadraticCost (½ pᵀQp + qᵀp + c) and one
    LinearConstraint of 2 × max_edges rows (polygon rows, then capture rows,
    unused rows 0 p ≤ 1), updated with UpdateCoefficients every solve by a
    Drake solver. With `daqp` (no Drake solver) the same rows in use go to
    DAQP directly and the program is left as it is.
    """

    def __init__(self, solver: str = "clarabel", max_edges: int = 16,
                 solver_options: dict[str, Union[int, float, str]] | None = None,
                 skip_unconstrained: bool = True) -> None:
        if solver not in SOLVERS:
            raise ValueError(f"unknown ZMP QP solver {solver!r}; choose from {sorted(SOLVERS)}")
        self.max_edges = int(max_edges)
        self.solver_name = solver
        self.prog = MathematicalProgram()
        self.p = self.prog.NewContinuousVariables(2, "p_WZmp")
        self.cost = self.prog.AddQuadraticCost(np.eye(2), np.zeros(2), 0.0, self.p, is_convex=True)
        rows = 2 * self.max_edges
        self._G = np.zeros((rows, 2))
        self._h = np.ones(rows)
        self._lb = np.full(rows, -np.inf)
        self.constraint = self.prog.AddLinearConstraint(self._G, self._lb, self._h, self.p)
        self.constraint.evaluator().set_description("support polygon (shrunk) and capture point")
        self.options = SolverOptions()
        self._daqp_options: dict = {}
        if SOLVERS[solver] is None:  # daqp
            self.solver = None
            self._daqp_options = dict(solver_options or {})
            self._daqp_lower = np.full(rows, -1e30)  # DAQP_INF: no lower bound
            self._daqp_sense = np.zeros(rows, dtype=np.int32)
        else:
            self.solver = SOLVERS[solver]()
            if not self.solver.available() or not self.solver.enabled():
                raise ValueError(f"ZMP QP solver {solver!r} is not available in this Drake build")
            sid = self.solver.solver_id()
            if solver == "osqp":
                self.options.SetOption(sid, "verbose", 0)
                self.options.SetOption(sid, "polishing", 0)  # we polish exactly; its message ignores verbose
            for key, value in (solver_options or {}).items():
                self.options.SetOption(sid, key, value)
        self.num_solves = 0
        # a feasible unconstrained minimiser is returned without the solver
        # (the polish would return exactly it); False: always run the solver
        self.skip_unconstrained = bool(skip_unconstrained)

    def solve(self, Q: np.ndarray, q: np.ndarray, A_zmp: np.ndarray, b_zmp: np.ndarray,
              A_cap: np.ndarray | None = None, b_cap: np.ndarray | None = None) -> ZmpQpSolution:
        """min ½pᵀQp + qᵀp s.t. A_zmp p ≤ b_zmp, A_cap p ≤ b_cap (each ≤ max_edges rows)."""
        K = A_zmp.shape[0]
        Kc = 0 if A_cap is None else A_cap.shape[0]
        if K > self.max_edges or Kc > self.max_edges:
            raise ValueError(f"support polygon has {max(K, Kc)} edges, more than the "
                             f"{self.max_edges} reserved (max_polygon_edges)")
        M = self.max_edges
        self.num_solves += 1
        # the rows in use (polygon, then capture), as G[rows] / h[rows] below
        Gr = np.concatenate((A_zmp, A_cap), dtype=float) if Kc else np.array(A_zmp, dtype=float)
        hr = np.concatenate((b_zmp, b_cap), dtype=float) if Kc else np.array(b_zmp, dtype=float)
        if self.skip_unconstrained:
            # Most ticks (a balanced motion passing through) no row binds: the
            # unconstrained minimiser is feasible, and the exact polish below
            # would return exactly it whatever the solver's point. Same test.
            with np.errstate(all="ignore"):
                try:
                    x_unc = _solve2(Q, -q)
                except np.linalg.LinAlgError:
                    x_unc = None
                if (x_unc is not None and np.isfinite(x_unc).all() and (
                        Gr @ x_unc <= hr + 1e-12).all()):  # _polish's feasibility [m]
                    return ZmpQpSolution(True, x_unc, False, False, "unconstrained", True)
        nan2 = np.full(2, np.nan)
        if self.solver is None:
            # DAQP: the program's rows in use, read directly; exit flag 1: optimal
            n = Gr.shape[0]
            x0, _, flag, _ = daqp.solve(np.asarray(Q, dtype=float), np.asarray(q, dtype=float),
                                        Gr, hr, self._daqp_lower[:n], self._daqp_sense[:n],
                                        **self._daqp_options)
            status = "daqp" if flag == 1 else f"daqp(exit flag {flag})"
            if flag != 1:
                return ZmpQpSolution(False, nan2, False, False, status, False)
            x0 = np.asarray(x0, dtype=float)
        else:
            # a Drake solver: the program's bindings, updated in place
            G, h = self._G, self._h
            G[:] = 0.0
            h[:] = 1.0
            G[:K] = A_zmp
            h[:K] = b_zmp
            if Kc:
                G[M:M + Kc] = A_cap
                h[M:M + Kc] = b_cap
            self.cost.evaluator().UpdateCoefficients(Q, q, 0.0, True)
            self.constraint.evaluator().UpdateCoefficients(G, self._lb, h)
            result = self.solver.Solve(self.prog, None, self.options)
            status = result.get_solution_result().name
            if not result.is_success():
                return ZmpQpSolution(False, nan2, False, False, status, False)
            x0 = np.asarray(result.GetSolution(self.p), dtype=float)
        if not np.all(np.isfinite(x0)):
            return ZmpQpSolution(False, nan2, False, False, status + "(non-finite)", False)
        # The (up to 6) rows within 1 mm of binding, or 10× the solver's worst
        # violation (first-order solvers are loose), are the active-set
        # candidates; the KKT check decides, so a loose tolerance is safe.
        viol = float(np.max(Gr @ x0 - hr, initial=0.0))
        pol = _polish(Q, q, Gr, hr, x0, act_tol=1e-3 + 10.0 * viol, feas_tol=1e-12, mu_tol=1e-9)
        if pol is not None:
            x, S = pol
            return ZmpQpSolution(True, x, any(i < K for i in S), any(i >= K for i in S),
                                 status, True)
        # The solver's point was too loose to tell the active set (seen with
        # OSQP on badly conditioned weights): never output it as is; take
        # the exact solution of the same problem by enumeration instead.
        try:
            x, S = solve_qp2_exact(Q, q, Gr, hr)
        except ValueError:
            return ZmpQpSolution(False, nan2, False, False, status + "(infeasible)", False)
        return ZmpQpSolution(True, x, any(i < K for i in S), any(i >= K for i in S),
                             status + "(enumerated)", False)


# --------------------------------------------------------------------------
# One corrector tick (pure in the state; the QP object is a workspace).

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

    SIZE = 17

    def to_vector(self) -> np.ndarray:
        """(SIZE,) the state as the LeafSystem's discrete state (from_vector's layout)."""
        return np.concatenate((
            self.p_WCoM, self.v_WCoM, self.p_WCoM_desired_prev, self.p_WZmp,
            (float(self.initialized), float(self.constraint_active), float(self.solve_ok),
             float(self.fallback_count), float(self.solve_time_ms),
             float(self.zmp_constraint_active), float(self.capture_constraint_active),
             float(self.tick_count), float(self.capture_reset_count))))

    @classmethod
    def from_vector(cls, x: np.ndarray) -> "CorrectorState":
        x = np.asarray(x, dtype=float)
        return cls(p_WCoM=x[0:2].copy(), v_WCoM=x[2:4].copy(),
                   p_WCoM_desired_prev=x[4:6].copy(), p_WZmp=x[6:8].copy(),
                   initialized=bool(x[8]), constraint_active=bool(x[9]), solve_ok=bool(x[10]),
                   fallback_count=int(x[11]), solve_time_ms=float(x[12]),
                   zmp_constraint_active=bool(x[13]), capture_constraint_active=bool(x[14]),
                   tick_count=int(x[15]), capture_reset_count=int(x[16]))


class ZmpCorrection:
    """The corrector's tick logic on plain arrays (no Drake system).

    ``tick(state, p_WCoM_desired, com_state_measured, polygon)`` returns the
    next state; its p_WCoM / v_WCoM are the corrected references. Holds
    (never outputs garbage) on non-finite input, a degenerate polygon or a
    failed solve, and counts it in ``fallback_count``.
    """

    def __init__(self, config: ZmpCorrectorConfig) -> None:
        config.validate()
        self.config = config
        self.qp = ZmpQp(config.solver, config.max_polygon_edges, config.solver_options)
        self._R = np.diag(np.asarray(config.R_weights, dtype=float))
        self._W = np.diag(np.asarray(config.regularisation_weights, dtype=float))
        self._source = config.reference_source_enum
        self._target = config.regularisation_target_enum
        # capture polygons by content (the margin halving, and its warning,
        # once per polygon); the last (polygon, margin, result): the same
        # polygon object tick after tick skips the content key
        self._capture: dict[tuple[bytes, float], SupportPolygon] = {}
        self._last_capture: tuple | None = None
        self.last_error: str = ""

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
                              capture_reset_count=s.capture_reset_count)

    # -- the tick ---------------------------------------------------------
    def tick(self, state: CorrectorState, p_WCoM_desired: np.ndarray,
             com_state_measured: np.ndarray, polygon: SupportPolygon | None,
             single_support: bool = False) -> CorrectorState:
        """One controller period; see the module docstring. single_support:
        shrink the polygon by the single-support margins."""
        cfg = self.config
        T, g = cfg.period_s, cfg.gravity_mps2
        d = np.asarray(p_WCoM_desired, dtype=float).reshape(-1)[:2]
        m = np.asarray(com_state_measured, dtype=float).reshape(-1)
        if m.shape[0] != 6:
            raise ValueError(f"com_state_measured must have 6 entries, got {m.shape[0]}")
        s = state
        if not s.initialized:
            if np.isfinite(d).all():
                s = self.initial_state(d)
            elif np.isfinite(m[:2]).all():
                s = self.initial_state(m[:2])
            else:
                return self._hold(s, "no finite desired or measured CoM yet")
        if not np.isfinite(d).all():
            return self._hold(s, f"non-finite desired CoM {d}")
        h = float(m[2])
        h_ok = math.isfinite(h) and h >= cfg.min_com_height_m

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
        if cfg.capture_constraint:
            Pc = self.capture_polygon(P)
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
        return CorrectorState(p_WCoM=c_next, v_WCoM=v_next, p_WCoM_desired_prev=d.copy(),
                              p_WZmp=p.copy(), initialized=True,
                              constraint_active=sol.constraint_active, solve_ok=True,
                              fallback_count=s.fallback_count, solve_time_ms=dt_ms,
                              zmp_constraint_active=sol.zmp_active,
                              capture_constraint_active=sol.capture_active,
                              tick_count=s.tick_count + 1, capture_reset_count=resets)
