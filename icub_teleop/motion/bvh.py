"""BVH reader: any BVH hierarchy into the MVN motion model via a skeleton map.

Parsing (`parse_bvh`): HIERARCHY with ROOT / JOINT / End Site, OFFSET,
CHANNELS (any subset and order of X/Y/Z position and rotation channels),
MOTION with `Frames:` and `Frame Time:`. A joint's local transform is
  p_parent = t + R p_local,  R = R_a1(v1) R_a2(v2) R_a3(v3)
with the rotation channels in the order the file lists them (intrinsic, deg);
t is the OFFSET, each position channel replacing its OFFSET component (the
convention of Blender and MotionBuilder; roots usually have a zero OFFSET).
`bvh_forward_kinematics` gives every joint's and End Site's global pose,
vectorised over frames, in file units and file axes.

Into the motion model (`read_bvh`), with a `BvhSkeletonMap` (YAML in
models/: bvh_xsens.yaml, bvh_cmu.yaml; auto-detected from the joint names):

1. Axes. From the rest pose (all channels zero) of the mapped skeleton:
   up = the file axis closest to Pelvis -> top of head, left = the file axis
   closest to (right -> left) of the shoulders and hips, forward = left x up.
   v_W = C v_B with C's rows (forward, left, up): right-handed, Z up, and the
   rest pose faces +x. Y-up (Xsens, CMU) and Z-up files are handled alike.
2. Units. The map's `length_unit_m`, else detected from the rest-pose height
   (top of head to lowest foot point): m, cm or mm, whichever gives a human
   height in [0.8, 2.5] m.
3. Segment frames. Each MVN segment S takes the global rotation of one BVH
   joint (map `joint`), re-expressed so it is the identity in the rest pose:
   R_Wj(t) = C R_Bj(t) C^T, and then R_WS(t) = R_Wj(t) A_S, where the
   rest-alignment A_S is the MVN frame of S in the rest pose:
     A_S = R_swing(S) T_S.
   T_S is S's frame in the pose the map declares the rest to be
   (`rest_pose`): "npose" -> identity; "tpose" -> MVN's T-pose (identity
   except the arms: upper arms R_x(-+90 deg), forearms and hands the MVN
   ISB frames of a palms-down T-pose, taken from the tpose / tpose-isb
   calibration frames of an MVN 2019 export, see _TPOSE_FRAMES). R_swing is
   the smallest rotation that takes S's bone axis in that pose (T_S u_S, u_S
   the map's `rest_axis`, e.g. -z for limbs) onto the bone's real rest
   direction (origin -> `tip` from the OFFSETs), e.g. CMU's legs, splayed by
   20 deg in its rest pose; no swing without a `rest_axis`. So every segment
   frame is x forward, y left, z up (along the bone) when the body stands
   in MVN's zero pose derived from the BVH rest pose, and the joint angles
   (joint_angles.joint_angles_from_orientations) are absolute anatomical
   angles, not angles relative to the calibration frame.
4. Segment origins: the mean of the map's `origin` joints (default `joint`),
   e.g. the Pelvis at the midpoint of the hip joints for CMU. Segments the
   skeleton lacks (`interpolate: [A, B]`, `fraction: f`) get
   p = (1-f) p_A + f p_B and the slerp of R_WA, R_WB at f.
5. World and calibration frame (`calibration_frame`, an index into the
   file's frames, default 0). Maps with `leading_tpose_frame` (both built-in
   ones: MVN Studio's BVH export writes the body model's T-pose as frame 0,
   the CMU conversions a T-pose too, before the motion) drop frame 0 from the
   motion once it is checked to be a T-pose (upper arms within 20 deg of
   horizontal), else keep it. The world is set by one frame, the
   calibration frame or, when that is the dropped T-pose, the first motion
   frame: the whole take is turned about z and shifted so that in it the
   pelvis x axis points along +x, the pelvis origin is above the world
   origin and the lowest foot/toe segment origin is at z = 0 (ground_z = 0).
   The CalibrationFrame is that frame (kind "first-frame", or "frame" for a
   later one, joint angles from its orientations) or the T-pose (kind
   "tpose", placed by the same rule on its own; joint_angles None, since it
   is a reference, not the operator's start posture: start_frame() is then
   the first motion sample and the retargeting starts with no jump).
   pelvis_height = pelvis origin above the lowest foot/toe segment origin
   of the calibration frame (MVN's definition; the T-pose gives the
   straight-leg height).
6. CoM: the synthetic operator's anthropometric mass fractions
   (synthetic.SEGMENT_MASS_FRACTIONS, de Leva 1996) at the synthetic
   operator's segment CoM locations (synthetic.segment_com_local), each
   scaled by this skeleton's segment length over the synthetic one.

BVH carries no foot contacts: foot_contacts is None.
"""

import dataclasses
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Optional, Union

import numpy as np
from pydrake.common.yaml import yaml_load_typed

from ..errors import MotionDataError
from ..geometry.rotations import (
    matrix_to_quat,
    min_rotation,
    quat_to_matrix,
    rot_axis,
    rot_z,
    slerp,
)
from ..paths import models_dir
from .joint_angles import joint_angles_from_orientations
from .model import (
    NUM_SEGMENTS,
    SEGMENT_INDEX,
    SEGMENT_NAMES,
    CalibrationFrame,
    HumanMotion,
    pelvis_height_above_ground,
)
from .synthetic import SEGMENT_MASS_FRACTIONS, Skeleton, segment_com_local

PathLike = Union[str, Path]

