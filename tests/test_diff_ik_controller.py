"""DifferentialIkController as a LeafSystem, kinematically (its own plant
model, no physics): config, ports, hold, convergence at the task gains,
limits on every command, failure handling, the measured mode."""

import dataclasses

import numpy as np
import pytest
from hypothesis import HealthCheck, example, given, settings
from hypothesis import strategies as st
from pydrake.systems.analysis import Simulator

from icub_teleop.control.controller import (
    BALANCE_FIRST_STACK,
    PAPER_STACK,
    DifferentialIkConfig,
    DifferentialIkController,
    load_controller_config,
)
from icub_teleop.errors import ControllerConfigError
from icub_teleop.geometry.rotations import quat_to_matrix, rotation_log
from icub_teleop.paths import models_dir
from icub_teleop.robot.icub import joint_groups
from icub_teleop.robot.station import MakeKinematicPlant

UPPER = ("torso", "head", "left_arm", "right_arm")


@pytest.fixture(scope="module")
def model():
    return MakeKinematicPlant()


@pytest.fixture(scope="module")
def controller(model):
    plant, icub = model
    return DifferentialIkController(plant, icub, load_controller_config())


def upper_indices(icub) -> np.ndarray:
    names = joint_groups()
    return np.array([icub.joint_names.index(n) for g in UPPER for n in names[g]])


class Run:
    """The controller alone in a Simulator, inputs fixed (re-fixable), the
    plant state at the start posture."""

    def __init__(self, ctrl: DifferentialIkController, plant, **inputs):
        self.ctrl = ctrl
        self.context = ctrl.CreateDefaultContext()
        self.q0 = plant.GetPositions(plant.CreateDefaultContext())
        self.x0 = np.concatenate([self.q0, np.zeros(plant.num_velocities())])
        ctrl.GetInputPort("plant_state").FixValue(self.context, self.x0)
        for name, value in inputs.items():
            self.fix(name, value)
        self.sim = Simulator(ctrl, self.context)
        self.sim.Initialize()
        self.k = 0  # ticks done

    def fix(self, name: str, value) -> None:
        self.ctrl.GetInputPort(name).FixValue(self.context, np.asarray(value, dtype=float))

    def tick(self) -> None:
        """Process exactly one tick, the one at t = k dt (the simulator
        handles an event at the start of the step that crosses it)."""
        self.sim.AdvanceTo((self.k + 0.5) * self.ctrl.dt)
        self.k += 1

    def out(self, name: str) -> np.ndarray:
        return self.ctrl.GetOutputPort(name).Eval(self.context).copy()

    def status(self) -> dict:
        return dict(zip(self.ctrl.status_names(), self.out("status")))


# ---------------------------------------------------------------- config
def test_controller_yaml_is_the_papers_stack_with_the_com_first():
    cfg = load_controller_config()
    # the paper's tasks; the CoM on a level of its own above the base
    assert cfg.stack == BALANCE_FIRST_STACK
    assert PAPER_STACK.replace("com + ", "") == cfg.stack.replace("com / ", "")
    assert cfg.period_s == 0.004
    assert cfg.integration == "open_loop" and cfg.solver == "hdaqp"
    assert cfg.tasks["lFoot"].frame == "l_sole" and cfg.tasks["rFoot"].frame == "r_sole"
    assert cfg.tasks["com"].rows == ["x", "y"]
    assert cfg.tasks["base"].rows == ["height", "roll", "pitch", "yaw"]
    assert cfg.tasks["head"].groups == ["head"]


