"""ZmpCorrector as a Drake LeafSystem in small diagrams."""

import numpy as np
import pytest
from pydrake.common.value import Value
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import BasicVector, DiagramBuilder, LeafSystem
from pydrake.systems.primitives import (
    ConstantValueSource,
    ConstantVectorSource,
    TrajectorySource,
)
from pydrake.trajectories import PiecewisePolynomial
from zmp_test_helpers import (
    H_COM,
    POLYGONS,
    T,
    hip_roll_reference,
    min_jerk_path,
    run,
    zmp_test_config,
)

from icub_teleop.balance.corrector import ZmpCorrector
from icub_teleop.geometry.polygon import shrink, signed_distance


def _diagram(corrector, desired_source, measured=(0.0, 0.0, H_COM, 0.0, 0.0, 0.0),
             polygon=POLYGONS["double_rotated_20deg"]):
    b = DiagramBuilder()
    z = b.AddSystem(corrector)
    d = b.AddSystem(desired_source)
    b.Connect(d.get_output_port(), z.GetInputPort("p_WCoM_desired"))
    if measured is not None:
        m = b.AddSystem(ConstantVectorSource(np.asarray(measured, float)))
        b.Connect(m.get_output_port(), z.GetInputPort("com_state_measured"))
    if polygon is not None:
        p = b.AddSystem(ConstantValueSource(Value[object](polygon)))
        b.Connect(p.get_output_port(), z.GetInputPort("support_polygon"))
    diagram = b.Build()
    sim = Simulator(diagram)
    sim.Initialize()
    return diagram, sim, z, z.GetMyContextFromRoot(sim.get_context())


def test_ports():
    z = ZmpCorrector(zmp_test_config())
    assert [(z.get_input_port(i).get_name(), z.get_input_port(i).size())
            for i in range(2)] == [("p_WCoM_desired", 2), ("com_state_measured", 6)]
    assert z.get_input_port(2).get_name() == "support_polygon"
    sizes = {z.get_output_port(i).get_name(): z.get_output_port(i).size()
             for i in range(z.num_output_ports())}
    assert sizes == {"p_WCoM_corrected": 2, "v_WCoM_corrected": 2, "p_WZmp": 2, "status": 4,
                     "diagnostics": 4, "p_WCoM_command": 2, "v_WCoM_command": 2}
    # outputs read state only: no direct feedthrough from any input
    assert not any(z.HasDirectFeedthrough(i, j) for i in range(3)
                   for j in range(z.num_output_ports()))


def test_ticks_once_per_period_and_eval_does_not_solve():
    z = ZmpCorrector(zmp_test_config())
    _, sim, z, ctx = _diagram(z, ConstantVectorSource([0.01, 0.02]))
    assert z.num_solves == 0  # initialization sets the state, no QP
    np.testing.assert_array_equal(z.GetOutputPort("p_WCoM_corrected").Eval(ctx), [0.01, 0.02])
    n = 50
    sim.AdvanceTo(n * T)
    # ticks at 0, T, ..., (n−1)T; the one at nT comes with the next step
    assert z.num_solves == n and z.get_state(ctx).tick_count == n
    for _ in range(10):
        for port in ("p_WCoM_corrected", "v_WCoM_corrected", "p_WZmp", "status"):
            z.GetOutputPort(port).Eval(ctx)
    assert z.num_solves == n
    sim.AdvanceTo(n * T + 0.5 * T)
    assert z.num_solves == n + 1
    status = z.GetOutputPort("status").Eval(ctx)
    assert status[0] == 0.0 and status[1] == 1.0 and status[2] == 0.0 and status[3] > 0.0
    np.testing.assert_allclose(z.GetOutputPort("p_WCoM_corrected").Eval(ctx), [0.01, 0.02],
                               atol=1e-12)


def test_balanced_trajectory_source_passes_through_at_the_tick_times():
    poly = POLYGONS["double_rotated_20deg"]
    D = min_jerk_path(np.array([[0.0, 0.0], [0.01, 0.03], [-0.01, -0.02]]), [1.0, 1.0],
                      t0=0.2, tail=0.2)
    t = T * np.arange(len(D))
    traj = PiecewisePolynomial.FirstOrderHold(t, D.T)
    _, sim, z, ctx = _diagram(ZmpCorrector(zmp_test_config()), TrajectorySource(traj), polygon=poly)
    for n in range(0, len(D) - 1, 7):
        sim.AdvanceTo(t[n] + 0.5 * T)  # after the tick at t[n]
        np.testing.assert_allclose(z.GetOutputPort("p_WCoM_corrected").Eval(ctx), D[n],
                                   atol=1e-9, rtol=0)
        assert z.GetOutputPort("status").Eval(ctx)[0] == 0.0


def test_unbalanced_sway_in_a_diagram_is_the_plain_tick_logic():
    """The LeafSystem gives exactly what ZmpCorrection gives, ZMP inside."""
    poly = POLYGONS["double_rotated_20deg"]
    D = hip_roll_reference(0.12, duration_s=2.0)
    t = T * np.arange(len(D))
    traj = PiecewisePolynomial.FirstOrderHold(t, D.T)
    _, sim, z, ctx = _diagram(ZmpCorrector(zmp_test_config()), TrajectorySource(traj), polygon=poly)
    _, ref = run(zmp_test_config(), D, poly)
    P = shrink(poly, 0.01)
    active = 0
    for n in range(0, len(D) - 1, 5):
        sim.AdvanceTo(t[n] + 0.5 * T)
        np.testing.assert_allclose(z.GetOutputPort("p_WCoM_corrected").Eval(ctx),
                                   ref[n].p_WCoM, atol=1e-12)
        np.testing.assert_allclose(z.GetOutputPort("v_WCoM_corrected").Eval(ctx),
                                   ref[n].v_WCoM, atol=1e-12)
        zmp = z.GetOutputPort("p_WZmp").Eval(ctx)
        assert signed_distance(P, zmp) >= -1e-12
        active += z.GetOutputPort("status").Eval(ctx)[0]
    assert active > 0


