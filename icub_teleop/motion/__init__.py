"""The operator's motion, from wherever it comes: the data model
(`HumanMotion`, `HumanFrame`, MVN segment and joint names, SI units, Z up),
the readers (MVNX, BVH, YARP dumps; `load_motion` picks one), the MVN joint
angle convention, the MVN network stream (codec in protocol.py, UDP receiver
and sender in udp.py), the built-in synthetic operator, fault injection and
hostile variants, edits (lead-in, window), and `MvnSource`, the Drake system
that replays a recording or receives a live stream.
"""

from .edit import crop_motion, shift_motion
from .load import load_motion
from .model import HumanFrame, HumanMotion
from .mvnx import read_mvnx, write_mvnx
from .source import MvnSource, MvnSourceConfig
from .synthetic import make_motion

__all__ = ["HumanFrame", "HumanMotion", "MvnSource", "MvnSourceConfig", "crop_motion",
           "load_motion", "make_motion", "read_mvnx", "shift_motion", "write_mvnx"]
