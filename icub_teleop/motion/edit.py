"""Edits of a recording before it is replayed: a lead-in, a window.

Both return a new HumanMotion (time re-zeroed) and leave the input alone.
"""

import dataclasses

import numpy as np

from ..errors import MotionDataError
from .model import HumanMotion

__all__ = ["crop_motion", "shift_motion"]


def shift_motion(motion: HumanMotion, hold_s: float) -> HumanMotion:
    """The motion with its first sample repeated over [0, hold_s): the robot
    stands still before the operator starts moving."""
    if hold_s <= 0:
        return motion
    n_hold = max(1, int(round(hold_s * motion.rate_hz)))
    t_hold = np.arange(n_hold) * (hold_s / n_hold)

    def rep(a):
        return None if a is None else np.concatenate([np.repeat(a[:1], n_hold, axis=0), a])

    return dataclasses.replace(
        motion, t=np.concatenate([t_hold, motion.t - motion.t[0] + hold_s]),
        joint_angles=rep(motion.joint_angles), p_WS=rep(motion.p_WS),
        quat_WS=rep(motion.quat_WS), p_WCoM=rep(motion.p_WCoM),
        foot_contacts=rep(motion.foot_contacts))


def crop_motion(motion: HumanMotion, start_s: float, end_s: float) -> HumanMotion:
    """The samples with start_s <= t - t[0] <= end_s, time re-zeroed; no
    calibration (the window's first sample becomes the operator's start)."""
    rel = motion.t - motion.t[0]
    idx = np.nonzero((rel >= start_s) & (rel <= end_s))[0]
    if idx.size < 2:
        raise MotionDataError(f"{motion.source}: no samples between {start_s} s and {end_s} s "
                              f"(it lasts {motion.duration:.2f} s)")
    cut = motion.slice(int(idx[0]), int(idx[-1]) + 1)
    return dataclasses.replace(cut, t=cut.t - cut.t[0], calibration=None,
                               metadata={**motion.metadata, "window_s": [start_s, end_s]})
