"""DifferentialIkController: the paper's stack of tasks (§III-B, §IV) as a
Drake LeafSystem ticking at the controller period.

Each tick (a periodic discrete update, default every 4 ms) sets the tasks'
references from the inputs, solves the prioritised QP cascade once
(icub_teleop.hqp), integrates the velocity over the period and stores the
joint position and velocity commands in its state; the outputs only read
that state. The stack is written in the config in the paper's syntax,
`(lFoot + rFoot + head) / (com + base + torso + lArm + rArm)`.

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
  reads the measured CoM. Measured on the standing robot with 15 deg, 0.5 Hz
  upper-body references (tests/test_diff_ik_sim.py): joint RMSE 0.5 deg
  open loop vs 1.2 deg from the measured state.
- "measured": each tick starts from the measured q (base pose and joints).
  It closes the loop on the Cartesian tasks (e.g. the real base orientation)
  at the price of the above; kept for robots or simulations with stiff,
  accurate joint tracking.

Safety: a failed or non-finite QP solution, or non-finite references, is
never sent: the controller holds its last command (zero velocity), keeps its
configuration and counts the tick in `status`. Commanded positions are always
inside [q_lower, q_upper] and speeds inside v_limit (the QP's bounds; a final
clip guards the measured mode and a start outside the range).
"""

import enum
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Optional

import numpy as np
from pydrake.common.yaml import yaml_load_typed
from pydrake.math import RollPitchYaw, RotationMatrix
from pydrake.multibody.plant import MultibodyPlant
from pydrake.systems.framework import BasicVector, Context, DiscreteValues, EventStatus, LeafSystem

from .hqp import SOLVERS, HierarchicalQp, StackSyntaxError, parse_stack
from .paths import models_dir
from .robot import IcubModel
from .tasks import (
    BaseTask,
    ComTask,
    FramePoseTask,
    JointLimits,
    PostureTask,
    RobotKinematics,
    Task,
    quat_to_rotation,
    rotation_to_quat,
)

PAPER_STACK = "(lFoot + rFoot + head) / (com + base + torso + lArm + rArm)"
# The stack models/controller.yaml ships: the paper's, with the CoM on a
# level of its own above the base (see the comment there and README).
BALANCE_FIRST_STACK = "(lFoot + rFoot + head) / com / (base + torso + lArm + rArm)"
TASK_TYPES = ("frame_pose", "com", "base", "posture")


class IntegrationMode(enum.Enum):
    OPEN_LOOP = "open_loop"
    MEASURED = "measured"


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
    }


@dataclass
class DifferentialIkConfig:
    """models/controller.yaml, typed. Units: s, 1/s."""

    period_s: float = 0.004
    stack: str = BALANCE_FIRST_STACK
    tasks: dict[str, TaskConfig] = field(default_factory=paper_tasks)
    damping: float = 1e-4  # weight of |v|^2 on every level
    joint_limit_gain: float = 0.05  # fraction of the distance to a limit per tick, (0, 1]
    integration: str = "open_loop"  # IntegrationMode value
    solver: str = "active_set"  # one of hqp.SOLVERS
    velocity_feedforward: bool = True  # v_cmd = the solved joint speeds (else 0)

    def integration_mode(self) -> IntegrationMode:
        return IntegrationMode(self.integration)


class ControllerConfigError(ValueError):
    pass


