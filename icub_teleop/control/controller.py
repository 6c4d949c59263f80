"""DifferentialIkController: the paper's stack of tasks (§III-B, §IV) as a
Drake LeafSystem ticking at the controller period, and its configuration
(models/controller.yaml).

Each tick (a periodic discrete update, default every 4 ms) reads the input
ports and runs one `DifferentialIk.tick` (control.differential_ik: the
tasks' references from the inputs, the prioritised QP cascade solved once,
the velocity integrated over the period, hold on failure), and stores the
joint position and velocity commands in its state; the outputs only read
that state. The stack is written in the config in the paper's syntax,
`(lFoot + rFoot + head) / (com + base + torso + lArm + rArm)`
(control.stack).

Integration mode (config `integration`):
- "open_loop" (default): the controller integrates its *own* configuration
  (floating base included) and only reads the measured state once, at
  initialization. iCub's joints are position-controlled (here the plant's PD
  actuators): the measured joints lag and sag under gravity by the PD
  tracking error, and feeding them back would make every task see that
  error and push the command further, fighting the joint controllers at
  4 ms; the kinematic model also keeps the feet exactly where the level-1
  tasks hold them, so the commands are smooth and exactly within the
  limits. This is how OpenSoT drives the real iCub in position mode, and
  how the paper ran. Balance feedback comes from outside: the ZMP corrector
  reads the measured CoM.
- "measured": each tick starts from the measured q (base pose and joints).
  It closes the loop on the Cartesian tasks (e.g. the real base orientation)
  at the price of the above; kept for robots or simulations with stiff,
  accurate joint tracking.

Support stacks (single support): besides `stack` (double support) the
config names one stack per single-support mode,
`single_support_stacks: {left: ..., right: ...}` (the stance side), e.g.
`(lFoot + rSwing + head) / com / (base + torso + lArm + rArm + rLeg)`. The
`support_stack` input (0 double, 1 left, 2 right support) selects the stack
each tick; every stack's HierarchicalQp is built once, in the constructor.
A switch keeps the integrated configuration and the last command (no
re-anchoring), warm-starts the new cascade from the last velocity, and
blends the references of the tasks the new stack adds from their value at
the switch to their input over `stack_blend_s` (minimum jerk), so a task
that appears with an error (the swing leg's posture) does not jump the
velocity. `feet_offset` moves the sole frame tasks' references from their
anchors (the swing foot's lift, the landing approach).

Safety: a failed or non-finite QP solution, or non-finite references, is
never sent: the controller holds its last command (zero velocity), keeps its
configuration and counts the tick in `status`. Commanded positions are always
inside [q_lower, q_upper] and speeds inside v_limit (the QP's bounds; a final
clip guards the measured mode and a start outside the range).
"""

import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Optional

import numpy as np
from pydrake.common.yaml import yaml_load_typed
from pydrake.multibody.plant import MultibodyPlant
from pydrake.systems.framework import (
    BasicVector,
    Context,
    DiscreteValues,
    EventStatus,
    LeafSystem,
)

from ..errors import ControllerConfigError, StackSyntaxError
from ..paths import models_dir
from ..robot.icub import JOINT_NAMES, IcubModel, joint_groups
from .differential_ik import (
    SUPPORT_STACKS,
    DifferentialIk,
    DifferentialIkInputs,
    DifferentialIkState,
    IntegrationMode,
)
from .kinematics import RobotKinematics
from .stack import parse_stack
from .tasks import (
    BASE_ROWS,
    COM_ROWS,
    FRAME_ROWS,
    BaseTask,
    ComTask,
    FramePoseTask,
    PostureTask,
    Task,
)

__all__ = [
    "BALANCE_FIRST_STACK", "CONTROLLER_SOLVERS", "PAPER_STACK", "SINGLE_SUPPORT_STACKS",
    "SUPPORT_STACKS", "ControllerConfigError", "DifferentialIkConfig",
    "DifferentialIkController", "IntegrationMode", "TaskConfig", "load_controller_config",
    "make_differential_ik", "make_task", "paper_tasks", "validate_config",
]

