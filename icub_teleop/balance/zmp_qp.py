"""The QP of the paper's eq. (13) on the support polygon: one ZMP per tick.

Decision variable the ZMP p ∈ R² (world xy [m]); the corrector
(:mod:`.correction`) writes the cost and the rows, this module solves

    min_p  ½ pᵀ Q p + qᵀ p      s.t.  A_zmp p ≤ b_zmp      (ZMP polygon)
                                      A_cap p ≤ b_cap      (capture rows, optional)

with Q ≻ 0 (2 × 2), at most `max_edges` rows of each kind.

Solvers, in the order tried (:data:`SOLVERS` names the first one):

1. The unconstrained minimiser −Q⁻¹q, when it satisfies every row to
   1e-12 m: no solver runs (a balanced motion passing through, most ticks).
2. ``daqp`` (the default): the rows in use go to DAQP (dual active set, C)
   directly.
3. Clarabel (interior point) through the MathematicalProgram built once at
   construction (one QuadraticCost, one LinearConstraint of 2 × max_edges
   rows, unused rows 0 p ≤ 1), updated in place with UpdateCoefficients:
   the fallback when DAQP fails (exit flag ≠ 1, a non-finite point, or a
   point whose active set the polish below cannot confirm), or the only
   solver with ``solver: clarabel`` (then solver_options go to Clarabel).
   A failure here is a failed solve (the corrector holds).

Every solver's point is then polished: the rows within 1 mm of binding (or
10× the point's worst violation) are the candidate active sets, tried
singles first, then pairs; the first whose KKT point (two variables, one or
two equality rows, solved in closed form) is feasible to 1e-12 m and has
multipliers ≥ −1e-9 is the answer. So a saturated ZMP lies on the polygon's
edge to rounding and inside every row to 1e-12 m, whatever the solver's own
tolerances: DAQP's point is feasible only to its primal tolerance (slightly
outside an edge, more so on a badly conditioned Q), an interior point's
strictly inside, off the edge (benchmarks/bench_zmp.py measures both).
"""

import itertools
from dataclasses import dataclass
from typing import Union

import daqp
import numpy as np
from pydrake.solvers import ClarabelSolver, MathematicalProgram, SolverOptions

from ..errors import BalanceConfigError

__all__ = ["SOLVERS", "ZmpQp", "ZmpQpSolution"]

# the first solver tried; Clarabel is the fallback of daqp (module docstring)
SOLVERS = ("daqp", "clarabel")


# --------------------------------------------------------------------------
# The exact polish: KKT points of one or two active rows, 2 variables.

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
    """Result of one QP solve. p_WZmp [m] (NaN when not ok); status names
    the solver that answered ("unconstrained", "daqp", or Drake's
    SolutionResult, after DAQP's exit flag when Clarabel was its fallback)."""

    ok: bool
    p_WZmp: np.ndarray
    zmp_active: bool
    capture_active: bool
    status: str

    @property
    def constraint_active(self) -> bool:
        return self.zmp_active or self.capture_active


class ZmpQp:
    """Eq. (13)'s QP with the solvers of the module docstring.

    solver: a name in SOLVERS, the first solver tried; solver_options are
    that solver's (DAQP's settings as keyword arguments, or Clarabel's
    SolverOptions). max_edges: rows reserved for each of the polygon and the
    capture rows. skip_unconstrained: False runs the solver even when the
    unconstrained minimiser is feasible (benchmarks).
    """

    def __init__(self, solver: str = "daqp", max_edges: int = 16,
                 solver_options: dict[str, Union[int, float, str]] | None = None,
                 skip_unconstrained: bool = True) -> None:
        if solver not in SOLVERS:
            raise BalanceConfigError(f"unknown ZMP QP solver {solver!r}; choose from "
                                     f"{list(SOLVERS)}")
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
        self.clarabel = ClarabelSolver()
        if not self.clarabel.available() or not self.clarabel.enabled():
            raise BalanceConfigError("the ZMP QP's Clarabel is not available in this Drake build")
        self.options = SolverOptions()
        self._daqp_options: dict = {}
        self._use_daqp = solver == "daqp"
        if self._use_daqp:
            self._daqp_options = dict(solver_options or {})
            self._daqp_lower = np.full(rows, -1e30)  # DAQP_INF: no lower bound
            self._daqp_sense = np.zeros(rows, dtype=np.int32)
        else:
            sid = self.clarabel.solver_id()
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
        self.num_solves += 1
        # the rows in use (polygon, then capture)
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
                    return ZmpQpSolution(True, x_unc, False, False, "unconstrained")
        status = ""
        if self._use_daqp:
            # the program's rows in use, read directly; exit flag 1: optimal
            n = Gr.shape[0]
            x0, _, flag, _ = daqp.solve(np.asarray(Q, dtype=float), np.asarray(q, dtype=float),
                                        Gr, hr, self._daqp_lower[:n], self._daqp_sense[:n],
                                        **self._daqp_options)
            if flag == 1:
                sol = self._polished(Q, q, Gr, hr, np.asarray(x0, dtype=float), K, "daqp")
                if sol is not None:
                    return sol
                status = "daqp(not polished), then "
            else:
                status = f"daqp(exit flag {flag}), then "
        # Clarabel: the program's bindings, updated in place
        G, h = self._G, self._h
        G[:] = 0.0
        h[:] = 1.0
        M = self.max_edges
        G[:K] = A_zmp
        h[:K] = b_zmp
        if Kc:
            G[M:M + Kc] = A_cap
            h[M:M + Kc] = b_cap
        self.cost.evaluator().UpdateCoefficients(Q, q, 0.0, True)
        self.constraint.evaluator().UpdateCoefficients(G, self._lb, h)
        result = self.clarabel.Solve(self.prog, None, self.options)
        status += result.get_solution_result().name
        nan2 = np.full(2, np.nan)
        if not result.is_success():
            return ZmpQpSolution(False, nan2, False, False, status)
        sol = self._polished(Q, q, Gr, hr, np.asarray(result.GetSolution(self.p), dtype=float),
                             K, status)
        if sol is None:  # never output a point whose active set is unknown
            return ZmpQpSolution(False, nan2, False, False, status + "(not polished)")
        return sol

    @staticmethod
    def _polished(Q, q, Gr: np.ndarray, hr: np.ndarray, x0: np.ndarray, K: int,
                  status: str) -> ZmpQpSolution | None:
        """The solver's point x0 polished (module docstring), or None when
        it is not finite or its active set is not confirmed."""
        if not np.all(np.isfinite(x0)):
            return None
        # The (up to 6) rows within 1 mm of binding, or 10× the solver's
        # worst violation, are the active-set candidates; the KKT check
        # decides, so a loose tolerance is safe.
        viol = float(np.max(Gr @ x0 - hr, initial=0.0))
        pol = _polish(Q, q, Gr, hr, x0, act_tol=1e-3 + 10.0 * viol, feas_tol=1e-12, mu_tol=1e-9)
        if pol is None:
            return None
        x, S = pol
        return ZmpQpSolution(True, x, any(i < K for i in S), any(i >= K for i in S), status)