__all__ = [
    "BvhJoint", "BvhFile", "BvhSegmentMap", "BvhSkeletonMap", "BUILTIN_MAPS",
    "parse_bvh", "bvh_forward_kinematics", "load_skeleton_map",
    "detect_skeleton_map", "read_bvh", "END_SITE_SUFFIX",
]

# An End Site is named after its parent: "<parent>/End".
END_SITE_SUFFIX = "/End"
BUILTIN_MAPS: tuple[str, ...] = ("xsens", "cmu")
FOOT_SEGMENTS: tuple[str, ...] = ("RightFoot", "RightToe", "LeftFoot", "LeftToe")
_FOOT_IDX = np.array([SEGMENT_INDEX[s] for s in FOOT_SEGMENTS])
_CHANNELS = ("Xposition", "Yposition", "Zposition",
             "Xrotation", "Yrotation", "Zrotation")
_AXES = {"+x": (1.0, 0.0, 0.0), "-x": (-1.0, 0.0, 0.0), "+y": (0.0, 1.0, 0.0),
         "-y": (0.0, -1.0, 0.0), "+z": (0.0, 0.0, 1.0), "-z": (0.0, 0.0, -1.0)}
_REST_POSES = ("npose", "tpose")
# Rest-pose height range [m] that unit detection accepts.
_HUMAN_HEIGHT_M = (0.8, 2.5)
_UNIT_CANDIDATES = (("m", 1.0), ("cm", 0.01), ("mm", 0.001))
# In a leading T-pose frame each upper arm is within this of horizontal [deg].
_TPOSE_ARM_TOL_DEG = 20.0

# MVN segment frames (columns x, y, z in world, facing +x) in MVN's T-pose,
# palms down: C_S = R_tpose^T R_tpose-isb of the MVN 2019 export
# andresfr_test_mocap.mvnx (exact to 1e-6), the other segments identity.
_TPOSE_FRAMES: dict[str, np.ndarray] = {
    "RightUpperArm": np.array([[1.0, 0, 0], [0, 0, 1], [0, -1, 0]]),
    "RightForeArm": np.array([[0.0, -1, 0], [0, 0, 1], [-1, 0, 0]]),
    "RightHand": np.array([[0.0, -1, 0], [0, 0, 1], [-1, 0, 0]]),
    "LeftUpperArm": np.array([[1.0, 0, 0], [0, 0, -1], [0, 1, 0]]),
    "LeftForeArm": np.array([[0.0, 1, 0], [0, 0, -1], [-1, 0, 0]]),
    "LeftHand": np.array([[0.0, 1, 0], [0, 0, -1], [-1, 0, 0]]),
}

# For the CoM scaling: the point that ends each segment (the next MVN segment
# origin, or a synthetic-skeleton point for the end segments).
_DISTAL: dict[str, str] = {
    "Pelvis": "L5", "L5": "L3", "L3": "T12", "T12": "T8", "T8": "Neck",
    "Neck": "Head", "Head": "pTopOfHead",
    "RightShoulder": "RightUpperArm", "RightUpperArm": "RightForeArm",
    "RightForeArm": "RightHand", "RightHand": "pRightTopOfHand",
    "LeftShoulder": "LeftUpperArm", "LeftUpperArm": "LeftForeArm",
    "LeftForeArm": "LeftHand", "LeftHand": "pLeftTopOfHand",
    "RightUpperLeg": "RightLowerLeg", "RightLowerLeg": "RightFoot",
    "RightFoot": "RightToe", "RightToe": "pRightToe",
    "LeftUpperLeg": "LeftLowerLeg", "LeftLowerLeg": "LeftFoot",
    "LeftFoot": "LeftToe", "LeftToe": "pLeftToe",
}


# --------------------------------------------------------------------- maps

@dataclass
class BvhSegmentMap:
    """How one MVN segment is made from BVH joints (names as in the file).

    joint: the BVH joint whose global rotation is the segment's orientation.
    origin: BVH joints whose mean position is the segment origin ([] ->
      `joint`). tip: the BVH joint or End Site ("<joint>/End") ending the
      segment's bone in the rest pose ("" -> first joint down the first-child
      chain of `joint` away from the origin). rest_axis: the bone axis in the
      segment frame ("-z" for limbs, ...) to align with the rest-pose bone,
      "" for none. interpolate: [A, B] MVN segments between which a segment
      the skeleton lacks is placed, at `fraction` from A to B.
    """

    joint: str = ""
    origin: list[str] = field(default_factory=list)
    tip: str = ""
    rest_axis: str = ""
    interpolate: list[str] = field(default_factory=list)
    fraction: float = 0.5


@dataclass
class BvhSkeletonMap:
    """A BVH skeleton's map onto the 23 MVN segments (models/bvh_*.yaml).

    length_unit_m: metres per file length unit (0 -> detect m / cm / mm).
    rest_pose: "tpose" or "npose", the pose of the file's rest skeleton.
    leading_tpose_frame: the file's frame 0 is a T-pose reference, not motion.
    """

    name: str = ""
    description: str = ""
    length_unit_m: float = 0.0
    rest_pose: str = "tpose"
    leading_tpose_frame: bool = False
    segments: dict[str, BvhSegmentMap] = field(default_factory=dict)

    def bvh_joints(self) -> list[str]:
        """Every BVH name the map refers to (End Sites as their parent)."""
        names: list[str] = []
        for s in self.segments.values():
            for n in [s.joint, *s.origin, s.tip]:
                n = n[:-len(END_SITE_SUFFIX)] if n.endswith(END_SITE_SUFFIX) else n
                if n and n not in names:
                    names.append(n)
        return names


