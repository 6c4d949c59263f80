"""The joint map, human -> iCub (the paper's eq. 2-3).

`models/joint_map.yaml` (typed: `JointMapConfig`) says which MVN joint angle
components feed each iCub joint, with which sign. `JointMap.from_config`
compiles it into a (32, 66) matrix A, robot joints in robot.JOINT_NAMES
order and the 22 x 3 MVN angles flattened joint-major (x y z), so that

    q_R = clamp(q_start_R + A wrap(q_H - q_start_H), q_lower, q_upper)

(`map_joints`) with wrap() into (-pi, pi], q_start_H the human's start frame
(`targets.HumanStart`) and q_start_R the robot's start posture. Clamping is
counted per joint. A joint map that names an unknown joint or axis, a sign
other than +-1, or one source twice is a `JointMapError` naming the file.
"""

from dataclasses import dataclass, field
from pathlib import Path
from typing import Optional, Union

import numpy as np
from pydrake.common.yaml import yaml_load_typed

from ..errors import JointMapError
from ..motion.model import JOINT_INDEX as MVN_JOINT_INDEX
from ..motion.model import NUM_JOINTS as MVN_NUM_JOINTS
from ..paths import models_dir
from ..robot.icub import JOINT_NAMES
from .numeric import wrap_angle

__all__ = ["AXES", "NUM_HUMAN_Q", "JointMap", "JointMapConfig", "JointMapEntry", "JointSource",
           "joint_map_path", "load_joint_map", "map_joints"]

PathLike = Union[str, Path]

AXES = {"x": 0, "y": 1, "z": 2}
NUM_HUMAN_Q = 3 * MVN_NUM_JOINTS  # 66


@dataclass
class JointSource:
    """One MVN joint angle component feeding an iCub joint: joint (MVN name),
    axis ("x", "y" or "z"), sign (+1 or -1)."""

    joint: str = ""
    axis: str = "z"
    sign: float = 1.0


@dataclass
class JointMapEntry:
    """An iCub joint: the sum of its sources; stack = the controller's stack
    tracks it (torso, neck, arms), else it is retargeted for logs only (legs)."""

    sources: list[JointSource] = field(default_factory=list)
    stack: bool = True


@dataclass
class JointMapConfig:
    """models/joint_map.yaml, typed: iCub joint name -> entry."""

    joints: dict[str, JointMapEntry] = field(default_factory=dict)


@dataclass(frozen=True)
class JointMap:
    """A compiled joint map, robot joints in robot.JOINT_NAMES order.

    A: (32, 66) dq_R = A dq_H, dq_H the MVN angles flattened (joint-major).
    mapped: (32,) bool, the joint has sources. stack: (32,) bool, the
    controller tracks it.
    """

    A: np.ndarray
    mapped: np.ndarray
    stack: np.ndarray
    config: JointMapConfig
    source: str = ""

    @staticmethod
    def from_config(cfg: JointMapConfig, source: str = "joint map") -> "JointMap":
        A = np.zeros((len(JOINT_NAMES), NUM_HUMAN_Q))
        stack = np.zeros(len(JOINT_NAMES), dtype=bool)
        for name, entry in cfg.joints.items():
            if name not in JOINT_NAMES:
                raise JointMapError(f"{source}: unknown iCub joint {name!r}")
            i = JOINT_NAMES.index(name)
            stack[i] = bool(entry.stack)
            for s in entry.sources:
                if s.joint not in MVN_JOINT_INDEX:
                    raise JointMapError(f"{source}: {name}: unknown MVN joint {s.joint!r}")
                if s.axis not in AXES:
                    raise JointMapError(f"{source}: {name}: axis must be x, y or z, got {s.axis!r}")
                if s.sign not in (1.0, -1.0):
                    raise JointMapError(f"{source}: {name}: sign must be +1 or -1, got {s.sign}")
                k = 3 * MVN_JOINT_INDEX[s.joint] + AXES[s.axis]
                if A[i, k] != 0.0:
                    raise JointMapError(f"{source}: {name}: {s.joint}.{s.axis} listed twice")
                A[i, k] = s.sign
        mapped = np.any(A != 0.0, axis=1)
        for arr in (A, mapped, stack):
            arr.setflags(write=False)
        return JointMap(A=A, mapped=mapped, stack=stack & mapped, config=cfg, source=source)

    def sources_of(self, joint: str) -> list[tuple[str, str, float]]:
        """[(MVN joint, axis, sign)] feeding an iCub joint."""
        e = self.config.joints.get(joint)
        return [] if e is None else [(s.joint, s.axis, s.sign) for s in e.sources]


def joint_map_path() -> Path:
    """models/joint_map.yaml."""
    return models_dir() / "joint_map.yaml"


def load_joint_map(path: Optional[PathLike] = None) -> JointMap:
    """Read and compile models/joint_map.yaml (or `path`); JointMapError
    naming the file when it cannot be read or does not compile."""
    path = Path(path) if path else joint_map_path()
    try:
        cfg = yaml_load_typed(schema=JointMapConfig, filename=str(path))
    except Exception as e:  # yaml_load_typed raises several kinds
        raise JointMapError(f"{path}: {type(e).__name__}: {e}") from None
    return JointMap.from_config(cfg, source=str(path))


def map_joints(A: np.ndarray, q_start_R: np.ndarray, q_lower: np.ndarray,
               q_upper: np.ndarray, q_H: np.ndarray, q_start_H: np.ndarray
               ) -> tuple[np.ndarray, np.ndarray]:
    """Eq. (2)-(3), clamped: (q_R (32,) [rad], clamped (32,) int64, 1 where
    the joint was clamped). A: (32, 66) the compiled map (the rows of the
    joints not retargeted zero); q_start_R, q_lower, q_upper: (32,) [rad];
    q_H, q_start_H: (22, 3) MVN joint angles [rad]."""
    dq_H = wrap_angle(q_H - q_start_H).reshape(-1)
    q = q_start_R + A @ dq_H
    q_c = q.clip(q_lower, q_upper)
    return q_c, (q_c != q).astype(np.int64)
