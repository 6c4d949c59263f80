"""iCub's kinematics at one configuration: what the tasks and the
controller read (poses, Jacobians, the CoM) and how a velocity moves q.

The controller's velocity vector v (38) is

    v = [w_WB (3), v_WB (3), qdot (32)]

w_WB the angular velocity of the floating base `root_link` in world [rad/s],
v_WB the translational velocity of its origin in world [m/s] (Drake's own
order for a quaternion floating joint), qdot the 32 joint speeds [rad/s] in
JOINT_NAMES order. The plant's q keeps Drake's layout (the base quaternion
w, x, y, z, its position [m], the joints [rad]); `v_columns` maps the 38
velocities to the plant's v.

The Jacobians come from the plant (CalcJacobianSpatialVelocity, the mass
matrix for the CoM) and are cached per configuration, so that tasks sharing
a frame share the call.
"""

import math

import numpy as np
from pydrake.multibody.plant import MultibodyPlant
from pydrake.multibody.tree import Frame, JacobianWrtVariable

from ..geometry.rotations import quat_exp, quat_multiply, quat_to_matrix
from ..robot.icub import IcubModel

__all__ = ["NUM_BASE_V", "RobotKinematics"]

NUM_BASE_V = 6  # the floating base's velocities: w_WB, v_WB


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
        self._q_bytes = self.q.tobytes()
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
        """The robot's frame `name` (a body or a URDF frame, e.g. "l_sole")."""
        return self.plant.GetFrameByName(name, self.icub.model_instance)

    def set_positions(self, q: np.ndarray) -> None:
        """Set the plant's full configuration q (nq) and drop the caches; a
        q bit for bit equal to the current one keeps them (they hold its
        values: e.g. the kinematic fast path's CoM and feet, then the
        controller's tick, at one configuration)."""
        q = np.array(q, dtype=float)
        q_bytes = q.tobytes()
        if q_bytes == self._q_bytes:
            return
        self.q = q
        self._q_bytes = q_bytes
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
        rounding; tests/test_tasks.py checks it) from one mass matrix."""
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
