"""DifferentialIkController per support mode, kinematically: the
single-support stacks in the config, one cascade per stack built once, the
feet_offset moving a sole, and clean switches (no velocity jump)."""

import dataclasses

import numpy as np
import pytest
from pydrake.systems.analysis import Simulator

from icub_teleop.control.controller import (
    SINGLE_SUPPORT_STACKS,
    DifferentialIkController,
    load_controller_config,
)
from icub_teleop.errors import ControllerConfigError
from icub_teleop.paths import models_dir
from icub_teleop.robot.station import MakeKinematicPlant


@pytest.fixture(scope="module")
def model():
    return MakeKinematicPlant()


class Loop:
    """The controller alone, integrating its own configuration, with fixed inputs."""

    def __init__(self, plant, icub, cfg, **inputs):
        self.ctrl = DifferentialIkController(plant, icub, cfg)
        self.context = self.ctrl.CreateDefaultContext()
        q0 = plant.GetPositions(plant.CreateDefaultContext())
        self.ctrl.GetInputPort("plant_state").FixValue(
            self.context, np.concatenate([q0, np.zeros(plant.num_velocities())]))
        for name, value in inputs.items():
            self.fix(name, value)
        self.sim = Simulator(self.ctrl, self.context)
        self.sim.Initialize()
        self.k = 0

    def fix(self, name, value):
        self.ctrl.GetInputPort(name).FixValue(self.context, np.asarray(value, dtype=float))

    def ticks(self, n: int) -> list[np.ndarray]:
        """The joint speed commands [rad/s] of the next n ticks."""
        out = []
        for _ in range(n):
            self.sim.AdvanceTo((self.k + 0.5) * self.ctrl.dt)
            self.k += 1
            out.append(self.ctrl.GetOutputPort("desired_state").Eval(self.context)[32:].copy())
        return out

    def sole_z(self, k: int) -> float:
        q = self.ctrl.GetOutputPort("configuration").Eval(self.context)
        kin = self.ctrl.kin
        kin.set_positions(q)
        return float(kin.frame_pose(kin.frame(("l_sole", "r_sole")[k]))[1][2])


def test_the_shipped_config_has_a_stack_per_support_mode():
    cfg = load_controller_config()
    assert cfg.has_single_support()
    assert cfg.single_support_stacks == SINGLE_SUPPORT_STACKS
    exprs = cfg.support_stack_expressions()
    assert exprs[0] == cfg.stack
    assert "lFoot" in exprs[1] and "rSwing" in exprs[1] and "rFoot" not in exprs[1]
    assert "rFoot" in exprs[2] and "lSwing" in exprs[2] and "lFoot" not in exprs[2]
    for e in exprs[1:]:  # balance first, as in double support
        assert e.split(" / ")[1] == "com"


def test_a_bad_single_support_stack_names_the_field(tmp_path):
    path = tmp_path / "controller.yaml"
    path.write_text((models_dir() / "controller.yaml").read_text()
                    + "\nsingle_support_stacks: {left: '(lFoot + rHand) / com'}\n")
    with pytest.raises(ControllerConfigError, match="single_support_stacks.left"):
        load_controller_config(path)


def test_one_cascade_per_stack_built_once(model):
    plant, icub = model
    loop = Loop(plant, icub, load_controller_config())
    hqps = [id(h) for h in loop.ctrl.hqps]
    assert len(set(hqps)) == 3 and loop.ctrl.hqp is loop.ctrl.hqps[0]
    for k in (1, 0, 2, 0):
        loop.fix("support_stack", [k])
        loop.ticks(5)
        assert int(loop.ctrl.GetOutputPort("active_stack").Eval(loop.context)[0]) == k
    assert [id(h) for h in loop.ctrl.hqps] == hqps


def test_feet_offset_lifts_a_sole_in_single_support(model):
    plant, icub = model
    loop = Loop(plant, icub, load_controller_config(), support_stack=[1])
    z0 = loop.sole_z(1)
    off = np.zeros(12)
    off[8] = 0.03  # the right sole 3 cm up
    loop.fix("feet_offset", off)
    loop.ticks(300)  # 1.2 s, gain 10/s
    assert loop.sole_z(1) - z0 == pytest.approx(0.03, abs=1e-4)
    left0 = loop.sole_z(0)
    loop.ticks(50)
    assert loop.sole_z(0) == pytest.approx(left0, abs=1e-7)  # the stance sole does not move


def jump_at_switch(plant, icub, blend_s: float) -> tuple[float, float]:
    """(largest change of the speed command over the switch tick, largest
    tick-to-tick change before it) [rad/s] when a stack adding the right leg's
    posture (its reference 10 deg off) is switched on."""
    cfg = load_controller_config()
    cfg = dataclasses.replace(
        cfg, stack_blend_s=blend_s,
        single_support_stacks={"left": cfg.single_support_stacks["left"][:-1] + " + rLeg)",
                               "right": cfg.single_support_stacks["right"]})
    q = plant.GetPositions(plant.CreateDefaultContext())[icub.q_index].copy()
    q[icub.group_indices("right_leg")] += np.radians(10.0) * np.array([1, 0, 0, -1, 0, 0])
    loop = Loop(plant, icub, cfg, support_stack=[0], q_desired=q)
    before = loop.ticks(20)
    loop.fix("support_stack", [1])
    after = loop.ticks(3)
    steady = max(np.abs(np.diff(before, axis=0)).max(), 1e-12)
    return float(np.abs(after[0] - before[-1]).max()), steady


def test_a_switch_keeps_the_command_continuous_when_a_task_blends_in(model):
    plant, icub = model
    jump, steady = jump_at_switch(plant, icub, load_controller_config().stack_blend_s)
    raw, _ = jump_at_switch(plant, icub, 0.0)
    assert raw > 1.0  # without the blend: gain x 10 deg at once, rad/s
    assert jump < 1e-3 * raw


def test_the_default_switch_with_the_swing_sole_on_the_ground_changes_nothing(model):
    """The swing task starts where the contact task held the sole: switching
    the stack alone does not change the command."""
    plant, icub = model
    loop = Loop(plant, icub, load_controller_config(), support_stack=[0])
    before = loop.ticks(10)
    loop.fix("support_stack", [1])
    after = loop.ticks(10)
    assert np.abs(np.asarray(after) - before[-1]).max() < 1e-9
