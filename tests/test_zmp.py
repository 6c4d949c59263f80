"""The eq. (13) ZMP/LIPM correction (icub_teleop.balance: lipm, zmp_qp,
correction), without a diagram.

Every expected value is recomputed here from the LIPM (zmp_test_helpers),
the closed-form per-axis clamp, Drake's ZmpPlanner or the analytic cosh/sinh
solution, never taken from the module under test.
"""

import math

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from pydrake.common.yaml import yaml_load_typed
from scipy.optimize import minimize
from zmp_test_helpers import (
    H_COM,
    POLYGONS,
    G,
    T,
    capture_point,
    corrected_zmp,
    desired_zmp,
    fall_back_reference,
    hip_roll_reference,
    min_jerk_path,
    run,
    shrunk,
    solve_qp2_exact,
    stack,
    synthetic_reference,
    zmp_test_config,
)

from icub_teleop.balance.correction import CorrectorState, ZmpCorrection
from icub_teleop.balance.corrector import ZmpCorrectorConfig
from icub_teleop.balance.lipm import dcm_coefficients, lipm_zmp_from_positions
from icub_teleop.balance.zmp_qp import SOLVERS, ZmpQp
from icub_teleop.errors import BalanceConfigError, DegeneratePolygonError
from icub_teleop.geometry.polygon import (
    centroid,
    contains,
    convex_hull,
    project,
    rect_polygon,
    shrink,
    signed_distance,
)

QP_SOLVERS = list(SOLVERS)  # daqp (its Clarabel fallback), clarabel alone
TOL = 1e-9
BOUNDARY_TOL = 1e-9


def _premise_balanced(D, h, poly, cfg) -> bool:
    """The desired's ZMP in the ZMP polygon and its capture point in the
    capture polygon on every tick (recomputed here)."""
    P, Pc = shrunk(poly, cfg)
    return bool(np.all(signed_distance(P, desired_zmp(D, h)) >= 1e-9)
                and np.all(signed_distance(Pc, capture_point(D, h)) >= 1e-9))


def _fit_inside(D, h, poly, cfg, fill=0.9):
    """D scaled about the polygon's centroid so that its ZMP and capture
    point use `fill` of the room (both are linear in D for a fixed h)."""
    P, Pc = shrunk(poly, cfg)
    o = centroid(Pc)
    rel = D - o
    Z = desired_zmp(rel, h)
    X = capture_point(rel, h)
    s = np.inf
    for poly_, pts in ((P, Z), (Pc, X), (Pc, rel)):
        num = poly_.b - poly_.A @ o  # room along each edge normal
        proj = pts @ poly_.A.T
        with np.errstate(divide="ignore"):
            r = np.where(proj > 0, num[None, :] / proj, np.inf)
        s = min(s, float(np.min(r)))
    return o + fill * min(s, 1e6) * rel


# ---------------------------------------------------------------- config ----
def test_config_loads_from_yaml_and_validates():
    cfg = yaml_load_typed(schema=ZmpCorrectorConfig, data="""
enabled: false
margin_m: 0.02
R_weights: [1.0, 3.0]
regularisation_weights: [1.0, 2.0]
regularisation_target: polygon_centre
reference_source: measured
solver: clarabel
solver_options: {max_iter: 50}
""")
    assert cfg.enabled is False and cfg.margin_m == 0.02 and cfg.R_weights == [1.0, 3.0]
    assert cfg.period_s == 0.004 and cfg.gravity_mps2 == 9.81
    assert cfg.reference_source_enum.value == "measured"
    ZmpCorrection(cfg)  # valid
    for bad in ({"reference_source": "feedback"}, {"regularisation_target": "middle"},
                {"solver": "gurobi"}, {"solver": "osqp"}, {"R_weights": [1.0]},
                {"margin_m": -0.01},
                {"R_weights": [0.0, 1.0], "regularisation_weights": [0.0, 1.0]},
                {"period_s": 0.0}):
        c = zmp_test_config(**bad)
        with pytest.raises(BalanceConfigError, match="ZmpCorrectorConfig"):
            ZmpCorrection(c)


# -------------------------------------------------------- LIPM helpers ----
def test_dcm_coefficients_make_the_capture_point_invariant():
    k = T * G / H_COM
    beta, lam = dcm_coefficients(T, k)
    assert beta == pytest.approx(math.sqrt(H_COM / G), rel=0.02)
    rng = np.random.default_rng(1)
    c, v, p = rng.normal(size=(3, 2))
    v_next = v + k * (c - p)
    c_next = c + T * v_next
    np.testing.assert_allclose(c_next + beta * v_next, lam * (c + beta * v) - (lam - 1) * p,
                               atol=1e-14)
    # p = ξ keeps ξ still
    xi = c + beta * v
    v2 = v + k * (c - xi)
    np.testing.assert_allclose(c + T * v2 + beta * v2, xi, atol=1e-14)


