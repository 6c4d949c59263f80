"""The contract every velocity-level task of the controller keeps.

A task of dimension `dim` (its rows) gives, at the configuration held by a
RobotKinematics, its error e (dim,) and its Jacobian J (dim, 38) with
respect to the controller's velocity v (control.kinematics), so that e
decays when

    J v = b,   b = gain * e + feedforward

gain [1/s]; feedforward the reference's rate of the task quantity, in the
units of e per second; weight (unitless) multiplies the squared residual
|J v - b|^2 inside the task's level of the stack. The error is reference
minus current (orientations: the rotation vector log(R_ref R^T) [rad],
positions [m], joint angles [rad]), so that de/dt = -J v where the
reference is fixed (exactly at e = 0 for the orientations; the Jacobians
are tested against finite differences there). `hold_current` sets the
reference to the current value with zero feed-forward.

A solver asks a task for its rows through `target` (J, b), `fill` (written
into the solver's own arrays), or, when `constant_jacobian` is not None,
J once and `rhs` (b alone) per tick; all three give the same numbers.
"""

import abc
from collections.abc import Sequence
from typing import NamedTuple, Optional

import numpy as np

from ...errors import ControllerConfigError
from ..kinematics import RobotKinematics

__all__ = ["Task", "TaskError", "TaskTarget", "select_rows"]


class TaskError(NamedTuple):
    """A task's Jacobian J (dim, 38) and error e (dim,) at one configuration."""

    J: np.ndarray
    e: np.ndarray


class TaskTarget(NamedTuple):
    """A task's row block: J (dim, 38) and b = gain * e + feedforward (dim,)."""

    J: np.ndarray
    b: np.ndarray


class Task(abc.ABC):
    """A velocity-level task J v = gain * e + feedforward, weighted in its
    level (see the module docstring for the contract and the units)."""

    def __init__(self, name: str, dim: int, gain: float, weight: float) -> None:
        if not (np.isfinite(gain) and gain >= 0.0):
            raise ControllerConfigError(f"task {name}: gain must be >= 0, got {gain}")
        if not (np.isfinite(weight) and weight > 0.0):
            raise ControllerConfigError(f"task {name}: weight must be > 0, got {weight}")
        self.name = name
        self.dim = dim
        self.gain = float(gain)
        self.weight = float(weight)
        self.feedforward = np.zeros(dim)

    @abc.abstractmethod
    def evaluate(self, kin: RobotKinematics) -> TaskError:
        """(J, e) at kin's configuration. J may be an array the kinematics
        caches: read it, never write it."""

    @abc.abstractmethod
    def hold_current(self, kin: RobotKinematics) -> None:
        """Reference := the task's current value at kin's configuration,
        feed-forward zero."""

    def target(self, kin: RobotKinematics) -> TaskTarget:
        """(J, b) with b = gain * e + feedforward, the task's row block."""
        J, e = self.evaluate(kin)
        return TaskTarget(J, self.gain * e + self.feedforward)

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


def select_rows(rows: Optional[Sequence[str]], names: Sequence[str], what: str) -> np.ndarray:
    """Indices into `names` of the rows named in `rows` (all of them when
    `rows` is empty or None). ControllerConfigError naming `what` for an
    unknown or repeated name."""
    if not rows:
        return np.arange(len(names))
    bad = [r for r in rows if r not in names]
    if bad or len(set(rows)) != len(rows):
        raise ControllerConfigError(
            f"{what}: rows {list(rows)} must be distinct names among {list(names)}")
    return np.array([names.index(r) for r in rows])
