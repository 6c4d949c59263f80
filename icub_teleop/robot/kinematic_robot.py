"""KinematicRobot: the plant's stand-in when there is no physics.

In kinematic mode the controller integrates its own configuration (open
loop); this system turns it into the "plant state" the rest of the diagram
reads, [q, v], with v the commanded joint speeds and the base at rest.
"""

import numpy as np
from pydrake.multibody.plant import MultibodyPlant
from pydrake.systems.framework import BasicVector, LeafSystem

from .icub import IcubModel

__all__ = ["KinematicRobot", "kinematic_state"]


def kinematic_state(q: np.ndarray, v_joints: np.ndarray, v_index, num_velocities: int
                    ) -> np.ndarray:
    """(..., nq + nv) [q, v] of (..., nq) configurations: v zero but the
    joints' rows v[v_index] = v_joints (..., 32) [rad/s]."""
    q = np.asarray(q, dtype=float)
    nq = q.shape[-1]
    x = np.zeros(q.shape[:-1] + (nq + num_velocities,))
    x[..., :nq] = q
    x[..., nq + np.asarray(v_index)] = v_joints
    return x


class KinematicRobot(LeafSystem):
    """Input ports: configuration (nq) the controller's integrated q;
    desired_state (64) its command [q_cmd, v_cmd]. Output ports: state
    (nq + nv) = kinematic_state(q, v_cmd); position (nq) = q."""

    def __init__(self, plant: MultibodyPlant, icub: IcubModel):
        super().__init__()
        self.set_name("kinematic_robot")
        nq, nv = plant.num_positions(), plant.num_velocities()
        self._nq, self._nv = nq, nv
        self._v_index = icub.v_index
        self._q = self.DeclareVectorInputPort("configuration", nq)
        self._cmd = self.DeclareVectorInputPort("desired_state", 64)
        self.DeclareVectorOutputPort("state", nq + nv, self._calc)
        self.DeclareVectorOutputPort("position", nq, lambda c, o: o.SetFromVector(self._q.Eval(c)))

    def _calc(self, context, out: BasicVector):
        out.SetFromVector(kinematic_state(self._q.Eval(context), self._cmd.Eval(context)[32:],
                                          self._v_index, self._nv))
