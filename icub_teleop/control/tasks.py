"""Velocity-level IK tasks for the floating-base iCub, and its joint limits.

Every task gives, at the current configuration q, its error e (dim,) and its
Jacobian J (dim, 38) such that the task asks for

    J v = gain * e + feedforward

with v the controller's velocity vector (38):

    v = [w_WB (3), v_WB (3), qdot (32)]

w_WB the angular velocity of the floating base `root_link` in world [rad/s],
v_WB the translational velocity of its origin in world [m/s] (Drake's own
order for a quaternion floating joint), qdot the 32 joint speeds [rad/s] in
JOINT_NAMES order. Orientation errors are the rotation vector
log(R_ref R^T) in the task's expression frame, so that de/dt = -w exactly
where e = 0 (the Jacobians are tested against finite differences there).

The Jacobians come from the plant (CalcJacobianSpatialVelocity,
CalcJacobianCenterOfMassTranslationalVelocity) through `RobotKinematics`,
which caches them per configuration so tasks sharing a frame share the call.
"""

import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Optional

import numpy as np
from pydrake.multibody.plant import MultibodyPlant
from pydrake.multibody.tree import Frame, JacobianWrtVariable

from ..geometry.rotations import (
    quat_exp,
    quat_multiply,
    quat_to_matrix,
    rotation_log,
    rpy_to_matrix,
)
from ..robot.icub import IcubModel, joint_groups

NUM_BASE_V = 6
FRAME_ROWS = ("rx", "ry", "rz", "x", "y", "z")  # spatial velocity rows: w then v
COM_ROWS = ("x", "y", "z")
BASE_ROWS = ("height", "roll", "pitch", "yaw")  # v_WB.z, then w_WB (world)