def validate_config(cfg: DifferentialIkConfig, source: str = "DifferentialIkConfig") -> None:
    """Raise ControllerConfigError naming `source` and the field."""
    def bad(msg: str) -> ControllerConfigError:
        return ControllerConfigError(f"{source}: {msg}")
    if not (np.isfinite(cfg.period_s) and cfg.period_s > 0):
        raise bad(f"period_s must be > 0, got {cfg.period_s}")
    if cfg.integration not in [m.value for m in IntegrationMode]:
        raise bad(f"integration must be one of {[m.value for m in IntegrationMode]}, "
                  f"got {cfg.integration!r}")
    if cfg.solver not in SOLVERS:
        raise bad(f"solver must be one of {list(SOLVERS)}, got {cfg.solver!r}")
    if not 0.0 < cfg.joint_limit_gain <= 1.0:
        raise bad(f"joint_limit_gain must be in (0, 1], got {cfg.joint_limit_gain}")
    if not (np.isfinite(cfg.damping) and cfg.damping > 0):
        raise bad(f"damping must be > 0, got {cfg.damping}")
    for name, tc in cfg.tasks.items():
        if tc.type not in TASK_TYPES:
            raise bad(f"tasks.{name}.type must be one of {list(TASK_TYPES)}, got {tc.type!r}")
        if tc.type == "frame_pose" and not tc.frame:
            raise bad(f"tasks.{name}: a frame_pose task needs `frame`")
        if tc.type == "posture" and not (tc.groups or tc.joints):
            raise bad(f"tasks.{name}: a posture task needs `groups` or `joints`")
    try:
        parse_stack(cfg.stack, list(cfg.tasks))
    except StackSyntaxError as e:
        raise bad(f"stack: {e}") from None


def load_controller_config(path: Optional[Path | str] = None) -> DifferentialIkConfig:
    """Read models/controller.yaml (or `path`) and validate it."""
    path = Path(path) if path else models_dir() / "controller.yaml"
    cfg = yaml_load_typed(schema=DifferentialIkConfig, filename=str(path))
    validate_config(cfg, str(path))
    return cfg


