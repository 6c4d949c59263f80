"""The corrector with the angular momentum's ZMP shift: the LIPM ZMP plus
the measured shift δ = (−L̇_y, L̇_x)/(m g) is what it keeps in the polygon."""

import numpy as np
import pytest
from pydrake.common.value import Value
from pydrake.multibody.plant import MultibodyPlant
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import DiagramBuilder
from pydrake.systems.primitives import (
    ConstantValueSource,
    ConstantVectorSource,
    TrajectorySource,
)
from pydrake.trajectories import PiecewisePolynomial
from zmp_test_helpers import (
    H_COM,
    POLYGONS,
    min_jerk_path,
    shrunk,
    stack,
    zmp_test_config,
)

from icub_teleop.app.scenario import load_scenario
from icub_teleop.balance.correction import ZmpCorrection
from icub_teleop.balance.corrector import ZmpCorrector
from icub_teleop.balance.monitor import (
    BalanceConfig,
    BalanceMonitor,
    angular_zmp_shift,
    low_pass,
)
from icub_teleop.errors import ScenarioError
from icub_teleop.geometry.polygon import (
    contains,
    rect_polygon,
    signed_distance,
    translate,
)
from icub_teleop.robot.icub import AddIcub, IcubModel, load_robot_config


def test_translate_moves_vertices_and_halfspaces_together():
    P = rect_polygon(np.array([0.01, -0.02]), (0.2, 0.3), 0.3)
    d = np.array([0.013, -0.007])
    Q = translate(P, d)
    np.testing.assert_allclose(Q.vertices, P.vertices + d)
    rng = np.random.default_rng(3)
    for p in rng.uniform(-0.2, 0.2, (200, 2)):
        assert contains(Q, p + d) == contains(P, p)
        assert signed_distance(Q, p + d) == pytest.approx(signed_distance(P, p), abs=1e-12)


def _ticks(cfg, D, poly, offsets):
    corr = ZmpCorrection(cfg)
    s = corr.initial_state(D[0])
    out = []
    m = np.r_[0.0, 0.0, H_COM, 0.0, 0.0, 0.0]
    for d, off in zip(D, offsets):
        s = corr.tick(s, d, m, poly, zmp_offset=off)
        out.append(s)
    return out


# a forward move whose LIPM ZMP stays inside the ZMP polygon by a few mm
_POLY = POLYGONS["double_rotated_20deg"]


def _forward_move():
    P, _ = shrunk(_POLY, zmp_test_config())
    x_front = P.vertices[:, 0].max()
    return min_jerk_path(np.array([[0.0, 0.0], [0.5 * x_front, 0.0]]), np.array([0.8]))


def test_without_the_option_the_offset_is_ignored():
    D = _forward_move()
    delta = np.tile([0.02, 0.0], (len(D), 1))
    a = _ticks(zmp_test_config(), D, _POLY, delta)
    b = _ticks(zmp_test_config(), D, _POLY, [None] * len(D))
    np.testing.assert_array_equal(stack(a, "p_WCoM"), stack(b, "p_WCoM"))
    np.testing.assert_allclose(stack(a, "p_WCoM"), D, rtol=0, atol=1e-15)  # passes through


@pytest.mark.parametrize("delta_x", [0.0, 0.025, -0.01])
def test_the_lipm_zmp_plus_the_offset_stays_inside(delta_x):
    cfg = zmp_test_config(angular_momentum_offset=True)
    D = _forward_move()
    P, _ = shrunk(_POLY, cfg)
    delta = np.array([delta_x, 0.004])
    states = _ticks(cfg, D, _POLY, np.tile(delta, (len(D), 1)))
    zmp = stack(states, "p_WZmp")
    margins = signed_distance(P, zmp + delta)
    assert margins.min() >= -1e-9  # p + δ in the ZMP polygon on every tick
    moved = np.abs(stack(states, "p_WCoM") - D).max()
    plain = signed_distance(P, zmp).min()
    if delta_x > 0:  # the shift pushes the move's ZMP out: it is corrected
        assert moved > 2e-3 and margins.min() < cfg.capture_margin_m + 1e-9
    elif delta_x < 0:  # the shift is away from the front edge: passes through
        assert moved < 1e-15 and plain >= 0.0


def test_the_offset_is_clipped_and_non_finite_is_none():
    cfg = zmp_test_config(angular_momentum_offset=True, angular_offset_max_m=0.01)
    D = _forward_move()
    big = _ticks(cfg, D, _POLY, np.tile([0.5, 0.0], (len(D), 1)))
    clipped = _ticks(cfg, D, _POLY, np.tile([0.01, 0.0], (len(D), 1)))
    np.testing.assert_array_equal(stack(big, "p_WCoM"), stack(clipped, "p_WCoM"))
    nan = _ticks(cfg, D, _POLY, np.tile([np.nan, 0.0], (len(D), 1)))
    none = _ticks(cfg, D, _POLY, [None] * len(D))
    np.testing.assert_array_equal(stack(nan, "p_WCoM"), stack(none, "p_WCoM"))
    assert all(s.fallback_count == 0 for s in big + nan)