def test_lipm_zmp_from_positions_inverts_the_dynamics():
    rng = np.random.default_rng(2)
    k = T * G / H_COM
    c, v = np.zeros(2), np.zeros(2)
    C, Z = [c, c], []  # at rest before
    for _ in range(50):
        p = rng.normal(scale=0.05, size=2)
        v = v + k * (c - p)
        c = c + T * v
        C.append(c)
        Z.append(p)
    np.testing.assert_allclose(lipm_zmp_from_positions(np.array(C), T, G, H_COM), Z, atol=1e-12)


# ------------------------------------------------------- (c) QP oracles ----
boxes = st.tuples(st.floats(-0.2, 0.2), st.floats(-0.2, 0.2), st.floats(0.02, 0.4),
                  st.floats(0.02, 0.4))
weights = st.tuples(st.floats(0.01, 100.0), st.floats(0.01, 100.0))
targets = st.tuples(st.floats(-2.0, 2.0), st.floats(-2.0, 2.0))


@pytest.mark.parametrize("solver", QP_SOLVERS)
@settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(box=boxes, w=weights, target=targets)
def test_box_polygon_solution_is_the_per_axis_clamp(solver, box, w, target):
    cx, cy, lx, ly = box
    poly = rect_polygon([cx, cy], (lx, ly))
    Q = 2 * np.diag(w)
    t = np.asarray(target)
    sol = ZmpQp(solver).solve(Q, -Q @ t, poly.A, poly.b)
    clamp = np.clip(t, [cx - lx / 2, cy - ly / 2], [cx + lx / 2, cy + ly / 2])
    assert sol.ok
    np.testing.assert_allclose(sol.p_WZmp, clamp, atol=1e-12)
    # active: the target outside the polygon's own rows by more than the
    # QP's feasibility tolerance, 1e-12 m (the clamp's box edges, computed
    # here as cx -+ lx / 2, can differ from those rows by rounding)
    inside = np.all(poly.A @ t <= poly.b + 1e-12)
    assert sol.zmp_active == (not inside)


polys = st.lists(st.tuples(st.floats(-0.3, 0.3), st.floats(-0.3, 0.3)), min_size=3, max_size=12)


@pytest.mark.parametrize("solver", QP_SOLVERS)
@settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(points=polys, L=st.tuples(st.floats(0.1, 10), st.floats(-5, 5), st.floats(0.1, 10)),
       target=targets)
def test_general_polygon_solution_matches_enumeration_and_scipy(solver, points, L, target):
    try:
        poly = convex_hull(points)
        shrink(poly, 1e-3)  # no slivers: at least a 1 mm disc inside (a foot is)
    except DegeneratePolygonError:
        return
    if poly.num_edges > 16:
        return
    Lm = np.array([[L[0], 0.0], [L[1], L[2]]])
    Q = Lm @ Lm.T + 1e-3 * np.eye(2)
    q = -Q @ np.asarray(target)
    sol = ZmpQp(solver).solve(Q, q, poly.A, poly.b)
    x_ref, _ = solve_qp2_exact(Q, q, poly.A, poly.b)
    assert sol.ok
    np.testing.assert_allclose(sol.p_WZmp, x_ref, atol=1e-10)
    # an independent NLP solve agrees to its own accuracy
    res = minimize(lambda x: 0.5 * x @ Q @ x + q @ x, centroid(poly), jac=lambda x: Q @ x + q,
                   constraints=[{"type": "ineq", "fun": lambda x: poly.b - poly.A @ x,
                                 "jac": lambda x: -poly.A}], method="SLSQP",
                   options={"ftol": 1e-14, "maxiter": 500})
    f = lambda x: 0.5 * x @ Q @ x + q @ x  # noqa: E731
    # SLSQP may stop slightly outside (at an acute vertex the cost it gains
    # there can exceed any first-order allowance): its point brought onto the
    # polygon is feasible, so the optimum costs no more than that
    x_nlp = project(poly, res.x)
    assert f(sol.p_WZmp) <= f(x_nlp) + 1e-12 * (1 + abs(f(x_nlp)))
    assert signed_distance(poly, sol.p_WZmp) >= -1e-12


@pytest.mark.parametrize("solver", QP_SOLVERS)
def test_every_solver_agrees_on_a_corrected_run(solver):
    """All solvers give the same corrected trajectory (to rounding)."""
    poly = POLYGONS["double_rotated_20deg"]
    D = hip_roll_reference(0.12, duration_s=2.0)
    _, ref = run(zmp_test_config(), D, poly)
    _, out = run(zmp_test_config(solver=solver), D, poly)
    assert out[-1].fallback_count == 0
    np.testing.assert_allclose(stack(out, "p_WCoM"), stack(ref, "p_WCoM"), atol=1e-9)