class _PerfectTracker(LeafSystem):
    """A 'robot' whose CoM is exactly at the corrector's current output (at
    height h): the measured CoM state of measured mode. No algebraic loop,
    the corrector's outputs only read its state."""

    def __init__(self):
        super().__init__()
        self._p = self.DeclareVectorInputPort("p_WCoM", 2)
        self._v = self.DeclareVectorInputPort("v_WCoM", 2)
        self.DeclareVectorOutputPort("com_state", 6, self._out)

    def _out(self, context, out: BasicVector):
        out.SetFromVector(np.r_[self._p.Eval(context), H_COM, self._v.Eval(context), 0.0])


def test_measured_mode_with_a_perfect_robot_equals_reference_mode():
    poly = POLYGONS["double_aligned"]
    D = hip_roll_reference(0.12, duration_s=1.5)
    t = T * np.arange(len(D))
    b = DiagramBuilder()
    z = b.AddSystem(ZmpCorrector(zmp_test_config(reference_source="measured"),
                                 default_polygon=poly))
    robot = b.AddSystem(_PerfectTracker())
    src = b.AddSystem(TrajectorySource(PiecewisePolynomial.FirstOrderHold(t, D.T)))
    b.Connect(src.get_output_port(), z.GetInputPort("p_WCoM_desired"))
    b.Connect(z.GetOutputPort("p_WCoM_corrected"), robot.GetInputPort("p_WCoM"))
    b.Connect(z.GetOutputPort("v_WCoM_corrected"), robot.GetInputPort("v_WCoM"))
    b.Connect(robot.GetOutputPort("com_state"), z.GetInputPort("com_state_measured"))
    sim = Simulator(b.Build())
    sim.Initialize()
    ctx = z.GetMyContextFromRoot(sim.get_context())
    _, ref = run(zmp_test_config(), D, poly)  # reference mode
    for n in range(0, len(D) - 1, 9):
        sim.AdvanceTo(t[n] + 0.5 * T)
        np.testing.assert_allclose(z.GetOutputPort("p_WCoM_corrected").Eval(ctx),
                                   ref[n].p_WCoM, atol=1e-10)
    assert sum(r.constraint_active for r in ref) > 0


def test_pass_through_in_a_diagram():
    D = hip_roll_reference(0.2, duration_s=1.0)  # far outside the feet
    t = T * np.arange(len(D))
    _, sim, z, ctx = _diagram(ZmpCorrector(zmp_test_config(enabled=False)),
                              TrajectorySource(PiecewisePolynomial.FirstOrderHold(t, D.T)))
    for n in range(0, len(D) - 1, 11):
        sim.AdvanceTo(t[n] + 0.5 * T)
        np.testing.assert_array_equal(z.GetOutputPort("p_WCoM_corrected").Eval(ctx), D[n])
    assert z.num_solves == 0


def test_unconnected_polygon_uses_the_default_or_holds():
    poly = POLYGONS["single_left"]
    _, sim, z, ctx = _diagram(ZmpCorrector(zmp_test_config(), default_polygon=poly),
                              ConstantVectorSource([0.0, 0.07]), polygon=None)
    sim.AdvanceTo(10 * T)
    assert z.GetOutputPort("status").Eval(ctx)[1] == 1.0 and z.num_solves == 10
    _, sim, z, ctx = _diagram(ZmpCorrector(zmp_test_config()), ConstantVectorSource([0.0, 0.07]), polygon=None)
    sim.AdvanceTo(10 * T)
    status = z.GetOutputPort("status").Eval(ctx)
    assert status[1] == 0.0 and status[2] == 10.0  # held and counted, no crash
    np.testing.assert_array_equal(z.GetOutputPort("p_WCoM_corrected").Eval(ctx), [0.0, 0.07])


def test_nan_desired_in_a_diagram_holds_and_counts():
    _, sim, z, ctx = _diagram(ZmpCorrector(zmp_test_config()), ConstantVectorSource([np.nan, 0.0]),
                              measured=(0.01, -0.01, H_COM, 0.0, 0.0, 0.0))
    # initialised on the measured CoM, since the desired is not finite
    np.testing.assert_array_equal(z.GetOutputPort("p_WCoM_corrected").Eval(ctx), [0.01, -0.01])
    sim.AdvanceTo(5 * T)
    status = z.GetOutputPort("status").Eval(ctx)
    assert status[1] == 0.0 and status[2] == 5.0
    assert np.all(np.isfinite(z.GetOutputPort("p_WCoM_corrected").Eval(ctx)))


def test_wrong_polygon_type_is_a_clear_error():
    _, sim, z, ctx = _diagram(ZmpCorrector(zmp_test_config()), ConstantVectorSource([0.0, 0.0]),
                              polygon=np.zeros((4, 2)))
    with pytest.raises(TypeError, match="SupportPolygon"):
        sim.AdvanceTo(T)