# ---------------------------------------------------------------- kinematics
class RobotKinematics:
    """iCub's kinematics at one configuration, for the tasks.

    Holds a context of `plant` (which may be the simulated plant itself or a
    kinematic copy with the same q/v layout). `set_positions(q)` takes the
    plant's full q; Jacobians and poses are computed once per configuration
    and cached. `v_columns` maps the 38 controller velocities to the plant's v.
    """

    def __init__(self, plant: MultibodyPlant, icub: IcubModel) -> None:
        self.plant = plant
        self.icub = icub
        self.context = plant.CreateDefaultContext()
        base = plant.GetBodyByName(icub.base_body_name, icub.model_instance)
        if not base.is_floating_base_body():
            raise ValueError(f"{icub.base_body_name} is not a floating body of the plant")
        self.base_frame: Frame = base.body_frame()
        self.world_frame: Frame = plant.world_frame()
        qs = base.floating_positions_start()
        vs = base.floating_velocities_start_in_v()
        self.quat_slice = slice(qs, qs + 4)
        self.pos_slice = slice(qs + 4, qs + 7)
        self.v_columns = np.concatenate([np.arange(vs, vs + NUM_BASE_V), icub.v_index])
        self._all_columns = (plant.num_velocities() == len(self.v_columns)
                             and np.array_equal(self.v_columns, np.arange(len(self.v_columns))))
        self.num_velocities = len(self.v_columns)  # 38
        self.joint_q_index = np.asarray(icub.q_index)
        self._instances = [icub.model_instance]
        self._mass = plant.CalcTotalMass(self.context, self._instances)
        # flat indices of M's rows v_WB (translational) and the 38 columns
        rows = self.v_columns[3:6]
        self._com_rows_of_M = (rows[:, None] * plant.num_velocities()
                               + self.v_columns[None, :])
        self._zero = np.zeros(3)
        self.q = plant.GetPositions(self.context).copy()
        self._q_joints = self.q.take(self.joint_q_index)
        self._q_joints.setflags(write=False)
        self._cache: dict = {}
        # the base's spatial velocity is v[0:6] itself: its Jacobian is
        # constant and its pose is q's quaternion and position (checked
        # against Drake here; else both come from the plant as any frame's)
        J_WB = np.zeros((NUM_BASE_V, self.num_velocities))
        J_WB[:, :NUM_BASE_V] = np.eye(NUM_BASE_V)
        J_WB.setflags(write=False)
        self._J_WB = J_WB
        self.base_from_q = self._check_base_from_q()

    def _check_base_from_q(self) -> bool:
        """True if, at a perturbed configuration, the base's pose from q and
        its constant Jacobian equal Drake's (to 1e-12)."""
        q0 = self.q.copy()
        q = q0.copy()
        quat = np.array([0.9, 0.1, -0.3, 0.2])
        q[self.quat_slice] = quat / np.linalg.norm(quat)
        q[self.pos_slice] += [0.1, -0.2, 0.05]
        self.plant.SetPositions(self.context, q)
        X = self.base_frame.CalcPoseInWorld(self.context)
        J = self._columns(self._plant_jacobian(self.base_frame))
        self.plant.SetPositions(self.context, q0)
        return bool(np.allclose(X.rotation().matrix(), quat_to_matrix(q[self.quat_slice], normalize=True),
                                rtol=0.0, atol=1e-12)
                    and np.allclose(X.translation(), q[self.pos_slice], rtol=0.0, atol=1e-12)
                    and np.allclose(J, self._J_WB, rtol=0.0, atol=1e-12))

    def frame(self, name: str) -> Frame:
        return self.plant.GetFrameByName(name, self.icub.model_instance)

    def set_positions(self, q: np.ndarray) -> None:
        """Set the plant's full configuration q (nq) and drop the caches."""
        self.q = np.array(q, dtype=float)
        self.plant.SetPositions(self.context, self.q)
        self._cache.clear()
        self._q_joints = self.q.take(self.joint_q_index)
        self._q_joints.setflags(write=False)

    def joint_positions(self) -> np.ndarray:
        """(32,) joint angles [rad] in JOINT_NAMES order (read-only, for this configuration)."""
        return self._q_joints

    def _plant_jacobian(self, frame: Frame) -> np.ndarray:
        """(6, plant nv) Drake's spatial velocity Jacobian of frame's origin in world."""
        return self.plant.CalcJacobianSpatialVelocity(
            self.context, JacobianWrtVariable.kV, frame, self._zero,
            self.world_frame, self.world_frame)

    def _columns(self, J: np.ndarray) -> np.ndarray:
        return J if self._all_columns else J.take(self.v_columns, axis=1)

    def frame_jacobian(self, frame: Frame) -> np.ndarray:
        """(6, 38) spatial velocity Jacobian of `frame`'s origin in world, rows w then v
        (read-only)."""
        if frame is self.base_frame and self.base_from_q:
            return self._J_WB
        key = ("J", frame)
        J = self._cache.get(key)
        if J is None:
            J = self._columns(self._plant_jacobian(frame))
            self._cache[key] = J
        return J

    def frame_jacobian_into(self, frame: Frame, out: np.ndarray) -> None:
        """frame_jacobian(frame) written into out (6, 38), without caching it."""
        J = self._cache.get(("J", frame))
        if J is not None or (frame is self.base_frame and self.base_from_q):
            out[...] = self.frame_jacobian(frame)
            return
        J = self._plant_jacobian(frame)
        if self._all_columns:
            out[...] = J
        else:
            J.take(self.v_columns, axis=1, out=out)

    def frame_pose(self, frame: Frame) -> tuple[np.ndarray, np.ndarray]:
        """(R_WF (3, 3), p_WF (3,)) of `frame` [m]."""
        key = ("X", frame)
        X = self._cache.get(key)
        if X is None:
            if frame is self.base_frame and self.base_from_q:
                X = (quat_to_matrix(self.q[self.quat_slice], normalize=True), self.q[self.pos_slice].copy())
            else:
                X_WF = frame.CalcPoseInWorld(self.context).GetAsMatrix34()
                X = (X_WF[:, :3], X_WF[:, 3])
            self._cache[key] = X
        return X

    def com_position(self) -> np.ndarray:
        """p_WCoM (3,) of iCub [m]."""
        p = self._cache.get("com")
        if p is None:
            p = self.plant.CalcCenterOfMassPositionInWorld(self.context, self._instances)
            self._cache["com"] = p
        return p

    def com_jacobian(self) -> np.ndarray:
        """(3, 38) Jacobian of v_WCoM.

        The rows of the mass matrix dual to the base's translational velocity
        v_WB are the total linear momentum m v_WCoM, so J_CoM = M[v_WB, :] / m:
        the same matrix as CalcJacobianCenterOfMassTranslationalVelocity (to
        rounding; tests/test_tasks.py checks it) in half the time."""
        J = self._cache.get("Jcom")
        if J is None:
            M = self.plant.CalcMassMatrix(self.context)
            J = M.take(self._com_rows_of_M) / self._mass
            self._cache["Jcom"] = J
        return J

    def com_jacobian_drake(self) -> np.ndarray:
        """(3, 38) CalcJacobianCenterOfMassTranslationalVelocity, for checks."""
        return self._columns(self.plant.CalcJacobianCenterOfMassTranslationalVelocity(
            self.context, self._instances, JacobianWrtVariable.kV,
            self.world_frame, self.world_frame))

    def integrate(self, q: np.ndarray, v: np.ndarray, dt: float) -> np.ndarray:
        """q (+) v dt: the base orientation by the exponential map of w_WB dt
        (world frame, left-multiplied), its position and the joints linearly."""
        q_next = np.array(q, dtype=float)
        quat = quat_multiply(quat_exp(v[0:3] * dt), q[self.quat_slice])
        q_next[self.quat_slice] = quat / math.sqrt(quat.dot(quat))  # / np.linalg.norm
        q_next[self.pos_slice] = q[self.pos_slice] + v[3:6] * dt
        q_next[self.joint_q_index] = q.take(self.joint_q_index) + v[NUM_BASE_V:] * dt
        return q_next


