"""One tick of the prioritised differential IK (the paper's §III-B, §IV):
references in, the stack solved once, the velocity integrated, commands
out. A plain class, so that the DifferentialIkController LeafSystem
(control.controller) and the kinematic fast path (app.kinematic) run the
same arithmetic; in the spirit of Drake's DoDifferentialInverseKinematics
and the DifferentialInverseKinematicsIntegrator around it.

`DifferentialIk` holds what does not change between ticks (the robot's
kinematics, the tasks, one HierarchicalQp per support stack, the joint
limits) and caches (the kinematics context, the QPs' warm starts, the sole
tasks' last references). A run's state is a `DifferentialIkState`:

    q        (nq) the controller's configuration of the plant (Drake's q)
    command  (64) q_cmd [rad], v_cmd [rad/s] for the joints' PD actuators
    status   (2 L + 3) per level ok, residual; tick [ms], held ticks,
             levels handed to a fallback solver (status_names())
    anchors  the poses at initialization: per frame task its sole's pose
             (quaternion w, x, y, z, position [m]), p_WCoM [m], the base's
             height [m] and roll, pitch, yaw [rad], the 32 joints [rad]
    switch   [active stack, previous stack, t_switch [s], the offsets of
             every task from its reference at the switch (see _blend)]

`initial_state(q_measured, support_stack)` anchors a run;
`tick(state, inputs, t)` returns the state after the tick at time t (and
the QP's result). Each tick:

1. reads the configuration: its own (open loop) or the measured one;
2. picks the stack of `inputs.support_stack` (0 double, 1 left, 2 right
   support). A switch keeps the configuration and the last command,
   warm-starts the new stack's QP from the last velocity, and blends the
   references of the tasks the new stack adds from their value at the
   switch to their input over stack_blend_s (minimum jerk);
3. sets every task's reference from the inputs (an input that is None
   holds its anchor): the sole tasks at their anchors moved by
   feet_offset, the posture tasks at q_desired with q_desired_rate, the
   CoM at p_WCoM_ref with v_WCoM_ref, the base at base_ref;
4. solves the stack within the joint limits over the period, integrates
   q (+) v dt, and commands q_cmd = the integrated joints and v_cmd = the
   solved joint speeds (zero without velocity feed-forward), both clipped
   to the commanded ranges and speed limits;
5. holds instead (the last q_cmd, v_cmd = 0, the configuration unchanged,
   counted in status) when the QP fails or a reference it uses is not
   finite.
"""

import enum
import time
from collections.abc import Mapping, Sequence
from collections.abc import Set as AbstractSet
from dataclasses import dataclass
from typing import Optional

import numpy as np
from pydrake.math import RollPitchYaw, RotationMatrix

from ..geometry.rotations import matrix_to_quat, quat_exp, quat_to_matrix, rotation_log
from .hqp import HierarchicalQp, HqpResult
from .kinematics import RobotKinematics
from .limits import JointLimits
from .stack import parse_stack
from .tasks import BaseTask, ComTask, FramePoseTask, JointReference, PostureTask, Task

__all__ = [
    "SUPPORT_STACKS", "DifferentialIk", "DifferentialIkInputs", "DifferentialIkState",
    "IntegrationMode",
]

# values of the support_stack input
SUPPORT_STACKS = ("double", "left", "right")
_NO_TASKS: frozenset = frozenset()  # no task blending in


class IntegrationMode(enum.Enum):
    """Where each tick starts: "open_loop" from the controller's own
    integrated configuration (the measurement is read once, at
    initialization), "measured" from the measured q (base pose and joints)."""

    OPEN_LOOP = "open_loop"
    MEASURED = "measured"