def test_the_shift_has_the_sign_of_the_ground_moment():
    # about the CoM the ground force (0, 0, m g) at p makes the moment
    # −(p_x − c_x) m g about y and (p_y − c_y) m g about x: L̇ = that moment
    mg, dt = 300.0, 0.004
    shift = angular_zmp_shift(np.array([0.0, 1.2, 0.0]), np.zeros(3), dt, mg)
    assert shift == pytest.approx([-1.2 / (dt * mg), 0.0])
    shift = angular_zmp_shift(np.array([0.6, 0.0, 5.0]), np.zeros(3), dt, mg)
    assert shift == pytest.approx([0.0, 0.6 / (dt * mg)])
    assert low_pass([1.0, 2.0], [3.0, 2.0], 0.25) == [1.5, 2.0]


def test_an_unknown_momentum_source_is_refused_before_the_run():
    sc = load_scenario("replay")
    sc.balance.angular_offset_source = "planned"
    with pytest.raises(ScenarioError, match="angular_offset_source"):
        sc.validate()


def _pitching_robot(alpha: float, duration_s: float = 0.3):
    """iCub's whole body turning about world y at alpha [rad/s²] from rest
    (joints at zero): samples every monitor period of its state, plant."""
    cfg = load_robot_config()
    plant = MultibodyPlant(0.0)
    inst = AddIcub(plant, None, cfg)
    plant.Finalize()
    icub = IcubModel.from_plant(plant, inst, cfg)
    ctx = plant.CreateDefaultContext()
    T = BalanceConfig().period_s
    t = np.arange(0.0, duration_s + T / 2, T)
    X = []
    for tk in t:
        theta, omega = 0.5 * alpha * tk ** 2, alpha * tk
        q = plant.GetPositions(ctx).copy()
        q[:4] = [np.cos(theta / 2), 0.0, np.sin(theta / 2), 0.0]  # w x y z
        v = np.zeros(plant.num_velocities())
        v[1] = omega  # the base's angular velocity in world, about y
        X.append(np.concatenate([q, v]))
    return plant, icub, t, np.array(X).T


@pytest.mark.parametrize("source", ["measured", "reference"])
def test_the_monitor_shift_is_the_inertia_times_the_angular_acceleration(source):
    alpha = 2.0
    plant, icub, t, X = _pitching_robot(alpha)
    cfg = BalanceConfig(angular_offset_source=source)
    b = DiagramBuilder()
    monitor = b.AddSystem(BalanceMonitor(plant, icub, cfg))
    if source == "measured":
        state = b.AddSystem(TrajectorySource(PiecewisePolynomial.FirstOrderHold(t, X)))
    else:  # the controller's model moves, the plant stands still
        state = b.AddSystem(ConstantVectorSource(X[:, 0]))
    b.Connect(state.get_output_port(), monitor.GetInputPort("plant_state"))
    if source == "reference":
        nq = plant.num_positions()
        ref = b.AddSystem(TrajectorySource(PiecewisePolynomial.FirstOrderHold(t, X[:nq])))
        b.Connect(ref.get_output_port(), monitor.GetInputPort("reference_configuration"))
    diagram = b.Build()
    sim = Simulator(diagram)
    sim.AdvanceTo(t[-1])
    out = monitor.GetOutputPort("zmp_angular_offset").Eval(
        monitor.GetMyContextFromRoot(sim.get_context()))
    # L about the CoM is I_G ω for a rigid motion: L̇_y = I_yy α
    ctx = plant.CreateDefaultContext()
    plant.SetPositionsAndVelocities(ctx, X[:, -1])
    I_G = plant.CalcSpatialInertia(ctx, plant.world_frame(), plant.GetBodyIndices(
        icub.model_instance)).Shift(plant.CalcCenterOfMassPositionInWorld(ctx))
    mg = plant.CalcTotalMass(ctx) * 9.81
    I_yy = I_G.CalcRotationalInertia().CopyToFullMatrix3()[1, 1]
    assert out[0] == pytest.approx(-I_yy * alpha / mg, rel=0.02)
    assert abs(out[1]) < 0.05 * abs(out[0])


@pytest.mark.parametrize("enabled", [True, False])
def test_the_corrector_system_plans_with_its_zmp_offset_input(enabled):
    """The LeafSystem's zmp_offset input gives what the tick gives with it
    (and nothing without the option)."""
    cfg = zmp_test_config(angular_momentum_offset=enabled)
    D = _forward_move()
    delta = np.array([0.025, 0.004])
    t = 0.004 * np.arange(len(D))
    b = DiagramBuilder()
    z = b.AddSystem(ZmpCorrector(cfg))
    for port, system in (
            ("p_WCoM_desired", TrajectorySource(PiecewisePolynomial.FirstOrderHold(t, D.T))),
            ("com_state_measured", ConstantVectorSource(np.r_[0.0, 0.0, H_COM, 0.0, 0.0, 0.0])),
            ("support_polygon", ConstantValueSource(Value[object](_POLY))),
            ("zmp_offset", ConstantVectorSource(delta))):
        b.Connect(b.AddSystem(system).get_output_port(), z.GetInputPort(port))
    sim = Simulator(b.Build())
    sim.AdvanceTo(t[-2] + 0.002)  # after the tick at t[-2]
    ctx = z.GetMyContextFromRoot(sim.get_context())
    ticks = _ticks(cfg, D, _POLY, np.tile(delta, (len(D), 1)))
    np.testing.assert_allclose(z.GetOutputPort("p_WCoM_corrected").Eval(ctx),
                               ticks[len(D) - 2].p_WCoM, atol=1e-12, rtol=0)
    moved = np.abs(stack(ticks, "p_WCoM") - D).max()
    assert (moved > 2e-3) == enabled