def test_corrector_tick_on_a_box_is_the_clamp_of_the_desired_zmp():
    """Paper case: feet aligned (box polygon), no capture constraint: each
    tick's ZMP is the clamp of the LIPM ZMP the desired asks for."""
    poly = POLYGONS["double_aligned"]
    cfg = zmp_test_config(capture_constraint=False)
    P = shrink(poly, cfg.margin_m)
    lo, hi = P.vertices.min(axis=0), P.vertices.max(axis=0)
    D = np.c_[0.5 * hip_roll_reference(0.12, 3.0)[:, 1], hip_roll_reference(0.12, 3.0)[:, 1]]
    corr, out = run(cfg, D, poly)
    k = T * G / H_COM
    s = corr.initial_state(D[0])
    for n, d in enumerate(D):
        v_des = (d - s.p_WCoM_desired_prev) / T + cfg.position_gain_per_s * (
            s.p_WCoM_desired_prev - s.p_WCoM)
        p_unc = s.p_WCoM - (v_des - s.v_WCoM) / k
        np.testing.assert_allclose(out[n].p_WZmp, np.clip(p_unc, lo, hi), atol=1e-12)
        s = out[n]
    assert sum(o.zmp_constraint_active for o in out) > 50


def test_matches_drake_zmp_planner_on_a_weight_shift():
    """Drake's ZmpPlanner plans a CoM whose ZMP shifts from the stance centre
    onto the left foot; sampled every T it is balanced, so it passes through
    unchanged, and the corrector's ZMP is the planner's c − (h/g) c̈."""
    from pydrake.planning import ZmpPlanner
    from pydrake.trajectories import PiecewisePolynomial

    poly = POLYGONS["double_rotated_20deg"]
    knots = np.array([0.0, 0.5, 1.5, 4.0])
    zmp_d = np.array([[0.0, 0.0, 0.01, 0.01], [0.0, 0.0, 0.05, 0.05]])
    planner = ZmpPlanner()
    planner.Plan(PiecewisePolynomial.FirstOrderHold(knots, zmp_d), np.zeros(4), H_COM, G)
    t = np.arange(0.0, 4.0, T)
    D = np.array([planner.get_nominal_com(ti).ravel() for ti in t])
    # the planner starts at rest on the origin, as the corrector does
    zmp_plan = np.array([(planner.get_nominal_com(ti) - H_COM / G * planner.get_nominal_comdd(ti)
                          ).ravel() for ti in t])
    cfg = zmp_test_config()
    assert _premise_balanced(D, H_COM, poly, cfg)
    _, out = run(cfg, D, poly)
    np.testing.assert_allclose(stack(out, "p_WCoM"), D, atol=TOL)
    # tick n's ZMP acts at sample n−1 (centred difference)
    np.testing.assert_allclose(stack(out, "p_WZmp")[2:], zmp_plan[1:-1], atol=2e-5)
    assert not any(o.constraint_active for o in out)


def test_saturated_zmp_follows_the_analytic_lipm():
    """A desired that accelerates laterally faster than any ZMP in the feet
    allows: the ZMP stays on the edge and the CoM follows the LIPM solution
    c(t) = p + (c0 − p) cosh ωt + (v0/ω) sinh ωt about that edge."""
    poly = POLYGONS["double_aligned"]
    cfg = zmp_test_config(capture_constraint=False, position_gain_per_s=0.0)
    P = shrink(poly, cfg.margin_m)
    y_lo = P.vertices[:, 1].min()
    t = np.arange(0.0, 0.6, T)
    D = np.c_[0 * t, 0.5 * 10.0 * t**2]  # 10 m/s² to the left: ZMP at −0.49 m
    _, out = run(cfg, D, poly)
    Z = stack(out, "p_WZmp")
    n0 = 1  # tick 0 is at rest (ṗ_des = 0); from tick 1 on the edge
    assert np.all(np.abs(Z[n0:, 1] - y_lo) < 1e-12)
    C = stack(out, "p_WCoM")[:, 1]
    V = stack(out, "v_WCoM")[:, 1]
    w = math.sqrt(G / H_COM)
    c0, v0 = C[n0 - 1], V[n0 - 1]
    # semi-implicit Euler: c_n sits at t_n, v_n at t_n − T/2
    tt = T * (np.arange(len(C)) - (n0 - 1))
    c_an = y_lo + (c0 - y_lo) * np.cosh(w * tt) + v0 / w * np.sinh(w * tt)
    err = np.abs(C - c_an)[n0:]
    # O(T) from the half-step velocity offset: |v| T / 2 at most
    assert np.all(err <= 0.5 * T * np.abs(V[n0:]).max() + 1e-9)
    assert C[-1] > 0.05  # it did move a lot


