"""Prioritised stack of tasks as a cascade of QPs (iHQP: Kanoun et al. 2011,
OpenSoT's iHQP), and the parser of the paper's stack syntax.

Level k (k = 1..L) solves, over the velocity v (38),

    min_v  sum_{i in level k} w_i |J_i v - b_i|^2 + damping |v|^2
    s.t.   lo <= v_j <= hi            (joint position/velocity limits, every level)
           J_l v = J_l v*_{k-1}       for every task l of the levels 1..k-1

with b_i = gain_i e_i + feedforward_i. The equalities keep each higher
level's *achieved* task velocity J_l v*_l, not its desired b_l: the relaxed
form, which stays feasible when a higher level is not met because it hit a
bound (its optimum v*_{k-1} is itself a feasible point of level k, so no
level can ever be infeasible; the desired form J_l v = b_l would be). And
since J_l v*_{k-1} = J_l v*_l for l < k by induction, one equality block with
the latest solution is enough. The box is nonempty by construction (see
tasks.JointLimits). Within a level the tasks add with their weights (soft
priority); `/` between levels is the strict (hard) priority.

Solvers (`solver=`), all on the same problem:
- "hdaqp" (models/controller.yaml's): every level in one call of DAQP's
  hierarchical mode (DAQP >= 0.11, `break_points`; _DaqpHierarchy). Each
  level's weighted least squares is solved exactly (no damping inside the
  levels; ties broken by the smallest |v|), the rows a level cannot meet
  keep their achieved J_l v, as above. The limit of this cascade as the
  damping goes to 0: the same velocities to 1e-6 as "active_set" with a
  damping of 1e-9 along motions inside and past the joint ranges (tests).
  One call instead of the per-level Python (forming each level's H and g,
  checking each answer): 0.71x the controller tick of "daqp" with the
  shipped three levels, 0.82-0.83x with the paper's two (in-process A/B,
  benchmarks/bench_tick.py's alternating rows). Known limit: on degenerate
  random problems (every joint's reference 1 rad past its range, feed-
  forwards 10x the speed limits; a one-off sweep of 16) it stops at a
  feasible point of the last level up to 0.4 % above that level's optimum,
  which point depending on its start; the levels above and the limits hold.
  A tick it does not solve goes to the per-level "daqp" chain (fallback).
- "daqp": DAQP (Arnstrom, Bemporad, Axehill 2022), a dual active-set method
  in C, per level as one QP (the box as simple bounds, the higher levels'
  rows as equalities), with the damping. DAQP reports some degenerate levels
  (more active bounds plus equalities than variables, e.g. the legs at
  their limits under the feet rows) infeasible; such a level is solved by
  "active_set" from the level above's optimum (counted as a fallback).
- "active_set": an exact active-set method on the box plus the
  equalities (`solve_box_eq_qp`). Each level first tries the previous
  tick's working set (one KKT solve; accepted only if it satisfies the KKT
  conditions, then it is the optimum) and repairs a wrong guess with a few
  primal-dual active-set updates; otherwise a primal active-set method from
  a feasible point (the previous level's optimum), its working set kept
  linearly independent of the equalities so that degenerate faces (leg
  joints at their bounds under the feet equalities) cannot make it cycle.
  Each level's answer is checked (finite, in the box, on the equalities);
  a level it cannot finish within its iteration cap goes to the
  MathematicalProgram path with Clarabel (OSQP hits its iteration limit on
  such degenerate levels), counted in the result.
- "osqp", "clarabel": one MathematicalProgram per level, built once; each
  tick only UpdateCoefficients / set_bounds on its bindings, warm-started with
  the previous tick's solution (OSQP uses it; Clarabel, interior point, not).
- "eqp_osqp": Drake's EqualityConstrainedQPSolver on the level without its
  bounds (exact, and optimal whenever no bound is active), OSQP on the full
  level when that solution leaves the box.
The benchmark (benchmarks/bench_controller.py) measures them against each
other; the tests check they agree.
"""

import math
import re
import time
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Optional

import daqp
import numpy as np
from pydrake.solvers import (
    ChooseBestSolver,
    ClarabelSolver,
    MakeSolver,
    MathematicalProgram,
    OsqpSolver,
    SolverOptions,
)
from scipy.linalg.lapack import dgesv as _dgesv
from scipy.linalg.lapack import dposv as _dposv

from ..errors import StackSyntaxError
from .tasks import PostureTask, RobotKinematics, Task

SOLVERS = ("hdaqp", "active_set", "daqp", "osqp", "clarabel", "eqp_osqp")


# ---------------------------------------------------------------- parser


@dataclass(frozen=True)
class StackTerm:
    name: str
    weight: float = 1.0  # multiplies the task's own weight


_TOKEN = re.compile(r"\s*(?:(?P<num>(?:\d+\.?\d*|\.\d+)(?:[eE][+-]?\d+)?)"
                    r"|(?P<name>[A-Za-z_][A-Za-z0-9_]*)|(?P<op>[()+/*])|(?P<bad>\S))")


def _error(expr: str, pos: int, msg: str) -> StackSyntaxError:
    caret = " " * pos + "^"
    return StackSyntaxError(f"stack {expr!r}: {msg} at position {pos}\n    {expr}\n    {caret}")


