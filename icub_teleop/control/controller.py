"""DifferentialIkController: the paper's stack of tasks (§III-B, §IV) as a
Drake LeafSystem ticking at the controller period.

Each tick (a periodic discrete update, default every 4 ms) sets the tasks'
references from the inputs, solves the prioritised QP cascade once
(icub_teleop.control.hqp), integrates the velocity over the period and stores the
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

Support stacks (single support, issue 10): besides `stack` (double
support) the config names one stack per single-support mode,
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

from ..errors import ControllerConfigError, StackSyntaxError
from ..geometry.rotations import matrix_to_quat, quat_exp, quat_to_matrix, rotation_log
from ..paths import models_dir
from ..robot.icub import IcubModel
from .hqp import SOLVERS, HierarchicalQp, parse_stack
from .tasks import (
    BaseTask,
    ComTask,
    FramePoseTask,
    JointLimits,
    JointReference,
    PostureTask,
    RobotKinematics,
    Task,
)

PAPER_STACK = "(lFoot + rFoot + head) / (com + base + torso + lArm + rArm)"
# The stack models/controller.yaml ships: the paper's, with the CoM on a
# level of its own above the base (see the comment there and README).
BALANCE_FIRST_STACK = "(lFoot + rFoot + head) / com / (base + torso + lArm + rArm)"
TASK_TYPES = ("frame_pose", "com", "base", "posture")
# Single support: the stance foot's contact task and a swing task on the
# other sole (hard: its contact pose raised by the support phase manager).
SINGLE_SUPPORT_STACKS = {
    "left": "(lFoot + rSwing + head) / com / (base + torso + lArm + rArm)",
    "right": "(rFoot + lSwing + head) / com / (base + torso + lArm + rArm)",
}
# values of the support_stack input
SUPPORT_STACKS = ("double", "left", "right")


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
    damping: float = 1e-4  # weight of |v|^2 on every level (per-level solvers; hdaqp: its fallback)
    joint_limit_gain: float = 0.05  # fraction of the distance to a limit per tick, (0, 1]
    integration: str = "open_loop"  # IntegrationMode value
    solver: str = "hdaqp"  # one of hqp.SOLVERS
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
      support_stack   (1) 0 double, 1 left, 2 right support: the stack to run
      feet_offset     (12) per sole (left, right): dx, dy, dz [m] and a rotation
                      vector r [rad] (world) moving the sole tasks' references
                      from their anchors: p = p_anchor + d, R = exp(r) R_anchor
      feet_offset_rate (12) its rate [m/s, rad/s] (the tasks' feed-forward)
    The kinematics context and the QP warm starts live in this object (caches:
    the result does not depend on them, except hdaqp's on degenerate
    problems, see hqp.py), so one instance serves one simulation at a time.

    Output ports (read from the discrete state):
      desired_state   (64) [q_cmd (32) rad, v_cmd (32) rad/s] for the PD actuators
      status          (2 L + 3) ok per level (1/0; 0 on a tick that moved:
                      no solver solved that level, which kept the level
                      above's optimum), residual per level (sqrt of the
                      level's weighted cost), tick time [ms], count of held
                      ticks (failed solve or bad references), count of levels
                      whose first solver failed (handed down the chain hdaqp
                      (every level) -> daqp -> active set -> Clarabel, or
                      kept) (status_names())
      configuration   (nq) the controller's integrated configuration of `plant`
      active_stack    (1) the stack the last tick ran (0 double, 1 left, 2 right)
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
        exprs = cfg.support_stack_expressions()
        parsed = [parse_stack(e, list(cfg.tasks)) for e in exprs]
        self.tasks: dict[str, Task] = {}
        for levels in parsed:
            for lev in levels:
                for term in lev:
                    if term.name not in self.tasks:
                        self.tasks[term.name] = _make_task(term.name, cfg.tasks[term.name],
                                                           self.kin, icub)
        # one cascade per distinct stack, built once; hqps[k] runs support_stack k
        built: dict[str, HierarchicalQp] = {}
        for e, levels in zip(exprs, parsed):
            if e not in built:
                built[e] = HierarchicalQp(
                    [[(self.tasks[t.name], t.weight) for t in lev] for lev in levels],
                    self.kin.num_velocities, np.arange(6, self.kin.num_velocities),
                    damping=cfg.damping, solver=cfg.solver)
        self.hqps: list[HierarchicalQp] = [built[e] for e in exprs]
        self.hqp = self.hqps[0]  # double support
        self._stack_tasks = [{t.name for lev in levels for t in lev} for levels in parsed]
        self.limits = JointLimits.from_model(icub, cfg.joint_limit_gain)
        self._frames = [t for t in self.tasks.values() if isinstance(t, FramePoseTask)]
        # which sole's offset moves each frame task (-1: none)
        soles = list(icub.sole_frame_names)
        self._frame_side = [soles.index(t.frame_name) if t.frame_name in soles else -1
                            for t in self._frames]
        self._coms = [t for t in self.tasks.values() if isinstance(t, ComTask)]
        self._bases = [t for t in self.tasks.values() if isinstance(t, BaseTask)]
        self._postures = [t for t in self.tasks.values() if isinstance(t, PostureTask)]
        # the joints the posture tasks of each stack use (only those must be finite)
        self._posture_rows = []
        for names in self._stack_tasks:
            rows = [t.joint_indices for t in self._postures if t.name in names]
            self._posture_rows.append(np.unique(np.concatenate(rows)) if rows
                                      else np.zeros(0, int))
        com_dim = self._coms[0].dim if self._coms else 2
        self._com_rows = self._coms[0].rows if self._coms else np.arange(2)
        nq, nv = plant.num_positions(), plant.num_velocities()
        self.nq = nq
        L = max(h.num_levels for h in self.hqps)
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
        self._status_out = np.zeros(2 * L + 3)  # _tick's output buffers
        self._cmd_out = np.zeros(64)
        self._v_min = -icub.v_limit

        self._plant_state = self.DeclareVectorInputPort("plant_state", nq + nv)
        self._q_desired = self.DeclareVectorInputPort("q_desired", 32)
        self._q_desired_rate = self.DeclareVectorInputPort("q_desired_rate", 32)
        self._p_com = self.DeclareVectorInputPort("p_WCoM_ref", com_dim)
        self._v_com = self.DeclareVectorInputPort("v_WCoM_ref", com_dim)
        self._base_ref = self.DeclareVectorInputPort("base_ref", 4)
        self._support_stack = self.DeclareVectorInputPort("support_stack", 1)
        self._feet_offset = self.DeclareVectorInputPort("feet_offset", 12)
        self._feet_offset_rate = self.DeclareVectorInputPort("feet_offset_rate", 12)

        self._q_index = self.DeclareDiscreteState(BasicVector(q_default))
        self._cmd_index = self.DeclareDiscreteState(BasicVector(self._hold_command(q_default)))
        self._status_index = self.DeclareDiscreteState(2 * L + 3)
        self._anchor_index = self.DeclareDiscreteState(BasicVector(self._anchors_at(q_default)))
        # stack switch: [active, previous, t_switch [s], per frame task its
        # offset from its reference at the switch (rotation vector, p) and
        # velocity difference (w, v) (12 nf), per joint the same (32 + 32)]
        self._switch_size = 3 + 12 * nf + 64
        self._switch_index = self.DeclareDiscreteState(BasicVector(
            np.concatenate([[0.0, 0.0, -np.inf], np.zeros(12 * nf + 64)])))
        self.DeclareInitializationDiscreteUpdateEvent(self._initialize)
        self.DeclarePeriodicDiscreteUpdateEvent(self.dt, 0.0, self._tick)
        self.DeclareStateOutputPort("desired_state", self._cmd_index)
        self.DeclareStateOutputPort("status", self._status_index)
        self.DeclareStateOutputPort("configuration", self._q_index)
        self.DeclareVectorOutputPort(
            "active_stack", 1,
            lambda c, o: o.SetFromVector(c.get_discrete_state(self._switch_index).value()[:1]),
            prerequisites_of_calc={self.discrete_state_ticket(self._switch_index)})

    # ------------------------------------------------------------ helpers
    def used_joint_rows(self, stack: int = 0) -> np.ndarray:
        """Indices (into the 32 joints) of q_desired / q_desired_rate that the
        posture tasks of support stack `stack` track; a non-finite value in
        any other row (e.g. the legs, only logged) is ignored."""
        return self._posture_rows[stack].copy()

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
            parts += [matrix_to_quat(R), p]
        R_WB, p_WB = kin.frame_pose(kin.base_frame)
        rpy = RollPitchYaw(RotationMatrix(R_WB)).vector()
        parts += [kin.com_position(), [p_WB[2]], rpy, kin.joint_positions()]
        return np.concatenate(parts)

    def _blend(self, t: float, switch: np.ndarray) -> tuple[set[str], tuple]:
        """(tasks blending in, (a, da/dt [1/s], T b, d(T b)/dt)) at time t after
        the last switch: a task added by a switch tracks its input reference
        plus a (1 - s) share of its offset at the switch and T b times its
        velocity difference, s the minimum-jerk 0 -> 1 over T = stack_blend_s
        and b = tau (1 - tau)^2 (so the reference starts at the task's pose
        and velocity and reaches its input with both derivatives continuous)."""
        T = self.config.stack_blend_s
        tau = (t - switch[2]) / T if T > 0 else np.inf
        if not tau < 1.0:
            return set(), (0.0, 0.0, 0.0, 0.0)
        new = self._stack_tasks[int(switch[0])] - self._stack_tasks[int(switch[1])]
        tau = max(tau, 0.0)
        a = 1.0 - tau ** 3 * (10 - 15 * tau + 6 * tau ** 2)
        da = -30 * tau ** 2 * (1 - tau) ** 2 / T
        b = T * tau * (1 - tau) ** 2
        db = 1 - 4 * tau + 3 * tau ** 2
        return new, (a, da, b, db)

    def _frame_references(self, context: Context, anchors: np.ndarray
                          ) -> Optional[list[tuple[np.ndarray, np.ndarray, np.ndarray]]]:
        """(R, p, V) of every frame task from its anchor and feet_offset; None
        if the offsets are not finite."""
        offsets = self._feet_offset.HasValue(context)
        off = self._feet_offset.Eval(context) if offsets else np.zeros(12)
        rate = (self._feet_offset_rate.Eval(context)
                if self._feet_offset_rate.HasValue(context) else np.zeros(12))
        if not (np.isfinite(off).all() and np.isfinite(rate).all()):
            return None
        out = []
        for i, t in enumerate(self._frames):
            a = anchors[self._a_frames][7 * i:7 * i + 7]
            R, p, V = quat_to_matrix(a[:4], normalize=True), a[4:].copy(), np.zeros(6)
            k = self._frame_side[i]
            if k >= 0 and offsets:
                d, dr = off[6 * k:6 * k + 6], rate[6 * k:6 * k + 6]
                R = quat_to_matrix(quat_exp(d[3:]), normalize=True) @ R
                p = p + d[:3]
                V = np.concatenate([dr[3:], dr[:3]])
            out.append((R, p, V))
        return out

    def _posture_references(self, context: Context, anchors: np.ndarray
                            ) -> tuple[np.ndarray, Optional[np.ndarray]]:
        q_des = (self._q_desired.Eval(context) if self._q_desired.HasValue(context)
                 else anchors[self._a_q])
        qd_des = (self._q_desired_rate.Eval(context) if self._q_desired_rate.HasValue(context)
                  else None)
        return np.asarray(q_des, float), qd_des

    def _switch_record(self, context: Context, anchors: np.ndarray, q: np.ndarray,
                       v_last: np.ndarray) -> np.ndarray:
        """The offsets and velocity differences of every task at a switch
        (see _switch_index), at configuration q with the last velocity v_last."""
        nf = len(self._frames)
        rec = np.zeros(12 * nf + 64)
        kin = self.kin
        kin.set_positions(q)
        frames = self._frame_references(context, anchors)
        if frames is not None:
            for i, (t, (R_in, p_in, V_in)) in enumerate(zip(self._frames, frames)):
                R0, p0 = kin.frame_pose(t.frame)
                V0 = kin.frame_jacobian(t.frame) @ v_last
                rec[12 * i:12 * i + 12] = np.concatenate(
                    [rotation_log(R0 @ R_in.T), p0 - p_in, V0 - V_in])
        q_in, qd_in = self._posture_references(context, anchors)
        q0 = kin.joint_positions()
        rec[12 * nf:12 * nf + 32] = np.where(np.isfinite(q_in), q0 - q_in, 0.0)
        qd = np.zeros(32) if qd_in is None else np.where(np.isfinite(qd_in), qd_in, 0.0)
        rec[12 * nf + 32:] = v_last[6:] - qd
        return rec

    def _references(self, context: Context, anchors: np.ndarray,
                    switch: np.ndarray) -> bool:
        """Set every task's reference; False if a used reference is not finite."""
        blending, (a, da, b_blend, db) = self._blend(context.get_time(), switch)
        rec = switch[3:]
        nf = len(self._frames)
        offsets = self._feet_offset.HasValue(context)
        # the same anchors and feet offsets as at the last setting: the same
        # references (the feet are set again only when these change or blend)
        key = anchors.tobytes()
        if offsets:
            key += np.asarray(self._feet_offset.Eval(context)).tobytes()
            if self._feet_offset_rate.HasValue(context):
                key += np.asarray(self._feet_offset_rate.Eval(context)).tobytes()
        if blending or key != self._anchor_key:
            frames = self._frame_references(context, anchors)
            if frames is None:
                return False
            for i, (t, (R, p, V)) in enumerate(zip(self._frames, frames)):
                if t.name in blending:  # from its pose and velocity at the switch
                    e, dv = rec[12 * i:12 * i + 6], rec[12 * i + 6:12 * i + 12]
                    d = a * e + b_blend * dv
                    R = quat_to_matrix(quat_exp(d[:3]), normalize=True) @ R
                    p = p + d[3:]
                    V = V + da * e + db * dv
                t.set_reference(R, p, V)
            self._anchor_key = b"" if blending else key
        q_des, qd_des = self._posture_references(context, anchors)
        active = self._stack_tasks[int(switch[0])]
        rows = self._posture_rows[int(switch[0])]
        used = [q_des.take(rows)] if qd_des is None else [q_des.take(rows), qd_des.take(rows)]
        p = v = b = None
        if self._coms:
            p = (self._p_com.Eval(context) if self._p_com.HasValue(context)
                 else anchors[self._a_com][self._com_rows])
            v = self._v_com.Eval(context) if self._v_com.HasValue(context) else None
            used += [p] if v is None else [p, v]
        if self._bases:
            b = (self._base_ref.Eval(context) if self._base_ref.HasValue(context)
                 else anchors[self._a_base])
            used.append(b)
        if not np.isfinite(np.concatenate(used)).all():  # one test of every value used
            return False
        shared = JointReference(q_des, qd_des)  # one for all: the HQP fills them in one pass
        for t in self._postures:
            if t.name not in active:
                continue
            if t.name in blending:
                e, dv = rec[12 * nf:12 * nf + 32], rec[12 * nf + 32:]
                qd = np.zeros(32) if qd_des is None else qd_des
                t.set_reference(q_des + a * e + b_blend * dv, qd + da * e + db * dv)
            else:
                t.set_shared_reference(shared)
        for t in self._coms:
            t.set_reference(p, v)
        for t in self._bases:
            t.set_reference(b)
        return True

    def _requested_stack(self, context: Context, current: int) -> int:
        """The support_stack input as 0, 1 or 2 (unconnected: 0; not finite: current)."""
        if not self._support_stack.HasValue(context):
            return 0
        k = float(self._support_stack.Eval(context)[0])
        if not np.isfinite(k):
            return current
        return int(min(max(round(k), 0), len(self.hqps) - 1))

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
        k = self._requested_stack(context, 0)
        discrete_state.get_mutable_vector(self._switch_index).SetFromVector(np.concatenate(
            [[k, k, -np.inf], np.zeros(self._switch_size - 3)]))
        return EventStatus.Succeeded()

    def _tick(self, context: Context, discrete_state: DiscreteValues) -> EventStatus:
        t0 = time.perf_counter()
        state = context.get_discrete_state()
        q_own = state.get_value(self._q_index)  # read-only views of the context's state
        status = state.get_value(self._status_index)
        anchors = state.get_value(self._anchor_index)
        switch = state.get_value(self._switch_index)
        L = self.num_levels
        fallbacks = float(status[2 * L + 1])
        solver_fallbacks = float(status[2 * L + 2])
        if self.mode is IntegrationMode.MEASURED:
            q = np.array(self._plant_state.Eval(context)[:self.nq])
        else:
            q = np.array(q_own)
        q_finite = bool(np.isfinite(q).all())
        active = int(switch[0])
        k = self._requested_stack(context, active)
        if k != active and q_finite:
            # switch: from the configuration and command as they are; the new
            # cascade starts from the last solution, added tasks blend in
            hqp_new = self.hqps[k]
            v_last = self.hqps[active].last_solution
            if hqp_new is not self.hqps[active]:
                hqp_new.warm_start(v_last)
            switch = np.concatenate([[k, active, context.get_time()],
                                     self._switch_record(context, anchors, q, v_last)])
            discrete_state.set_value(self._switch_index, switch)
            active = k
        hqp = self.hqps[active]
        # the new status and command are written into these buffers, which
        # set_value copies into the state
        out, cmd_out = self._status_out, self._cmd_out
        solved = False
        if self._references(context, anchors, switch) and q_finite:
            kin = self.kin
            kin.set_positions(q)
            lo, hi = self.limits.velocity_bounds(kin.joint_positions(), self.dt)
            res = hqp.solve(kin, lo, hi)
            n = hqp.num_levels
            out[:2 * L] = 0.0
            out[n:L] = 1.0  # levels a shorter stack does not have
            out[:n] = res.ok
            out[L:L + n] = res.residual
            solved = res.success
            solver_fallbacks += np.count_nonzero(res.fallback)
        else:
            out[:L] = 0.0
            out[L:2 * L] = np.nan
        if solved:
            v = res.v
            q_next = self.kin.integrate(q, v, self.dt)
            # np.clip as minimum(maximum()), without its overhead
            np.minimum(np.maximum(q_next.take(self.kin.joint_q_index), self.icub.q_lower),
                       self.icub.q_upper, out=cmd_out[:32])
            if self.config.velocity_feedforward:
                np.minimum(np.maximum(v[6:], self._v_min), self.icub.v_limit, out=cmd_out[32:])
            else:
                cmd_out[32:] = 0.0
        else:
            fallbacks += 1
            q_next = np.array(q_own)
            cmd_out[:32] = state.get_value(self._cmd_index)[:32]
            cmd_out[32:] = 0.0
        discrete_state.set_value(self._q_index, q_next)
        discrete_state.set_value(self._cmd_index, cmd_out)
        out[2 * L + 1] = fallbacks
        out[2 * L + 2] = solver_fallbacks
        out[2 * L] = (time.perf_counter() - t0) * 1e3  # tick [ms]
        discrete_state.set_value(self._status_index, out)
        return EventStatus.Succeeded()


__all__ = [
    "PAPER_STACK", "SINGLE_SUPPORT_STACKS", "SUPPORT_STACKS", "ControllerConfigError", "DifferentialIkConfig", "DifferentialIkController",
    "IntegrationMode", "TaskConfig", "load_controller_config",
    "paper_tasks", "validate_config",
]
