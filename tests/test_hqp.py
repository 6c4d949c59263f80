"""The prioritised QP cascade (control.hqp): hdaqp against the exact
per-level cascade, the per-level cascade against an independent one
(Clarabel through a MathematicalProgram of the test's own), the fallback
on degenerate levels, hard and soft priorities, limits."""

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from pydrake.solvers import ClarabelSolver, MathematicalProgram

from icub_teleop.control.hqp import SOLVERS, HierarchicalQp
from icub_teleop.control.kinematics import RobotKinematics
from icub_teleop.control.limits import JointLimits
from icub_teleop.control.tasks import (
    BaseTask,
    ComTask,
    FramePoseTask,
    JointReference,
    PostureTask,
)
from icub_teleop.errors import StackSyntaxError
from icub_teleop.robot.station import MakeKinematicPlant

PAPER = "(lFoot + rFoot + head) / (com + base + torso + lArm + rArm)"
DT = 0.004


# ---------------------------------------------------------------- on iCub
@pytest.fixture(scope="module")
def kin():
    plant, icub = MakeKinematicPlant()
    return RobotKinematics(plant, icub)


def paper_tasks(kin: RobotKinematics) -> dict:
    icub = kin.icub
    groups = {"head": ["head"], "torso": ["torso"], "lArm": ["left_arm"], "rArm": ["right_arm"]}
    tasks = {"lFoot": FramePoseTask("lFoot", kin, "l_sole", gain=10.0),
             "rFoot": FramePoseTask("rFoot", kin, "r_sole", gain=10.0),
             "com": ComTask("com", kin, gain=10.0, weight=10.0),
             "base": BaseTask("base", kin, gain=10.0)}
    for name, gr in groups.items():
        tasks[name] = PostureTask(name, kin, PostureTask.joints_of(icub, gr), gain=20.0)
    return tasks


def start(kin: RobotKinematics) -> np.ndarray:
    q = kin.plant.GetPositions(kin.plant.CreateDefaultContext())
    kin.set_positions(q)
    return q


def random_references(tasks, kin, rng, beyond: float = 1.0):
    """References up to `beyond` rad past the joint ranges, a CoM 0.3 m off,
    a random base, feed-forwards up to 10x the speed limits."""
    icub = kin.icub
    q_ref = rng.uniform(icub.q_lower - beyond, icub.q_upper + beyond)
    qd_ref = rng.uniform(-10, 10, 32) * icub.v_limit
    for t in tasks.values():
        if isinstance(t, PostureTask):
            t.set_reference(q_ref, qd_ref)
    tasks["com"].set_reference(kin.com_position()[:2] + rng.uniform(-0.3, 0.3, 2),
                               rng.uniform(-1, 1, 2))
    R, p = kin.frame_pose(kin.base_frame)
    tasks["base"].set_reference(np.array([p[2] + rng.uniform(-0.2, 0.1), *rng.uniform(-0.5, 0.5, 2),
                                          np.pi + rng.uniform(-0.5, 0.5)]))


def clarabel_cascade(hqp: HierarchicalQp, lo: np.ndarray, hi: np.ndarray
                     ) -> tuple[np.ndarray, np.ndarray]:
    """The cascade of hqp.py's docstring over `hqp`'s last rows (its weights
    and damping), level by level with Clarabel in MathematicalPrograms of
    its own: an independent implementation, as the reference. (v, the
    residual per level)."""
    A, b, sw, n = hqp._A, hqp._b, hqp._sqrt_w, hqp.n
    x = None
    for k in range(hqp.num_levels):
        r0, r1 = hqp.row_start[k], hqp.row_start[k + 1]
        Aw, bw = sw[r0:r1, None] * A[r0:r1], sw[r0:r1] * b[r0:r1]
        prog = MathematicalProgram()
        v = prog.NewContinuousVariables(n)
        prog.AddQuadraticCost(2.0 * (Aw.T @ Aw) + 2.0 * hqp.damping * np.eye(n),
                              -2.0 * (Aw.T @ bw), v, is_convex=True)
        prog.AddBoundingBoxConstraint(lo, hi, v[hqp.bounded])
        if k:
            prog.AddLinearEqualityConstraint(A[:r0], A[:r0] @ x, v)
        result = ClarabelSolver().Solve(prog)
        assert result.is_success(), f"level {k + 1}"
        x = result.GetSolution(v)
        x[hqp.bounded] = np.clip(x[hqp.bounded], lo, hi)
    r = sw * (A @ x - b)
    return x, np.sqrt(np.add.reduceat(r * r, hqp.row_start[:-1]))