PAPER_STACK = "(lFoot + rFoot + head) / (com + base + torso + lArm + rArm)"
# The stack models/controller.yaml ships: the paper's, with the CoM on a
# level of its own above the base (see the comment there).
BALANCE_FIRST_STACK = "(lFoot + rFoot + head) / com / (base + torso + lArm + rArm)"
TASK_TYPES = ("frame_pose", "com", "base", "posture")
TASK_ROWS = {"frame_pose": FRAME_ROWS, "com": COM_ROWS, "base": BASE_ROWS}
# Single support: the stance foot's contact task and a swing task on the
# other sole (hard: its contact pose raised by the support phase manager).
SINGLE_SUPPORT_STACKS = {
    "left": "(lFoot + rSwing + head) / com / (base + torso + lArm + rArm)",
    "right": "(rFoot + lSwing + head) / com / (base + torso + lArm + rArm)",
}
# the QP solver the controller runs (control.hqp: DAQP's hierarchical mode,
# with its per-level cascade as the fallback)
CONTROLLER_SOLVERS = ("hdaqp",)


@dataclass
class TaskConfig:
    """One task. type: frame_pose | com | base | posture. gain [1/s]."""

    type: str = "posture"
    gain: float = 10.0
    weight: float = 1.0
    frame: str = ""  # frame_pose: the robot frame held at its initial pose
    expressed_in: str = "world"  # frame_pose: "world" or "local"
    rows: list[str] = field(default_factory=list)  # subset of the type's rows; [] = all
    groups: list[str] = field(default_factory=list)  # posture: joint groups
    joints: list[str] = field(default_factory=list)  # posture: further joints


def paper_tasks() -> dict[str, TaskConfig]:
    """The tasks of the paper's stack (and the legs', for single support)."""
    return {
        "lFoot": TaskConfig(type="frame_pose", frame="l_sole", gain=10.0),
        "rFoot": TaskConfig(type="frame_pose", frame="r_sole", gain=10.0),
        "head": TaskConfig(type="posture", groups=["head"], gain=20.0),
        "com": TaskConfig(type="com", rows=["x", "y"], gain=10.0, weight=10.0),
        "base": TaskConfig(type="base", rows=["height", "roll", "pitch", "yaw"], gain=10.0),
        "torso": TaskConfig(type="posture", groups=["torso"], gain=20.0),
        "lArm": TaskConfig(type="posture", groups=["left_arm"], gain=20.0),
        "rArm": TaskConfig(type="posture", groups=["right_arm"], gain=20.0),
        "lLeg": TaskConfig(type="posture", groups=["left_leg"], gain=10.0),
        "rLeg": TaskConfig(type="posture", groups=["right_leg"], gain=10.0),
        "lSwing": TaskConfig(type="frame_pose", frame="l_sole", gain=10.0),
        "rSwing": TaskConfig(type="frame_pose", frame="r_sole", gain=10.0),
    }


@dataclass
class DifferentialIkConfig:
    """models/controller.yaml, typed. Units: s, 1/s."""

    period_s: float = 0.004
    stack: str = BALANCE_FIRST_STACK  # double support
    # stance side ("left", "right") -> its stack; "" = no single support on that side
    single_support_stacks: dict[str, str] = field(
        default_factory=lambda: dict(SINGLE_SUPPORT_STACKS))
    stack_blend_s: float = 1.0  # references of the tasks a switch adds blend in over this [s]
    tasks: dict[str, TaskConfig] = field(default_factory=paper_tasks)
    damping: float = 1e-4  # weight of |v|^2 on every level of hdaqp's fallback cascade
    joint_limit_gain: float = 0.05  # fraction of the distance to a limit per tick, (0, 1]
    integration: str = "open_loop"  # IntegrationMode value
    solver: str = "hdaqp"  # one of CONTROLLER_SOLVERS
    velocity_feedforward: bool = True  # v_cmd = the solved joint speeds (else 0)

    def integration_mode(self) -> IntegrationMode:
        return IntegrationMode(self.integration)

    def support_stack_expressions(self) -> list[str]:
        """The stacks for support_stack 0, 1, 2 (double, left, right); a
        side without a stack of its own runs the double-support one."""
        return [self.stack] + [self.single_support_stacks.get(k) or self.stack
                               for k in SUPPORT_STACKS[1:]]

    def has_single_support(self) -> bool:
        """Both sides have a single-support stack."""
        return all(self.single_support_stacks.get(k) for k in SUPPORT_STACKS[1:])


