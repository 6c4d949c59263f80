"""The robot's centre of mass in world (the ZMP corrector's reference).

Rows a subset of ("x", "y", "z") of p_WCoM; error p_WCoM_ref - p_WCoM [m];
J the rows of the CoM's translational velocity Jacobian
(RobotKinematics.com_jacobian); feed-forward v_WCoM_ref [m/s].
"""

from collections.abc import Sequence
from typing import Optional

import numpy as np

from ..kinematics import RobotKinematics
from .base import Task, TaskError, select_rows

__all__ = ["COM_ROWS", "ComTask"]

COM_ROWS = ("x", "y", "z")


class ComTask(Task):
    """Centre of mass position in world: rows of p_WCoM_ref - p_WCoM [m]
    (`rows` "x", "y" or all three); feed-forward v_WCoM_ref [m/s]."""

    def __init__(self, name: str, kin: RobotKinematics, *, gain: float, weight: float = 1.0,
                 rows: Optional[Sequence[str]] = ("x", "y")) -> None:
        self.rows = select_rows(rows, COM_ROWS, f"task {name}")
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

    def evaluate(self, kin: RobotKinematics) -> TaskError:
        return TaskError(kin.com_jacobian()[self.rows],
                         self.p_ref - kin.com_position()[self.rows])

    def fill(self, kin: RobotKinematics, J_out: np.ndarray, b_out: np.ndarray) -> None:
        kin.com_jacobian().take(self.rows, axis=0, out=J_out)
        np.multiply(self.gain, self.p_ref - kin.com_position().take(self.rows), out=b_out)
        b_out += self.feedforward