def _validate_map(m: BvhSkeletonMap, where: str) -> None:
    missing = [s for s in SEGMENT_NAMES if s not in m.segments]
    extra = [s for s in m.segments if s not in SEGMENT_INDEX]
    if missing or extra:
        raise MotionDataError(
            f"{where}: skeleton map must list the 23 MVN segments"
            f" (missing {missing}, unknown {extra})")
    if m.rest_pose not in _REST_POSES:
        raise MotionDataError(
            f"{where}: rest_pose {m.rest_pose!r} is not one of {list(_REST_POSES)}")
    if not (math.isfinite(m.length_unit_m) and m.length_unit_m >= 0.0):
        raise MotionDataError(f"{where}: length_unit_m must be >= 0, got {m.length_unit_m}")
    for name, s in m.segments.items():
        if bool(s.joint) == bool(s.interpolate):
            raise MotionDataError(
                f"{where}: segment {name} needs exactly one of joint or interpolate")
        if s.interpolate:
            bad = [x for x in s.interpolate if x not in SEGMENT_INDEX or x == name]
            if len(s.interpolate) != 2 or bad:
                raise MotionDataError(
                    f"{where}: segment {name}: interpolate must name two other MVN"
                    f" segments, got {s.interpolate}")
            if not 0.0 <= s.fraction <= 1.0:
                raise MotionDataError(f"{where}: segment {name}: fraction must be in [0, 1]")
        if s.rest_axis and s.rest_axis not in _AXES:
            raise MotionDataError(
                f"{where}: segment {name}: rest_axis {s.rest_axis!r} is not one of"
                f" {list(_AXES)} or empty")
    _interpolation_order(m, where)


def _interpolation_order(m: BvhSkeletonMap, where: str) -> list[str]:
    """Segments in an order where interpolation sources come first."""
    done = [s for s in SEGMENT_NAMES if m.segments[s].joint]
    todo = [s for s in SEGMENT_NAMES if not m.segments[s].joint]
    while todo:
        ready = [s for s in todo if all(x in done for x in m.segments[s].interpolate)]
        if not ready:
            raise MotionDataError(f"{where}: segments {todo} interpolate in a cycle")
        done += ready
        todo = [s for s in todo if s not in ready]
    return done


def load_skeleton_map(spec: Union[str, Path, BvhSkeletonMap]) -> BvhSkeletonMap:
    """A skeleton map: a BvhSkeletonMap, a built-in name ("xsens", "cmu") or a
    YAML path. Raises MotionDataError for a bad map."""
    if isinstance(spec, BvhSkeletonMap):
        _validate_map(spec, f"skeleton map {spec.name or '(unnamed)'}")
        return spec
    s = str(spec)
    path = models_dir() / f"bvh_{s}.yaml" if s in BUILTIN_MAPS else Path(s)
    if not path.is_file():
        raise MotionDataError(
            f"{s}: no such skeleton map (built-in: {', '.join(BUILTIN_MAPS)}, or a YAML path)")
    try:
        m = yaml_load_typed(schema=BvhSkeletonMap, filename=str(path))
    except Exception as e:  # yaml_load_typed raises several kinds
        raise MotionDataError(f"{path}: bad skeleton map: {e}") from None
    if not m.name:
        m = dataclasses.replace(m, name=path.stem)
    _validate_map(m, str(path))
    return m


# ------------------------------------------------------------------ parsing

@dataclass(frozen=True)
class BvhJoint:
    """One node of the hierarchy: a joint or an End Site ("<parent>/End").

    parent: index in BvhFile.joints, -1 for the root. offset (3,) [file units].
    channels: channel names in file order; channel_start: the first one's
    column in BvhFile.values.
    """

    name: str
    parent: int
    offset: np.ndarray
    channels: tuple[str, ...] = ()
    channel_start: int = 0

    @property
    def is_end_site(self) -> bool:
        return self.name.endswith(END_SITE_SUFFIX)


@dataclass(frozen=True)
class BvhFile:
    """A parsed BVH file: joints (parents first), frame_time [s], values
    (N, num_channels) in file units and degrees."""

    path: str
    joints: tuple[BvhJoint, ...]
    frame_time: float
    values: np.ndarray
    frame_time_text: str = ""

    def rate_hz(self) -> float:
        """1 / frame_time [Hz], snapped to a whole number of Hz when that is
        within the rounding of the written Frame Time (0.016667 -> 60)."""
        r = 1.0 / self.frame_time
        txt = self.frame_time_text
        if "." in txt and txt.replace(".", "", 1).isdigit():
            half_ulp = 0.5 * 10.0 ** -len(txt.split(".")[1])
            r_int = round(r)
            if r_int > 0 and abs(1.0 / r_int - self.frame_time) <= half_ulp:
                return float(r_int)
        return r

    @property
    def num_frames(self) -> int:
        return int(self.values.shape[0])

    @property
    def num_channels(self) -> int:
        return int(self.values.shape[1])

    def index(self, name: str) -> int:
        for i, j in enumerate(self.joints):
            if j.name == name:
                return i
        raise KeyError(name)

    def joint_names(self) -> list[str]:
        return [j.name for j in self.joints if not j.is_end_site]

    def children(self, i: int) -> list[int]:
        return [k for k, j in enumerate(self.joints) if j.parent == i]