@pytest.mark.parametrize("yaml_text, message", [
    ("solver: gurobi", "solver must be one of"),
    ("integration: closed", "integration must be one of"),
    ("stack: '(lFoot + rFoot) / (com + lHand)'", "unknown task 'lHand'"),
    ("stack: '(lFoot + rFoot'", "at position 14"),
    ("joint_limit_gain: 0.0", "joint_limit_gain"),
    ("tasks: {lHand: {type: hand}}", "tasks.lHand.type"),
    ("tasks: {lHand: {type: frame_pose}}", "needs `frame`"),
    ("solver: daqp", "solver must be one of ['hdaqp']"),
    ("tasks: {lHand: {type: frame_pose, frame: l_hand, gain: -1.0}}", "tasks.lHand.gain"),
    ("tasks: {lHand: {type: frame_pose, frame: l_hand, weight: 0.0}}", "tasks.lHand.weight"),
    ("tasks: {lHand: {type: frame_pose, frame: l_hand, rows: [x, q]}}", "tasks.lHand.rows"),
    ("tasks: {lHand: {type: frame_pose, frame: l_hand, expressed_in: hand}}",
     "tasks.lHand.expressed_in"),
    ("tasks: {lHand: {type: posture, groups: [tail]}}", "tasks.lHand.groups"),
    ("tasks: {lHand: {type: posture, joints: [l_thumb]}}", "tasks.lHand.joints"),
])
def test_bad_config_names_the_file_and_the_field(tmp_path, yaml_text, message):
    path = tmp_path / "bad_controller.yaml"
    path.write_text((models_dir() / "controller.yaml").read_text() + "\n" + yaml_text + "\n")
    with pytest.raises(ControllerConfigError) as info:
        load_controller_config(path)
    assert message in str(info.value) and str(path) in str(info.value)


def test_a_frame_the_robot_does_not_have_is_a_config_error(model):
    plant, icub = model
    cfg = load_controller_config()
    tasks = dict(cfg.tasks)
    tasks["lFoot"] = dataclasses.replace(tasks["lFoot"], frame="l_sol")
    with pytest.raises(ControllerConfigError, match="task lFoot: the robot has no frame 'l_sol'"):
        DifferentialIkController(plant, icub, dataclasses.replace(cfg, tasks=tasks))


def test_ports(controller, model):
    plant, _ = model
    sizes = {"plant_state": plant.num_positions() + plant.num_velocities(), "q_desired": 32,
             "q_desired_rate": 32, "p_WCoM_ref": 2, "v_WCoM_ref": 2, "base_ref": 4}
    for name, size in sizes.items():
        assert controller.GetInputPort(name).size() == size
    assert controller.GetOutputPort("desired_state").size() == 64
    assert controller.GetOutputPort("configuration").size() == plant.num_positions()
    assert controller.GetOutputPort("status").size() == len(controller.status_names()) \
        == 2 * controller.num_levels + 3


# ---------------------------------------------------------------- behaviour
def test_without_references_it_holds_the_start_posture(controller, model):
    plant, icub = model
    run = Run(controller, plant)
    for _ in range(50):
        run.tick()
    cmd = run.out("desired_state")
    np.testing.assert_allclose(cmd[:32], run.q0[icub.q_index], atol=1e-10)
    np.testing.assert_allclose(cmd[32:], 0.0, atol=1e-9)
    np.testing.assert_allclose(run.out("configuration"), run.q0, atol=1e-10)
    st = run.status()
    assert st["level1_ok"] == st["level2_ok"] == 1.0 and st["fallback_count"] == 0


def _task_errors(ctrl, q, names=("lFoot", "rFoot")):
    """Errors of the named tasks at configuration q (their last references)."""
    kin = ctrl.kin
    kin.set_positions(q)
    return {name: ctrl.tasks[name].evaluate(kin)[1].copy() for name in names}