def parse_stack(expr: str, known: Optional[Sequence[str]] = None) -> list[list[StackTerm]]:
    """Parse `(lFoot + rFoot + head) / (com + 0.5*base)` into levels of terms.

    `/` separates levels (first = highest priority), `+` adds tasks to a level,
    `w*name` scales a task's weight (w > 0). Parentheses around a level are
    optional. Raises StackSyntaxError naming the position for bad syntax, an
    unknown task (when `known` is given) or a task used twice."""
    tokens: list[tuple[str, str, int]] = []
    pos = 0
    while pos < len(expr):
        m = _TOKEN.match(expr, pos)
        if m is None:  # only trailing whitespace left
            break
        kind = m.lastgroup
        start = m.start(kind)
        if kind == "bad":
            raise _error(expr, start, f"unexpected character {m.group(kind)!r}")
        tokens.append((kind, m.group(kind), start))
        pos = m.end()
    tokens.append(("end", "", len(expr)))
    i = 0

    def peek() -> tuple[str, str, int]:
        return tokens[i]

    def take(kind: str, value: Optional[str] = None, what: str = "") -> tuple[str, str, int]:
        nonlocal i
        t = tokens[i]
        if t[0] != kind or (value is not None and t[1] != value):
            found = "end of expression" if t[0] == "end" else repr(t[1])
            raise _error(expr, t[2], f"expected {what or repr(value)}, found {found}")
        i += 1
        return t

    def term() -> StackTerm:
        t = peek()
        weight = 1.0
        if t[0] == "num":
            take("num")
            weight = float(t[1])
            if not (np.isfinite(weight) and weight > 0.0):
                raise _error(expr, t[2], f"weight must be > 0, got {t[1]}")
            take("op", "*", "'*' after a weight")
        name = take("name", what="a task name")
        if known is not None and name[1] not in known:
            raise _error(expr, name[2],
                         f"unknown task {name[1]!r} (known: {', '.join(sorted(known))})")
        return StackTerm(name[1], weight)

    def level() -> list[tuple[StackTerm, int]]:
        paren = peek()[0] == "op" and peek()[1] == "("
        if paren:
            take("op", "(")
        terms = [(term(), tokens[i - 1][2])]
        while peek()[0] == "op" and peek()[1] == "+":
            take("op", "+")
            terms.append((term(), tokens[i - 1][2]))
        if paren:
            take("op", ")", "'+' or ')'")
        return terms

    if peek()[0] == "end":
        raise _error(expr, 0, "empty stack")
    levels = [level()]
    while peek()[0] == "op" and peek()[1] == "/":
        take("op", "/")
        levels.append(level())
    t = peek()
    if t[0] != "end":
        raise _error(expr, t[2], f"expected '+', '/' or end of expression, found {t[1]!r}")
    seen: set[str] = set()
    for lev in levels:
        for st, p in lev:
            if st.name in seen:
                raise _error(expr, p, f"task {st.name!r} appears twice")
            seen.add(st.name)
    return [[st for st, _ in lev] for lev in levels]


def format_stack(levels: Sequence[Sequence[StackTerm]]) -> str:
    def t(s: StackTerm) -> str:
        return s.name if s.weight == 1.0 else f"{s.weight:g}*{s.name}"
    return " / ".join("(" + " + ".join(t(s) for s in lev) + ")" for lev in levels)


# ---------------------------------------------------------------- active set
@dataclass
class BoxQpResult:
    x: np.ndarray
    success: bool
    iterations: int  # faces solved (1 when the guessed working set was right)
    at_lower: np.ndarray  # bool (n,): the final working set
    at_upper: np.ndarray
    guessed: bool = False  # the guess was optimal


def _spd_solve(A: np.ndarray, b: np.ndarray) -> tuple[np.ndarray, bool]:
    """Solve A x = b for symmetric positive definite A (LAPACK dposv)."""
    _, x, info = _dposv(A, b)
    return x, info == 0


class _Faces:
    """Face optima of min 1/2 x'Hx + g'x s.t. C x = d, x_j = bound_j (j in a
    working set W).

    With equalities, first the KKT system of the free variables
    [[H_FF, C_F'], [C_F, 0]] [x_F; -mu] = [-g_F - H_FW x_W; d - C_W x_W]
    (one LU solve); its solution is accepted only if it satisfies both KKT
    rows to rounding (so it is exact whatever the rank of C_F). Else (C_F
    rank deficient: singular KKT) the null-space path: x = x0 + Z z with Z
    the null space of C (one SVD per problem) and A_W z = c_W, A_W = Z[W]
    (a small SVD, |W| rows). Without equalities the free variables are
    solved for directly."""

    def __init__(self, H, g, C, d, x0, rank_tol: float) -> None:
        self.H, self.g, self.C, self.d, self.x0, self.rank_tol = H, g, C, d, x0, rank_tol
        self.Z = None  # null-space data, computed on first need
        self.rank_C: Optional[int] = None
        self.scale = 1.0 + float(np.abs(g).max(initial=0.0)) + float(np.abs(H).max(initial=0.0))

    def optimum(self, working: np.ndarray, xw: np.ndarray
                ) -> tuple[Optional[np.ndarray], Optional[np.ndarray]]:
        """(x*, lambda_W): the face optimum with x[working] = xw, and the bound
        multipliers (grad f = C' mu + sum lambda_j e_j). (None, None) if the
        face is empty."""
        H, g, C = self.H, self.g, self.C
        n = g.size
        x = np.zeros(n)
        if not working.any():  # the common case: no bound active
            if C is None:
                x, ok = _spd_solve(H, -g)
                return (x, np.zeros(0)) if ok else (None, None)
            return self._kkt(H, -g, C, self.d, np.ones(n, dtype=bool), working, x)
        free = ~working
        x[working] = xw
        HF = H[free][:, free]
        r_top = -(g[free] + H[free][:, working] @ xw)
        if C is None:
            if free.any():
                x[free], ok = _spd_solve(HF, r_top)
                if not ok:
                    return None, None
            return x, (H[working] @ x + g[working])
        return self._kkt(HF, r_top, C, self.d - C[:, working] @ xw, free, working, x)

    def _kkt(self, HF, r_top, C, r_bot, free, working, x):
        """Face optimum from the KKT system of the free variables, verified;
        else the null-space path."""
        m = C.shape[0]
        nf = HF.shape[0]
        CF = C[:, free] if working.any() else C
        K = np.zeros((nf + m, nf + m))
        K[:nf, :nf] = HF
        K[:nf, nf:] = CF.T
        K[nf:, :nf] = CF
        _, _, sol, info = _dgesv(K, np.concatenate([r_top, r_bot]))
        if info == 0 and np.all(np.isfinite(sol)):
            xF, mu = sol[:nf], -sol[nf:]
            mu_max = float(np.abs(mu).max(initial=0.0))
            eq_res = np.abs(CF @ xF - r_bot).max(initial=0.0)
            st_res = np.abs(HF @ xF - CF.T @ mu - r_top).max(initial=0.0)
            tol = 1e-10 * (self.scale + mu_max + float(np.abs(xF).max(initial=0.0)) * self.scale)
            if (eq_res <= 1e-10 * (1.0 + np.abs(r_bot).max(initial=0.0)) and st_res <= tol
                    and mu_max < 1e8 * self.scale):
                x[free] = xF
                if not working.any():
                    return x, np.zeros(0)
                grad_w = self.H[working] @ x + self.g[working]
                return x, grad_w - C[:, working].T @ mu
        return self._nullspace_optimum(working, x[working])

    def _nullspace_optimum(self, working, xw):
        H, g = self.H, self.g
        if self.Z is None:
            _, s, Vt = np.linalg.svd(self.C, full_matrices=True)
            r = int(np.sum(s > self.rank_tol * s[0])) if s.size and s[0] > 0.0 else 0
            self.Z = Vt[r:].T  # (n, nz)
            self.Hz = self.Z.T @ H @ self.Z
            self.gz = self.Z.T @ (H @ self.x0 + g)
        Z, Hz, gz = self.Z, self.Hz, self.gz
        if not working.any():
            z = -np.linalg.solve(Hz, gz) if Z.shape[1] else np.zeros(0)
            return self.x0 + Z @ z, np.zeros(0)
        Aw = Z[working]
        cw = xw - self.x0[working]
        U, s, Vt = np.linalg.svd(Aw, full_matrices=True)
        r = int(np.sum(s > self.rank_tol * s[0])) if s.size and s[0] > 0.0 else 0
        zp = Vt[:r].T @ ((U[:, :r].T @ cw) / s[:r])
        if np.abs(Aw @ zp - cw).max() > 1e-9 * (1.0 + np.abs(cw).max()):
            return None, None
        N = Vt[r:].T
        z = zp
        if N.shape[1]:
            z = zp - N @ np.linalg.solve(N.T @ Hz @ N, N.T @ (Hz @ zp + gz))
        lam = U[:, :r] @ ((Vt[:r] @ (Hz @ z + gz)) / s[:r])
        return self.x0 + Z @ z, lam