class _Tokens:
    """Whitespace tokens with line numbers."""

    def __init__(self, path: str, lines: list[str]):
        self.path = path
        self.items: list[tuple[str, int]] = [
            (tok, n + 1) for n, line in enumerate(lines) for tok in line.split()]
        self.i = 0

    def peek(self) -> Optional[str]:
        return self.items[self.i][0] if self.i < len(self.items) else None

    def line(self) -> int:
        if self.i < len(self.items):
            return self.items[self.i][1]
        return self.items[-1][1] if self.items else 0

    def next(self, what: str) -> str:
        if self.i >= len(self.items):
            raise MotionDataError(f"{self.path}: unexpected end of file, expected {what}")
        tok = self.items[self.i][0]
        self.i += 1
        return tok

    def expect(self, word: str) -> None:
        line = self.line()
        tok = self.next(repr(word))
        if tok != word:
            raise MotionDataError(f"{self.path}: line {line}: expected {word!r}, found {tok!r}")

    def number(self, what: str) -> float:
        line = self.line()
        tok = self.next(what)
        try:
            return float(tok)
        except ValueError:
            raise MotionDataError(
                f"{self.path}: line {line}: {what}: {tok!r} is not a number") from None


def _parse_hierarchy(tk: _Tokens) -> list[BvhJoint]:
    joints: list[BvhJoint] = []
    n_channels = 0
    names: set[str] = set()

    def node(parent: int, name: str, end_site: bool) -> None:
        nonlocal n_channels
        tk.expect("{")
        tk.expect("OFFSET")
        off = np.array([tk.number(f"OFFSET of {name}") for _ in range(3)])
        channels: tuple[str, ...] = ()
        start = n_channels
        if not end_site and tk.peek() == "CHANNELS":
            tk.next("CHANNELS")
            line = tk.line()
            count_tok = tk.next(f"channel count of {name}")
            if not count_tok.isdigit():
                raise MotionDataError(
                    f"{tk.path}: line {line}: CHANNELS of {name}: {count_tok!r}"
                    " is not a channel count")
            chans = []
            for _ in range(int(count_tok)):
                c = tk.peek()
                if c not in _CHANNELS:
                    raise MotionDataError(
                        f"{tk.path}: line {tk.line()}: CHANNELS of {name} declares"
                        f" {count_tok} channels but lists {len(chans)}"
                        f" ({c!r} is not a channel name)")
                chans.append(tk.next("channel"))
            if len(set(chans)) != len(chans):
                raise MotionDataError(
                    f"{tk.path}: line {line}: CHANNELS of {name} repeats a channel: {chans}")
            if tk.peek() in _CHANNELS:
                raise MotionDataError(
                    f"{tk.path}: line {line}: CHANNELS of {name} declares {count_tok}"
                    f" channels but lists more ({tk.peek()!r} follows)")
            channels = tuple(chans)
            n_channels += len(channels)
        idx = len(joints)
        joints.append(BvhJoint(name=name, parent=parent, offset=off,
                               channels=channels, channel_start=start))
        while True:
            line = tk.line()
            tok = tk.next("'}', JOINT or End Site")
            if tok == "}":
                return
            if end_site:
                raise MotionDataError(f"{tk.path}: line {line}: End Site of a joint"
                                      f" has {tok!r}, expected '}}'")
            if tok == "JOINT":
                child = tk.next("joint name")
                if child in names:
                    raise MotionDataError(f"{tk.path}: line {line}: joint name {child!r}"
                                          " appears twice")
                names.add(child)
                node(idx, child, False)
            elif tok == "End":
                tk.expect("Site")
                node(idx, name + END_SITE_SUFFIX, True)
            else:
                raise MotionDataError(
                    f"{tk.path}: line {line}: unexpected {tok!r} in joint {name}")

    if tk.peek() != "HIERARCHY":
        _missing(tk.path, "HIERARCHY")
    tk.next("HIERARCHY")
    while tk.peek() == "ROOT":
        tk.next("ROOT")
        name = tk.next("root name")
        names.add(name)
        node(-1, name, False)
    if not joints:
        raise MotionDataError(f"{tk.path}: line {tk.line()}: HIERARCHY has no ROOT")
    return joints


def _missing(path: str, what: str) -> None:
    raise MotionDataError(f"{path}: no {what} section (not a BVH file?)")