def test_static_posture_targets_decay_at_the_task_gain(controller, model):
    """Open-loop kinematic integration, the paper's stack: a reachable static
    posture target's error decays by (1 - K dt) per tick, i.e. e^{-K' t}
    with K' = -ln(1 - K dt)/dt within 5 % of the gain K; the feet stay."""
    plant, icub = model
    cfg = controller.config
    dt = cfg.period_s
    q0 = plant.GetPositions(plant.CreateDefaultContext())
    idx = upper_indices(icub)
    q_ref = q0[icub.q_index].copy()
    # 2 deg: gain x error stays below the speed limits (no saturation)
    q_ref[idx] = np.clip(q_ref[idx] + np.radians(2.0), icub.q_lower[idx] + 0.05,
                         icub.q_upper[idx] - 0.05)
    controller.kin.set_positions(q0)
    run = Run(controller, plant, q_desired=q_ref)
    e0 = q_ref[idx] - q0[icub.q_index][idx]
    N = 40
    for _ in range(N + 1):  # the tick at t = 0, then N more
        run.tick()
    q_cmd = run.out("desired_state")[:32]
    K = cfg.tasks["torso"].gain
    ratio = (q_ref[idx] - q_cmd[idx]) / e0
    # per tick the error shrinks by 1 - K dt w / (w + damping) (the damping
    # on |v|^2 takes its tiny share); every upper-body joint also moves the
    # CoM, so the com task of the same level (soft priority) bends the decay
    # by ~1e-4 relative: rtol 1e-3
    w = cfg.tasks["torso"].weight
    expected = (1 - K * dt * w / (w + cfg.damping)) ** (N + 1)
    np.testing.assert_allclose(ratio, expected, rtol=1e-3)
    rate = -np.log(ratio[0]) / ((N + 1) * dt)
    assert abs(rate / K - 1) < 0.05
    c = _task_errors(controller, run.out("configuration"))
    # and the feet stay where they were (level 1)
    assert np.abs(c["lFoot"]).max() < 1e-6 and np.abs(c["rFoot"]).max() < 1e-6


@pytest.mark.parametrize("task, offset", [("com", [0.01, -0.005]),
                                          ("base", [-0.01, 0.02, -0.02, 0.03])])
def test_cartesian_targets_decay_at_their_gains(model, task, offset):
    """Under the feet, alone on level 2, the CoM and base targets' errors
    decay as e^{-K' t}, K' = -ln(1 - K dt)/dt (within 5 % of the gain K)."""
    plant, icub = model
    cfg = dataclasses.replace(load_controller_config(), stack=f"(lFoot + rFoot) / ({task})")
    ctrl = DifferentialIkController(plant, icub, cfg)
    q0 = plant.GetPositions(plant.CreateDefaultContext())
    a = ctrl.ik.anchors_at(q0)
    ref = (a[ctrl.ik.a_com][:2] if task == "com" else a[ctrl.ik.a_base]) + np.array(offset)
    run = Run(ctrl, plant, **{"p_WCoM_ref" if task == "com" else "base_ref": ref})
    run.tick()
    e0 = np.linalg.norm(_task_errors(ctrl, run.q0, (task,))[task])
    N = 40
    for _ in range(N):
        run.tick()
    e = np.linalg.norm(_task_errors(ctrl, run.out("configuration"), (task,))[task])
    K = cfg.tasks[task].gain
    rate = -np.log(e / e0) / ((N + 1) * cfg.period_s)
    expected = -np.log(1 - K * cfg.period_s) / cfg.period_s
    assert abs(rate / expected - 1) < 0.02 and abs(rate / K - 1) < 0.05, rate
    # the feet hold to the second-order error of the explicit integration
    # (|v dt|^2 per tick, corrected by their own gain): well below 0.1 mm
    feet = _task_errors(ctrl, run.out("configuration"), ("lFoot", "rFoot"))
    assert max(np.abs(f).max() for f in feet.values()) < 1e-4