def validate_config(cfg: DifferentialIkConfig, source: str = "DifferentialIkConfig") -> None:
    """Raise ControllerConfigError naming `source` and the field."""
    def bad(msg: str) -> ControllerConfigError:
        return ControllerConfigError(f"{source}: {msg}")
    if not (np.isfinite(cfg.period_s) and cfg.period_s > 0):
        raise bad(f"period_s must be > 0, got {cfg.period_s}")
    if cfg.integration not in [m.value for m in IntegrationMode]:
        raise bad(f"integration must be one of {[m.value for m in IntegrationMode]}, "
                  f"got {cfg.integration!r}")
    if cfg.solver not in CONTROLLER_SOLVERS:
        raise bad(f"solver must be one of {list(CONTROLLER_SOLVERS)}, got {cfg.solver!r}")
    if not 0.0 < cfg.joint_limit_gain <= 1.0:
        raise bad(f"joint_limit_gain must be in (0, 1], got {cfg.joint_limit_gain}")
    if not (np.isfinite(cfg.damping) and cfg.damping > 0):
        raise bad(f"damping must be > 0, got {cfg.damping}")
    groups = joint_groups()
    for name, tc in cfg.tasks.items():
        if tc.type not in TASK_TYPES:
            raise bad(f"tasks.{name}.type must be one of {list(TASK_TYPES)}, got {tc.type!r}")
        if not (np.isfinite(tc.gain) and tc.gain >= 0.0):
            raise bad(f"tasks.{name}.gain must be >= 0, got {tc.gain}")
        if not (np.isfinite(tc.weight) and tc.weight > 0.0):
            raise bad(f"tasks.{name}.weight must be > 0, got {tc.weight}")
        names = TASK_ROWS.get(tc.type, ())
        if tc.rows and (any(r not in names for r in tc.rows) or len(set(tc.rows)) != len(tc.rows)):
            raise bad(f"tasks.{name}.rows must be distinct names among {list(names)}, "
                      f"got {tc.rows}")
        if tc.type == "frame_pose" and not tc.frame:
            raise bad(f"tasks.{name}: a frame_pose task needs `frame`")
        if tc.type == "frame_pose" and tc.expressed_in not in ("world", "local"):
            raise bad(f"tasks.{name}.expressed_in must be 'world' or 'local', "
                      f"got {tc.expressed_in!r}")
        if tc.type == "posture" and not (tc.groups or tc.joints):
            raise bad(f"tasks.{name}: a posture task needs `groups` or `joints`")
        if tc.type == "posture":
            unknown = [g for g in tc.groups if g not in groups]
            if unknown:
                raise bad(f"tasks.{name}.groups: unknown {unknown}; groups: {sorted(groups)}")
            unknown = [j for j in tc.joints if j not in JOINT_NAMES]
            if unknown:
                raise bad(f"tasks.{name}.joints: unknown {unknown}")
    try:
        parse_stack(cfg.stack, list(cfg.tasks))
    except StackSyntaxError as e:
        raise bad(f"stack: {e}") from None
    for side, expr in cfg.single_support_stacks.items():
        if side not in SUPPORT_STACKS[1:]:
            raise bad(f"single_support_stacks: keys must be 'left' or 'right', got {side!r}")
        if expr:
            try:
                parse_stack(expr, list(cfg.tasks))
            except StackSyntaxError as e:
                raise bad(f"single_support_stacks.{side}: {e}") from None
    if not (np.isfinite(cfg.stack_blend_s) and cfg.stack_blend_s >= 0):
        raise bad(f"stack_blend_s must be >= 0, got {cfg.stack_blend_s}")


def load_controller_config(path: Optional[Path | str] = None) -> DifferentialIkConfig:
    """Read models/controller.yaml (or `path`) and validate it."""
    path = Path(path) if path else models_dir() / "controller.yaml"
    cfg = yaml_load_typed(schema=DifferentialIkConfig, filename=str(path))
    validate_config(cfg, str(path))
    return cfg


def make_task(name: str, tc: TaskConfig, kin: RobotKinematics, icub: IcubModel) -> Task:
    """The task `name` of the config (ControllerConfigError for a bad one)."""
    rows = tc.rows or None
    if tc.type == "frame_pose":
        return FramePoseTask(name, kin, tc.frame, gain=tc.gain, weight=tc.weight, rows=rows,
                             expressed_in=tc.expressed_in)
    if tc.type == "com":
        return ComTask(name, kin, gain=tc.gain, weight=tc.weight, rows=rows or ("x", "y"))
    if tc.type == "base":
        return BaseTask(name, kin, gain=tc.gain, weight=tc.weight, rows=rows)
    return PostureTask(name, kin, PostureTask.joints_of(icub, tc.groups, tc.joints),
                       gain=tc.gain, weight=tc.weight)