def parse_bvh(path: PathLike) -> BvhFile:
    """Parse a BVH file (any channel order and subset). Raises MotionDataError
    naming the file and line for a missing HIERARCHY or MOTION section, bad
    CHANNELS, non-numeric values, a frame line with the wrong number of
    values, or fewer / more frame lines than `Frames:` declares."""
    path = Path(path)
    if not path.is_file():
        raise MotionDataError(f"{path}: no such BVH file")
    try:
        text = path.read_text(encoding="utf-8", errors="replace")
    except OSError as e:
        raise MotionDataError(f"{path}: cannot read: {e}") from None
    lines = text.splitlines()
    motion_at = next((n for n, line in enumerate(lines) if line.strip() == "MOTION"), None)
    if not any(line.strip() == "HIERARCHY" for line in lines[:motion_at]):
        _missing(str(path), "HIERARCHY")
    tk = _Tokens(str(path), lines[:motion_at] if motion_at is not None else lines)
    joints = _parse_hierarchy(tk)
    if tk.peek() is not None:
        raise MotionDataError(f"{path}: line {tk.line()}: unexpected {tk.peek()!r}"
                              " after the hierarchy")
    if motion_at is None:
        _missing(str(path), "MOTION")
    n_channels = sum(len(j.channels) for j in joints)

    def header(n: int, key: str) -> str:
        if n >= len(lines) or not lines[n].strip().startswith(key):
            got = lines[n].strip() if n < len(lines) else "end of file"
            raise MotionDataError(f"{path}: line {n + 1}: expected '{key} ...' after"
                                  f" MOTION, found {got!r}")
        return lines[n].strip()[len(key):].strip()

    frames_tok = header(motion_at + 1, "Frames:")
    time_tok = header(motion_at + 2, "Frame Time:")
    if not frames_tok.isdigit():
        raise MotionDataError(f"{path}: line {motion_at + 2}: Frames: {frames_tok!r}"
                              " is not a frame count")
    n_frames = int(frames_tok)
    try:
        frame_time = float(time_tok)
    except ValueError:
        raise MotionDataError(f"{path}: line {motion_at + 3}: Frame Time: {time_tok!r}"
                              " is not a number") from None
    if not (math.isfinite(frame_time) and frame_time > 0):
        raise MotionDataError(f"{path}: line {motion_at + 3}: Frame Time must be"
                              f" positive, got {frame_time}")
    if n_frames == 0:
        raise MotionDataError(f"{path}: Frames: 0, no motion")
    first = motion_at + 3
    rows = [(n, line) for n, line in enumerate(lines[first:], start=first + 1)
            if line.strip()]
    if len(rows) < n_frames:
        raise MotionDataError(
            f"{path}: truncated motion block: Frames: {n_frames} declared but only"
            f" {len(rows)} frame lines")
    if len(rows) > n_frames:
        raise MotionDataError(
            f"{path}: line {rows[n_frames][0]}: more frame lines than the"
            f" {n_frames} that Frames: declares")
    tokens: list[str] = []
    for k, (n, line) in enumerate(rows):
        parts = line.split()
        if len(parts) != n_channels:
            short = "truncated frame line" if len(parts) < n_channels else "frame line"
            raise MotionDataError(
                f"{path}: line {n}: {short}: frame {k} has {len(parts)} values, the"
                f" hierarchy declares {n_channels} channels")
        tokens += parts
    try:
        values = np.array(tokens, dtype=float).reshape(n_frames, n_channels)
    except ValueError:
        for k, (n, line) in enumerate(rows):
            for tok in line.split():
                try:
                    float(tok)
                except ValueError:
                    raise MotionDataError(f"{path}: line {n}: frame {k}: {tok!r} is not"
                                          " a number") from None
        raise
    bad = ~np.isfinite(values)
    if bad.any():
        k, c = np.argwhere(bad)[0]
        raise MotionDataError(f"{path}: line {rows[k][0]}: frame {k}: value {c + 1}"
                              " is not finite")
    return BvhFile(path=str(path), joints=tuple(joints), frame_time=frame_time,
                   values=values, frame_time_text=time_tok)


# --------------------------------------------------------------- kinematics

def bvh_forward_kinematics(bvh: BvhFile, values: Optional[np.ndarray] = None,
                           rest: bool = False) -> tuple[np.ndarray, np.ndarray]:
    """Global positions (N, J, 3) [file units] and rotations (N, J, 3, 3) of
    every joint and End Site, in file axes. values: (N, num_channels), default
    the file's; rest=True gives the rest pose (all channels zero, the root at
    its OFFSET) as N = 1."""
    if rest:
        vals = None
        n = 1
    else:
        vals = bvh.values if values is None else np.asarray(values, dtype=float)
        n = vals.shape[0]
    J = len(bvh.joints)
    p = np.zeros((n, J, 3))
    R = np.zeros((n, J, 3, 3))
    for i, jt in enumerate(bvh.joints):
        t = np.broadcast_to(jt.offset, (n, 3)).copy()
        R_loc = np.broadcast_to(np.eye(3), (n, 3, 3)).copy()
        if vals is not None and jt.channels:
            rot = None
            for c, name in enumerate(jt.channels):
                v = vals[:, jt.channel_start + c]
                if name.endswith("position"):
                    t[:, "XYZ".index(name[0])] = v
                else:
                    Ra = rot_axis("XYZ".index(name[0]), np.radians(v))
                    rot = Ra if rot is None else rot @ Ra
            if rot is not None:
                R_loc = rot
        if jt.parent < 0:
            p[:, i] = t
            R[:, i] = R_loc
        else:
            Rp = R[:, jt.parent]
            p[:, i] = p[:, jt.parent] + np.einsum("nij,nj->ni", Rp, t)
            R[:, i] = Rp @ R_loc
    return p, R


# ----------------------------------------------------------- map detection

def detect_skeleton_map(bvh: BvhFile) -> BvhSkeletonMap:
    """The built-in map whose joint names the file has all of; else a
    MotionDataError naming the file and, per built-in map, the missing joints."""
    have = set(bvh.joint_names())
    report = []
    for name in BUILTIN_MAPS:
        m = load_skeleton_map(name)
        missing = [j for j in m.bvh_joints() if j not in have]
        if not missing:
            return m
        report.append(f"not {name} (missing {', '.join(missing)})")
    raise MotionDataError(
        f"{bvh.path}: unknown BVH skeleton, no skeleton map given and the joint"
        f" names match no built-in map: {'; '.join(report)}. Give a skeleton map"
        f" (read_bvh(path, skeleton_map=YAML), like models/bvh_xsens.yaml)")


def _check_map_joints(bvh: BvhFile, m: BvhSkeletonMap) -> None:
    have = set(bvh.joint_names())
    missing = [j for j in m.bvh_joints() if j not in have]
    if missing:
        raise MotionDataError(
            f"{bvh.path}: the skeleton map {m.name!r} needs BVH joints the file lacks:"
            f" {', '.join(missing)}")
    for s in m.segments.values():
        if s.tip.endswith(END_SITE_SUFFIX) and s.tip not in [j.name for j in bvh.joints]:
            raise MotionDataError(f"{bvh.path}: the skeleton map {m.name!r} needs an"
                                  f" End Site under {s.tip[:-len(END_SITE_SUFFIX)]}")


