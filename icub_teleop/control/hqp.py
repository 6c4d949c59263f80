"""Prioritised stack of tasks as a cascade of QPs (iHQP: Kanoun, Lamiraux,
Wieber 2011; OpenSoT's iHQP), solved by DAQP's hierarchical mode.

Level k (k = 1..L) solves, over the velocity v (n = 38),

    min_v  sum_{i in level k} w_i |J_i v - b_i|^2 (+ damping |v|^2)
    s.t.   lo <= v_j <= hi            (joint position/velocity limits, every level)
           J_l v = J_l v*_{k-1}       for every task l of the levels 1..k-1

with b_i = gain_i e_i + feedforward_i (control.tasks). The equalities keep
each higher level's *achieved* task velocity J_l v*_l, not its desired b_l:
the relaxed form, which stays feasible when a higher level is not met
because it hit a bound (its optimum v*_{k-1} is itself a feasible point of
level k, so no level can ever be infeasible; the desired form J_l v = b_l
would be). And since J_l v*_{k-1} = J_l v*_l for l < k by induction, one
equality block with the latest solution is enough. The box is nonempty by
construction (control.limits). Within a level the tasks add with their
weights (soft priority); `/` between levels is the strict (hard) priority.

Solvers (`solver=`), on the same problem:
- "hdaqp" (the controller's): every level in one call of DAQP's
  hierarchical mode (Arnstrom, Bemporad, Axehill 2022; DAQP >= 0.11,
  `break_points`; _DaqpHierarchy). Each level's weighted least squares is
  solved exactly (no damping inside the levels; ties broken by the
  smallest |v|), the rows a level cannot meet keep their achieved J_l v,
  as above: the limit of the damped cascade as the damping goes to 0 (the
  same velocities to 1e-6 as "daqp" with a damping of 1e-9 along motions
  inside and past the joint ranges, tests/test_hqp.py). On degenerate
  problems (references far past the joint ranges, feed-forwards far past
  the speed limits) it may stop at a feasible point of the last level a
  little above that level's optimum, which point depending on its start;
  the levels above and the limits hold. A tick it does not solve (not
  (soft-)optimal, not finite, outside the box by more than 1e-9, or rows
  that are not finite) is solved again by the cascade below, every level
  marked in `fallback`.
- "daqp": the cascade level by level, with the damping: each level one
  DAQP QP (the box as simple bounds, the higher levels' rows as
  equalities; dual active set in C, exact). DAQP reports some degenerate
  levels (more active bounds plus equalities than variables, e.g. the legs
  at their limits under the feet rows) infeasible; such a level is solved
  by Clarabel (interior point, through Drake's MathematicalProgram) from
  the same data, marked in `fallback`. A level below the first that
  neither solves keeps the level above's optimum (`degraded`): it meets
  the box and every higher level's rows, so the lower levels go on from it.
"""

import math
import time
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Optional

import daqp
import numpy as np
from pydrake.solvers import ClarabelSolver, MathematicalProgram

from ..errors import ControllerConfigError
from .kinematics import RobotKinematics
from .stack import parse_stack
from .tasks import PostureTask, Task

__all__ = ["SOLVERS", "HierarchicalQp", "HqpResult"]

SOLVERS = ("hdaqp", "daqp")


# ---------------------------------------------------------------- DAQP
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


# ---------------------------------------------------------------- Clarabel
class _ClarabelLevel:
    """One level as a MathematicalProgram built once (quadratic cost, the
    higher levels' rows as linear equalities, the box on the bounded
    variables), solved by Clarabel; each solve only updates the bindings'
    coefficients and bounds in place."""

    def __init__(self, n: int, bounded: np.ndarray, num_eq: int) -> None:
        self.prog = MathematicalProgram()
        self.v = self.prog.NewContinuousVariables(n, "v")
        self.cost = self.prog.AddQuadraticCost(np.eye(n), np.zeros(n), self.v, is_convex=True)
        self.eq = (self.prog.AddLinearEqualityConstraint(np.zeros((num_eq, n)), np.zeros(num_eq),
                                                         self.v) if num_eq else None)
        self.box = self.prog.AddBoundingBoxConstraint(
            -np.ones(bounded.size), np.ones(bounded.size), self.v[bounded])
        self.solver = ClarabelSolver()

    def solve(self, H, g, C, d, lo, hi) -> tuple[np.ndarray, bool]:
        """(x, Clarabel reported success) for min 1/2 x'Hx + g'x, C x = d,
        lo <= x[bounded] <= hi."""
        self.cost.evaluator().UpdateCoefficients(H, g, 0.0, True)
        if self.eq is not None:
            self.eq.evaluator().UpdateCoefficients(C, d)
        self.box.evaluator().set_bounds(lo, hi)
        r = self.solver.Solve(self.prog, None, None)
        return r.GetSolution(self.v), bool(r.is_success())