# ------------------------------------------------- (a) balanced: exact ----
@pytest.mark.parametrize("poly_name", sorted(POLYGONS))
@pytest.mark.parametrize("source", ["reference", "measured_perfect_tracking"])
def test_balanced_motion_passes_through_exactly(poly_name, source):
    poly = POLYGONS[poly_name]
    cfg = zmp_test_config()
    rng = np.random.default_rng(sorted(POLYGONS).index(poly_name))
    W = rng.normal(scale=0.05, size=(6, 2))
    D = _fit_inside(min_jerk_path(W, np.full(5, 0.7)), H_COM, poly, cfg)
    assert _premise_balanced(D, H_COM, poly, cfg)
    if source == "reference":
        _, out = run(cfg, D, poly)
    else:  # measured mode with a robot that tracks perfectly (LIPM model)
        cfg = zmp_test_config(reference_source="measured")
        corr = ZmpCorrection(cfg)
        s = corr.initial_state(D[0])
        out = []
        for d in D:
            m = np.r_[s.p_WCoM, H_COM, s.v_WCoM, 0.0]
            s = corr.tick(s, d, m, poly)
            out.append(s)
    np.testing.assert_allclose(stack(out, "p_WCoM"), D, atol=TOL, rtol=0)
    V_des = np.diff(np.vstack([D[:1], D]), axis=0) / T
    np.testing.assert_allclose(stack(out, "v_WCoM"), V_des, atol=TOL, rtol=0)
    np.testing.assert_allclose(stack(out, "p_WZmp"), desired_zmp(D, H_COM), atol=1e-9)
    assert not any(o.constraint_active for o in out)
    assert out[-1].fallback_count == 0


def test_synthetic_hip_roll_on_the_robot_is_balanced_and_passes_through():
    D = synthetic_reference("hip_roll")
    if D is None:
        pytest.skip("icub_teleop.motion.synthetic not available")
    poly = POLYGONS["double_rotated_20deg"]
    # its ZMP comes within 1.3 cm of the feet's edge: balanced for a 1 cm
    # margin (the 2 cm default corrects it)
    cfg = zmp_test_config(margin_m=0.01)
    assert _premise_balanced(D, H_COM, poly, cfg), \
        "the synthetic hip_roll, mapped onto the robot's feet, is no longer balanced"
    _, out = run(cfg, D, poly)
    np.testing.assert_allclose(stack(out, "p_WCoM"), D, atol=TOL, rtol=0)
    assert not any(o.constraint_active for o in out)