# ------------------------------------------------------------ segment poses

@dataclass
class _Layout:
    """How to compute the 23 segments from BVH FK output."""

    rot_joint: dict[str, int]            # direct segments: BVH joint index
    origin_joints: dict[str, list[int]]  # direct segments: origin joint indices
    tip_joint: dict[str, int]            # direct segments: tip index
    order: list[str]                     # evaluation order (interpolation last)


def _first_chain_tip(bvh: BvhFile, j: int, origin_rest: np.ndarray,
                     p_rest: np.ndarray) -> int:
    """Down the first-child chain of j, the first node away from origin_rest."""
    k = j
    scale = max(float(np.ptp(p_rest, axis=0).max()), 1e-12)
    while True:
        ch = bvh.children(k)
        if not ch:
            raise MotionDataError(f"{bvh.path}: joint {bvh.joints[j].name} has no child"
                                  " or End Site away from it to define its bone")
        k = ch[0]
        if np.linalg.norm(p_rest[k] - origin_rest) > 1e-6 * scale:
            return k


def _layout(bvh: BvhFile, m: BvhSkeletonMap, p_rest: np.ndarray) -> _Layout:
    rot, org, tip = {}, {}, {}
    for seg in SEGMENT_NAMES:
        s = m.segments[seg]
        if not s.joint:
            continue
        rot[seg] = bvh.index(s.joint)
        org[seg] = [bvh.index(n) for n in (s.origin or [s.joint])]
        o = p_rest[org[seg]].mean(axis=0)
        if s.tip:
            tip[seg] = bvh.index(s.tip)
            if np.linalg.norm(p_rest[tip[seg]] - o) <= 0:
                raise MotionDataError(f"{bvh.path}: segment {seg}: tip {s.tip} is at its"
                                      " origin in the rest pose")
        else:
            tip[seg] = _first_chain_tip(bvh, rot[seg], o, p_rest)
    return _Layout(rot, org, tip, _interpolation_order(m, m.name))


def _segment_poses(m: BvhSkeletonMap, lay: _Layout, p_W: np.ndarray, R_Wj: np.ndarray,
                   A: dict[str, np.ndarray]) -> tuple[np.ndarray, np.ndarray]:
    """(N, 23, 3) origins and (N, 23, 4) quaternions of the MVN segments."""
    n = p_W.shape[0]
    p = np.zeros((n, NUM_SEGMENTS, 3))
    q = np.zeros((n, NUM_SEGMENTS, 4))
    for seg in lay.order:
        i = SEGMENT_INDEX[seg]
        s = m.segments[seg]
        if s.joint:
            p[:, i] = p_W[:, lay.origin_joints[seg]].mean(axis=1)
            q[:, i] = matrix_to_quat(R_Wj[:, lay.rot_joint[seg]] @ A[seg])
        else:
            a, b = (SEGMENT_INDEX[x] for x in s.interpolate)
            p[:, i] = (1.0 - s.fraction) * p[:, a] + s.fraction * p[:, b]
            q[:, i] = slerp(q[:, a], q[:, b], s.fraction)
    q *= np.where(q[..., :1] < 0, -1.0, 1.0)
    return p, q


def _axis_conversion(bvh: BvhFile, m: BvhSkeletonMap, lay: _Layout,
                     p_rest: np.ndarray) -> np.ndarray:
    """C (3, 3), v_W = C v_B: rows forward, left, up of the rest skeleton."""
    def snap(v: np.ndarray, what: str) -> np.ndarray:
        if np.linalg.norm(v) <= 0:
            raise MotionDataError(f"{bvh.path}: cannot tell the {what} direction of the"
                                  " rest skeleton (zero length)")
        k = int(np.argmax(np.abs(v)))
        e = np.zeros(3)
        e[k] = math.copysign(1.0, v[k])
        return e

    up = snap(_rest_head_top(m, lay, p_rest) - _rest_origin(m, lay, p_rest, "Pelvis"), "up")
    left = np.zeros(3)
    for a, b in (("LeftUpperArm", "RightUpperArm"), ("LeftUpperLeg", "RightUpperLeg")):
        left += _rest_origin(m, lay, p_rest, a) - _rest_origin(m, lay, p_rest, b)
    left = snap(left, "left")
    if abs(float(left @ up)) > 0.5:
        raise MotionDataError(f"{bvh.path}: rest skeleton's left and up directions are"
                              " the same axis")
    fwd = np.cross(left, up)
    toes = np.zeros(3)
    for side in ("Right", "Left"):
        toes += (_rest_origin(m, lay, p_rest, f"{side}Toe")
                 - _rest_origin(m, lay, p_rest, f"{side}Foot"))
    if float(toes @ fwd) < 0:
        raise MotionDataError(f"{bvh.path}: the rest skeleton's toes point backward for its"
                              " left/right sides: a mirrored skeleton (Left and Right joints"
                              " swapped?)")
    return np.stack([fwd, left, up])


def _rest_head_top(m: BvhSkeletonMap, lay: _Layout, p_rest: np.ndarray) -> np.ndarray:
    """Top of the head in the rest pose: the Head segment's tip."""
    if m.segments["Head"].joint:
        return p_rest[lay.tip_joint["Head"]]
    return _rest_origin(m, lay, p_rest, "Head")