# ---------------------------------------------------------------- tasks
class Task:
    """A velocity-level task J v = gain * e + feedforward, weighted in its level.

    gain [1/s]; weight (unitless, multiplies the squared residual). Subclasses
    implement `evaluate(kin) -> (J, e)` and `hold_current(kin)` (reference :=
    the current value, feed-forward zero).
    """

    def __init__(self, name: str, dim: int, gain: float, weight: float) -> None:
        if not (np.isfinite(gain) and gain >= 0.0):
            raise ValueError(f"task {name}: gain must be >= 0, got {gain}")
        if not (np.isfinite(weight) and weight > 0.0):
            raise ValueError(f"task {name}: weight must be > 0, got {weight}")
        self.name = name
        self.dim = dim
        self.gain = float(gain)
        self.weight = float(weight)
        self.feedforward = np.zeros(dim)

    def evaluate(self, kin: RobotKinematics) -> tuple[np.ndarray, np.ndarray]:
        raise NotImplementedError

    def hold_current(self, kin: RobotKinematics) -> None:
        raise NotImplementedError

    def target(self, kin: RobotKinematics) -> tuple[np.ndarray, np.ndarray]:
        """(J, b) with b = gain * e + feedforward, the task's row block."""
        J, e = self.evaluate(kin)
        return J, self.gain * e + self.feedforward

    def constant_jacobian(self, kin: RobotKinematics) -> Optional[np.ndarray]:
        """J if it is the same at every configuration of kin (then a solver
        may keep it and ask only for `rhs`), else None."""
        return None

    def rhs(self, kin: RobotKinematics) -> np.ndarray:
        """b = gain * e + feedforward alone (for a constant Jacobian)."""
        return self.target(kin)[1]

    def fill(self, kin: RobotKinematics, J_out: np.ndarray, b_out: np.ndarray) -> None:
        """Write the task's (J, b) into the solver's rows J_out (dim, 38), b_out (dim,)."""
        J, b = self.target(kin)
        J_out[...] = J
        b_out[...] = b

    def __repr__(self) -> str:
        return (f"{type(self).__name__}({self.name!r}, dim={self.dim}, gain={self.gain}, "
                f"weight={self.weight})")


def _row_indices(rows: Optional[Sequence[str]], names: Sequence[str], what: str) -> np.ndarray:
    if not rows:
        return np.arange(len(names))
    bad = [r for r in rows if r not in names]
    if bad or len(set(rows)) != len(rows):
        raise ValueError(f"{what}: rows {list(rows)} must be distinct names among {list(names)}")
    return np.array([names.index(r) for r in rows])