def test_rows_filled_in_one_pass_are_the_tasks_own(kin):
    """The cascade's rows (the constant ones written once, the posture
    tasks' b in one pass from a shared JointReference) equal the tasks' own
    target() rows, also after solve_rows() replaced them, and give the same
    velocities as references of their own."""
    rng = np.random.default_rng(23)
    tasks = paper_tasks(kin)
    limits = JointLimits.from_model(kin.icub, 0.5)
    hqp = HierarchicalQp.from_stack(PAPER, tasks, 38, np.arange(6, 38), solver="hdaqp")
    q0 = start(kin)
    for t in ("lFoot", "rFoot"):
        tasks[t].hold_current(kin)
    postures = [t for t in tasks.values() if isinstance(t, PostureTask)]
    for trial in range(4):
        q = q0.copy()
        q[kin.joint_q_index] = rng.uniform(kin.icub.q_lower, kin.icub.q_upper)
        kin.set_positions(q)
        random_references(tasks, kin, rng, beyond=0.2)
        own = [(t.q_ref, t.feedforward) for t in postures]
        lo, hi = limits.velocity_bounds(kin.joint_positions(), DT)
        hqp.warm_start(np.zeros(38))  # the same start for both solves (hdaqp depends on it)
        a = hqp.solve(kin, lo, hi)
        A_own, b_own = hqp._A.copy(), hqp._b.copy()
        for t, sl in hqp._slices:
            J, b = t.target(kin)
            np.testing.assert_array_equal(A_own[sl], J, err_msg=t.name)
            np.testing.assert_array_equal(b_own[sl], b, err_msg=t.name)
        shared = JointReference(rng.uniform(-1, 1, 32), rng.uniform(-1, 1, 32))
        for t, (q_ref, qd_ref) in zip(postures, own):
            shared.q[t.joint_indices], shared.qdot[t.joint_indices] = q_ref, qd_ref
        for t in postures:
            t.set_shared_reference(shared)
        if trial % 2:  # rows given directly in between: the next solve writes its own again
            hqp.solve_rows(np.ones_like(A_own), np.ones_like(b_own), lo, hi)
        hqp.warm_start(np.zeros(38))
        b_ = hqp.solve(kin, lo, hi)
        np.testing.assert_array_equal(hqp._A, A_own)
        np.testing.assert_array_equal(hqp._b, b_own)
        np.testing.assert_array_equal(b_.v, a.v)


@pytest.mark.parametrize("solver", [s for s in SOLVERS if s != "hdaqp"])
def test_solvers_agree_on_the_papers_stack(kin, solver):
    """Every per-level solver gives the reference cascade's solution
    (clarabel_cascade) on the same problems (bounds active), and respects
    the bounds. (hdaqp is left out: on these degenerate random problems,
    every joint's reference up to 1 rad past its range and feed-forwards 10x
    the speed limits, DAQP 0.11's hierarchical mode may stop at a feasible
    point of the last level a little above its optimum, depending on its
    start; see the next test and hqp.py.)"""
    rng = np.random.default_rng(21)
    tasks = paper_tasks(kin)
    limits = JointLimits.from_model(kin.icub, 0.5)
    other = HierarchicalQp.from_stack(PAPER, tasks, 38, np.arange(6, 38), solver=solver)
    q0 = start(kin)
    for t in ("lFoot", "rFoot"):
        tasks[t].hold_current(kin)
    for _ in range(8):
        q = q0.copy()
        q[kin.joint_q_index] = rng.uniform(kin.icub.q_lower, kin.icub.q_upper)
        (v_ref, residual_ref), b, lo, hi = _solve_both(other, kin, tasks, q, limits, rng)
        assert np.any(np.isclose(v_ref[6:], lo) | np.isclose(v_ref[6:], hi))  # bounds active
        np.testing.assert_allclose(b.residual, residual_ref, rtol=1e-4, atol=1e-6)