def _rest_origin(m: BvhSkeletonMap, lay: _Layout, p_rest: np.ndarray, seg: str) -> np.ndarray:
    s = m.segments[seg]
    if s.joint:
        return p_rest[lay.origin_joints[seg]].mean(axis=0)
    a, b = s.interpolate
    return ((1 - s.fraction) * _rest_origin(m, lay, p_rest, a)
            + s.fraction * _rest_origin(m, lay, p_rest, b))


def _rest_alignment(bvh: BvhFile, m: BvhSkeletonMap, lay: _Layout,
                    p_rest_W: np.ndarray) -> dict[str, np.ndarray]:
    """A_S, the MVN frame of each direct segment in the rest pose (world)."""
    A = {}
    for seg in lay.rot_joint:
        T = _TPOSE_FRAMES.get(seg, np.eye(3)) if m.rest_pose == "tpose" else np.eye(3)
        axis = m.segments[seg].rest_axis
        if axis:
            d = p_rest_W[lay.tip_joint[seg]] - p_rest_W[lay.origin_joints[seg]].mean(axis=0)
            d = d / np.linalg.norm(d)
            A[seg] = min_rotation(T @ np.array(_AXES[axis]), d) @ T
        else:
            A[seg] = T
    return A


def _world_transform(path: str, p: np.ndarray, q: np.ndarray,
                     frame: int) -> tuple[np.ndarray, np.ndarray]:
    """(R_h, shift) with p_new = R_h (p - shift) putting one frame's pelvis
    above the origin, its x axis along +x, its lowest foot/toe origin at z=0.
    p (23, 3) [m], q (23, 4)."""
    x_axis = quat_to_matrix(q[SEGMENT_INDEX["Pelvis"]])[:, 0]
    if math.hypot(x_axis[0], x_axis[1]) < 1e-6:
        raise MotionDataError(f"{path}: frame {frame}: the pelvis x axis is vertical,"
                              " no heading to calibrate on")
    shift = p[SEGMENT_INDEX["Pelvis"]].copy()
    shift[2] = float(np.min(p[_FOOT_IDX, 2]))
    return rot_z(-math.atan2(x_axis[1], x_axis[0])), shift


def _segment_com_local(m: BvhSkeletonMap, lay: _Layout, p_rest_seg: np.ndarray,
                       p_rest_W: np.ndarray) -> tuple[np.ndarray, dict[str, float]]:
    """(23, 3) segment CoM in the segment frames [m]: the synthetic operator's
    (height 1) scaled by this skeleton's segment length over the synthetic."""
    syn = Skeleton(height=1.0)
    syn_p, syn_q = syn.npose()
    base = segment_com_local(1.0)
    out = np.zeros((NUM_SEGMENTS, 3))
    ratio = {}
    for seg in SEGMENT_NAMES:
        i = SEGMENT_INDEX[seg]
        d = _DISTAL[seg]
        if d in SEGMENT_INDEX:
            L_syn = np.linalg.norm(syn_p[SEGMENT_INDEX[d]] - syn_p[i])
            L = np.linalg.norm(p_rest_seg[SEGMENT_INDEX[d]] - p_rest_seg[i])
        else:
            L_syn = np.linalg.norm(syn.points[d][1])
            if m.segments[seg].joint:
                L = np.linalg.norm(p_rest_W[lay.tip_joint[seg]] - p_rest_seg[i])
            else:
                L = L_syn  # an interpolated end segment: no length of its own
        ratio[seg] = float(L / L_syn)
        out[i] = base[i] * ratio[seg]
    return out, ratio


def _com(p_WS: np.ndarray, quat_WS: np.ndarray, com_local: np.ndarray) -> np.ndarray:
    R = quat_to_matrix(quat_WS)
    c = p_WS + np.einsum("...ij,...j->...i", R, com_local)
    return np.einsum("s,...si->...i", np.asarray(SEGMENT_MASS_FRACTIONS), c)


def _detect_unit(bvh: BvhFile, m: BvhSkeletonMap, height_units: float) -> tuple[float, str]:
    if m.length_unit_m > 0:
        return m.length_unit_m, f"{m.length_unit_m:g} m per unit (skeleton map)"
    for name, s in _UNIT_CANDIDATES:
        if _HUMAN_HEIGHT_M[0] <= height_units * s <= _HUMAN_HEIGHT_M[1]:
            return s, f"{name} (rest skeleton {height_units:.4g} units tall)"
    raise MotionDataError(
        f"{bvh.path}: cannot tell the length unit: the rest skeleton is"
        f" {height_units:.4g} units tall, a human height in m, cm or mm for none;"
        " give length_unit_m in the skeleton map")


def _upper_arms_horizontal(p: np.ndarray, deg: float) -> bool:
    """Both upper arms (shoulder -> elbow) within `deg` of horizontal."""
    ok = True
    for side in ("Right", "Left"):
        d = p[SEGMENT_INDEX[f"{side}ForeArm"]] - p[SEGMENT_INDEX[f"{side}UpperArm"]]
        elev = math.degrees(math.asin(abs(d[2]) / max(np.linalg.norm(d), 1e-12)))
        ok = ok and elev <= deg
    return ok


# ------------------------------------------------------------------- reader

