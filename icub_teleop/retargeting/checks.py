"""What a human sample may not be: the checks the retargeter runs on every
sample before mapping it.

A bad sample is rejected, counted per reason (`REJECTION_REASONS`, the
mapper's `rejections` port) and the last good output is held.
`sample_problem` checks one sample alone: wrong shapes, non-finite values,
joint angles outside (-pi, pi], a quaternion far from unit, a segment or
the CoM farther than max_position_m from the world origin or metres from
the pelvis, coincident feet. `step_problem` checks it against the last good
one: a joint angle or a segment position that moved more than
`SampleChecks` allows per sample, scaled by the sample interval
(`sample_interval`: the time stamps' difference, or the mapper's clock when
those do not advance, at least one sample at `reference_rate_hz`). A live
start (no calibration) is taken only from a sample the next one agrees with
(`confirm_start`, enforced by the retargeter).
"""

import math
from dataclasses import dataclass
from typing import Optional

import numpy as np

from ..motion.model import JOINT_NAMES as MVN_JOINT_NAMES
from ..motion.model import NUM_JOINTS as MVN_NUM_JOINTS
from ..motion.model import NUM_SEGMENTS as MVN_NUM_SEGMENTS
from ..motion.model import SEGMENT_INDEX, HumanFrame
from ..motion.model import SEGMENT_NAMES as MVN_SEGMENT_NAMES
from .com import foot_points
from .numeric import row_norms, wrap_angle

__all__ = ["REJECTION_INDEX", "REJECTION_REASONS", "SampleChecks", "frame_problem",
           "sample_interval", "sample_problem", "step_problem"]

_PELVIS = SEGMENT_INDEX["Pelvis"]
# MVN Euler angles are within (-pi, pi] (|x| <= pi/2); beyond this a frame is corrupt.
_MAX_ABS_ANGLE = math.pi + 1e-6
_QUAT_NORM_TOL = 1e-2
_MIN_FOOT_SEPARATION_M = 0.01


@dataclass
class SampleChecks:
    """What a sample may not do (it is rejected and counted).

    max_joint_step_deg: change of any MVN joint angle component per sample
      at reference_rate_hz [deg], scaled by the sample interval (default
      30 deg per 1/240 s = 7200 deg/s, far beyond any human joint; the
      recordings in shared/data stay under 6 deg).
    max_position_step_m: the same for any segment position [m] (0.1 m per
      1/240 s = 24 m/s).
    reference_rate_hz: the rate these per-sample bounds are given at [Hz];
      an interval shorter than 1 / reference_rate_hz counts as one such
      sample (time-code rounding).
    max_quaternion_norm_error: | |q| - 1 | allowed on any segment.
    max_segment_distance_m: any segment origin or the CoM this far from the
      pelvis [m] is a corrupt sample (a raised hand is ~1.3 m from it).
    confirm_start: a start taken from the stream (no calibration) needs the
      next sample to pass the step checks against it.
    """

    max_joint_step_deg: float = 30.0
    max_position_step_m: float = 0.1
    reference_rate_hz: float = 240.0
    max_quaternion_norm_error: float = 0.01
    max_segment_distance_m: float = 2.0
    confirm_start: bool = True


# Why a sample is rejected: the mapper counts each (its `rejections` port).
REJECTION_REASONS = (
    "not_a_frame",        # not a HumanFrame / fields not numeric
    "bad_shape",          # arrays of the wrong shapes
    "non_finite",         # NaN or inf anywhere
    "angle_range",        # a joint angle outside (-pi, pi]
    "quaternion_norm",    # a segment quaternion far from unit
    "position_range",     # a segment or the CoM beyond max_position_m of the origin
    "segment_far",        # a segment or the CoM metres from the pelvis
    "feet_coincide",      # the two feet at one point
    "joint_jump",         # a joint angle moved more than possible since the last good sample
    "position_jump",      # a segment moved more than possible since the last good sample
    "start_unconfirmed",  # a live start candidate the next sample disagreed with
    "bad_start",          # cannot start from this sample (e.g. implausible pelvis height)
    "mapping_failed",     # the mapping raised or gave non-finite references
)
REJECTION_INDEX = {r: i for i, r in enumerate(REJECTION_REASONS)}


