"""load_motion(spec): one entry point for every recorded or synthetic motion."""

from __future__ import annotations

from pathlib import Path

from ..errors import MotionDataError
from .bvh import read_bvh
from .model import HumanMotion
from .mvnx import read_mvnx
from .synthetic import make_motion
from .yarp_dump import read_yarp_dump

ACCEPTED_KINDS = (
    "a .mvnx file (MVN Analyze/Studio XML export, v3 or v4)",
    "a .bvh file (Xsens or CMU skeleton)",
    "a YARP dump folder (with jointAngles/, pos/, COM/ streams)",
    "synthetic:NAME (the built-in synthetic operator, e.g. synthetic:squat)",
)
SYNTHETIC_PREFIX = "synthetic:"


def _accepted() -> str:
    return "accepted inputs: " + "; ".join(ACCEPTED_KINDS)


def load_motion(spec: str, *, height: float = 1.75, rate_hz: float = 240.0) -> HumanMotion:
    """Load a motion from `spec`: a .mvnx or .bvh path, a YARP dump folder,
    or "synthetic:NAME". height [m] and rate_hz [Hz] apply to synthetic
    motions only. Raises MotionDataError for anything else."""
    spec = str(spec)
    if spec.startswith(SYNTHETIC_PREFIX):
        name = spec[len(SYNTHETIC_PREFIX):]
        if not name:
            raise MotionDataError(f"{spec!r}: no synthetic motion name; {_accepted()}")
        return make_motion(name, height=height, rate_hz=rate_hz)
    path = Path(spec).expanduser()
    suffix = path.suffix.lower()
    if path.is_dir():
        return read_yarp_dump(path)
    if not path.exists():
        raise MotionDataError(f"{spec}: no such file or folder; {_accepted()}")
    if suffix == ".mvnx":
        return read_mvnx(path)
    if suffix == ".bvh":
        return read_bvh(path)
    raise MotionDataError(f"{spec}: unknown kind of motion input; {_accepted()}")


__all__ = ["load_motion", "ACCEPTED_KINDS"]