def _rank(M: np.ndarray, rank_tol: float) -> int:
    if M.size == 0:
        return 0
    s = np.linalg.svd(M, compute_uv=False)
    return int(np.sum(s > rank_tol * s[0])) if s[0] > 0.0 else 0


def _independent_working_set(C: Optional[np.ndarray], at_lo: np.ndarray, at_hi: np.ndarray,
                             fixed: np.ndarray, rank_tol: float
                             ) -> tuple[np.ndarray, np.ndarray]:
    """A working set whose bounds are linearly independent of the equalities:
    rank C[:, free] = rank C. Then the bound multipliers are unique, and the
    primal method cannot cycle on a degenerate face (e.g. leg joints at
    their bounds taking rank from the feet equalities). Bounds are kept
    greedily (fixed variables first); a dropped one is still at its bound,
    and is added back only if a step would move it off."""
    working = at_lo | at_hi
    if C is None or not working.any():
        return at_lo, at_hi
    r = _rank(C, rank_tol)
    if _rank(C[:, ~working], rank_tol) == r:
        return at_lo, at_hi
    keep = np.zeros_like(working)
    order = np.concatenate([np.flatnonzero(working & fixed), np.flatnonzero(working & ~fixed)])
    for j in order:
        keep[j] = True
        if _rank(C[:, ~keep], rank_tol) < r:
            keep[j] = False
    return at_lo & keep, at_hi & keep


def _keeps_rank(faces: "_Faces", working: np.ndarray, j: int) -> bool:
    """Whether bound j can join the working set independently."""
    if faces.rank_C is None:
        faces.rank_C = _rank(faces.C, faces.rank_tol)
    w = working.copy()
    w[j] = True
    return _rank(faces.C[:, ~w], faces.rank_tol) == faces.rank_C


def _worst_multiplier(lam: np.ndarray, working: np.ndarray, at_lo: np.ndarray,
                      fixed: np.ndarray, scale: float, dual_tol: float) -> int:
    """Index of the working-set bound whose multiplier has the wrong sign the
    most (lower bounds need lambda >= 0, upper ones lambda <= 0), or -1."""
    if not working.any():
        return -1
    viol = np.where(at_lo[working], -lam, lam)
    viol[fixed[working]] = -np.inf
    k = int(np.argmax(viol))
    if viol[k] <= dual_tol * scale:
        return -1
    return int(np.flatnonzero(working)[k])


def solve_box_eq_qp(H: np.ndarray, g: np.ndarray, C: Optional[np.ndarray],
                    d: Optional[np.ndarray], lower: np.ndarray, upper: np.ndarray,
                    x0: np.ndarray, *, guess: Optional[tuple[np.ndarray, np.ndarray]] = None,
                    max_iterations: int = 200, max_guess_updates: int = 8,
                    rank_tol: float = 1e-10, dual_tol: float = 1e-10,
                    trace: Optional[list] = None) -> BoxQpResult:
    """Exact active-set method for

        min 1/2 x'Hx + g'x   s.t.  C x = d,  lower <= x <= upper

    H positive definite; lower/upper (n,) with -inf/inf for free variables;
    x0 feasible (C x0 = d, inside the box). C may be rank deficient (the
    equalities are consistent: x0 satisfies them); each face is solved by its
    KKT system or, when that is singular, in the null space of C (SVD with
    relative tolerance `rank_tol`), see _Faces.

    1. `guess` (at_lower, at_upper), e.g. the last tick's working set: its
       face optimum is returned at once if it is inside the box and its bound
       multipliers have the right sign, i.e. if it satisfies the KKT
       conditions (then it is the optimum: the QP is strictly convex). If
       not, up to `max_guess_updates` primal-dual active-set updates (add
       every violated bound, drop every wrong-signed one) are tried, which
       usually repair a guess that is a bound or two off.
    2. Otherwise the primal active-set method (Nocedal & Wright, Numerical
       Optimization, Alg. 16.3) from a feasible point (the last feasible
       face optimum of step 1, else x0 with its active bounds): every
       iterate is feasible; a face optimum is accepted when its multipliers
       have the right sign (within `dual_tol` relative to the gradient),
       else the worst bound is released; a blocked step adds the blocking
       bound. It terminates (finitely many faces, the cost decreases), so
       the answer is the exact optimum up to rounding.
    3. If a guessed start fails (a stale guess can lead to a singular face),
       the whole method runs once more from x0 without the guess."""
    res = _solve_box_eq_qp(H, g, C, d, lower, upper, x0, guess, max_iterations,
                           max_guess_updates, rank_tol, dual_tol, trace)
    if res.success or guess is None:
        return res
    cold = _solve_box_eq_qp(H, g, C, d, lower, upper, x0, None, max_iterations,
                            max_guess_updates, rank_tol, dual_tol, trace)
    cold.iterations += res.iterations
    return cold