@pytest.mark.parametrize("beyond", [0.0, 0.25])
def test_hdaqp_is_the_exact_cascade_along_a_motion(kin, beyond):
    """DAQP's hierarchical mode (every level in one call, each level's least
    squares exact) against the per-level DAQP cascade with a vanishing
    damping (1e-9, the exact lexicographic optimum) along 300 ticks of an upper-body
    motion inside the joint ranges, and 25 % of each range past both limits
    (the joint-limit bounds active): the same velocities to 1e-6."""
    rng = np.random.default_rng(5)
    icub = kin.icub
    tasks = paper_tasks(kin)
    stack = "(lFoot + rFoot + head) / com / (base + torso + lArm + rArm)"
    exact = HierarchicalQp.from_stack(stack, tasks, 38, np.arange(6, 38), solver="daqp",
                                      damping=1e-9)
    hier = HierarchicalQp.from_stack(stack, tasks, 38, np.arange(6, 38), solver="hdaqp")
    limits = JointLimits.from_model(icub, 0.05)
    q = start(kin)
    for t in tasks.values():
        t.hold_current(kin)
    upper = np.r_[icub.group_indices("torso"), icub.group_indices("head"),
                  icub.group_indices("left_arm"), icub.group_indices("right_arm")]
    q_mid = 0.5 * (icub.q_lower + icub.q_upper)
    half = (0.5 + beyond) * (icub.q_upper - icub.q_lower)
    phase = rng.uniform(0, 2 * np.pi, 32)
    q_start = kin.joint_positions().copy()
    bounds_hit = 0
    for k in range(300):
        t = k * DT
        s = min(t / 0.5, 1.0)
        q_ref = q_start.copy()
        q_ref[upper] = (1 - s) * q_start[upper] + s * (q_mid + half * np.sin(2 * np.pi * 0.5 * t
                                                                              + phase))[upper]
        for name in ("head", "torso", "lArm", "rArm"):
            tasks[name].set_reference(q_ref)
        kin.set_positions(q)
        lo, hi = limits.velocity_bounds(kin.joint_positions(), DT)
        a = exact.solve(kin, lo, hi)
        b = hier.solve(kin, lo, hi)
        assert a.success and b.success and not b.fallback.any()
        np.testing.assert_allclose(b.v, a.v, atol=1e-6)
        assert np.all(b.v[6:] >= lo) and np.all(b.v[6:] <= hi)
        bounds_hit += int(np.any(np.isclose(a.v[6:], lo) | np.isclose(a.v[6:], hi)))
        q = kin.integrate(q, a.v, DT)
    if beyond:
        assert bounds_hit > 100  # the limits were what this run exercised


def _solve_both(other, kin, tasks, q, limits, rng):
    """The cascade `other` and the reference (clarabel_cascade, on the same
    rows) at configuration q with random references: both succeed, agree,
    and the other one keeps the bounds. ((v, residual) of the reference,
    other's result, lo, hi)."""
    kin.set_positions(q)
    random_references(tasks, kin, rng)
    lo, hi = limits.velocity_bounds(kin.joint_positions(), DT)
    b = other.solve(kin, lo, hi)
    v_ref, residual_ref = clarabel_cascade(other, lo, hi)
    assert b.success
    np.testing.assert_allclose(b.v, v_ref, atol=2e-4 * (1 + np.abs(v_ref).max()))
    assert np.all(b.v[6:] >= lo - 1e-12) and np.all(b.v[6:] <= hi + 1e-12)
    return (v_ref, residual_ref), b, lo, hi


def test_daqp_degenerate_levels_fall_back_to_clarabel(kin):
    """Leg joints pinned at their limits under the feet rows make levels with
    more active bounds plus equalities than variables, which DAQP reports
    infeasible: the level is then solved by Clarabel, so every tick succeeds
    with the reference cascade's answer. (With all twelve pinned, levels 2+
    become ill-posed: their feasible set jumps with 1e-15 changes of the
    level above's optimum, and the solvers' answers differ by more than
    rounding; that case is left out.)"""
    rng = np.random.default_rng(3)
    icub = kin.icub
    tasks = paper_tasks(kin)
    stack = "(lFoot + rFoot + head) / com / (base + torso + lArm + rArm)"
    daqp = HierarchicalQp.from_stack(stack, tasks, 38, np.arange(6, 38), solver="daqp")
    limits = JointLimits.from_model(icub, 0.05)
    legs = np.r_[icub.group_indices("left_leg"), icub.group_indices("right_leg")]
    q0 = start(kin)
    for t in ("lFoot", "rFoot"):
        tasks[t].hold_current(kin)
    fell_back = 0
    for _ in range(10):
        q = q0.copy()
        qj = rng.uniform(icub.q_lower, icub.q_upper)
        pin = legs[rng.random(legs.size) < 0.7]  # all 12 make levels 2+ ill-posed
        qj[pin] = np.where(rng.random(pin.size) < 0.5, icub.q_lower[pin], icub.q_upper[pin])
        q[kin.joint_q_index] = qj
        _, b, _, _ = _solve_both(daqp, kin, tasks, q, limits, rng)
        fell_back += bool(b.fallback.any())
    assert fell_back >= 5  # the degenerate path is what this test exercises