def make_differential_ik(plant: MultibodyPlant, icub: IcubModel,
                         cfg: DifferentialIkConfig) -> DifferentialIk:
    """The controller's tick for `plant` (the simulated plant or a kinematic
    copy with its q/v layout) and the config (validated here): its own
    kinematics context, the tasks its stacks name, one cascade per stack."""
    validate_config(cfg)
    kin = RobotKinematics(plant, icub)
    exprs = cfg.support_stack_expressions()
    tasks: dict[str, Task] = {}
    for expr in exprs:
        for lev in parse_stack(expr, list(cfg.tasks)):
            for term in lev:
                if term.name not in tasks:
                    tasks[term.name] = make_task(term.name, cfg.tasks[term.name], kin, icub)
    return DifferentialIk(kin, tasks, exprs, period_s=cfg.period_s, damping=cfg.damping,
                          solver=cfg.solver, joint_limit_gain=cfg.joint_limit_gain,
                          integration=cfg.integration_mode(),
                          velocity_feedforward=cfg.velocity_feedforward,
                          stack_blend_s=cfg.stack_blend_s)


class DifferentialIkController(LeafSystem):
    """The prioritised differential IK of iCub (see the module docstring).

    Input ports (all references optional: unconnected, a reference holds its
    value at initialization):
      plant_state     (nq + nv) measured state of `plant` (required)
      q_desired       (32) joint references [rad] (posture tasks use their rows)
      q_desired_rate  (32) their rates [rad/s] (posture feed-forward)
      p_WCoM_ref      (2 or 3, the com task's rows) CoM reference [m]
      v_WCoM_ref      (same) CoM velocity feed-forward [m/s]
      base_ref        (4) base height [m], roll, pitch, yaw [rad] of root_link
      support_stack   (1) 0 double, 1 left, 2 right support: the stack to run
      feet_offset     (12) per sole (left, right): dx, dy, dz [m] and a rotation
                      vector r [rad] (world) moving the sole tasks' references
                      from their anchors: p = p_anchor + d, R = exp(r) R_anchor
      feet_offset_rate (12) its rate [m/s, rad/s] (the tasks' feed-forward)
    The tick (`ik`, a DifferentialIk) keeps the kinematics context and the
    QP warm starts (caches: the result does not depend on them, except
    hdaqp's on degenerate problems, see hqp.py), so one instance serves one
    simulation at a time.

    Output ports (read from the discrete state):
      desired_state   (64) [q_cmd (32) rad, v_cmd (32) rad/s] for the PD actuators
      status          (2 L + 3) ok per level (1/0; 0 on a tick that moved:
                      no solver solved that level, which kept the level
                      above's optimum), residual per level (sqrt of the
                      level's weighted cost), tick time [ms] (the whole
                      update: ports read, tick, state written), count of
                      held ticks (failed solve or bad references), count of
                      levels whose first solver failed (handed down the
                      chain hdaqp (every level) -> DAQP per level ->
                      Clarabel, or kept) (status_names())
      configuration   (nq) the controller's integrated configuration of `plant`
      active_stack    (1) the stack the last tick ran (0 double, 1 left, 2 right)
    """

    def __init__(self, plant: MultibodyPlant, icub: IcubModel,
                 config: Optional[DifferentialIkConfig] = None) -> None:
        super().__init__()
        self.config = cfg = config or DifferentialIkConfig()
        self.ik = ik = make_differential_ik(plant, icub, cfg)
        self.mode = ik.mode
        self.icub = icub
        self.dt = ik.dt
        self.kin = ik.kin
        self.tasks = ik.tasks
        self.hqps = ik.hqps
        self.hqp = ik.hqp  # double support
        self.limits = ik.limits
        self.num_levels = L = ik.num_levels
        self.nq = nq = ik.nq
        nv = plant.num_velocities()
        self._inputs = DifferentialIkInputs()  # filled from the ports every tick
        # set to the views of the context's state every tick
        self._state = DifferentialIkState(*(np.zeros(0),) * 5)

        self._plant_state = self.DeclareVectorInputPort("plant_state", nq + nv)
        self._q_desired = self.DeclareVectorInputPort("q_desired", 32)
        self._q_desired_rate = self.DeclareVectorInputPort("q_desired_rate", 32)
        self._p_com = self.DeclareVectorInputPort("p_WCoM_ref", ik.com_dim)
        self._v_com = self.DeclareVectorInputPort("v_WCoM_ref", ik.com_dim)
        self._base_ref = self.DeclareVectorInputPort("base_ref", 4)
        self._support_stack = self.DeclareVectorInputPort("support_stack", 1)
        self._feet_offset = self.DeclareVectorInputPort("feet_offset", 12)
        self._feet_offset_rate = self.DeclareVectorInputPort("feet_offset_rate", 12)

        s0 = ik.initial_state(None)  # the layout (and the values until initialization)
        self._q_index = self.DeclareDiscreteState(BasicVector(s0.q))
        self._cmd_index = self.DeclareDiscreteState(BasicVector(s0.command))
        self._status_index = self.DeclareDiscreteState(2 * L + 3)
        self._anchor_index = self.DeclareDiscreteState(BasicVector(s0.anchors))
        self._switch_index = self.DeclareDiscreteState(BasicVector(
            np.concatenate([[0.0, 0.0, -np.inf], np.zeros(ik.switch_size - 3)])))
        self.DeclareInitializationDiscreteUpdateEvent(self._initialize)
        self.DeclarePeriodicDiscreteUpdateEvent(self.dt, 0.0, self._tick)
        self.DeclareStateOutputPort("desired_state", self._cmd_index)
        self.DeclareStateOutputPort("status", self._status_index)
        self.DeclareStateOutputPort("configuration", self._q_index)
        self.DeclareVectorOutputPort(
            "active_stack", 1,
            lambda c, o: o.SetFromVector(c.get_discrete_state(self._switch_index).value()[:1]),
            prerequisites_of_calc={self.discrete_state_ticket(self._switch_index)})

    def used_joint_rows(self, stack: int = 0) -> np.ndarray:
        """Indices (into the 32 joints) of q_desired / q_desired_rate that the
        posture tasks of support stack `stack` track (DifferentialIk's)."""
        return self.ik.used_joint_rows(stack)

    def status_names(self) -> list[str]:
        return self.ik.status_names()

    # ------------------------------------------------------------ events
    def _support_stack_input(self, context: Context) -> Optional[float]:
        return (float(self._support_stack.Eval(context)[0])
                if self._support_stack.HasValue(context) else None)

    def _initialize(self, context: Context, discrete_state: DiscreteValues) -> EventStatus:
        """Anchor the configuration and the feet at the measured state (the
        plant's default configuration if the measurement is not finite)."""
        s = self.ik.initial_state(self._plant_state.Eval(context),
                                  self._support_stack_input(context))
        discrete_state.get_mutable_vector(self._q_index).SetFromVector(s.q)
        discrete_state.get_mutable_vector(self._cmd_index).SetFromVector(s.command)
        discrete_state.get_mutable_vector(self._status_index).SetFromVector(s.status)
        discrete_state.get_mutable_vector(self._anchor_index).SetFromVector(s.anchors)
        discrete_state.get_mutable_vector(self._switch_index).SetFromVector(s.switch)
        return EventStatus.Succeeded()

    def _tick(self, context: Context, discrete_state: DiscreteValues) -> EventStatus:
        t0 = time.perf_counter()
        inputs = self._inputs
        inputs.q_measured = (self._plant_state.Eval(context)
                             if self.mode is IntegrationMode.MEASURED else None)
        port = self._q_desired
        inputs.q_desired = port.Eval(context) if port.HasValue(context) else None
        port = self._q_desired_rate
        inputs.q_desired_rate = port.Eval(context) if port.HasValue(context) else None
        port = self._p_com
        inputs.p_WCoM_ref = port.Eval(context) if port.HasValue(context) else None
        port = self._v_com
        inputs.v_WCoM_ref = port.Eval(context) if port.HasValue(context) else None
        port = self._base_ref
        inputs.base_ref = port.Eval(context) if port.HasValue(context) else None
        port = self._feet_offset
        inputs.feet_offset = port.Eval(context) if port.HasValue(context) else None
        port = self._feet_offset_rate
        inputs.feet_offset_rate = port.Eval(context) if port.HasValue(context) else None
        inputs.support_stack = self._support_stack_input(context)
        state = context.get_discrete_state()
        before = self._state  # read-only views of the context's state
        before.q = state.get_value(self._q_index)
        before.command = state.get_value(self._cmd_index)
        before.status = state.get_value(self._status_index)
        before.anchors = state.get_value(self._anchor_index)
        before.switch = state.get_value(self._switch_index)
        after, _ = self.ik.tick(before, inputs, context.get_time(), t0)
        if after.switch is not before.switch:
            discrete_state.set_value(self._switch_index, after.switch)
        discrete_state.set_value(self._q_index, after.q)
        discrete_state.set_value(self._cmd_index, after.command)
        after.status[2 * self.num_levels] = (time.perf_counter() - t0) * 1e3  # the whole update
        discrete_state.set_value(self._status_index, after.status)
        return EventStatus.Succeeded()