def _make_task(name: str, tc: TaskConfig, kin: RobotKinematics, icub: IcubModel) -> Task:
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
    The kinematics context and the QP warm starts live in this object (caches:
    the active-set result does not depend on them), so one instance serves
    one simulation at a time.

    Output ports (read from the discrete state):
      desired_state   (64) [q_cmd (32) rad, v_cmd (32) rad/s] for the PD actuators
      status          (2 L + 3) ok per level (1/0), residual per level
                      (sqrt of the level's weighted cost), tick time [ms], count
                      of held ticks (failed solve or bad references), count of
                      levels the active set handed to Clarabel (status_names())
      configuration   (nq) the controller's integrated configuration of `plant`
    """

    def __init__(self, plant: MultibodyPlant, icub: IcubModel,
                 config: Optional[DifferentialIkConfig] = None) -> None:
        super().__init__()
        self.config = cfg = config or DifferentialIkConfig()
        validate_config(cfg)
        self.mode = cfg.integration_mode()
        self.icub = icub
        self.dt = float(cfg.period_s)
        self.kin = RobotKinematics(plant, icub)
        levels = parse_stack(cfg.stack, list(cfg.tasks))
        self.tasks: dict[str, Task] = {
            s.name: _make_task(s.name, cfg.tasks[s.name], self.kin, icub)
            for lev in levels for s in lev}
        self.hqp = HierarchicalQp([[(self.tasks[s.name], s.weight) for s in lev] for lev in levels],
                                  self.kin.num_velocities, np.arange(6, self.kin.num_velocities),
                                  damping=cfg.damping, solver=cfg.solver)
        self.limits = JointLimits.from_model(icub, cfg.joint_limit_gain)
        self._frames = [t for t in self.tasks.values() if isinstance(t, FramePoseTask)]
        self._coms = [t for t in self.tasks.values() if isinstance(t, ComTask)]
        self._bases = [t for t in self.tasks.values() if isinstance(t, BaseTask)]
        self._postures = [t for t in self.tasks.values() if isinstance(t, PostureTask)]
        self._posture_rows = np.unique(np.concatenate(
            [t.joint_indices for t in self._postures])) if self._postures else np.zeros(0, int)
        com_dim = self._coms[0].dim if self._coms else 2
        self._com_rows = self._coms[0].rows if self._coms else np.arange(2)
        nq, nv = plant.num_positions(), plant.num_velocities()
        self.nq = nq
        L = self.hqp.num_levels
        self.num_levels = L
        # anchors: frame poses (quat wxyz, p), p_WCoM (3), base (4), joints (32)
        nf = len(self._frames)
        self._a_frames = slice(0, 7 * nf)
        self._a_com = slice(7 * nf, 7 * nf + 3)
        self._a_base = slice(7 * nf + 3, 7 * nf + 7)
        self._a_q = slice(7 * nf + 7, 7 * nf + 39)
        q_default = plant.GetPositions(plant.CreateDefaultContext())
        self._q_default = q_default
        self._anchor_key = b""

        self._plant_state = self.DeclareVectorInputPort("plant_state", nq + nv)
        self._q_desired = self.DeclareVectorInputPort("q_desired", 32)
        self._q_desired_rate = self.DeclareVectorInputPort("q_desired_rate", 32)
        self._p_com = self.DeclareVectorInputPort("p_WCoM_ref", com_dim)
        self._v_com = self.DeclareVectorInputPort("v_WCoM_ref", com_dim)
        self._base_ref = self.DeclareVectorInputPort("base_ref", 4)

        self._q_index = self.DeclareDiscreteState(BasicVector(q_default))
        self._cmd_index = self.DeclareDiscreteState(BasicVector(self._hold_command(q_default)))
        self._status_index = self.DeclareDiscreteState(2 * L + 3)
        self._anchor_index = self.DeclareDiscreteState(BasicVector(self._anchors_at(q_default)))
        self.DeclareInitializationDiscreteUpdateEvent(self._initialize)
        self.DeclarePeriodicDiscreteUpdateEvent(self.dt, 0.0, self._tick)
        self.DeclareStateOutputPort("desired_state", self._cmd_index)
        self.DeclareStateOutputPort("status", self._status_index)
        self.DeclareStateOutputPort("configuration", self._q_index)

    # ------------------------------------------------------------ helpers
    def status_names(self) -> list[str]:
        L = self.num_levels
        return ([f"level{k + 1}_ok" for k in range(L)]
                + [f"level{k + 1}_residual" for k in range(L)]
                + ["tick_ms", "fallback_count", "solver_fallback_count"])

    def _hold_command(self, q: np.ndarray) -> np.ndarray:
        qj = np.clip(q[self.kin.joint_q_index], self.icub.q_lower, self.icub.q_upper)
        return np.concatenate([qj, np.zeros(32)])

    def _anchors_at(self, q: np.ndarray) -> np.ndarray:
        kin = self.kin
        kin.set_positions(q)
        parts = []
        for t in self._frames:
            R, p = kin.frame_pose(t.frame)
            parts += [rotation_to_quat(R), p]
        R_WB, p_WB = kin.frame_pose(kin.base_frame)
        rpy = RollPitchYaw(RotationMatrix(R_WB)).vector()
        parts += [kin.com_position(), [p_WB[2]], rpy, kin.joint_positions()]
        return np.concatenate(parts)

    def _references(self, context: Context, anchors: np.ndarray) -> bool:
        """Set every task's reference; False if a used reference is not finite."""
        key = anchors.tobytes()
        if key != self._anchor_key:  # the feet poses change only at initialization
            for i, t in enumerate(self._frames):
                a = anchors[self._a_frames][7 * i:7 * i + 7]
                t.set_reference(quat_to_rotation(a[:4]), a[4:])
            self._anchor_key = key
        q_des = (self._q_desired.Eval(context) if self._q_desired.HasValue(context)
                 else anchors[self._a_q])
        qd_des = (self._q_desired_rate.Eval(context) if self._q_desired_rate.HasValue(context)
                  else None)
        rows = self._posture_rows
        if not np.isfinite(q_des[rows]).all() or (
                qd_des is not None and not np.isfinite(qd_des[rows]).all()):
            return False
        for t in self._postures:
            t.set_reference(q_des, qd_des)
        if self._coms:
            p = (self._p_com.Eval(context) if self._p_com.HasValue(context)
                 else anchors[self._a_com][self._com_rows])
            v = self._v_com.Eval(context) if self._v_com.HasValue(context) else None
            if not np.isfinite(p).all() or (v is not None and not np.isfinite(v).all()):
                return False
            for t in self._coms:
                t.set_reference(p, v)
        if self._bases:
            b = (self._base_ref.Eval(context) if self._base_ref.HasValue(context)
                 else anchors[self._a_base])
            if not np.isfinite(b).all():
                return False
            for t in self._bases:
                t.set_reference(b)
        return True

    # ------------------------------------------------------------ events
    def _initialize(self, context: Context, discrete_state: DiscreteValues) -> EventStatus:
        """Anchor the configuration and the feet at the measured state (the
        plant's default configuration if the measurement is not finite)."""
        x = self._plant_state.Eval(context)
        q0 = np.array(x[:self.nq])
        if not np.all(np.isfinite(q0)):  # never anchor on a broken measurement
            q0 = self._q_default.copy()
        discrete_state.get_mutable_vector(self._q_index).SetFromVector(q0)
        discrete_state.get_mutable_vector(self._cmd_index).SetFromVector(self._hold_command(q0))
        discrete_state.get_mutable_vector(self._status_index).SetZero()
        discrete_state.get_mutable_vector(self._anchor_index).SetFromVector(self._anchors_at(q0))
        return EventStatus.Succeeded()

    def _tick(self, context: Context, discrete_state: DiscreteValues) -> EventStatus:
        t0 = time.perf_counter()
        q_own = context.get_discrete_state(self._q_index).value()
        cmd = context.get_discrete_state(self._cmd_index).value()
        status = context.get_discrete_state(self._status_index).value()
        anchors = context.get_discrete_state(self._anchor_index).value()
        L = self.num_levels
        fallbacks = status[2 * L + 1]
        solver_fallbacks = status[2 * L + 2]
        if self.mode is IntegrationMode.MEASURED:
            q = np.array(self._plant_state.Eval(context)[:self.nq])
        else:
            q = np.array(q_own)
        ok = np.zeros(L)
        residual = np.full(L, np.nan)
        solved = False
        if self._references(context, anchors) and np.isfinite(q).all():
            kin = self.kin
            kin.set_positions(q)
            lo, hi = self.limits.velocity_bounds(kin.joint_positions(), self.dt)
            res = self.hqp.solve(kin, lo, hi)
            ok = res.ok.astype(float)
            residual = res.residual
            solved = res.success
            solver_fallbacks += int(res.fallback.sum())
        if solved:
            v = res.v
            q_next = self.kin.integrate(q, v, self.dt)
            jq = self.kin.joint_q_index
            q_cmd = np.clip(q_next[jq], self.icub.q_lower, self.icub.q_upper)
            v_cmd = (np.clip(v[6:], -self.icub.v_limit, self.icub.v_limit)
                     if self.config.velocity_feedforward else np.zeros(32))
            new_cmd = np.concatenate([q_cmd, v_cmd])
        else:
            fallbacks += 1
            q_next = np.array(q_own)
            new_cmd = np.concatenate([cmd[:32], np.zeros(32)])
        discrete_state.get_mutable_vector(self._q_index).SetFromVector(q_next)
        discrete_state.get_mutable_vector(self._cmd_index).SetFromVector(new_cmd)
        tick_ms = (time.perf_counter() - t0) * 1e3
        discrete_state.get_mutable_vector(self._status_index).SetFromVector(
            np.concatenate([ok, residual, [tick_ms, fallbacks, solver_fallbacks]]))
        return EventStatus.Succeeded()


def MakeKinematicPlant(robot_config=None) -> tuple[MultibodyPlant, IcubModel]:
    """iCub alone in a continuous, geometry-free plant in its start posture
    (default positions): for the controller's model, tests and benchmarks."""
    from .robot import AddIcub, load_robot_config
    from .start_posture import load_start_posture

    cfg = robot_config or load_robot_config()
    plant = MultibodyPlant(0.0)
    instance = AddIcub(plant, None, cfg)
    plant.Finalize()
    icub = IcubModel.from_plant(plant, instance, cfg)
    posture = load_start_posture(cfg.robot)
    base = plant.GetBodyByName(icub.base_body_name, instance)
    plant.SetDefaultFloatingBaseBodyPose(base, posture.X_WB())
    for name, q in zip(icub.joint_names, posture.joint_vector()):
        plant.GetJointByName(name, instance).set_default_angle(q)
    return plant, icub


__all__ = [
    "PAPER_STACK", "ControllerConfigError", "DifferentialIkConfig", "DifferentialIkController",
    "IntegrationMode", "MakeKinematicPlant", "TaskConfig", "load_controller_config",
    "paper_tasks", "validate_config",
]