def _residuals(kin, levels, lo, hi, solver):
    hqp = HierarchicalQp(levels, 38, np.arange(6, 38), solver=solver)
    r = hqp.solve(kin, lo, hi)
    assert r.success
    return r, {t.name: hqp.task_residual(t, r.v) for lev in levels for t, _ in lev}


@pytest.mark.parametrize("solver", SOLVERS)
@pytest.mark.parametrize("reach", [0.05, 0.5])  # 0.5 m: the bounds stop the CoM task
def test_hard_priority_holds_and_swapping_swaps_the_winner(kin, solver, reach):
    """CoM 3D task vs. holding every joint and the base's 6D pose (all of v):
    adding the conflicting task below changes the higher level's residual by
    < 1e-6; swapping the levels makes the other task win."""
    icub = kin.icub
    start(kin)
    com = ComTask("com", kin, gain=10.0, rows=["x", "y", "z"])
    com.set_reference(kin.com_position() + [reach, -reach / 2, -reach / 3])
    hold = PostureTask("hold", kin, np.arange(32), gain=10.0)
    hold.hold_current(kin)
    base = FramePoseTask("base", kin, "root_link", gain=10.0)
    base.hold_current(kin)
    lo, hi = JointLimits.from_model(icub, 0.5).velocity_bounds(kin.joint_positions(), DT)
    alone, r_alone = _residuals(kin, [[(com, 1.0)]], lo, hi, solver)
    below, r_below = _residuals(kin, [[(com, 1.0)], [(hold, 1.0), (base, 1.0)]], lo, hi, solver)
    assert abs(r_below["com"] - r_alone["com"]) < 1e-6
    assert abs(below.residual[0] - alone.residual[0]) < 1e-6
    _, r_hold_alone = _residuals(kin, [[(hold, 1.0), (base, 1.0)]], lo, hi, solver)
    _, r_swap = _residuals(kin, [[(hold, 1.0), (base, 1.0)], [(com, 1.0)]], lo, hi, solver)
    assert abs(r_swap["hold"] - r_hold_alone["hold"]) < 1e-6
    assert abs(r_swap["base"] - r_hold_alone["base"]) < 1e-6
    # a real conflict (the robot's base and joints must move for the CoM),
    # and who wins swaps
    swap, _ = _residuals(kin, [[(hold, 1.0), (base, 1.0)], [(com, 1.0)]], lo, hi, solver)
    b_com = np.linalg.norm(com.target(kin)[1])
    held_below = below.residual[1]  # hold + base, below the CoM
    held_above = swap.residual[0]  # hold + base, above it
    assert held_below > 0.05 * b_com and r_swap["com"] > 0.9 * b_com
    assert r_below["com"] < r_swap["com"] - 0.3 * b_com
    assert held_above < 1e-3 * held_below
    if reach == 0.05:  # reachable: the winner is met up to the damping
        assert r_below["com"] < 1e-3 * b_com


def test_soft_priority_trades_off_by_weight(kin):
    """Two posture tasks on the same joints in one level, solved by the
    damped per-level cascade: the solution is the weighted mean of what they
    ask, (w_a b_a + w_b b_b) / (w_a + w_b + damping)."""
    icub = kin.icub
    start(kin)
    idx = PostureTask.joints_of(icub, ["torso"])
    q = kin.joint_positions()
    a = PostureTask("a", kin, idx, gain=1.0, weight=2.0)
    b = PostureTask("b", kin, idx, gain=1.0)
    qa, qb = q.copy(), q.copy()
    qa[idx] += 0.2
    qb[idx] -= 0.1
    a.set_reference(qa)
    b.set_reference(qb)
    lo, hi = -icub.v_limit, icub.v_limit
    damping = 1e-4
    shares = []
    for wa_stack in (0.25, 1.0, 4.0):
        hqp = HierarchicalQp([[(a, wa_stack), (b, 1.0)]], 38, np.arange(6, 38), damping=damping,
                             solver="daqp")
        r = hqp.solve(kin, lo, hi)
        wa, wb = 2.0 * wa_stack, 1.0
        expected = (wa * 0.2 + wb * -0.1) / (wa + wb + damping)
        np.testing.assert_allclose(r.v[6 + np.array(idx)], expected, atol=1e-10)
        shares.append(r.v[6 + idx[0]])
    assert shares[0] < shares[1] < shares[2]  # more weight on a, closer to a
    # the same through the stack syntax
    hqp = HierarchicalQp.from_stack("0.25*a + b", {"a": a, "b": b}, 38, np.arange(6, 38),
                                    damping=damping, solver="daqp")
    np.testing.assert_allclose(hqp.solve(kin, lo, hi).v[6 + idx[0]], shares[0], atol=1e-12)


