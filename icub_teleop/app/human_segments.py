"""The operator's segment positions as a logged signal, for the skeleton
that replay.html draws beside the robot.

`human_segments` (SEGMENT_ROWS = 73 rows): the latched HumanFrame's 23
segment origins p_WS [m] (MVN order, x y z each, in the motion's world),
then the pelvis orientation quat_WPelvis (w, x, y, z); NaN when no frame
is latched (a live run before its first sample). `segment_row(frame)` makes
one row; the `HumanSegments` LeafSystem outputs it from MvnSource's
`human_frame`, logged at the skeleton's drawing period
(TeleopVisualizerConfig.period_s) by the diagram and sampled the same way by
the kinematic fast path.
"""

from typing import Optional

import numpy as np
from pydrake.common.value import Value
from pydrake.systems.framework import BasicVector, Context, LeafSystem

from ..motion.model import NUM_SEGMENTS, SEGMENT_INDEX, SEGMENT_NAMES, HumanFrame
from .run_log import SignalFields

__all__ = ["HumanSegments", "PELVIS_QUAT_ROWS", "SEGMENT_POSITION_ROWS", "SEGMENT_ROWS",
           "segment_fields", "segment_row", "split_segment_rows"]

SEGMENT_POSITION_ROWS = slice(0, 3 * NUM_SEGMENTS)  # p_WS, segment-major [m]
PELVIS_QUAT_ROWS = slice(3 * NUM_SEGMENTS, 3 * NUM_SEGMENTS + 4)  # quat_WPelvis (w, x, y, z)
SEGMENT_ROWS = 3 * NUM_SEGMENTS + 4
_PELVIS = SEGMENT_INDEX["Pelvis"]


def segment_row(frame: Optional[HumanFrame]) -> np.ndarray:
    """(SEGMENT_ROWS,) p_WS flattened then the pelvis quaternion; NaN
    without a frame."""
    out = np.full(SEGMENT_ROWS, np.nan)
    if frame is not None:
        out[SEGMENT_POSITION_ROWS] = np.asarray(frame.p_WS, dtype=float).reshape(-1)
        out[PELVIS_QUAT_ROWS] = np.asarray(frame.quat_WS, dtype=float)[_PELVIS]
    return out


def split_segment_rows(data: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The logged signal (SEGMENT_ROWS, K) -> (p_WS (K, 23, 3) [m],
    quat_WPelvis (K, 4))."""
    data = np.asarray(data, dtype=float)
    p = data[SEGMENT_POSITION_ROWS].T.reshape(-1, NUM_SEGMENTS, 3)
    return p, data[PELVIS_QUAT_ROWS].T.copy()


def segment_fields() -> SignalFields:
    """Row names and units of `human_segments`."""
    names = [f"{s}_{a}" for s in SEGMENT_NAMES for a in "xyz"]
    names += [f"Pelvis_q{a}" for a in "wxyz"]
    return SignalFields(names, ["m"] * (3 * NUM_SEGMENTS) + [""] * 4)


class HumanSegments(LeafSystem):
    """Input `human_frame` (abstract HumanFrame or None, MvnSource's port);
    output `segments` (SEGMENT_ROWS): segment_row of it, computed when read
    (the logger reads it at the skeleton's period only)."""

    def __init__(self) -> None:
        super().__init__()
        self.set_name("human_segments")
        self._frame = self.DeclareAbstractInputPort("human_frame", Value[object](None))
        self.DeclareVectorOutputPort("segments", SEGMENT_ROWS, self._calc)

    def _calc(self, context: Context, output: BasicVector) -> None:
        frame = self._frame.Eval(context) if self._frame.HasValue(context) else None
        output.SetFromVector(segment_row(frame if isinstance(frame, HumanFrame) else None))