def sample_problem(frame, max_position_m: float = 1000.0,
                   checks: Optional[SampleChecks] = None) -> tuple[str, str]:
    """("", "") if the frame can be retargeted, else (reason, message), the
    reason one of REJECTION_REASONS. Without `checks` only the pelvis
    quaternion is checked for unit norm and no segment-distance check is made."""
    if not isinstance(frame, HumanFrame):
        return "not_a_frame", f"not a HumanFrame ({type(frame).__name__})"
    try:
        ja = np.asarray(frame.joint_angles, dtype=float)
        p = np.asarray(frame.p_WS, dtype=float)
        q = np.asarray(frame.quat_WS, dtype=float)
        c = np.asarray(frame.p_WCoM, dtype=float)
        t = float(frame.t)
    except (TypeError, ValueError, OverflowError):
        return "not_a_frame", "fields are not numeric arrays"
    if ja.shape != (MVN_NUM_JOINTS, 3) or p.shape != (MVN_NUM_SEGMENTS, 3) \
            or q.shape != (MVN_NUM_SEGMENTS, 4) or c.shape != (3,):
        return "bad_shape", "fields have wrong shapes"
    fc = frame.foot_contacts
    if fc is not None and np.shape(fc) != (4,):
        return "bad_shape", "foot_contacts has a wrong shape"
    # (the values are finite from here on: x.max() > m is np.any(x > m))
    if not (math.isfinite(t) and np.isfinite(ja).all() and np.isfinite(p).all()
            and np.isfinite(q).all() and np.isfinite(c).all()):
        return "non_finite", "non-finite value"
    if ja.max() > _MAX_ABS_ANGLE or ja.min() < -_MAX_ABS_ANGLE:
        return "angle_range", "joint angle outside (-pi, pi]"
    if checks is None:
        if abs(np.linalg.norm(q[_PELVIS]) - 1.0) > _QUAT_NORM_TOL:
            return "quaternion_norm", "pelvis quaternion is not unit"
    else:
        err = np.abs(row_norms(q) - 1.0)
        if err.max() > checks.max_quaternion_norm_error:
            k = int(np.argmax(err))
            return "quaternion_norm", (f"{MVN_SEGMENT_NAMES[k]} quaternion norm"
                                       f" {np.linalg.norm(q[k]):.3g} is not unit")
    if np.abs(p).max() > max_position_m or np.abs(c).max() > max_position_m:
        return "position_range", f"position farther than {max_position_m} m"
    if checks is not None:
        d = row_norms(np.concatenate((p, c[None])) - p[_PELVIS])  # the segments, then the CoM
        if d.max() > checks.max_segment_distance_m:
            k = int(np.argmax(d))
            name = MVN_SEGMENT_NAMES[k] if k < MVN_NUM_SEGMENTS else "CoM"
            return "segment_far", f"{name} is {d[k]:.2f} m from the pelvis"
    feet = foot_points(p)
    u = feet[1, :2] - feet[0, :2]
    if math.sqrt(u.dot(u)) < _MIN_FOOT_SEPARATION_M:  # np.linalg.norm's formula
        return "feet_coincide", "feet coincide"
    return "", ""


def frame_problem(frame, max_position_m: float = 1000.0) -> str:
    """'' if the frame can be retargeted, else why not (sample_problem's
    message, without the SampleChecks)."""
    return sample_problem(frame, max_position_m)[1]


def sample_interval(t: float, t_prev: float, now: Optional[float], now_prev: float,
                    checks: SampleChecks) -> float:
    """Interval [s] between a sample at t and the previous good one at t_prev
    (their time stamps; when these do not advance, e.g. a sender restarted
    its time code, the mapper's times now, now_prev), at least one sample
    at checks.reference_rate_hz."""
    dt = t - t_prev
    if not (math.isfinite(dt) and dt > 0.0):
        dt = (now - now_prev) if now is not None else math.nan
    if not (math.isfinite(dt) and dt > 0.0):
        dt = 0.0
    return max(dt, 1.0 / checks.reference_rate_hz)


def step_problem(ja: np.ndarray, p_WS: np.ndarray, ja_prev: np.ndarray,
                 p_prev: np.ndarray, dt: float, checks: SampleChecks) -> tuple[str, str]:
    """("", "") or (reason, message) when a sample moved more than possible
    in dt [s] since the previous good one: joint angles (22, 3) [rad]
    (wrapped differences), segment positions (23, 3) [m]."""
    n = dt * checks.reference_rate_hz  # in reference samples
    dq = np.abs(wrap_angle(np.asarray(ja, dtype=float) - ja_prev))
    lim = math.radians(checks.max_joint_step_deg) * n
    if dq.max() > lim:  # np.any(dq > lim), NaN included (nan > lim is False)
        j, a = np.unravel_index(int(np.argmax(dq)), dq.shape)
        return "joint_jump", (f"{MVN_JOINT_NAMES[j]}.{'xyz'[a]} moved"
                              f" {math.degrees(dq[j, a]):.1f} deg in {dt * 1e3:.1f} ms"
                              f" (at most {math.degrees(lim):.1f})")
    dp = row_norms(np.asarray(p_WS, dtype=float) - p_prev)
    lim = checks.max_position_step_m * n
    if dp.max() > lim:
        k = int(np.argmax(dp))
        return "position_jump", (f"{MVN_SEGMENT_NAMES[k]} moved {dp[k]:.3f} m in"
                                 f" {dt * 1e3:.1f} ms (at most {lim:.3f})")
    return "", ""