def _solve_box_eq_qp(H, g, C, d, lower, upper, x0, guess, max_iterations, max_guess_updates,
                     rank_tol, dual_tol, trace) -> BoxQpResult:
    fin_lo, fin_hi = np.isfinite(lower), np.isfinite(upper)
    fixed = fin_lo & fin_hi & (lower >= upper)
    faces = _Faces(H, g, C if (C is not None and C.shape[0]) else None, d, x0, rank_tol)
    scale = 1.0 + float(np.abs(H @ x0 + g).max())
    it = 0
    start, start_lo, start_hi = x0, None, None
    if guess is not None:
        at_lo = (guess[0] & fin_lo) | fixed
        at_hi = guess[1] & fin_hi & ~at_lo
        seen: set = set()
        for _ in range(max_guess_updates):
            working = at_lo | at_hi
            xn, lam = faces.optimum(working, np.where(at_lo, lower, upper)[working])
            it += 1
            if xn is None or not np.all(np.isfinite(xn)):
                break
            tol = 1e-12 * (1.0 + np.abs(xn))
            below = ~working & (xn < lower - tol)
            above = ~working & (xn > upper + tol)
            viol = np.where(at_lo[working], -lam, lam)
            viol[fixed[working]] = -np.inf
            wrong = np.zeros_like(working)
            wrong[working] = viol > dual_tol * scale
            primal_ok = not (below.any() or above.any())
            if primal_ok:
                if not wrong.any():
                    return BoxQpResult(np.clip(xn, lower, upper), True, it, at_lo, at_hi, True)
                start, start_lo, start_hi = xn, at_lo.copy(), at_hi.copy()
            # primal-dual active-set update: add the violated bounds, drop the
            # wrong-signed ones (Hintermueller, Ito, Kunisch 2002)
            at_lo = (at_lo & ~wrong) | below
            at_hi = (at_hi & ~wrong) | above
            key = (at_lo.tobytes(), at_hi.tobytes())
            if key in seen:
                break
            seen.add(key)
    # primal active set from a feasible point: the last feasible face optimum
    # of the guess phase (with its working set) or x0 (with its active bounds)
    x = np.array(start, dtype=float)
    if start_lo is not None:
        at_lo, at_hi = start_lo, start_hi
    else:
        tol_b = 1e-12 * (1.0 + np.abs(x))
        at_lo = fin_lo & (x - lower <= tol_b)
        at_hi = fin_hi & (upper - x <= tol_b) & ~at_lo
    x[at_lo] = lower[at_lo]
    x[at_hi] = upper[at_hi]
    at_lo, at_hi = _independent_working_set(faces.C, at_lo, at_hi, fixed, rank_tol)
    while it < max_iterations:
        it += 1
        working = at_lo | at_hi
        xn, lam = faces.optimum(working, x[working])
        if xn is None or not np.all(np.isfinite(xn)):
            break
        p = xn - x
        p[working] = 0.0
        p_max = float(np.abs(p).max(initial=0.0))
        if p_max <= 1e-12 * (1.0 + float(np.abs(x).max(initial=0.0))):
            p[:] = 0.0  # x is this face's optimum (to rounding)
            p_max = 0.0
        # ratio test: the first bound a free variable hits along p; components
        # below 1e-9 |p| are rounding (variables the equalities determine) and
        # must not enter the working set, which would make it dependent
        small = 1e-9 * p_max + 1e-300
        with np.errstate(divide="ignore", invalid="ignore"):
            ratio = np.where(p < -small, (lower - x) / p,
                             np.where(p > small, (upper - x) / p, np.inf))
        j = int(np.argmin(ratio))
        while ratio[j] < 1.0 and faces.C is not None and not _keeps_rank(faces, at_lo | at_hi, j):
            # j is determined by the equalities and the working set: its p_j
            # is rounding; adding it would make the working set dependent
            # (on a near-degenerate face it may not be: the final check
            # below reports that as a failure)
            ratio[j] = np.inf
            p[j] = 0.0
            j = int(np.argmin(ratio))
        if trace is not None:
            trace.append(("step", int(j), float(ratio[j]), float(p[j]), 0.5 * x @ H @ x + g @ x,
                          int((at_lo | at_hi).sum())))
        if ratio[j] < 1.0:
            x = x + max(float(ratio[j]), 0.0) * p
            if p[j] < 0.0:
                at_lo[j] = True
                x[j] = lower[j]
            else:
                at_hi[j] = True
                x[j] = upper[j]
            continue
        x = xn  # the optimum of this face: release a bound or stop
        x[working] = np.where(at_lo, lower, upper)[working]
        j = _worst_multiplier(lam, working, at_lo, fixed, scale, dual_tol)
        if trace is not None:
            trace.append(("face", int(j), 0.5 * x @ H @ x + g @ x, lam.copy(),
                          np.flatnonzero(working)))
        if j < 0:
            xc = np.clip(x, lower, upper)
            if faces.C is not None and (np.abs(faces.C @ xc - d).max()
                                        > 1e-9 * (1.0 + np.abs(d).max())):
                # a bound skipped as dependent above was not (a near-degenerate
                # face): x left the box, and inside it the equalities fail
                break
            return BoxQpResult(xc, True, it, at_lo, at_hi)
        at_lo[j] = False
        at_hi[j] = False
    return BoxQpResult(x, False, it, at_lo, at_hi)


