"""Joint angles of a subset of the 32 joints (the retargeted head, torso,
arms; the swing leg in single support).

Rows: the task's joints (indices into JOINT_NAMES); error q_ref - q [rad];
J the selection of their columns of v (constant); feed-forward the
reference rates qdot_ref [rad/s]. The reference is a JointReference over
all 32 joints: posture tasks given the same one (`set_shared_reference`)
let a solver compute all their rows in one pass.
"""

from collections.abc import Sequence
from typing import Optional

import numpy as np

from ...errors import ControllerConfigError
from ...robot.icub import IcubModel, joint_groups
from ..kinematics import NUM_BASE_V, RobotKinematics
from .base import Task, TaskError

__all__ = ["JointReference", "PostureTask"]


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
            raise ControllerConfigError(
                f"task {name}: joint indices must be non-empty and distinct")
        self.joint_indices = idx
        self.reference = JointReference(np.zeros(32))
        super().__init__(name, idx.size, gain, weight)
        self._J = np.zeros((idx.size, kin.num_velocities))
        self._J[np.arange(idx.size), NUM_BASE_V + idx] = 1.0
        self._J.setflags(write=False)

    @staticmethod
    def joints_of(icub: IcubModel, groups: Sequence[str] = (),
                  joints: Sequence[str] = ()) -> list[int]:
        """Indices (into the 32) of the joints of `groups` plus `joints`;
        ControllerConfigError for an unknown group or joint."""
        table = joint_groups()
        names: list[str] = []
        for g in groups:
            if g not in table:
                raise ControllerConfigError(f"unknown joint group {g!r}; groups: {sorted(table)}")
            names += table[g]
        for j in joints:
            if j not in icub.joint_names:
                raise ControllerConfigError(f"unknown joint {j!r}")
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

    def evaluate(self, kin: RobotKinematics) -> TaskError:
        return TaskError(self._J, self.q_ref - kin.joint_positions().take(self.joint_indices))

    def constant_jacobian(self, kin: RobotKinematics) -> Optional[np.ndarray]:
        return self._J