@settings(max_examples=40, deadline=None,
          suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(seed=st.integers(0, 2**32 - 1), beyond=st.floats(0.0, 3.0), gain=st.sampled_from([0.5, 1.0]))
def test_limits_hold_for_any_target(kin, seed, beyond, gain):
    """References beyond the ranges and feed-forwards beyond the speed limits:
    the solution keeps q + v dt in the range and |v| within the limits."""
    rng = np.random.default_rng(seed)
    icub = kin.icub
    tasks = paper_tasks(kin)
    q = start(kin)
    for t in ("lFoot", "rFoot"):
        tasks[t].hold_current(kin)
    q[kin.joint_q_index] = rng.uniform(icub.q_lower, icub.q_upper)
    kin.set_positions(q)
    random_references(tasks, kin, rng, beyond)
    hqp = HierarchicalQp.from_stack(PAPER, tasks, 38, np.arange(6, 38))
    limits = JointLimits.from_model(icub, gain)
    lo, hi = limits.velocity_bounds(kin.joint_positions(), DT)
    r = hqp.solve(kin, lo, hi)
    assert r.success
    qd = r.v[6:]
    assert np.all(np.abs(qd) <= icub.v_limit * (1 + 1e-12))
    q1 = kin.joint_positions() + qd * DT
    assert np.all(q1 >= icub.q_lower - 1e-12) and np.all(q1 <= icub.q_upper + 1e-12)


def test_stack_errors_and_bad_arguments(kin):
    tasks = paper_tasks(kin)
    with pytest.raises(StackSyntaxError, match="unknown task 'lHand'"):
        HierarchicalQp.from_stack("(lFoot) / (lHand)", tasks, 38, np.arange(6, 38))
    with pytest.raises(ValueError, match="unknown solver"):
        HierarchicalQp.from_stack(PAPER, tasks, 38, np.arange(6, 38), solver="gurobi")
    with pytest.raises(ValueError, match="damping"):
        HierarchicalQp.from_stack(PAPER, tasks, 38, np.arange(6, 38), damping=0.0)


@pytest.mark.parametrize("solver", ["hdaqp", "daqp"])
def test_a_level_no_solver_solves_keeps_the_level_above(kin, solver):
    """A level below the first that no solver of the chain solves (here its
    targets are not finite, so every solver fails on it for certain) keeps
    the level above's optimum: the tick still succeeds, the box and the
    higher rows hold exactly, and the levels below go on from it. (Seen in
    the controller with references far past the joint ranges: tests/
    test_diff_ik_controller.py's limits test, seed 153.) The first level has
    nothing above it: failing there fails the tick. (hdaqp: such a tick goes
    to the per-level daqp cascade, which does this.)"""
    rng = np.random.default_rng(5)
    tasks = paper_tasks(kin)
    stack = "(lFoot + rFoot + head) / com / (base + torso + lArm + rArm)"
    hqp = HierarchicalQp.from_stack(stack, tasks, 38, np.arange(6, 38), solver=solver)
    # hdaqp hands a tick with rows that are not finite to the daqp cascade
    one = HierarchicalQp.from_stack("lFoot + rFoot + head", tasks, 38, np.arange(6, 38),
                                    solver="daqp" if solver == "hdaqp" else solver)
    limits = JointLimits.from_model(kin.icub, 0.5)
    start(kin)
    random_references(tasks, kin, rng)
    lo, hi = limits.velocity_bounds(kin.joint_positions(), DT)
    hqp.solve(kin, lo, hi)  # the rows at this configuration
    A, b = hqp._A.copy(), hqp._b.copy()
    r1, r2 = hqp.row_start[1], hqp.row_start[2]
    b[r1:r2] = np.nan  # the CoM level: unsolvable
    res = hqp.solve_rows(A, b, lo, hi)
    assert res.success
    assert list(res.ok) == [True, False, True] and list(res.degraded) == [False, True, False]
    assert res.fallback[1]
    v1 = one.solve_rows(A[:r1], b[:r1], lo, hi).v  # level 1 alone
    np.testing.assert_allclose(A[:r2] @ res.v, A[:r2] @ v1, atol=1e-9)  # levels 1-2 rows kept
    assert np.all(res.v[6:] >= lo - 1e-12) and np.all(res.v[6:] <= hi + 1e-12)
    assert not np.allclose(res.v, v1)  # level 3 moved on from there
    b[:r1] = np.nan  # the first level: nothing to keep
    assert not hqp.solve_rows(A, b, lo, hi).success
