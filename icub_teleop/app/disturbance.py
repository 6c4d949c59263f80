"""BasePush: external forces on the robot base over time windows (for
push-recovery and fall tests), configured by the scenario's `pushes:` list."""

from dataclasses import dataclass, field

import numpy as np
from pydrake.common.value import Value
from pydrake.multibody.math import SpatialForce
from pydrake.multibody.plant import ExternallyAppliedSpatialForce
from pydrake.systems.framework import LeafSystem


@dataclass
class Push:
    """An external force on the robot base (root_link) [N], over a time window [s]."""

    start_s: float = 1.0
    duration_s: float = 0.1
    force_W: list[float] = field(default_factory=lambda: [0.0, 0.0, 0.0])  # N, world
    torque_W: list[float] = field(default_factory=lambda: [0.0, 0.0, 0.0])  # N m


class BasePush(LeafSystem):
    """Output `applied_spatial_force`: the active pushes on `body_index`,
    applied at the body origin, expressed in world."""

    def __init__(self, body_index, pushes: list[Push]):
        super().__init__()
        self.set_name("base_push")
        self._body = body_index
        self._pushes = list(pushes)
        self.DeclareAbstractOutputPort(
            "applied_spatial_force",
            lambda: Value[list[ExternallyAppliedSpatialForce]]([]),
            self._calc)

    def _calc(self, context, output):
        t = context.get_time()
        out = []
        for p in self._pushes:
            if p.start_s <= t < p.start_s + p.duration_s:
                f = ExternallyAppliedSpatialForce()
                f.body_index = self._body
                f.p_BoBq_B = np.zeros(3)
                f.F_Bq_W = SpatialForce(np.asarray(p.torque_W, float),
                                        np.asarray(p.force_W, float))
                out.append(f)
        output.set_value(out)