def read_bvh(path: PathLike, *, skeleton_map: Union[None, str, Path, BvhSkeletonMap] = None,
             calibration_frame: int = 0) -> HumanMotion:
    """Read a BVH file into a HumanMotion (SI, Z up, MVN segments and joints).

    skeleton_map: None (auto-detect Xsens or CMU from the joint names), a
    built-in name ("xsens", "cmu"), a YAML path or a BvhSkeletonMap.
    calibration_frame: index into the file's frames of the CalibrationFrame,
    which also sets the world (heading, origin, ground); with a leading T-pose
    frame (both built-in maps) 0 is that T-pose and 1 the first motion sample.
    The module docstring says exactly what is done; metadata records it
    (p = R_z(-heading_yaw_removed_deg) (p_file_in_W - world_shift_m)).
    Raises MotionDataError naming the file.
    """
    bvh = parse_bvh(path)
    m = detect_skeleton_map(bvh) if skeleton_map is None else load_skeleton_map(skeleton_map)
    _check_map_joints(bvh, m)
    if not (isinstance(calibration_frame, (int, np.integer))
            and 0 <= calibration_frame < bvh.num_frames):
        raise MotionDataError(f"{bvh.path}: calibration_frame {calibration_frame!r} is"
                              f" not a frame index in [0, {bvh.num_frames - 1}]")
    k_cal = int(calibration_frame)

    # Rest pose: axes, units, alignment.
    p_rest_B, _ = bvh_forward_kinematics(bvh, rest=True)
    p_rest_B = p_rest_B[0]
    lay = _layout(bvh, m, p_rest_B)
    C = _axis_conversion(bvh, m, lay, p_rest_B)
    feet_j = [k for seg in FOOT_SEGMENTS if m.segments[seg].joint
              for k in lay.origin_joints[seg] + [lay.tip_joint[seg]]] or list(range(len(bvh.joints)))
    height_units = float(C[2] @ _rest_head_top(m, lay, p_rest_B)
                         - np.min(p_rest_B[feet_j] @ C[2]))
    scale, unit_note = _detect_unit(bvh, m, height_units)
    p_rest_W = scale * p_rest_B @ C.T
    A = _rest_alignment(bvh, m, lay, p_rest_W)

    # Motion: FK, world axes, segments.
    p_B, R_B = bvh_forward_kinematics(bvh)
    p_W = scale * p_B @ C.T
    R_Wj = C @ R_B @ C.T
    p_WS, q_WS = _segment_poses(m, lay, p_W, R_Wj, A)
    p_rest_seg, _ = _segment_poses(m, lay, p_rest_W[None], np.broadcast_to(
        np.eye(3), (1,) + R_Wj.shape[1:]), A)
    p_rest_seg = p_rest_seg[0]

    # A leading T-pose reference frame (MVN BVH exports).
    leading = False
    notes: dict = {}
    if m.leading_tpose_frame:
        if bvh.num_frames < 2:
            notes["leading_tpose_frame"] = "one frame only: kept as motion"
        elif _upper_arms_horizontal(p_WS[0], _TPOSE_ARM_TOL_DEG):
            leading = True
        else:
            notes["leading_tpose_frame"] = ("frame 0 is not a T-pose (upper arms not"
                                            " horizontal): kept as motion")
    first = 1 if leading else 0

    # The world: heading, origin and ground of one frame (see the docstring).
    cal_is_tpose = leading and k_cal == 0
    k_world = first if cal_is_tpose else k_cal
    R_h, shift = _world_transform(bvh.path, p_WS[k_world], q_WS[k_world], k_world)
    p_cal, q_cal = p_WS[k_cal], q_WS[k_cal]
    if cal_is_tpose:  # the T-pose reference stands by itself at the origin
        R_c, shift_c = _world_transform(bvh.path, p_cal, q_cal, 0)
        p_cal = (p_cal - shift_c) @ R_c.T
        q_cal = matrix_to_quat(R_c @ quat_to_matrix(q_cal))
    p_WS = (p_WS - shift) @ R_h.T
    q_WS = matrix_to_quat(R_h @ quat_to_matrix(q_WS))
    if not cal_is_tpose:
        p_cal, q_cal = p_WS[k_cal], q_WS[k_cal]
    yaw = math.atan2(R_h[0, 1], R_h[0, 0])  # the heading that was removed

    com_local, ratios = _segment_com_local(m, lay, p_rest_seg, p_rest_W)
    p_WCoM = _com(p_WS, q_WS, com_local)
    ja = joint_angles_from_orientations(q_WS)
    kind = "tpose" if cal_is_tpose else ("first-frame" if k_cal == first else "frame")
    calibration = CalibrationFrame(
        kind=kind, p_WS=p_cal, quat_WS=q_cal,
        pelvis_height=pelvis_height_above_ground(p_cal, float(np.min(p_cal[_FOOT_IDX, 2]))),
        joint_angles=None if cal_is_tpose else joint_angles_from_orientations(q_cal))
    n = bvh.num_frames - first
    rate = bvh.rate_hz()
    t = np.arange(n) / rate
    info = {
        "format": "bvh", "skeleton_map": m.name, "length_unit": unit_note,
        "length_unit_m": scale, "rest_height_m": height_units * scale,
        "axes_W_from_file": C.tolist(), "rest_pose": m.rest_pose,
        "heading_yaw_removed_deg": math.degrees(yaw),
        "world_frame": k_world, "world_shift_m": shift.tolist(),
        "frames_in_file": bvh.num_frames, "first_motion_frame": first,
        "calibration_frame": k_cal, "bvh_joints": len(bvh.joint_names()),
        "unmapped_bvh_joints": [j for j in bvh.joint_names() if j not in m.bvh_joints()],
        "com_length_ratio": ratios, "p_WCoM_calibration": _com(p_cal, q_cal, com_local).tolist(),
    }
    info.update(notes)
    return HumanMotion(
        t=t, joint_angles=ja[first:], p_WS=p_WS[first:], quat_WS=q_WS[first:],
        p_WCoM=p_WCoM[first:], source=str(bvh.path), rate_hz=rate,
        foot_contacts=None, calibration=calibration, ground_z=0.0, metadata=info)