class FramePoseTask(Task):
    """Pose of a frame F of the robot: rows of [log(R_WF_ref R_WF^T), p_WF_ref - p_WF]
    (rotation vector [rad], position [m]), both re-expressed in frame E
    (`expressed_in="world"` or `"local"` = F itself). `rows` picks a subset of
    ("rx", "ry", "rz", "x", "y", "z"). Feed-forward: the reference spatial
    velocity (w, v) in E [rad/s, m/s]. For the feet: hold each sole at its pose."""

    def __init__(self, name: str, kin: RobotKinematics, frame_name: str, *,
                 gain: float, weight: float = 1.0, rows: Optional[Sequence[str]] = None,
                 expressed_in: str = "world") -> None:
        if expressed_in not in ("world", "local"):
            raise ValueError(f"task {name}: expressed_in must be 'world' or 'local', "
                             f"got {expressed_in!r}")
        self.rows = _row_indices(rows, FRAME_ROWS, f"task {name}")
        super().__init__(name, len(self.rows), gain, weight)
        self.frame = kin.frame(frame_name)
        self.frame_name = frame_name
        self.local = expressed_in == "local"
        self._all_rows = np.array_equal(self.rows, np.arange(len(FRAME_ROWS)))
        self.R_WF_ref = np.eye(3)
        self.p_WF_ref = np.zeros(3)

    def set_reference(self, R_WF: np.ndarray, p_WF: np.ndarray,
                      V_ref: Optional[np.ndarray] = None) -> None:
        """Reference pose (R_WF (3, 3), p_WF [m]); V_ref (6,) optional (w, v) in E."""
        self.R_WF_ref = np.asarray(R_WF, dtype=float)
        self.p_WF_ref = np.asarray(p_WF, dtype=float)
        self.feedforward = np.zeros(self.dim) if V_ref is None else np.asarray(V_ref)[self.rows]

    def hold_current(self, kin: RobotKinematics) -> None:
        R, p = kin.frame_pose(self.frame)
        self.set_reference(R, p)

    def evaluate(self, kin: RobotKinematics) -> tuple[np.ndarray, np.ndarray]:
        R_WF, p_WF = kin.frame_pose(self.frame)
        J = kin.frame_jacobian(self.frame)
        e = np.concatenate([rotation_log(self.R_WF_ref @ R_WF.T), self.p_WF_ref - p_WF])
        if self.local:
            R_FW = R_WF.T
            e = np.concatenate([R_FW @ e[:3], R_FW @ e[3:]])
            J = np.vstack([R_FW @ J[:3], R_FW @ J[3:]])
        if self._all_rows:  # the kinematics' cached array: read, never written
            return J, e
        return J[self.rows], e[self.rows]

    def fill(self, kin: RobotKinematics, J_out: np.ndarray, b_out: np.ndarray) -> None:
        if self.local or not self._all_rows:
            super().fill(kin, J_out, b_out)
            return
        # target()'s arithmetic, written in place (the same bits)
        R_WF, p_WF = kin.frame_pose(self.frame)
        kin.frame_jacobian_into(self.frame, J_out)
        np.multiply(self.gain, rotation_log(self.R_WF_ref @ R_WF.T), out=b_out[:3])
        np.multiply(self.gain, self.p_WF_ref - p_WF, out=b_out[3:])
        b_out += self.feedforward


class ComTask(Task):
    """Centre of mass position in world: rows of p_WCoM_ref - p_WCoM [m]
    (`rows` "x", "y" or all three); feed-forward v_WCoM_ref [m/s]."""

    def __init__(self, name: str, kin: RobotKinematics, *, gain: float, weight: float = 1.0,
                 rows: Optional[Sequence[str]] = ("x", "y")) -> None:
        self.rows = _row_indices(rows, COM_ROWS, f"task {name}")
        super().__init__(name, len(self.rows), gain, weight)
        self.p_ref = np.zeros(self.dim)

    def set_reference(self, p_WCoM: np.ndarray, v_WCoM: Optional[np.ndarray] = None) -> None:
        """p_WCoM [m] and v_WCoM [m/s], each either (dim,) or (3,)."""
        self.p_ref = self._rows_of(p_WCoM)
        self.feedforward = np.zeros(self.dim) if v_WCoM is None else self._rows_of(v_WCoM)

    def _rows_of(self, x: np.ndarray) -> np.ndarray:
        x = np.asarray(x, dtype=float)
        if x.size == 3:  # a full xyz vector
            return x[self.rows]
        if x.size == self.dim:
            return x.copy()
        raise ValueError(f"task {self.name}: expected 3 or {self.dim} values, got {x.size}")

    def hold_current(self, kin: RobotKinematics) -> None:
        self.set_reference(kin.com_position())

    def evaluate(self, kin: RobotKinematics) -> tuple[np.ndarray, np.ndarray]:
        return kin.com_jacobian()[self.rows], self.p_ref - kin.com_position()[self.rows]

    def fill(self, kin: RobotKinematics, J_out: np.ndarray, b_out: np.ndarray) -> None:
        kin.com_jacobian().take(self.rows, axis=0, out=J_out)
        np.multiply(self.gain, self.p_ref - kin.com_position().take(self.rows), out=b_out)
        b_out += self.feedforward