# ---------------------------------------------------------------- DAQP path
class _DaqpLevel:
    """One level for DAQP: min 1/2 x'Hx + g'x over all n variables, the box
    as DAQP's simple bounds (free variables at +-DAQP_INF) and the higher
    levels' rows C x = d as equality constraints (sense 5: immutable,
    active). Arrays allocated once; each tick only fills them. Tolerances
    1e-12 (DAQP's defaults, 1e-6, leave box violations of ~1e-6 rad/s)."""

    INF = 1e30  # DAQP_INF: a bound at or beyond it is absent
    SETTINGS = {"primal_tol": 1e-12, "dual_tol": 1e-12}

    def __init__(self, n: int, num_eq: int) -> None:
        self.n, self.m = n, num_eq
        self.upper = np.empty(n + num_eq)
        self.lower = np.empty(n + num_eq)
        self.sense = np.zeros(n + num_eq, dtype=np.int32)
        self.no_rows = np.zeros((0, n))

    def solve(self, H, g, C, d, lo_all, hi_all) -> tuple[Optional[np.ndarray], int]:
        """(the level's optimum (n,), or None when DAQP reports no solution;
        DAQP's iterations)."""
        n = self.n
        np.minimum(hi_all, self.INF, out=self.upper[:n])
        np.maximum(lo_all, -self.INF, out=self.lower[:n])
        if self.m:
            self.upper[n:] = d
            self.lower[n:] = d
        self.sense[:n] = 0
        self.sense[n:] = 5
        x, _, flag, info = daqp.solve(H, g, C if self.m else self.no_rows, self.upper,
                                      self.lower, self.sense, **self.SETTINGS)
        return (x if flag >= 1 else None), int(info["iterations"])


class _DaqpHierarchy:
    """Every level in one call of DAQP's hierarchical mode (DAQP >= 0.11:
    `break_points`): level 0 the hard box (DAQP's simple bounds, free
    variables at +-INF), level k the rows of the stack's level k as soft
    equalities J_i v = b_i with reciprocal weights rho / w_i. DAQP minimises
    each level's weighted violation sum_i w_i |J_i v - b_i|^2 exactly
    (proximal iterations take the soft penalty out), freezes the violations
    of the rows it cannot meet (J_i v stays at J_i v*, the relaxed form of
    the cascade below) and goes on in what is left; ties are broken by the
    smallest |v| (the LDP's metric, H = I). One DAQP model set up at the
    first tick; each tick updates the rows and the bounds in place, and DAQP
    starts from the last tick's active set."""

    INF = 1e30
    RHO = 1e-6  # DAQP's default rho_soft, divided by each row's weight
    SETTINGS = {"primal_tol": 1e-12, "dual_tol": 1e-12}

    def __init__(self, n: int, row_start: np.ndarray, sqrt_w: np.ndarray) -> None:
        m = int(row_start[-1])
        self.n, self.m = n, m
        self.upper = np.empty(n + m)
        self.lower = np.empty(n + m)
        self.sense = np.zeros(n + m, dtype=np.intc)
        self.break_points = (n + np.asarray(row_start)).astype(np.intc)  # [n, n + m1, ..., n + m]
        self.rho = np.full(n + m, self.RHO)
        self.rho[n:] = self.RHO / np.maximum(sqrt_w ** 2, 1e-300)
        self.model: Optional[daqp.Model] = None

    def solve(self, A, b, lo_all, hi_all) -> tuple[Optional[np.ndarray], int]:
        """(the lexicographic optimum (n,), or None when DAQP reports
        anything but (soft-)optimal; DAQP's iterations over all levels)."""
        n = self.n
        np.minimum(hi_all, self.INF, out=self.upper[:n])
        np.maximum(lo_all, -self.INF, out=self.lower[:n])
        self.upper[n:] = b
        self.lower[n:] = b
        if self.model is None:
            model = daqp.Model()
            model.settings = self.SETTINGS
            flag, _ = model.setup(np.eye(n), np.zeros(n), A, self.upper, self.lower,
                                  self.sense, self.break_points)
            if flag < 0:
                return None, 0
            model.soft_weights(rho_l=self.rho, rho_u=self.rho)
            self.model = model
        elif self.model.update(A=A, bupper=self.upper, blower=self.lower) < 0:
            self.model = None  # set up again next tick
            return None, 0
        x, _, flag, info = self.model.solve()
        if flag not in (1, 2):  # optimal, soft optimal (some rows not met)
            self.model = None
            return None, int(info["iterations"])
        return x, int(info["iterations"])


# ---------------------------------------------------------------- MathematicalProgram path
class _MpLevel:
    """One level as a MathematicalProgram built once; bindings updated in place."""

    def __init__(self, n: int, bounded: np.ndarray, num_eq: int, solver: str,
                 options: SolverOptions) -> None:
        self.prog = MathematicalProgram()
        self.v = self.prog.NewContinuousVariables(n, "v")
        self.cost = self.prog.AddQuadraticCost(np.eye(n), np.zeros(n), self.v, is_convex=True)
        self.eq = (self.prog.AddLinearEqualityConstraint(np.zeros((num_eq, n)), np.zeros(num_eq),
                                                         self.v) if num_eq else None)
        self.bounded = bounded
        self.box = self.prog.AddBoundingBoxConstraint(
            -np.ones(bounded.size), np.ones(bounded.size), self.v[bounded])
        self.solver = ClarabelSolver() if solver == "clarabel" else OsqpSolver()
        self.options = options
        self.eqp = None
        if solver == "eqp_osqp":  # the same level without its bounds
            self.eqp = MathematicalProgram()
            ve = self.eqp.NewContinuousVariables(n, "v")
            self.eqp_v = ve
            self.eqp_cost = self.eqp.AddQuadraticCost(np.eye(n), np.zeros(n), ve, is_convex=True)
            self.eqp_eq = (self.eqp.AddLinearEqualityConstraint(
                np.zeros((num_eq, n)), np.zeros(num_eq), ve) if num_eq else None)
            self.eqp_solver = MakeSolver(ChooseBestSolver(self.eqp))

    def solve(self, H, g, C, d, lo, hi, x0) -> tuple[np.ndarray, bool]:
        if self.eqp is not None:
            self.eqp_cost.evaluator().UpdateCoefficients(H, g, 0.0, True)
            if self.eqp_eq is not None:
                self.eqp_eq.evaluator().UpdateCoefficients(C, d)
            r = self.eqp_solver.Solve(self.eqp, None, None)
            if r.is_success():
                x = r.GetSolution(self.eqp_v)
                xb = x[self.bounded]
                if np.all(np.isfinite(x)) and np.all(xb >= lo) and np.all(xb <= hi):
                    return x, True
        self.cost.evaluator().UpdateCoefficients(H, g, 0.0, True)
        if self.eq is not None:
            self.eq.evaluator().UpdateCoefficients(C, d)
        self.box.evaluator().set_bounds(lo, hi)
        r = self.solver.Solve(self.prog, x0, self.options)
        x = r.GetSolution(self.v)
        return x, bool(r.is_success())