@settings(max_examples=25, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(data=st.data())
def test_random_balanced_trajectories_pass_through_exactly(data):
    poly = POLYGONS[data.draw(st.sampled_from(sorted(POLYGONS)))]
    n_wp = data.draw(st.integers(2, 6))
    W = np.array(data.draw(st.lists(st.tuples(st.floats(-0.2, 0.2), st.floats(-0.2, 0.2)),
                                    min_size=n_wp, max_size=n_wp)))
    durs = np.array(data.draw(st.lists(st.floats(0.2, 1.5), min_size=n_wp - 1,
                                       max_size=n_wp - 1)))
    D0 = min_jerk_path(W, durs, t0=0.1, tail=0.3)
    # a squat-like smooth CoM height between 0.42 and 0.50 m
    amp, f = data.draw(st.floats(0.0, 0.04)), data.draw(st.floats(0.1, 1.0))
    h = 0.46 + amp * np.sin(2 * np.pi * f * T * np.arange(len(D0)))
    cfg = zmp_test_config(solver=data.draw(st.sampled_from(QP_SOLVERS)))
    D = _fit_inside(D0, h, poly, cfg, fill=data.draw(st.floats(0.1, 0.95)))
    if np.ptp(D0, axis=0).max() < 1e-9:
        return
    assert _premise_balanced(D, h, poly, cfg)
    _, out = run(cfg, D, poly, h=h)
    np.testing.assert_allclose(stack(out, "p_WCoM"), D, atol=TOL, rtol=0)
    assert not any(o.constraint_active for o in out)


def test_pass_through_when_disabled():
    poly = POLYGONS["double_aligned"]
    D = fall_back_reference()
    _, out = run(zmp_test_config(enabled=False), D, poly)
    np.testing.assert_array_equal(stack(out, "p_WCoM"), D)
    np.testing.assert_allclose(stack(out, "p_WZmp"), desired_zmp(D, H_COM), atol=1e-12)
    assert not any(o.constraint_active for o in out)
    assert min(signed_distance(poly, stack(out, "p_WZmp"))) < -0.05  # it is unbalanced


# ------------------------------------------------ (b) unbalanced motions ----
def _check_corrected(cfg, D, poly, h, out, expect_correction=True, strict_capture=True):
    """The properties every corrected run must have (recomputed here)."""
    P, Pc = shrunk(poly, cfg)
    C = stack(out, "p_WCoM")
    Z = stack(out, "p_WZmp")
    assert out[-1].fallback_count == 0
    assert all(o.solve_ok for o in out)
    # every ZMP solution inside the ZMP polygon...
    assert np.all(signed_distance(P, Z) >= -1e-12)
    # ...and it is the LIPM ZMP of the corrected trajectory itself, except on
    # a tick that starts with a capture reset (the velocity is set back onto
    # the capture polygon, by design and counted: the positions' second
    # difference there is not that tick's ZMP; Hypothesis found one with a
    # swinging CoM height)
    Zc = corrected_zmp(C, D[0], h)
    resets = np.diff([0] + [o.capture_reset_count for o in out]) > 0
    np.testing.assert_allclose(Zc[~resets], Z[~resets], atol=1e-9)
    assert np.all(signed_distance(P, Zc[~resets]) >= -BOUNDARY_TOL)
    # where the output differs from what the desired asked for, a constraint
    # is tight: the ZMP on the polygon's edge, or the next capture point on
    # the capture polygon's edge
    hh = np.broadcast_to(h, (len(D),))
    prev = [None] + out[:-1]
    n_on_edge = n_corrected = 0
    for n, (o, p) in enumerate(zip(out, prev)):
        c, v, dp = (D[0], np.zeros(2), D[0]) if p is None else (p.p_WCoM, p.v_WCoM,
                                                                 p.p_WCoM_desired_prev)
        k = T * G / hh[n]
        v_des = (D[n] - dp) / T + cfg.position_gain_per_s * (dp - c)
        p_unc = c - (v_des - v) / k
        if np.linalg.norm(o.p_WZmp - p_unc) > 1e-9:
            assert o.constraint_active
            n_corrected += 1
            on_edge = abs(signed_distance(P, o.p_WZmp)) < BOUNDARY_TOL
            n_on_edge += on_edge
            if cfg.capture_constraint:
                beta = max(np.roots([k, k * T, -T]).real)
                d_next = signed_distance(Pc, o.p_WCoM + beta * o.v_WCoM)
                if strict_capture:
                    assert on_edge or abs(d_next) < BOUNDARY_TOL
                else:
                    # a changing h moves ξ a little between ticks; once out
                    # of P', ξ may stay where it is (relaxed bound): still
                    # binding (ξ⁺ not strictly inside), no further out than ξ
                    xi = c + beta * v
                    assert on_edge or d_next < BOUNDARY_TOL
                    if signed_distance(P, xi) >= 0:
                        assert d_next >= min(0.0, signed_distance(Pc, xi)) - BOUNDARY_TOL
            else:
                assert on_edge
    if expect_correction:
        # (with the capture constraint the brake may start early enough that
        # the ZMP never needs the edge: then the capture point is on its edge)
        assert n_corrected > 0 and (cfg.capture_constraint or n_on_edge == n_corrected)
    return P, Pc


UNBALANCED = {
    "hip_roll_x1.8": lambda: hip_roll_reference(0.12),
    "fall_back": lambda: fall_back_reference(),
    "synthetic_hip_roll_x1.6": lambda: synthetic_reference("hip_roll", lateral_gain=1.6),
    "synthetic_fall_back": lambda: synthetic_reference("fall_back"),
}


@pytest.mark.parametrize("poly_name", ["double_aligned", "double_rotated_20deg"])
@pytest.mark.parametrize("ref", sorted(UNBALANCED))
def test_unbalanced_reference_is_corrected_into_the_polygon(ref, poly_name):
    D = UNBALANCED[ref]()
    if D is None:
        pytest.skip("icub_teleop.motion.synthetic not available")
    poly = POLYGONS[poly_name]
    cfg = zmp_test_config()
    P, Pc = shrunk(poly, cfg)
    assert np.min(signed_distance(P, desired_zmp(D, H_COM))) < -0.005, "premise: unbalanced"
    _, out = run(cfg, D, poly)
    P, Pc = _check_corrected(cfg, D, poly, H_COM, out)
    # the capture constraint also keeps the corrected CoM itself inside
    assert np.all(signed_distance(Pc, stack(out, "p_WCoM")) >= -1e-9)


def test_single_support_sway_is_corrected():
    poly = POLYGONS["single_left"]
    D = hip_roll_reference(0.05) + [0.0, 0.07]  # ±5 cm about the foot centre
    cfg = zmp_test_config()
    _, out = run(cfg, D, poly)
    _check_corrected(cfg, D, poly, H_COM, out)


def test_without_the_capture_constraint_eq13_alone_lets_the_com_run_away():
    """The paper's eq. (13) on its own: every corrected ZMP is on the edge
    and the reference's ZMP is always inside, but the CoM crosses the heels
    and diverges (why the capture constraint is on by default)."""
    poly = POLYGONS["double_aligned"]
    D = fall_back_reference(duration_s=2.5)
    cfg = zmp_test_config(capture_constraint=False)
    _, out = run(cfg, D, poly)
    _check_corrected(cfg, D, poly, H_COM, out)
    P = shrink(poly, cfg.margin_m)
    assert np.min(signed_distance(P, stack(out, "p_WCoM"))) < -0.5
    # with it, the CoM comes to rest inside, capture_margin_m from the edge
    _, out2 = run(zmp_test_config(), D, poly)
    P, Pc = shrunk(poly, zmp_test_config())
    assert np.all(signed_distance(Pc, stack(out2, "p_WCoM")) >= -1e-9)
    assert abs(signed_distance(Pc, out2[-1].p_WCoM)) < 1e-3
    assert np.linalg.norm(out2[-1].v_WCoM) < 1e-3


def test_after_the_operator_comes_back_the_reference_returns_to_the_desired():
    """The position feedback of ṗ_des: after a saturated sway the corrected
    CoM converges back onto the desired one (eq. 13 alone keeps the offset)."""
    poly = POLYGONS["double_rotated_20deg"]
    D = np.vstack([hip_roll_reference(0.12, duration_s=3.9),  # ends near 0, moving
                   min_jerk_path(np.array([hip_roll_reference(0.12, 3.9)[-1], [0.0, 0.0]]),
                                 [1.0], t0=0.0, tail=3.0)])
    _, out = run(zmp_test_config(), D, poly)
    assert np.linalg.norm(out[-1].p_WCoM - D[-1]) < 1e-4
    _, out0 = run(zmp_test_config(position_gain_per_s=0.0), D, poly)
    assert np.linalg.norm(out0[-1].p_WCoM - D[-1]) > 1e-3


@settings(max_examples=25, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(data=st.data())
def test_random_unbalanced_trajectories_stay_balanced(data):
    poly = POLYGONS[data.draw(st.sampled_from(sorted(POLYGONS)))]
    n_wp = data.draw(st.integers(2, 6))
    W = np.array(data.draw(st.lists(st.tuples(st.floats(-0.4, 0.4), st.floats(-0.4, 0.4)),
                                    min_size=n_wp, max_size=n_wp)))
    W[0] = centroid(poly)  # starting from a balanced stance
    durs = np.array(data.draw(st.lists(st.floats(0.05, 1.0), min_size=n_wp - 1,
                                       max_size=n_wp - 1)))
    D = min_jerk_path(W, durs, t0=0.1, tail=0.5)
    amp, f = data.draw(st.floats(0.0, 0.04)), data.draw(st.floats(0.1, 1.0))
    h = 0.46 + amp * np.sin(2 * np.pi * f * T * np.arange(len(D)))
    # (eq. 13 alone, capture_constraint off, runs away on such references:
    # shown deterministically above; here the product default)
    cfg = zmp_test_config(solver=data.draw(st.sampled_from(QP_SOLVERS)))
    _, out = run(cfg, D, poly, h=h)
    _check_corrected(cfg, D, poly, h, out, expect_correction=False,
                     strict_capture=amp == 0.0)
    # bounded: the corrected CoM stays in the capture polygon (up to the
    # small drift a changing h causes)
    P, Pc = shrunk(poly, cfg)
    assert np.all(signed_distance(Pc, stack(out, "p_WCoM")) >= -2e-3)


# ------------------------------------------------------- (d) polygons ----
def test_degenerate_polygon_is_a_clear_error_and_the_corrector_holds():
    tiny = rect_polygon([0.0, 0.07], (0.12, 0.015))  # narrower than 2 × margin
    cfg = zmp_test_config()
    with pytest.raises(DegeneratePolygonError, match="no support area"):
        shrink(tiny, cfg.margin_m)
    corr = ZmpCorrection(cfg)
    s0 = corr.initial_state([0.0, 0.07])
    s = corr.tick(s0, [0.01, 0.07], np.r_[0, 0, H_COM, 0, 0, 0], tiny)
    assert not s.solve_ok and s.fallback_count == 1
    np.testing.assert_array_equal(s.p_WCoM, s0.p_WCoM)
    assert "no support area" in corr.last_error
    # no polygon at all (no foot in contact): the same
    s = corr.tick(s, [0.01, 0.07], np.r_[0, 0, H_COM, 0, 0, 0], None)
    assert s.fallback_count == 2 and np.all(np.isfinite(s.p_WCoM))
    # too many edges for the rows reserved
    circle = convex_hull(np.c_[np.cos(np.linspace(0, 2 * np.pi, 40, endpoint=False)),
                               np.sin(np.linspace(0, 2 * np.pi, 40, endpoint=False))] * 0.1)
    s = corr.tick(s, [0.01, 0.07], np.r_[0, 0, H_COM, 0, 0, 0], circle)
    assert s.fallback_count == 3 and "max_polygon_edges" in corr.last_error


def test_polygon_change_to_single_support_keeps_the_zmp_inside():
    """Weight on the left foot, then the right foot lifts: the capture point
    may be outside the new polygon; the QP stays feasible and the ZMP in."""
    cfg = zmp_test_config()
    corr = ZmpCorrection(cfg)
    two, one = POLYGONS["double_rotated_20deg"], POLYGONS["single_left"]
    D = min_jerk_path(np.array([[0.0, 0.0], [0.0, 0.06]]), [1.0], t0=0.1, tail=2.0)
    s = corr.initial_state(D[0])
    P1 = shrink(one, cfg.margin_m)
    for n, d in enumerate(D):
        poly = two if n < 200 else one  # lifts at 0.8 s, still moving
        s = corr.tick(s, d, np.r_[0, 0, H_COM, 0, 0, 0], poly)
        assert s.solve_ok
        if n >= 200:
            assert signed_distance(P1, s.p_WZmp) >= -1e-12
    assert s.fallback_count == 0
    assert contains(P1, s.p_WCoM)


# -------------------------------------------- (e) failures and bad input ----
def test_a_failed_daqp_solve_falls_back_to_clarabel():
    """DAQP stopped after one iteration (exit flag -4, iteration limit): the
    QP goes to Clarabel through the MathematicalProgram, whose point is
    polished to the same exact answer, and the corrected run is the same."""
    box = rect_polygon([0.0, 0.0], (0.1, 0.06))
    Q = 2.0 * np.eye(2)
    target = np.array([0.2, 0.1])  # outside: the corner (0.05, 0.03) binds
    sol = ZmpQp("daqp", solver_options={"iter_limit": 1}).solve(Q, -Q @ target, box.A, box.b)
    assert sol.ok and sol.zmp_active
    assert sol.status == "daqp(exit flag -4), then kSolutionFound"
    np.testing.assert_allclose(sol.p_WZmp, [0.05, 0.03], atol=1e-15)
    assert ZmpQp("daqp").solve(Q, -Q @ target, box.A, box.b).status == "daqp"
    poly = POLYGONS["double_rotated_20deg"]
    D = hip_roll_reference(0.12, duration_s=2.0)
    _, ref = run(zmp_test_config(), D, poly)
    _, out = run(zmp_test_config(solver_options={"iter_limit": 1}), D, poly)
    assert out[-1].fallback_count == 0 and sum(o.constraint_active for o in out) > 50
    np.testing.assert_allclose(stack(out, "p_WCoM"), stack(ref, "p_WCoM"), atol=1e-12)


def test_failed_solve_holds_the_last_safe_reference_and_counts():
    poly = POLYGONS["double_rotated_20deg"]
    D = hip_roll_reference(0.12, duration_s=1.5)
    good = ZmpCorrection(zmp_test_config())
    failing = ZmpCorrection(zmp_test_config(solver="clarabel", solver_options={"max_iter": 1}))
    m = np.r_[0, 0, H_COM, 0, 0, 0]
    s = good.initial_state(D[0])
    for d in D[:200]:
        s = good.tick(s, d, m, poly)
    safe = s
    for i, d in enumerate(D[200:210]):
        s = failing.tick(s, d, m, poly)
        assert not s.solve_ok and s.fallback_count == i + 1
        np.testing.assert_array_equal(s.p_WCoM, safe.p_WCoM)
        np.testing.assert_array_equal(s.v_WCoM, safe.v_WCoM)
        np.testing.assert_array_equal(s.p_WZmp, safe.p_WZmp)
    assert "kIterationLimit" in failing.last_error
    for d in D[210:]:
        s = good.tick(s, d, m, poly)
        assert s.solve_ok
    assert s.fallback_count == 10
    # and what it produced after the failures is still balanced
    assert signed_distance(shrink(poly, 0.01), s.p_WZmp) >= -1e-12


@pytest.mark.parametrize("bad", ["desired_nan", "desired_inf", "height_nan", "height_low",
                                 "measured_v_nan_measured_mode"])
def test_bad_input_holds_and_counts_then_recovers(bad):
    poly = POLYGONS["double_aligned"]
    cfg = zmp_test_config(reference_source="measured" if "measured_mode" in bad
                             else "reference")
    corr = ZmpCorrection(cfg)
    D = hip_roll_reference(0.05, duration_s=1.0)
    s = corr.initial_state(D[0])
    for n, d in enumerate(D):
        m = np.r_[s.p_WCoM, H_COM, s.v_WCoM, 0.0]
        if 100 <= n < 105:
            if bad == "desired_nan":
                d = np.array([np.nan, 0.0])
            elif bad == "desired_inf":
                d = np.array([0.0, np.inf])
            elif bad == "height_nan":
                m[2] = np.nan
            elif bad == "height_low":
                m[2] = 0.01
            else:
                m[3] = np.nan
            before = s
            s = corr.tick(s, d, m, poly)
            assert not s.solve_ok
            np.testing.assert_array_equal(s.p_WCoM, before.p_WCoM)
        else:
            s = corr.tick(s, d, m, poly)
            assert s.solve_ok
        assert np.all(np.isfinite(s.to_vector()))
    assert s.fallback_count == 5


def test_unused_measured_velocity_does_not_stop_the_reference_mode():
    corr = ZmpCorrection(zmp_test_config())
    s = corr.initial_state([0.0, 0.0])
    s = corr.tick(s, [0.001, 0.0], np.r_[0, 0, H_COM, np.nan, np.nan, np.nan],
                  POLYGONS["double_aligned"])
    assert s.solve_ok and s.fallback_count == 0


def test_state_vector_round_trip():
    s = CorrectorState(p_WCoM=np.array([1.0, 2.0]), v_WCoM=np.array([3.0, 4.0]),
                       p_WCoM_desired_prev=np.array([5.0, 6.0]), p_WZmp=np.array([7.0, 8.0]),
                       initialized=True, constraint_active=True, solve_ok=False,
                       fallback_count=9, solve_time_ms=0.5, zmp_constraint_active=True,
                       capture_constraint_active=False, tick_count=11)
    x = s.to_vector()
    assert x.shape == (CorrectorState.SIZE,)
    np.testing.assert_array_equal(CorrectorState.from_vector(x).to_vector(), x)


def test_regularisation_towards_polygon_centre_biases_a_balanced_motion():
    """The original formulation (pull to the centre) does not pass a balanced
    motion through; ours does (tested above). Documented trade-off."""
    poly = POLYGONS["double_aligned"]
    cfg = zmp_test_config(regularisation_target="polygon_centre",
                             regularisation_weights=[1e-2, 2e-2])
    D = _fit_inside(min_jerk_path(np.array([[0.0, 0.0], [0.03, 0.05]]), [1.0]), H_COM, poly,
                    zmp_test_config())
    _, out = run(cfg, D, poly)
    assert np.max(np.abs(stack(out, "p_WCoM") - D)) > 1e-4


def test_support_flicker_does_not_make_the_reference_run_away():
    """The measured polygon drops to the left foot for 0.48 s (a foot
    unloading in the closed loop) with the CoM between the feet: the capture
    point is far outside, the velocity is reset (counted), the reference
    shifts onto the left foot and comes back to the desired CoM afterwards;
    without the reset it diverges (what made the closed-loop hip_roll fall)."""
    two, one = POLYGONS["double_rotated_20deg"], POLYGONS["single_left"]
    D = np.zeros((1000, 2))
    polys = [two] * 100 + [one] * 120 + [two] * 780
    finals = {}
    for reset_m in (zmp_test_config().capture_reset_m, 1e9):
        cfg = zmp_test_config(capture_reset_m=reset_m)
        corr = ZmpCorrection(cfg)
        s = corr.initial_state(D[0])
        C = []
        for d, poly in zip(D, polys):
            s = corr.tick(s, d, np.r_[0, 0, H_COM, 0, 0, 0], poly)
            C.append(s.p_WCoM)
        finals[reset_m] = (np.array(C), s)
    C, s = finals[zmp_test_config().capture_reset_m]
    P, Pc = shrunk(two, zmp_test_config())
    assert s.capture_reset_count >= 1 and s.fallback_count == 0
    assert np.all(signed_distance(P, C) >= 0)
    assert np.linalg.norm(s.p_WCoM - D[-1]) < 1e-3 and np.linalg.norm(s.v_WCoM) < 1e-2
    C0, s0 = finals[1e9]
    assert s0.capture_reset_count == 0
    assert np.min(signed_distance(P, C0)) < -0.1