class BaseTask(Task):
    """The paper's base_sub: height of root_link's origin [m] and its
    orientation from roll/pitch/yaw [rad] (R_WB_ref = RollPitchYaw(rpy)).
    Rows ("height", "roll", "pitch", "yaw") = v_WB.z and w_WB (world);
    errors z_ref - z and log(R_WB_ref R_WB^T). The angular rows are the
    world axes x, y, z: with all three the full orientation is regulated."""

    def __init__(self, name: str, kin: RobotKinematics, *, gain: float, weight: float = 1.0,
                 rows: Optional[Sequence[str]] = None) -> None:
        self.rows = _row_indices(rows, BASE_ROWS, f"task {name}")
        super().__init__(name, len(self.rows), gain, weight)
        self.frame = kin.base_frame
        self.height_ref = 0.0
        self.R_WB_ref = np.eye(3)
        self._frame_rows = np.array([5, 0, 1, 2])[self.rows]
        self._all_rows = len(self.rows) == len(BASE_ROWS) and bool(
            np.array_equal(self.rows, np.arange(len(BASE_ROWS))))

    def set_reference(self, base_ref: np.ndarray) -> None:
        """base_ref (4,): height [m], roll, pitch, yaw [rad]."""
        h, roll, pitch, yaw = np.asarray(base_ref, dtype=float).tolist()
        self.height_ref = h
        self.R_WB_ref = rpy_to_matrix((roll, pitch, yaw))

    def hold_current(self, kin: RobotKinematics) -> None:
        R, p = kin.frame_pose(self.frame)
        self.height_ref = float(p[2])
        self.R_WB_ref = R.copy()

    def _error(self, kin: RobotKinematics) -> np.ndarray:
        R_WB, p_WB = kin.frame_pose(self.frame)
        rx, ry, rz = rotation_log(self.R_WB_ref @ R_WB.T).tolist()
        e = np.array([self.height_ref - float(p_WB[2]), rx, ry, rz])
        return e if self._all_rows else e[self.rows]

    def evaluate(self, kin: RobotKinematics) -> tuple[np.ndarray, np.ndarray]:
        return kin.frame_jacobian(self.frame)[self._frame_rows], self._error(kin)

    def constant_jacobian(self, kin: RobotKinematics) -> Optional[np.ndarray]:
        """The base's rows of v itself when kin reads the base from q."""
        return kin.frame_jacobian(self.frame)[self._frame_rows] if kin.base_from_q else None

    def rhs(self, kin: RobotKinematics) -> np.ndarray:
        return self.gain * self._error(kin) + self.feedforward


class JointReference:
    """Joint references of posture tasks: q (32,) [rad] and qdot (32,)
    [rad/s] or None (zero rates), in JOINT_NAMES order; copied on
    construction. Several posture tasks given the same object
    (`PostureTask.set_shared_reference`) let a solver fill all their rows in
    one pass (HierarchicalQp does)."""

    __slots__ = ("q", "qdot")

    def __init__(self, q: np.ndarray, qdot: Optional[np.ndarray] = None) -> None:
        self.q = np.array(q, dtype=float)
        self.qdot = None if qdot is None else np.array(qdot, dtype=float)
        if self.q.shape != (32,) or (self.qdot is not None and self.qdot.shape != (32,)):
            raise ValueError(f"a joint reference needs 32 values, got {self.q.shape} and "
                             f"{None if self.qdot is None else self.qdot.shape}")