# ---------------------------------------------------------------- the cascade
@dataclass
class HqpResult:
    v: np.ndarray  # (n,) the solution (that of the last level solved)
    ok: np.ndarray  # (L,) bool: level solved
    residual: np.ndarray  # (L,) sqrt(sum_i w_i |J_i v - b_i|^2) at v, per level
    iterations: np.ndarray  # (L,) active-set iterations, DAQP's or ours (0 for the MP solvers)
    fallback: np.ndarray  # (L,) bool: the level's first solver did not solve it (daqp ->
    #                       active_set -> Clarabel, active_set -> Clarabel)
    jacobian_ms: float  # task evaluation (Jacobians, errors) [ms]
    level_ms: np.ndarray  # (L,) each level's build + solve [ms]
    # (L,) bool: no solver solved the level (below the first); it kept the
    # level above's optimum, which meets the box and every higher row
    degraded: np.ndarray
    # v is a solution: every level solved or (below the first) kept the
    # level above's optimum, and v is finite
    success: bool


class HierarchicalQp:
    """The cascade of QPs over `levels` (highest priority first), each a list
    of (task, weight multiplier); variables 0..n-1, those in `bounded` boxed.

    Per tick: `solve(kin, lower, upper)` with lower/upper the bounds (len(bounded),)."""

    def __init__(self, levels: Sequence[Sequence[tuple[Task, float]]], num_velocities: int,
                 bounded: np.ndarray, *, damping: float = 1e-4, solver: str = "active_set",
                 osqp_eps: float = 1e-7) -> None:
        if not levels or any(len(lev) == 0 for lev in levels):
            raise ValueError("a stack needs at least one level, each with at least one task")
        if solver not in SOLVERS:
            raise ValueError(f"unknown solver {solver!r}; choose one of {SOLVERS}")
        if not (np.isfinite(damping) and damping > 0.0):
            raise ValueError(f"damping must be > 0, got {damping}")
        self.levels = [[(t, float(w)) for t, w in lev] for lev in levels]
        self.n = int(num_velocities)
        self.bounded = np.asarray(bounded, dtype=int)
        # as a slice when contiguous (the floating base first: 6..n-1)
        contiguous = self.bounded.size > 0 and np.array_equal(
            self.bounded, np.arange(self.bounded[0], self.bounded[0] + self.bounded.size))
        self._bounded_index = (slice(int(self.bounded[0]), int(self.bounded[-1]) + 1)
                               if contiguous else self.bounded)
        self.damping = float(damping)
        self.solver = solver
        dims = [sum(t.dim for t, _ in lev) for lev in self.levels]
        self.row_start = np.concatenate([[0], np.cumsum(dims)]).astype(int)
        m = int(self.row_start[-1])
        self._A = np.zeros((m, self.n))
        self._b = np.zeros(m)
        self._plan_kin: Optional[RobotKinematics] = None  # see _plan
        # hdaqp's result flags when it solves the tick (shared, read-only)
        self._all_ok = np.ones(len(self.levels), dtype=bool)
        self._no_level = np.zeros(len(self.levels), dtype=bool)
        self._all_ok.setflags(write=False)
        self._no_level.setflags(write=False)
        self._Aw = np.zeros((m, self.n))  # the rows times sqrt(weight), per tick
        self._bw = np.zeros(m)
        self._rows = [(int(self.row_start[k]), int(self.row_start[k + 1]))
                      for k in range(len(self.levels))]
        self._sqrt_w = np.concatenate([np.full(t.dim, np.sqrt(t.weight * w))
                                       for lev in self.levels for t, w in lev])
        self._slices = []
        r = 0
        for lev in self.levels:
            for t, _ in lev:
                self._slices.append((t, slice(r, r + t.dim)))
                r += t.dim
        self._lower = np.full(self.n, -np.inf)
        self._upper = np.full(self.n, np.inf)
        self._warm = np.zeros(self.n)
        self._warm_levels = np.zeros((len(self.levels), self.n))
        self._guess: list = [None] * len(self.levels)  # last tick's working sets
        self._damp_eye = 2.0 * self.damping * np.eye(self.n)
        opts = SolverOptions()
        opts.SetOption(OsqpSolver().solver_id(), "eps_abs", osqp_eps)
        opts.SetOption(OsqpSolver().solver_id(), "eps_rel", osqp_eps)
        # no polishing: OSQP 1.x prints a line whenever polishing finds no
        # active set (every tick); eps 1e-7 meets the tests' tolerances
        opts.SetOption(OsqpSolver().solver_id(), "polishing", 0)
        opts.SetOption(OsqpSolver().solver_id(), "verbose", 0)
        mp_solver = "clarabel" if solver in ("hdaqp", "active_set", "daqp") else solver
        self._daqp = [_DaqpLevel(self.n, int(self.row_start[k])) for k in range(len(self.levels))]
        self._hier = _DaqpHierarchy(self.n, self.row_start, self._sqrt_w)
        self._mp = [_MpLevel(self.n, self.bounded, int(self.row_start[k]), mp_solver, opts)
                    for k in range(len(self.levels))]

    @property
    def num_levels(self) -> int:
        return len(self.levels)

    @staticmethod
    def from_stack(expr: str, tasks: Mapping[str, Task], num_velocities: int,
                   bounded: np.ndarray, **kwargs) -> "HierarchicalQp":
        """Levels from a stack expression over the named `tasks`."""
        levels = parse_stack(expr, list(tasks))
        return HierarchicalQp([[(tasks[s.name], s.weight) for s in lev] for lev in levels],
                              num_velocities, bounded, **kwargs)

    @property
    def last_solution(self) -> np.ndarray:
        """(n,) the last successful tick's solution (the next tick's start)."""
        return self._warm.copy()

    def warm_start(self, v: np.ndarray) -> None:
        """Start the next solve from v (n,), e.g. another cascade's last
        solution when a controller switches stacks; the working-set guesses
        of an earlier use (and hdaqp's DAQP model) are dropped (they belong
        to another motion)."""
        v = np.asarray(v, dtype=float)
        if v.shape == (self.n,) and np.isfinite(v).all():
            self._warm = v.copy()
            self._warm_levels[:] = v
        self._guess = [None] * len(self.levels)
        self._hier.model = None  # hdaqp: set up again, without its old active set

    def level_tasks(self, k: int) -> list[Task]:
        return [t for t, _ in self.levels[k]]

    def _plan(self, kin: RobotKinematics) -> None:
        """Which rows to fill how, for kin: the rows of the tasks whose
        Jacobian is constant (posture, the base read from q) are written
        into A here, once; per tick those tasks give only their b, the
        posture tasks' all in one pass when they share one JointReference."""
        self._plan_kin = kin
        self._dynamic, self._constant, postures = [], [], []
        for task, sl in self._slices:
            J = task.constant_jacobian(kin)
            if J is None:
                self._dynamic.append((task, self._A[sl], self._b[sl]))  # views, filled per tick
                continue
            self._A[sl] = J
            (postures if isinstance(task, PostureTask) else self._constant).append((task, sl))
        self._postures = [t for t, _ in postures]
        self._posture_slices = postures
        if postures:
            self._posture_rows = np.concatenate([np.arange(sl.start, sl.stop) for _, sl in postures])
            self._posture_joints = np.concatenate([t.joint_indices for t, _ in postures])
            self._posture_gains = np.concatenate([np.full(t.dim, t.gain) for t, _ in postures])

    def _posture_rhs(self, kin: RobotKinematics) -> None:
        """b of every posture task: gain (q_ref - q) + qdot_ref."""
        b = self._b
        ref = self._postures[0].reference
        for t in self._postures:
            if t.reference is not ref:  # references of their own: task by task
                for task, sl in self._posture_slices:
                    b[sl] = task.rhs(kin)
                return
        idx = self._posture_joints
        e = ref.q.take(idx) - kin.joint_positions().take(idx)
        bp = self._posture_gains * e
        if ref.qdot is not None:
            bp += ref.qdot.take(idx)
        b[self._posture_rows] = bp

    def solve(self, kin: RobotKinematics, lower: np.ndarray, upper: np.ndarray) -> HqpResult:
        """Evaluate every task at kin's configuration and solve the cascade."""
        t0 = time.perf_counter()
        if self._plan_kin is not kin:
            self._plan(kin)
        b = self._b
        for task, A_rows, b_rows in self._dynamic:
            task.fill(kin, A_rows, b_rows)
        for task, sl in self._constant:
            b[sl] = task.rhs(kin)
        if self._postures:
            self._posture_rhs(kin)
        t1 = time.perf_counter()
        return self._solve_rows(lower, upper, (t1 - t0) * 1e3)

    def solve_rows(self, A: np.ndarray, b: np.ndarray, lower: np.ndarray,
                   upper: np.ndarray) -> HqpResult:
        """The cascade for given stacked task rows (A (m, n), b (m,)), for tests."""
        self._plan_kin = None  # the constant rows are written again by the next solve()
        self._A[:] = A
        self._b[:] = b
        return self._solve_rows(lower, upper, 0.0)

    def _solve_rows(self, lower: np.ndarray, upper: np.ndarray, jac_ms: float) -> HqpResult:
        lo_all, hi_all = self._lower, self._upper
        lo_all[self._bounded_index] = lower
        hi_all[self._bounded_index] = upper
        if self.solver == "hdaqp":
            x, ok, fallback, iters, level_ms, degraded = self._hierarchy()
        else:
            x, ok, fallback, iters, level_ms, degraded = self._cascade(lower, upper, self.solver)
        solved = ok is self._all_ok or bool(np.logical_and.reduce(ok | degraded))
        if solved:
            self._warm = x
        r = self._sqrt_w * (self._A @ x - self._b)
        residual = np.sqrt(np.add.reduceat(r * r, self.row_start[:-1]))
        success = solved and (ok is self._all_ok  # hdaqp's answer: checked finite
                              or bool(np.isfinite(x).all()))
        return HqpResult(x, ok, residual, iters, fallback, jac_ms, level_ms, degraded, success)

    def _hierarchy(self):
        """Every level in one DAQP call (_DaqpHierarchy); its time and
        iterations are level 1's entries (the other levels' are 0). A tick it
        does not solve (not (soft-)optimal, not finite or outside the box by
        more than 1e-9) is solved again by the per-level cascade ("daqp" and
        its chain), every level marked in fallback; so is a tick with rows
        that are not finite (DAQP returned a solution "for" those, as if
        met), where the cascade keeps the level above's optimum."""
        L = self.num_levels
        lo_all, hi_all = self._lower, self._upper
        t0 = time.perf_counter()
        # every row finite (a sum that is not finite: an entry is not, or
        # the sum of huge ones overflowed, which the cascade handles as well)
        if math.isfinite(float(np.add.reduce(self._A, axis=None))
                         + float(np.add.reduce(self._b))):
            x, it = self._hier.solve(self._A, self._b, lo_all, hi_all)
        else:
            x, it = None, 0
        level_ms = np.zeros(L)
        level_ms[0] = (time.perf_counter() - t0) * 1e3
        if x is not None:
            # finite and inside the box within 1e-9 (NaN fails the test)
            x_in = np.minimum(np.maximum(x, lo_all), hi_all)
            if np.maximum.reduce(np.abs(x - x_in)) <= 1e-9:
                iters = np.zeros(L, dtype=int)
                iters[0] = it
                self._warm_levels[:] = x_in
                return x_in, self._all_ok, self._no_level, iters, level_ms, self._no_level
        x, ok, fallback, iters, lms, degraded = self._cascade(
            lo_all[self.bounded], hi_all[self.bounded], "daqp")
        iters[0] += it
        return x, ok, np.ones(L, dtype=bool), iters, lms + level_ms, degraded

    def _cascade(self, lower: np.ndarray, upper: np.ndarray, solver: str):
        """Levels 1..L with `solver`; a level it does not solve goes on to the
        next solver of the chain daqp -> active_set -> the MP solver
        (Clarabel), marked in fallback. A level below the first that none
        of them solves keeps the level above's optimum (degraded): it meets
        the box and every higher level's rows, so the lower levels go on
        from it. Returns (x, ok, fallback, iterations, level_ms, degraded)."""
        L = self.num_levels
        ok = np.zeros(L, dtype=bool)
        degraded = np.zeros(L, dtype=bool)
        fallback = np.zeros(L, dtype=bool)
        iters = np.zeros(L, dtype=int)
        level_ms = np.zeros(L)
        lo_all, hi_all = self._lower, self._upper
        # np.clip(x, lo, hi) is minimum(maximum(x, lo), hi) (NaN kept), here
        # without np.clip's Python-level overhead
        x = np.minimum(np.maximum(self._warm, lo_all), hi_all)  # feasible start of level 1
        A, sw = self._A, self._sqrt_w
        Aw_all, bw_all = self._Aw, self._bw
        np.multiply(sw[:, None], A, out=Aw_all)  # every level's weighted rows at once
        np.multiply(sw, self._b, out=bw_all)
        lo_9, hi_9 = lo_all - 1e-9, hi_all + 1e-9  # the box within 1e-9 (the checks below)
        for k in range(L):
            tk = time.perf_counter()
            r0, r1 = self._rows[k]
            Aw = Aw_all[r0:r1]
            H = 2.0 * (Aw.T @ Aw) + self._damp_eye
            g = -2.0 * (Aw.T @ bw_all[r0:r1])
            C = A[:r0] if k else None
            d = C @ x if k else None
            xk, good = None, False
            # a non-finite cost goes to no solver (Clarabel was seen to
            # return a feasible point for one, as if solved)
            posed = bool(np.isfinite(g).all() and np.isfinite(H).all())
            if not posed:
                fallback[k] = True
            elif solver == "daqp":
                xk, iters[k] = self._daqp[k].solve(H, g, C, d, lo_all, hi_all)
                good = self._valid(xk, C, d, lo_9, hi_9, 1e-8)
                if not good:
                    # DAQP reports some degenerate levels (more active bounds
                    # plus equalities than variables: the legs at their
                    # limits under the feet rows) infeasible: this level with
                    # the exact active set, from the level above's optimum
                    fallback[k] = True
            if posed and not good and solver in ("daqp", "active_set"):
                warm = solver == "active_set"  # its own last working sets (daqp: none)
                res = solve_box_eq_qp(H, g, C, d, lo_all, hi_all, x,
                                      guess=self._guess[k] if warm else None)
                if warm:
                    self._guess[k] = (res.at_lower, res.at_upper) if res.success else None
                iters[k] += res.iterations
                if res.success and self._valid(res.x, C, d, lo_9, hi_9, 1e-8):
                    xk, good = res.x, True
                else:
                    fallback[k] = True
            if posed and not good:
                xk, good = self._mp[k].solve(H, g, C, d, lower, upper, self._warm_levels[k])
                good = good and self._valid(xk, C, d, lo_all - 1e-5, hi_all + 1e-5, 1e-5)
            level_ms[k] = (time.perf_counter() - tk) * 1e3
            if not good:
                if k == 0:
                    break  # nothing above to keep: the tick fails
                # Seen with references far past the joint ranges: the higher
                # rows and the bounds at their limits make the level
                # degenerate for all three solvers. x (the level above's
                # optimum) is feasible for it: keep it, this level unimproved.
                degraded[k] = True
                fallback[k] = True
                self._warm_levels[k] = x
                continue
            ok[k] = True
            x = np.minimum(np.maximum(xk, lo_all), hi_all)  # MP solvers: exactly inside the box
            self._warm_levels[k] = x
        return x, ok, fallback, iters, level_ms, degraded

    def _valid(self, x, C, d, lo_tol, hi_tol, eq_tol: float) -> bool:
        """Finite, inside the box widened by a tolerance (lo_tol, hi_tol (n,):
        the bounds minus / plus it, +-inf on the free variables) and on the
        higher levels' equalities (within eq_tol relative to |d|)."""
        if x is None or not np.isfinite(x).all():
            return False
        if not ((x >= lo_tol) & (x <= hi_tol)).all():
            return False
        if C is not None and C.shape[0]:
            if float(np.abs(C @ x - d).max()) > eq_tol * (1.0 + float(np.abs(d).max())):
                return False
        return True

    def task_residual(self, task: Task, v: np.ndarray) -> float:
        """|J v - b| of one task (unweighted) at the last tick's rows."""
        for t, sl in self._slices:
            if t is task:
                return float(np.linalg.norm(self._A[sl] @ v - self._b[sl]))
        raise KeyError(task.name)


__all__ = [
    "SOLVERS", "BoxQpResult", "HierarchicalQp", "HqpResult", "StackSyntaxError",
    "StackTerm", "format_stack", "parse_stack", "solve_box_eq_qp",
]