@dataclass(slots=True)
class DifferentialIkInputs:
    """One tick's inputs; None = not given (the reference holds its anchor).

    q_measured the plant's measured q (nq; or its state, q first: the
    first nq values are read), read in the measured mode;
    q_desired (32) [rad] and q_desired_rate (32) [rad/s] the posture
    references (the posture tasks use their rows); p_WCoM_ref [m] and
    v_WCoM_ref [m/s] (2 or 3: the com task's rows); base_ref (4) the base's
    height [m], roll, pitch, yaw [rad]; support_stack 0 double, 1 left, 2
    right support (None: 0; not finite: the active one); feet_offset (12)
    per sole (left, right) dx, dy, dz [m] and a rotation vector r [rad]
    (world) moving the sole tasks' references from their anchors (p =
    p_anchor + d, R = exp(r) R_anchor); feet_offset_rate (12) its rate
    [m/s, rad/s] (the sole tasks' feed-forward)."""

    q_measured: Optional[np.ndarray] = None
    q_desired: Optional[np.ndarray] = None
    q_desired_rate: Optional[np.ndarray] = None
    p_WCoM_ref: Optional[np.ndarray] = None
    v_WCoM_ref: Optional[np.ndarray] = None
    base_ref: Optional[np.ndarray] = None
    support_stack: Optional[float] = None
    feet_offset: Optional[np.ndarray] = None
    feet_offset_rate: Optional[np.ndarray] = None


@dataclass(slots=True)
class DifferentialIkState:
    """A run's state (see the module docstring for the layout). The state
    `tick` returns, and its command and status arrays, are the tick's own
    objects, rewritten by the next tick: a caller that keeps them past it
    copies them (handing them back to the next tick as its state is fine)."""

    q: np.ndarray
    command: np.ndarray
    status: np.ndarray
    anchors: np.ndarray
    switch: np.ndarray