class PostureTask(Task):
    """Joint angles of a subset of the 32 joints: q_ref - q [rad]; feed-forward
    the reference rate qdot_ref [rad/s]. Constant Jacobian (selection). The
    reference is a JointReference over all 32 joints (the task reads its rows)."""

    def __init__(self, name: str, kin: RobotKinematics, joint_indices: Sequence[int], *,
                 gain: float, weight: float = 1.0) -> None:
        idx = np.asarray(joint_indices, dtype=int)
        if idx.size == 0 or len(set(idx.tolist())) != idx.size:
            raise ValueError(f"task {name}: joint indices must be non-empty and distinct")
        self.joint_indices = idx
        self.reference = JointReference(np.zeros(32))
        super().__init__(name, idx.size, gain, weight)
        self._J = np.zeros((idx.size, kin.num_velocities))
        self._J[np.arange(idx.size), NUM_BASE_V + idx] = 1.0
        self._J.setflags(write=False)

    @staticmethod
    def joints_of(icub: IcubModel, groups: Sequence[str] = (),
                  joints: Sequence[str] = ()) -> list[int]:
        """Indices (into the 32) of the joints of `groups` plus `joints`."""
        table = joint_groups()
        names: list[str] = []
        for g in groups:
            if g not in table:
                raise ValueError(f"unknown joint group {g!r}; groups: {sorted(table)}")
            names += table[g]
        for j in joints:
            if j not in icub.joint_names:
                raise ValueError(f"unknown joint {j!r}")
            names.append(j)
        return [icub.joint_names.index(n) for n in dict.fromkeys(names)]

    def set_reference(self, q_ref: np.ndarray, qdot_ref: Optional[np.ndarray] = None) -> None:
        """q_ref, qdot_ref: either (32,) (the task takes its rows) or (dim,)."""
        self.reference = JointReference(self._full(q_ref),
                                        None if qdot_ref is None else self._full(qdot_ref))

    def set_shared_reference(self, reference: JointReference) -> None:
        """Track `reference` (kept, not copied: set a new one to change it)."""
        self.reference = reference

    def _full(self, x: np.ndarray) -> np.ndarray:
        x = np.asarray(x, dtype=float)
        if x.size == 32:  # a full joint vector in JOINT_NAMES order
            return x.reshape(32)
        if x.size == self.dim:  # this task's rows; the other joints' values unused
            full = np.zeros(32)
            full[self.joint_indices] = x.reshape(self.dim)
            return full
        raise ValueError(f"task {self.name}: expected 32 or {self.dim} values, got {x.size}")

    @property
    def q_ref(self) -> np.ndarray:
        """(dim,) the reference angles of the task's joints [rad]."""
        return self.reference.q.take(self.joint_indices)

    @property
    def feedforward(self) -> np.ndarray:
        """(dim,) the reference rates of the task's joints [rad/s]."""
        qdot = self.reference.qdot
        return np.zeros(self.dim) if qdot is None else qdot.take(self.joint_indices)

    @feedforward.setter
    def feedforward(self, value: np.ndarray) -> None:
        """Assigned (32,) or (dim,) rates: a new reference with these (Task's
        constructor assigns zeros)."""
        self.reference = JointReference(self.reference.q, self._full(value))

    def hold_current(self, kin: RobotKinematics) -> None:
        self.set_reference(kin.joint_positions())

    def evaluate(self, kin: RobotKinematics) -> tuple[np.ndarray, np.ndarray]:
        return self._J, self.q_ref - kin.joint_positions().take(self.joint_indices)

    def constant_jacobian(self, kin: RobotKinematics) -> Optional[np.ndarray]:
        return self._J


# ---------------------------------------------------------------- limits
@dataclass
class JointLimits:
    """Joint position and speed limits as bounds on qdot over one tick dt:

        clip(gain (q_lower - q) / dt, -v_limit, v_limit) <= qdot
            <= clip(gain (q_upper - q) / dt, -v_limit, v_limit)

    so q + qdot dt stays in [q_lower, q_upper] (gain in (0, 1]) and
    |qdot| <= v_limit. From outside the range it moves back at most at
    v_limit. The base velocity is free."""

    q_lower: np.ndarray  # [rad]
    q_upper: np.ndarray  # [rad]
    v_limit: np.ndarray  # [rad/s]
    gain: float = 1.0

    def __post_init__(self) -> None:
        if not 0.0 < self.gain <= 1.0:
            raise ValueError(f"joint-limit gain must be in (0, 1], got {self.gain}")
        if np.any(self.q_lower >= self.q_upper) or np.any(self.v_limit <= 0):
            raise ValueError("joint limits need q_lower < q_upper and v_limit > 0")

    @staticmethod
    def from_model(icub: IcubModel, gain: float = 1.0) -> "JointLimits":
        return JointLimits(icub.q_lower.copy(), icub.q_upper.copy(), icub.v_limit.copy(), gain)

    def velocity_bounds(self, q: np.ndarray, dt: float) -> tuple[np.ndarray, np.ndarray]:
        """(lower, upper) (32,) bounds on qdot [rad/s] at joint angles q [rad]."""
        k = self.gain / dt
        # np.clip(x, -v, v) as minimum(maximum(x, -v), v), without its overhead
        v_max = self.v_limit
        v_min = -v_max
        lo = np.minimum(np.maximum(k * (self.q_lower - q), v_min), v_max)
        hi = np.minimum(np.maximum(k * (self.q_upper - q), v_min), v_max)
        return lo, hi


__all__ = [
    "BASE_ROWS", "COM_ROWS", "FRAME_ROWS", "BaseTask", "ComTask", "FramePoseTask",
    "JointLimits", "JointReference", "PostureTask", "RobotKinematics", "Task",
]