# ---------------------------------------------------------------- the cascade
@dataclass
class HqpResult:
    v: np.ndarray  # (n,) the solution (that of the last level solved)
    ok: np.ndarray  # (L,) bool: level solved
    residual: np.ndarray  # (L,) sqrt(sum_i w_i |J_i v - b_i|^2) at v, per level
    iterations: np.ndarray  # (L,) DAQP's iterations (hdaqp: all levels', as level 1's)
    fallback: np.ndarray  # (L,) bool: the level's first solver did not solve it
    #                       (hdaqp: every level of a tick handed to the cascade;
    #                       daqp: a level handed to Clarabel)
    jacobian_ms: float  # task evaluation (Jacobians, errors) [ms]
    level_ms: np.ndarray  # (L,) each level's build + solve [ms] (hdaqp: all, as level 1's)
    # (L,) bool: no solver solved the level (below the first); it kept the
    # level above's optimum, which meets the box and every higher row
    degraded: np.ndarray
    # v is a solution: every level solved or (below the first) kept the
    # level above's optimum, and v is finite
    success: bool


class HierarchicalQp:
    """The cascade of QPs over `levels` (highest priority first), each a list
    of (task, weight multiplier); variables 0..n-1, those in `bounded` boxed.
    solver: one of SOLVERS (see the module docstring); damping: the weight
    of |v|^2 on every level of the "daqp" cascade (hdaqp's fallback).

    Per tick: `solve(kin, lower, upper)` with lower/upper the bounds (len(bounded),)."""

    def __init__(self, levels: Sequence[Sequence[tuple[Task, float]]], num_velocities: int,
                 bounded: np.ndarray, *, damping: float = 1e-4, solver: str = "hdaqp") -> None:
        if not levels or any(len(lev) == 0 for lev in levels):
            raise ValueError("a stack needs at least one level, each with at least one task")
        if solver not in SOLVERS:
            raise ControllerConfigError(f"unknown solver {solver!r}; choose one of {SOLVERS}")
        if not (np.isfinite(damping) and damping > 0.0):
            raise ControllerConfigError(f"damping must be > 0, got {damping}")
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
        self._damp_eye = 2.0 * self.damping * np.eye(self.n)
        self._daqp = [_DaqpLevel(self.n, int(self.row_start[k])) for k in range(len(self.levels))]
        self._hier = _DaqpHierarchy(self.n, self.row_start, self._sqrt_w)
        self._clarabel = [_ClarabelLevel(self.n, self.bounded, int(self.row_start[k]))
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
        solution when a controller switches stacks; hdaqp's DAQP model (its
        active set, from an earlier use) is dropped: it belongs to another
        motion."""
        v = np.asarray(v, dtype=float)
        if v.shape == (self.n,) and np.isfinite(v).all():
            self._warm = v.copy()
        self._hier.model = None  # hdaqp: set up again, without its old active set

    def level_tasks(self, k: int) -> list[Task]:
        """The tasks of level k (0: the highest priority)."""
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
            x, ok, fallback, iters, level_ms, degraded = self._cascade(lower, upper)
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
        more than 1e-9) is solved again by the per-level cascade ("daqp",
        then Clarabel), every level marked in fallback; so is a tick with rows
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
                return x_in, self._all_ok, self._no_level, iters, level_ms, self._no_level
        x, ok, fallback, iters, lms, degraded = self._cascade(
            lo_all[self.bounded], hi_all[self.bounded])
        iters[0] += it
        return x, ok, np.ones(L, dtype=bool), iters, lms + level_ms, degraded

    def _cascade(self, lower: np.ndarray, upper: np.ndarray):
        """Levels 1..L, each by DAQP; a level DAQP does not solve goes to
        Clarabel, marked in fallback. A level below the first that neither
        solves keeps the level above's optimum (degraded): it meets the box
        and every higher level's rows, so the lower levels go on from it.
        lower, upper: the bounds of the bounded variables. Returns (x, ok,
        fallback, iterations, level_ms, degraded)."""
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
            else:
                xk, iters[k] = self._daqp[k].solve(H, g, C, d, lo_all, hi_all)
                good = self._valid(xk, C, d, lo_9, hi_9, 1e-8)
                if not good:
                    # DAQP reports some degenerate levels (more active bounds
                    # plus equalities than variables: the legs at their
                    # limits under the feet rows) infeasible: Clarabel
                    fallback[k] = True
                    xk, good = self._clarabel[k].solve(H, g, C, d, lower, upper)
                    good = good and self._valid(xk, C, d, lo_all - 1e-5, hi_all + 1e-5, 1e-5)
            level_ms[k] = (time.perf_counter() - tk) * 1e3
            if not good:
                if k == 0:
                    break  # nothing above to keep: the tick fails
                # references far past the joint ranges can make the higher
                # rows and the bounds at their limits a degenerate level for
                # both solvers. x (the level above's optimum) is feasible
                # for it: keep it, this level unimproved.
                degraded[k] = True
                fallback[k] = True
                continue
            ok[k] = True
            x = np.minimum(np.maximum(xk, lo_all), hi_all)  # Clarabel: exactly inside the box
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