class DifferentialIk:
    """The controller's tick (see the module docstring).

    tasks: every task any stack names, by name; stacks: the stack
    expressions run for support_stack 0, 1, 2 (one HierarchicalQp per
    distinct expression, built here); period_s the tick [s]; damping and
    solver for HierarchicalQp; joint_limit_gain for JointLimits;
    velocity_feedforward: v_cmd = the solved joint speeds (else 0);
    stack_blend_s [s] the blend of the tasks a switch adds."""

    def __init__(self, kin: RobotKinematics, tasks: Mapping[str, Task], stacks: Sequence[str],
                 *, period_s: float, damping: float, solver: str, joint_limit_gain: float,
                 integration: IntegrationMode, velocity_feedforward: bool,
                 stack_blend_s: float) -> None:
        self.kin = kin
        icub = self.icub = kin.icub
        self.tasks = dict(tasks)
        self.dt = float(period_s)
        self.mode = integration
        self.velocity_feedforward = bool(velocity_feedforward)
        self.stack_blend_s = float(stack_blend_s)
        parsed = [parse_stack(e, list(self.tasks)) for e in stacks]
        # one cascade per distinct stack; hqps[k] runs support_stack k
        built: dict[str, HierarchicalQp] = {}
        for e, levels in zip(stacks, parsed):
            if e not in built:
                built[e] = HierarchicalQp(
                    [[(self.tasks[t.name], t.weight) for t in lev] for lev in levels],
                    kin.num_velocities, np.arange(6, kin.num_velocities),
                    damping=damping, solver=solver)
        self.hqps: list[HierarchicalQp] = [built[e] for e in stacks]
        self.stack_tasks = [{t.name for lev in levels for t in lev} for levels in parsed]
        self.limits = JointLimits.from_model(icub, joint_limit_gain)
        self.frames = [t for t in self.tasks.values() if isinstance(t, FramePoseTask)]
        # which sole's offset moves each frame task (-1: none)
        soles = list(icub.sole_frame_names)
        self._frame_side = [soles.index(t.frame_name) if t.frame_name in soles else -1
                            for t in self.frames]
        self._coms = [t for t in self.tasks.values() if isinstance(t, ComTask)]
        self._bases = [t for t in self.tasks.values() if isinstance(t, BaseTask)]
        self._postures = [t for t in self.tasks.values() if isinstance(t, PostureTask)]
        # the joints the posture tasks of each stack use (only those must be finite)
        self._posture_rows = []
        for names in self.stack_tasks:
            rows = [t.joint_indices for t in self._postures if t.name in names]
            self._posture_rows.append(np.unique(np.concatenate(rows)) if rows
                                      else np.zeros(0, int))
        self.com_dim = self._coms[0].dim if self._coms else 2
        self._com_rows = self._coms[0].rows if self._coms else np.arange(2)
        plant = kin.plant
        self.nq = plant.num_positions()
        L = max(h.num_levels for h in self.hqps)
        self.num_levels = L
        # anchors: frame poses (quat wxyz, p), p_WCoM (3), base (4), joints (32)
        nf = len(self.frames)
        self.a_frames = slice(0, 7 * nf)
        self.a_com = slice(7 * nf, 7 * nf + 3)
        self.a_base = slice(7 * nf + 3, 7 * nf + 7)
        self.a_q = slice(7 * nf + 7, 7 * nf + 39)
        # switch: [active, previous, t_switch [s], per frame task its offset
        # from its reference at the switch (rotation vector, p) and velocity
        # difference (w, v) (12 nf), per joint the same (32 + 32)]
        self.switch_size = 3 + 12 * nf + 64
        self.q_default = plant.GetPositions(plant.CreateDefaultContext())
        self._anchor_key = b""  # the anchors and feet offsets the sole tasks were last set from
        self._status_out = np.zeros(2 * L + 3)  # tick's output buffers
        self._cmd_out = np.zeros(64)
        self._next = DifferentialIkState(self.q_default, self._cmd_out, self._status_out,
                                         np.zeros(0), np.zeros(0))
        self._v_min = -icub.v_limit

    # ------------------------------------------------------------ queries
    @property
    def hqp(self) -> HierarchicalQp:
        """The double-support cascade (support_stack 0)."""
        return self.hqps[0]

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

    def hold_command(self, q: np.ndarray) -> np.ndarray:
        """(64) the command holding configuration q: its joints clipped to the
        commanded ranges, zero speeds."""
        qj = np.clip(q[self.kin.joint_q_index], self.icub.q_lower, self.icub.q_upper)
        return np.concatenate([qj, np.zeros(32)])

    def anchors_at(self, q: np.ndarray) -> np.ndarray:
        """The anchors of configuration q (see the module docstring)."""
        kin = self.kin
        kin.set_positions(q)
        parts = []
        for t in self.frames:
            R, p = kin.frame_pose(t.frame)
            parts += [matrix_to_quat(R), p]
        R_WB, p_WB = kin.frame_pose(kin.base_frame)
        rpy = RollPitchYaw(RotationMatrix(R_WB)).vector()
        parts += [kin.com_position(), [p_WB[2]], rpy, kin.joint_positions()]
        return np.concatenate(parts)

    def requested_stack(self, support_stack: Optional[float], current: int) -> int:
        """The support_stack input as 0, 1 or 2 (None: 0; not finite: current)."""
        if support_stack is None:
            return 0
        k = float(support_stack)
        if not np.isfinite(k):
            return current
        return int(min(max(round(k), 0), len(self.hqps) - 1))

    # ------------------------------------------------------------ a run
    def initial_state(self, q_measured: Optional[np.ndarray],
                      support_stack: Optional[float] = None) -> DifferentialIkState:
        """Anchor a run at the measured configuration (the plant's default
        configuration if it is None or not finite), holding it, on the
        stack of support_stack."""
        q0 = None if q_measured is None else np.array(q_measured[:self.nq])
        if q0 is None or not np.all(np.isfinite(q0)):  # never anchor on a broken measurement
            q0 = self.q_default.copy()
        k = self.requested_stack(support_stack, 0)
        return DifferentialIkState(
            q=q0, command=self.hold_command(q0), status=np.zeros(2 * self.num_levels + 3),
            anchors=self.anchors_at(q0),
            switch=np.concatenate([[k, k, -np.inf], np.zeros(self.switch_size - 3)]))

    def tick(self, state: DifferentialIkState, inputs: DifferentialIkInputs, t: float,
             t_start: Optional[float] = None) -> tuple[DifferentialIkState, Optional[HqpResult]]:
        """The state after the tick at time t [s] from `state` (read, never
        written; it may be the state the previous tick returned: read
        before it is rewritten) with `inputs`; and the QP's result (None
        when the tick held without solving: a reference or the
        configuration not finite). t_start: perf_counter() at the start of
        the caller's update, for status' tick time (default: now)."""
        t0 = time.perf_counter() if t_start is None else t_start
        q_own, status, anchors, switch = state.q, state.status, state.anchors, state.switch
        L = self.num_levels
        fallbacks = float(status[2 * L + 1])
        solver_fallbacks = float(status[2 * L + 2])
        if self.mode is IntegrationMode.MEASURED:
            q = np.array(inputs.q_measured[:self.nq])
        else:
            q = np.array(q_own)
        q_finite = bool(np.isfinite(q).all())
        active = int(switch[0])
        k = self.requested_stack(inputs.support_stack, active)
        if k != active and q_finite:
            # switch: from the configuration and command as they are; the new
            # cascade starts from the last solution, added tasks blend in
            hqp_new = self.hqps[k]
            v_last = self.hqps[active].last_solution
            if hqp_new is not self.hqps[active]:
                hqp_new.warm_start(v_last)
            switch = np.concatenate([[k, active, t],
                                     self._switch_record(inputs, anchors, q, v_last)])
            active = k
        hqp = self.hqps[active]
        out, cmd_out = self._status_out, self._cmd_out
        solved = False
        res = None
        if self._references(inputs, t, anchors, switch) and q_finite:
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
            if self.velocity_feedforward:
                np.minimum(np.maximum(v[6:], self._v_min), self.icub.v_limit, out=cmd_out[32:])
            else:
                cmd_out[32:] = 0.0
        else:
            fallbacks += 1
            q_next = np.array(q_own)
            cmd_out[:32] = state.command[:32]
            cmd_out[32:] = 0.0
        out[2 * L + 1] = fallbacks
        out[2 * L + 2] = solver_fallbacks
        out[2 * L] = (time.perf_counter() - t0) * 1e3  # tick [ms]
        nxt = self._next  # the tick's own state object: its fields set here
        nxt.q, nxt.command, nxt.status = q_next, cmd_out, out
        nxt.anchors, nxt.switch = anchors, switch
        return nxt, res

    # ------------------------------------------------------------ references
    def _blend(self, t: float, switch: np.ndarray) -> tuple[AbstractSet[str], tuple]:
        """(tasks blending in, (a, da/dt [1/s], T b, d(T b)/dt)) at time t after
        the last switch: a task added by a switch tracks its input reference
        plus a (1 - s) share of its offset at the switch and T b times its
        velocity difference, s the minimum-jerk 0 -> 1 over T = stack_blend_s
        and b = tau (1 - tau)^2 (so the reference starts at the task's pose
        and velocity and reaches its input with both derivatives continuous)."""
        T = self.stack_blend_s
        tau = (t - switch[2]) / T if T > 0 else np.inf
        if not tau < 1.0:
            return _NO_TASKS, (0.0, 0.0, 0.0, 0.0)
        new = self.stack_tasks[int(switch[0])] - self.stack_tasks[int(switch[1])]
        tau = max(tau, 0.0)
        a = 1.0 - tau ** 3 * (10 - 15 * tau + 6 * tau ** 2)
        da = -30 * tau ** 2 * (1 - tau) ** 2 / T
        b = T * tau * (1 - tau) ** 2
        db = 1 - 4 * tau + 3 * tau ** 2
        return new, (a, da, b, db)

    def _frame_references(self, inputs: DifferentialIkInputs, anchors: np.ndarray
                          ) -> Optional[list[tuple[np.ndarray, np.ndarray, np.ndarray]]]:
        """(R, p, V) of every frame task from its anchor and feet_offset; None
        if the offsets are not finite."""
        offsets = inputs.feet_offset is not None
        off = inputs.feet_offset if offsets else np.zeros(12)
        rate = inputs.feet_offset_rate if inputs.feet_offset_rate is not None else np.zeros(12)
        if not (np.isfinite(off).all() and np.isfinite(rate).all()):
            return None
        out = []
        for i, t in enumerate(self.frames):
            a = anchors[self.a_frames][7 * i:7 * i + 7]
            R, p, V = quat_to_matrix(a[:4], normalize=True), a[4:].copy(), np.zeros(6)
            k = self._frame_side[i]
            if k >= 0 and offsets:
                d, dr = off[6 * k:6 * k + 6], rate[6 * k:6 * k + 6]
                R = quat_to_matrix(quat_exp(d[3:]), normalize=True) @ R
                p = p + d[:3]
                V = np.concatenate([dr[3:], dr[:3]])
            out.append((R, p, V))
        return out

    def _posture_references(self, inputs: DifferentialIkInputs, anchors: np.ndarray
                            ) -> tuple[np.ndarray, Optional[np.ndarray]]:
        q_des = inputs.q_desired if inputs.q_desired is not None else anchors[self.a_q]
        return np.asarray(q_des, float), inputs.q_desired_rate

    def _switch_record(self, inputs: DifferentialIkInputs, anchors: np.ndarray, q: np.ndarray,
                       v_last: np.ndarray) -> np.ndarray:
        """The offsets and velocity differences of every task at a switch
        (see the switch's layout), at configuration q with the last velocity
        v_last."""
        nf = len(self.frames)
        rec = np.zeros(12 * nf + 64)
        kin = self.kin
        kin.set_positions(q)
        frames = self._frame_references(inputs, anchors)
        if frames is not None:
            for i, (t, (R_in, p_in, V_in)) in enumerate(zip(self.frames, frames)):
                R0, p0 = kin.frame_pose(t.frame)
                V0 = kin.frame_jacobian(t.frame) @ v_last
                rec[12 * i:12 * i + 12] = np.concatenate(
                    [rotation_log(R0 @ R_in.T), p0 - p_in, V0 - V_in])
        q_in, qd_in = self._posture_references(inputs, anchors)
        q0 = kin.joint_positions()
        rec[12 * nf:12 * nf + 32] = np.where(np.isfinite(q_in), q0 - q_in, 0.0)
        qd = np.zeros(32) if qd_in is None else np.where(np.isfinite(qd_in), qd_in, 0.0)
        rec[12 * nf + 32:] = v_last[6:] - qd
        return rec

    def _references(self, inputs: DifferentialIkInputs, t: float, anchors: np.ndarray,
                    switch: np.ndarray) -> bool:
        """Set every task's reference; False if a used reference is not finite."""
        blending, (a, da, b_blend, db) = self._blend(t, switch)
        rec = switch[3:]
        nf = len(self.frames)
        # the same anchors and feet offsets as at the last setting: the same
        # references (the feet are set again only when these change or blend)
        key = anchors.tobytes()
        if inputs.feet_offset is not None:
            key += np.asarray(inputs.feet_offset).tobytes()
            if inputs.feet_offset_rate is not None:
                key += np.asarray(inputs.feet_offset_rate).tobytes()
        if blending or key != self._anchor_key:
            frames = self._frame_references(inputs, anchors)
            if frames is None:
                return False
            for i, (task, (R, p, V)) in enumerate(zip(self.frames, frames)):
                if task.name in blending:  # from its pose and velocity at the switch
                    e, dv = rec[12 * i:12 * i + 6], rec[12 * i + 6:12 * i + 12]
                    d = a * e + b_blend * dv
                    R = quat_to_matrix(quat_exp(d[:3]), normalize=True) @ R
                    p = p + d[3:]
                    V = V + da * e + db * dv
                task.set_reference(R, p, V)
            self._anchor_key = b"" if blending else key
        q_des, qd_des = self._posture_references(inputs, anchors)
        active = self.stack_tasks[int(switch[0])]
        rows = self._posture_rows[int(switch[0])]
        used = [q_des.take(rows)] if qd_des is None else [q_des.take(rows), qd_des.take(rows)]
        p = v = b = None
        if self._coms:
            p = (inputs.p_WCoM_ref if inputs.p_WCoM_ref is not None
                 else anchors[self.a_com][self._com_rows])
            v = inputs.v_WCoM_ref
            used += [p] if v is None else [p, v]
        if self._bases:
            b = inputs.base_ref if inputs.base_ref is not None else anchors[self.a_base]
            used.append(b)
        if not np.isfinite(np.concatenate(used)).all():  # one test of every value used
            return False
        shared = JointReference(q_des, qd_des)  # one for all: the HQP fills them in one pass
        for task in self._postures:
            if task.name not in active:
                continue
            if task.name in blending:
                e, dv = rec[12 * nf:12 * nf + 32], rec[12 * nf + 32:]
                qd = np.zeros(32) if qd_des is None else qd_des
                task.set_reference(q_des + a * e + b_blend * dv, qd + da * e + db * dv)
            else:
                task.set_shared_reference(shared)
        for task in self._coms:
            task.set_reference(p, v)
        for task in self._bases:
            task.set_reference(b)
        return True