@settings(max_examples=25, deadline=None,
          suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(seed=st.integers(0, 2**32 - 1), beyond=st.floats(0.0, 2.0),
       rate_factor=st.floats(0.0, 20.0))
# found by Hypothesis: level 3 degenerate for DAQP, the active set and
# Clarabel on 9 of the 30 ticks, which were held until such a level kept the
# level above's optimum (hqp.HierarchicalQp._cascade)
@example(seed=153, beyond=0.2109375, rate_factor=11.0)
def test_commands_never_leave_the_ranges_or_exceed_the_speed_limits(controller, model, seed,
                                                                     beyond, rate_factor):
    """Random references up to `beyond` rad past the joint ranges, reference
    rates up to 20x the speed limits, CoM and base references far off: every
    tick's command stays in [q_lower, q_upper] and within v_limit, and so
    does the controller's own integrated configuration (the QP's bounds, not
    only the final clip)."""
    plant, icub = model
    rng = np.random.default_rng(seed)
    run = Run(controller, plant)
    lo, hi, vmax = icub.q_lower, icub.q_upper, icub.v_limit
    for k in range(30):
        if k % 10 == 0:  # new targets every 40 ms
            run.fix("q_desired", rng.uniform(lo - beyond, hi + beyond))
            run.fix("q_desired_rate", rng.uniform(-1, 1, 32) * rate_factor * vmax)
            run.fix("p_WCoM_ref", rng.uniform(-0.3, 0.3, 2))
            run.fix("v_WCoM_ref", rng.uniform(-1, 1, 2))
            run.fix("base_ref", [rng.uniform(0.4, 0.7), *rng.uniform(-0.5, 0.5, 2),
                                 np.pi + rng.uniform(-1, 1)])
        run.tick()
        cmd = run.out("desired_state")
        q_cmd, v_cmd = cmd[:32], cmd[32:]
        assert np.all(q_cmd >= lo) and np.all(q_cmd <= hi)
        assert np.all(np.abs(v_cmd) <= vmax)
        q_own = run.out("configuration")[icub.q_index]
        assert np.all(q_own >= lo - 1e-12) and np.all(q_own <= hi + 1e-12)
    assert run.status()["fallback_count"] == 0


def test_a_non_finite_reference_holds_the_last_command_and_is_counted(controller, model):
    plant, icub = model
    q0 = plant.GetPositions(plant.CreateDefaultContext())[icub.q_index]
    q_ref = q0.copy()
    arm = icub.group_indices("left_arm")
    q_ref[arm] = np.clip(q_ref[arm] + 0.3, icub.q_lower[arm], icub.q_upper[arm])
    run = Run(controller, plant, q_desired=q_ref)
    for _ in range(10):
        run.tick()
    moving = run.out("desired_state")
    assert np.abs(moving[32:]).max() > 0.1
    bad = q_ref.copy()
    bad[icub.joint_index("neck_pitch")] = np.nan
    run.fix("q_desired", bad)
    for k in range(5):
        run.tick()
        held = run.out("desired_state")
        np.testing.assert_array_equal(held[:32], moving[:32])
        np.testing.assert_array_equal(held[32:], 0.0)
        assert run.status()["fallback_count"] == k + 1
    # NaN in rows no task uses (the legs) is not a reason to stop
    unused = q_ref.copy()
    unused[icub.group_indices("left_leg")] = np.nan
    run.fix("q_desired", unused)
    run.tick()
    assert run.status()["fallback_count"] == 5
    assert np.all(np.isfinite(run.out("desired_state")))
    assert np.abs(run.out("desired_state")[32:]).max() > 0.0


def test_a_broken_measurement_at_initialization_is_not_anchored(controller, model):
    plant, icub = model
    run = Run(controller, plant)
    x = run.x0.copy()
    x[3] = np.nan
    controller.GetInputPort("plant_state").FixValue(run.context, x)
    run.sim.Initialize()
    run.tick()
    cmd = run.out("desired_state")
    assert np.all(np.isfinite(cmd)) and np.all(np.isfinite(run.out("configuration")))
    np.testing.assert_allclose(cmd[:32], run.q0[icub.q_index], atol=1e-9)


def test_measured_mode_starts_every_tick_from_the_measured_state(model):
    plant, icub = model
    cfg = dataclasses.replace(load_controller_config(), integration="measured")
    ctrl = DifferentialIkController(plant, icub, cfg)
    q0 = plant.GetPositions(plant.CreateDefaultContext())
    q_ref = q0[icub.q_index].copy()
    arm = icub.group_indices("right_arm")
    q_ref[arm] = np.clip(q_ref[arm] + 0.2, icub.q_lower[arm], icub.q_upper[arm])
    run = Run(ctrl, plant, q_desired=q_ref)
    firsts = []
    for _ in range(5):
        run.tick()
        cmd = run.out("desired_state")
        # the measured state never moves: each command is one step from it
        np.testing.assert_allclose(cmd[:32], q0[icub.q_index] + cmd[32:] * cfg.period_s,
                                   atol=1e-12)
        firsts.append(cmd[32:].copy())
    np.testing.assert_allclose(firsts[-1], firsts[0], atol=1e-9)  # no accumulation


def test_open_loop_tracks_a_moving_upper_body_with_the_feet_fixed(controller, model):
    """1 s of smooth upper-body references with their rates: the command
    follows (the feed-forward leaves only the discretisation), both soles
    stay at their initial pose, the CoM stays over its reference."""
    plant, icub = model
    dt = controller.dt
    q0 = plant.GetPositions(plant.CreateDefaultContext())
    idx = upper_indices(icub)
    lo, hi = icub.q_lower[idx] + 0.05, icub.q_upper[idx] - 0.05
    amp = np.minimum(np.radians(15.0), 0.5 * (hi - lo))
    centre = np.clip(q0[icub.q_index][idx], lo + amp, hi - amp)
    phase = np.linspace(0, 2 * np.pi, len(idx), endpoint=False)
    w = 2 * np.pi * 0.5

    def ref(t):
        s = min(t, 1.0) ** 2 * (3 - 2 * min(t, 1.0))
        ds = 6 * min(t, 1.0) * (1 - min(t, 1.0))
        tr = centre + amp * np.sin(w * t + phase)
        a = q0[icub.q_index][idx]
        q, qd = q0[icub.q_index].copy(), np.zeros(32)
        q[idx] = a + s * (tr - a)
        qd[idx] = ds * (tr - a) + s * amp * w * np.cos(w * t + phase)
        return q, qd

    run = Run(controller, plant)
    kin = controller.kin
    kin.set_positions(q0)
    X0 = {f: kin.frame_pose(kin.frame(f)) for f in ("l_sole", "r_sole")}
    com0 = kin.com_position().copy()
    worst = 0.0
    for k in range(int(1.5 / dt)):
        q, qd = ref(k * dt)
        run.fix("q_desired", q)
        run.fix("q_desired_rate", qd)
        run.tick()
        cmd = run.out("desired_state")
        # the command is for the end of the tick: compare with the reference there
        worst = max(worst, np.abs(cmd[idx] - ref((k + 1) * dt)[0][idx]).max())
    assert np.degrees(worst) < 0.1
    kin.set_positions(run.out("configuration"))
    for f, (R0, p0) in X0.items():
        R, p = kin.frame_pose(kin.frame(f))
        assert np.linalg.norm(p - p0) < 1e-5
        assert np.linalg.norm(rotation_log(R @ R0.T)) < 1e-5
    assert np.linalg.norm(kin.com_position()[:2] - com0[:2]) < 1e-4
    assert run.status()["fallback_count"] == 0


def test_default_config_equals_the_yaml_defaults_for_the_stack():
    """DifferentialIkConfig() (no file) runs the same stack as the YAML."""
    assert DifferentialIkConfig().stack == load_controller_config().stack


def test_anchors_round_trip_the_sole_poses(controller, model):
    plant, _ = model
    q0 = plant.GetPositions(plant.CreateDefaultContext())
    a = controller.ik.anchors_at(q0)
    kin = controller.kin
    for i, t in enumerate(controller.ik.frames):
        quat, p = a[7 * i:7 * i + 4], a[7 * i + 4:7 * i + 7]
        R, p_true = kin.frame_pose(t.frame)
        np.testing.assert_allclose(quat_to_matrix(quat, normalize=True), R, atol=1e-12)
        np.testing.assert_allclose(p, p_true, atol=1e-15)
