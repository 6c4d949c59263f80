"""Hostile variants of a recorded or synthetic motion, for tests and
scenarios (`motion.variant` in a scenario YAML).

- "no_com_shift": the operator's CoM stays where it was in the first frame
  for the whole motion, whatever the body does. With `synthetic:one_foot`
  this is an operator who lifts a foot without first shifting the weight
  (physically impossible for the human, but a stream can say so, e.g. a
  bad CoM estimate): the robot is asked to stand on one foot with its CoM
  reference still between the feet.
- "compress=T0:T1:F": the part of the motion between T0 and T1 [s] is
  played F times faster (F > 1), the rest unchanged: a weight shift and
  lift done in a fraction of the time.
- "speed=K": the whole motion played K times faster (K > 0; K > 1 a faster
  operator, K < 1 a slower one): t' = t0 + (t - t0) / K, the poses the same
  (a time-warp: every velocity times K, every acceleration times K^2). The
  calibration frames keep their poses.
"""

from __future__ import annotations

import dataclasses

import numpy as np

from ..errors import MotionDataError
from .model import HumanMotion

__all__ = ["VARIANTS", "apply_variant", "compress_time", "speed_up", "without_com_shift"]

VARIANTS = ("no_com_shift", "compress=T0:T1:F", "speed=K")


def without_com_shift(motion: HumanMotion) -> HumanMotion:
    """The motion with its CoM held at the first frame's [m]."""
    c = np.repeat(motion.p_WCoM[:1], motion.num_samples, axis=0)
    meta = dict(motion.metadata, variant="no_com_shift")
    return dataclasses.replace(motion, p_WCoM=c, source=f"{motion.source}+no_com_shift",
                               metadata=meta)


def compress_time(motion: HumanMotion, t0: float, t1: float, factor: float) -> HumanMotion:
    """The samples in [t0, t1] [s] played `factor` times faster; later ones
    shifted earlier accordingly (time stamps only; the poses are the same)."""
    if not (factor >= 1.0 and t1 > t0):
        raise MotionDataError(f"compress: need t1 > t0 and factor >= 1, got "
                              f"{t0}:{t1}:{factor}")
    t = motion.t - motion.t[0]
    squeezed = np.where(t <= t0, t, np.where(t <= t1, t0 + (t - t0) / factor,
                                             t0 + (t1 - t0) / factor + (t - t1)))
    meta = dict(motion.metadata, variant=f"compress={t0}:{t1}:{factor}")
    return dataclasses.replace(motion, t=squeezed + motion.t[0],
                               source=f"{motion.source}+compress", metadata=meta)


def speed_up(motion: HumanMotion, factor: float) -> HumanMotion:
    """The whole motion played `factor` times faster [-] (time stamps
    t0 + (t - t0) / factor and the nominal rate times factor; the poses, the
    CoM and the contacts the same)."""
    if not (np.isfinite(factor) and factor > 0.0):
        raise MotionDataError(f"speed: need a factor > 0, got {factor}")
    t0 = motion.t[0]
    meta = dict(motion.metadata, variant=f"speed={factor:g}")
    return dataclasses.replace(motion, t=t0 + (motion.t - t0) / factor,
                               rate_hz=motion.rate_hz * factor,
                               source=f"{motion.source}+speed={factor:g}", metadata=meta)


def apply_variant(motion: HumanMotion, spec: str) -> HumanMotion:
    """Apply a comma-separated list of VARIANTS ("" = none)."""
    for part in (p.strip() for p in (spec or "").split(",")):
        if not part:
            continue
        if part == "no_com_shift":
            motion = without_com_shift(motion)
        elif part.startswith("compress="):
            try:
                t0, t1, f = (float(x) for x in part[len("compress="):].split(":"))
            except ValueError:
                raise MotionDataError(f"motion variant {part!r}: expected "
                                      "compress=T0:T1:F (seconds, seconds, factor)") from None
            motion = compress_time(motion, t0, t1, f)
        elif part.startswith("speed="):
            try:
                k = float(part[len("speed="):])
            except ValueError:
                raise MotionDataError(f"motion variant {part!r}: expected speed=K "
                                      "(a factor > 0)") from None
            motion = speed_up(motion, k)
        else:
            raise MotionDataError(f"unknown motion variant {part!r}; known: "
                                  f"{', '.join(VARIANTS)}")
    return motion
