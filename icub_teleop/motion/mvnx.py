"""MVNX (Xsens MVN XML export) reader, v3 and v4, and a v4 writer.

The reader streams the XML (`xml.etree.ElementTree.iterparse`, elements
cleared as it goes), ignores namespaces, accepts both joint namings
(v4 `jRightT4Shoulder` = `jRightC7Shoulder`), maps the file's `<segments>` and
`<joints>` orders onto SEGMENT_NAMES / JOINT_NAMES by label and converts to SI.

What the real files showed (shared/data/mvnx, tests/test_mvnx.py):
- Joint angles: the `jointAngle` field means the same thing in v3 and v4
  (the convention of joint_angles.py, also the one of the YARP streamer).
- Segment orientations: v3 files (normal and calibration frames) use arm
  segment frames whose -z axis runs down the arm: the frames of joint_angles.py,
  all aligned with world when the arms hang down (N-pose). v4 files
  (MVN 2019) give the arm segments (upper arm, forearm, hand) frames aligned
  with world in T-pose instead (long axis along -y / +y) and declare the
  offset with their `tpose-isb` calibration frame:
  R_A = R_v4 · C_S, C_S = R_tpose,S^T R_tpose-isb,S (identity off the arms).
  The reader applies C_S to every v4 orientation (normal and calibration
  frames) when both `tpose` and `tpose-isb` frames are present, so that
  `joint_angles.joint_angles_from_orientations(quat_WS)` reproduces the
  `jointAngle` field for every file (v3: 3e-4 deg; v4: 2e-3 deg, the worst
  near the gimbal lock of a left elbow at 86 deg abduction).
- MVN calibration frames are the body model's reference layout, not a
  recording of the operator: even the v3 `npose` / v4 `identity` frames have
  the arms sideways (T-pose positions), their arm frames rotated by C_S. The
  reader gives an npose/identity calibration MVN's N-pose joint angles
  (zeros) but keeps the frame's segment poses as stored.
- `time` is an integer number of ms in MVN exports: at 240 Hz the steps
  alternate 4 and 5 ms (+-0.5 ms jitter); the reader keeps it as written.
"""

from __future__ import annotations

import xml.etree.ElementTree as ET
from pathlib import Path
from typing import Optional, Union
from xml.sax.saxutils import escape, quoteattr

import numpy as np

from ..errors import MotionDataError
from ..geometry.rotations import matrix_to_quat, quat_to_matrix
from .joint_angles import joint_angles_from_orientations
from .model import (
    FOOT_CONTACT_NAMES,
    JOINT_NAME_ALIASES,
    JOINT_NAMES,
    JOINT_SEGMENTS,
    NUM_JOINTS,
    NUM_SEGMENTS,
    SEGMENT_INDEX,
    SEGMENT_NAMES,
    CalibrationFrame,
    HumanMotion,
    normalize_quaternions,
    pelvis_height_above_ground,
)

PathLike = Union[str, Path]

CALIBRATION_KINDS_PREFERRED: tuple[str, ...] = ("npose", "tpose", "identity", "tpose-isb")
# Calibration kinds whose joint angles are zero by MVN's definition (N-pose).
ZERO_ANGLE_KINDS = frozenset({"npose", "identity"})
FOOT_SEGMENTS: tuple[str, ...] = ("RightFoot", "RightToe", "LeftFoot", "LeftToe")
_FOOT_IDX = np.array([SEGMENT_INDEX[s] for s in FOOT_SEGMENTS])
# Joint names the writer uses (MVNX v4 spelling).
_V4_NAME = {v: k for k, v in JOINT_NAME_ALIASES.items()}
_NORMAL_FIELDS = ("orientation", "position", "jointAngle", "centerOfMass", "footContacts")
_REQUIRED_NORMAL = ("orientation", "position", "jointAngle", "centerOfMass")


def ground_height(p_WS: np.ndarray) -> float:
    """The ground under one frame [m]: the lowest foot/toe segment origin z,
    minus nothing (MVN's own floor lies ~2 cm below the toe origins in the
    normal frames of the real exports; callers needing the sole subtract it)."""
    return float(np.min(p_WS[_FOOT_IDX, 2]))


class _Rows:
    """Rows of one frame field, appended into a buffer that doubles (the
    frame count is not known before the end of the file): a 10 min take
    held as one array instead of 144000 small ones. A None row (the field
    absent from a frame) is a NaN row, marked False in `present`."""

    def __init__(self, capacity: int = 1024) -> None:
        self._buf: Optional[np.ndarray] = None
        self._capacity = capacity
        self.n = 0
        self.present: list[bool] = []

    def append(self, row: Optional[np.ndarray]) -> None:
        self.present.append(row is not None)
        if row is None:
            if self._buf is not None:
                self._grow()
                self._buf[self.n] = np.nan
            self.n += 1
            return
        if self._buf is None:
            self._buf = np.full((max(self._capacity, self.n + 1), row.size), np.nan)
        self._grow()
        self._buf[self.n] = row
        self.n += 1

    def _grow(self) -> None:
        if self.n >= self._buf.shape[0]:
            self._buf.resize((2 * self._buf.shape[0], self._buf.shape[1]), refcheck=False)

    def any(self) -> bool:
        return any(self.present)

    def array(self) -> np.ndarray:
        """(n, row size): the rows, the buffer trimmed in place (and released)."""
        buf, self._buf = self._buf, None
        buf.resize((self.n, buf.shape[1]), refcheck=False)
        return buf


def _local(tag: str) -> str:
    return tag.rsplit("}", 1)[-1]


def _numbers(path: Path, what: str, text: Optional[str], count: int) -> np.ndarray:
    """Parse `count` space-separated numbers of one field."""
    parts = (text or "").split()
    if len(parts) != count:
        raise MotionDataError(
            f"{path}: {what} has {len(parts)} values, expected {count}")
    try:
        return np.array(parts, dtype=float)
    except ValueError:
        bad = next(p for p in parts if not _is_float(p))
        raise MotionDataError(f"{path}: {what} has a non-numeric value {bad!r}") from None


def _is_float(s: str) -> bool:
    try:
        float(s)
    except ValueError:
        return False
    return True


def _order(path: Path, what: str, file_labels: list[str], model_names: tuple[str, ...],
           aliases: dict[str, str]) -> np.ndarray:
    """Index into the file's order for each model name (fails on mismatch)."""
    names = [aliases.get(lab, lab) for lab in file_labels]
    missing = [n for n in model_names if n not in names]
    extra = [lab for lab, n in zip(file_labels, names) if n not in model_names]
    if missing or extra or len(names) != len(model_names) or len(set(names)) != len(names):
        raise MotionDataError(
            f"{path}: the file's {what} do not match the {len(model_names)} MVN {what}"
            f" (file has {len(file_labels)}; missing {missing}, unexpected {extra})")
    return np.array([names.index(n) for n in model_names])


def _rotate_segments(quat: np.ndarray, C: np.ndarray) -> np.ndarray:
    """quat_WS (.., 23, 4) -> the orientation of frames S·C_S (C: (23, 3, 3))."""
    return matrix_to_quat(quat_to_matrix(quat) @ C)


def read_mvnx(path: PathLike) -> HumanMotion:
    """Read an MVNX v3 or v4 file into a HumanMotion (SI, MVN orders).

    t [s] from the frames' `time` [ms], shifted to start at 0; rate [Hz] from
    the subject's frameRate; angles deg -> rad; quaternions normalised; foot
    contacts (N, 4) bool when the file has them. The calibration frame is the
    npose, else tpose, else identity frame (joint angles zero for npose /
    identity, computed from the orientations for a tpose; a `jointAngle`
    element in a calibration frame, as write_mvnx writes, wins). pelvis height
    = pelvis z minus the lowest foot/toe z of that frame; ground_z = the lowest
    foot/toe z of the first normal frame. Raises MotionDataError naming the file.
    """
    path = Path(path)
    if not path.is_file():
        raise MotionDataError(f"{path}: no such MVNX file")
    info: dict = {"format": "mvnx"}
    seg_labels: list[str] = []
    joint_labels: list[str] = []
    joint_connectors: list[tuple[str, str]] = []
    contact_labels: list[tuple[int, str]] = []
    calib: dict[str, dict[str, np.ndarray]] = {}
    calib_attrs: dict[str, dict[str, str]] = {}
    times: list[float] = []
    indices: list[int] = []
    fields: dict[str, _Rows] = {k: _Rows() for k in _NORMAL_FIELDS}
    frame_rate: Optional[float] = None
    ground_attr: Optional[str] = None
    skipped_types: dict[str, int] = {}
    n_seg = n_joint = None
    seg_order: Optional[np.ndarray] = None
    joint_order: Optional[np.ndarray] = None
    subject_seg_count: Optional[str] = None
    frames_el = None
    in_segments = False
    k = 0  # normal frame counter

    try:
        for event, el in ET.iterparse(path, events=("start", "end")):
            tag = _local(el.tag)
            if event == "start":
                if tag == "mvnx":
                    info["mvnx_version"] = el.get("version")
                elif tag == "subject":
                    fr = el.get("frameRate")
                    if fr is not None:
                        try:
                            frame_rate = float(fr)
                        except ValueError:
                            raise MotionDataError(
                                f"{path}: subject frameRate {fr!r} is not a number") from None
                    info["configuration"] = el.get("configuration")
                    info["subject_label"] = el.get("label")
                    ground_attr = el.get("groundZ")
                    subject_seg_count = el.get("segmentCount")
                elif tag == "segments":
                    in_segments = True
                elif tag == "frames":
                    frames_el = el
                continue
            # end events
            if tag == "frame":
                kind = el.get("type", "normal")
                children = {_local(c.tag): c.text for c in el}
                if n_seg is None:
                    n_seg = len(seg_labels) or NUM_SEGMENTS
                    n_joint = len(joint_labels) or NUM_JOINTS
                if kind == "normal":
                    _read_normal(path, el, children, k, n_seg, n_joint,
                                 len(contact_labels) or 4, times, indices, fields)
                    k += 1
                elif kind in calib or kind not in CALIBRATION_KINDS_PREFERRED + ("first-frame",):
                    skipped_types[kind] = skipped_types.get(kind, 0) + 1
                else:
                    calib[kind] = _read_calibration(path, kind, children, n_seg, n_joint)
                    calib_attrs[kind] = dict(el.attrib)
                if frames_el is not None:
                    frames_el.clear()
                else:
                    el.clear()
            elif tag == "segment" and in_segments:
                seg_labels.append(el.get("label", ""))
                el.clear()
            elif tag == "segments":
                in_segments = False
                seg_order = _order(path, "segments", seg_labels, SEGMENT_NAMES, {})
                if subject_seg_count is not None and subject_seg_count != str(len(seg_labels)):
                    raise MotionDataError(
                        f"{path}: subject segmentCount={subject_seg_count} but"
                        f" {len(seg_labels)} <segment> elements")
            elif tag == "joints":
                joint_order = _order(path, "joints", joint_labels, JOINT_NAMES,
                                     JOINT_NAME_ALIASES)
                _check_connectors(path, joint_labels, joint_connectors)
            elif tag == "joint":
                joint_labels.append(el.get("label", ""))
                c = {_local(ch.tag): (ch.text or "").strip() for ch in el}
                joint_connectors.append((c.get("connector1", ""), c.get("connector2", "")))
                el.clear()
            elif tag == "contactDefinition":
                idx = el.get("index", str(len(contact_labels)))
                if not idx.isdigit():
                    raise MotionDataError(f"{path}: contactDefinition index {idx!r} is not a number")
                contact_labels.append((int(idx), el.get("label", "")))
            elif tag == "mvn":
                info["mvn_version"] = el.get("version")
    except ET.ParseError as e:
        line, col = e.position
        what = str(e).split(": line")[0]
        raise MotionDataError(
            f"{path}: truncated or malformed XML at line {line}, column {col}"
            f" ({what}); {k} normal frames read before it") from None

    if k == 0:
        raise MotionDataError(f"{path}: no normal (motion) frames in the file")
    if seg_order is None:
        seg_order = np.arange(NUM_SEGMENTS)
        info["note_segments"] = "no <segments>: MVN segment order assumed"
    if joint_order is None:
        joint_order = np.arange(NUM_JOINTS)
        info["note_joints"] = "no <joints>: MVN joint order assumed"

    t_ms = np.array(times)
    dt = np.diff(t_ms)
    if np.any(dt <= 0):
        i = int(np.argmax(dt <= 0)) + 1
        how = "repeats" if dt[i - 1] == 0 else "goes backwards"
        raise MotionDataError(
            f"{path}: frame time {how} at normal frame index={indices[i]}"
            f" (time {t_ms[i - 1]:g} ms then {t_ms[i]:g} ms)")
    if frame_rate is None:
        if k < 2:
            raise MotionDataError(f"{path}: no subject frameRate and a single frame")
        frame_rate = 1000.0 / float(np.median(dt))
        info["note_rate"] = "no frameRate attribute: rate from the median time step"
    n = k

    def reordered(a: np.ndarray, order: np.ndarray) -> np.ndarray:
        return a if np.array_equal(order, np.arange(order.size)) else a[:, order]

    quat = reordered(fields.pop("orientation").array().reshape(n, n_seg, 4), seg_order)
    p_WS = reordered(fields.pop("position").array().reshape(n, n_seg, 3), seg_order)
    ja = reordered(fields.pop("jointAngle").array().reshape(n, n_joint, 3), joint_order)
    np.radians(ja, out=ja)
    com = fields.pop("centerOfMass").array().reshape(n, 3)
    contacts = None
    fc_rows = fields.pop("footContacts")
    have_fc = fc_rows.present
    if fc_rows.any():
        if not all(have_fc):
            i = have_fc.index(False)
            raise MotionDataError(
                f"{path}: normal frame index={indices[i]} has no footContacts"
                f" while other frames have them")
        fc = fc_rows.array() > 0.5
        if contact_labels:
            labels = [lab for _, lab in sorted(contact_labels)]
            fc_order = _order(path, "foot contact points", labels, FOOT_CONTACT_NAMES, {})
            fc = fc[:, fc_order]
        contacts = fc

    # v4 ISB alignment of the arm segment frames (see the module docstring).
    C = None
    if "tpose" in calib and "tpose-isb" in calib:
        R_tp = quat_to_matrix(normalize_quaternions(calib["tpose"]["orientation"]))
        R_isb = quat_to_matrix(normalize_quaternions(calib["tpose-isb"]["orientation"]))
        C = np.swapaxes(R_tp, -1, -2) @ R_isb  # file order
        C = C[seg_order]
        off = np.degrees(np.arccos(np.clip((np.trace(C, axis1=-2, axis2=-1) - 1) / 2, -1, 1)))
        aligned = [SEGMENT_NAMES[i] for i in np.flatnonzero(off > 1.0)]
        info["segment_frame_alignment"] = (
            "v4 tpose-isb: orientations of " + ", ".join(aligned)
            + " post-multiplied by R_tpose^T R_tpose-isb")
        quat = _rotate_segments(normalize_quaternions(quat), C)
    quat = normalize_quaternions(quat)

    ground_z = float(ground_attr) if ground_attr is not None else ground_height(p_WS[0])
    calibration = _calibration(calib, calib_attrs, seg_order, joint_order, C)
    info.update(
        calibration_frames=sorted(calib), start_time_ms=float(t_ms[0]),
        frame_indices=(int(indices[0]), int(indices[-1])),
        orientation_vs_joint_angle_max_deg=_consistency_deg(quat, ja))
    if skipped_types:
        info["skipped_frames"] = skipped_types
    return HumanMotion(
        t=(t_ms - t_ms[0]) / 1000.0, joint_angles=ja, p_WS=p_WS, quat_WS=quat,
        p_WCoM=com, source=str(path), rate_hz=float(frame_rate),
        foot_contacts=contacts, calibration=calibration, ground_z=ground_z,
        metadata=info)


def _read_normal(path: Path, el: ET.Element, children: dict, k: int, n_seg: int,
                 n_joint: int, n_contacts: int, times: list, indices: list,
                 fields: dict) -> None:
    """Append one normal frame's values to `fields` (raises on bad content)."""
    idx_attr = el.get("index")
    where = f"normal frame index={idx_attr if idx_attr is not None else k}"
    t_attr = el.get("time")
    if t_attr is None:
        raise MotionDataError(f"{path}: {where} has no time attribute")
    try:
        times.append(float(t_attr))
        indices.append(int(idx_attr) if idx_attr is not None else k)
    except ValueError:
        raise MotionDataError(
            f"{path}: {where} has a non-numeric time or index ({t_attr!r}, {idx_attr!r})") from None
    for name in _REQUIRED_NORMAL:
        if name not in children:
            raise MotionDataError(f"{path}: {where} (time {t_attr} ms) has no <{name}>")
    counts = {"orientation": 4 * n_seg, "position": 3 * n_seg,
              "jointAngle": 3 * n_joint, "centerOfMass": 3, "footContacts": n_contacts}
    for name in _NORMAL_FIELDS:
        if name in children:
            fields[name].append(_numbers(path, f"{where} <{name}>", children[name], counts[name]))
        else:
            fields[name].append(None)


def _read_calibration(path: Path, kind: str, children: dict, n_seg: int,
                      n_joint: int) -> dict[str, np.ndarray]:
    where = f"calibration frame type={kind}"
    out = {}
    for name, count in (("orientation", 4 * n_seg), ("position", 3 * n_seg)):
        if name not in children:
            raise MotionDataError(f"{path}: {where} has no <{name}>")
        out[name] = _numbers(path, f"{where} <{name}>", children[name], count).reshape(n_seg, -1)
    if "jointAngle" in children:
        out["jointAngle"] = _numbers(path, f"{where} <jointAngle>", children["jointAngle"],
                                     3 * n_joint).reshape(n_joint, 3)
    return out


def _check_connectors(path: Path, labels: list[str], connectors: list[tuple[str, str]]) -> None:
    """Each joint must connect the segments the model says (when given)."""
    expected = dict(zip(JOINT_NAMES, JOINT_SEGMENTS))
    for lab, (c1, c2) in zip(labels, connectors):
        if not c1 or not c2:
            continue
        got = (c1.split("/")[0], c2.split("/")[0])
        want = expected[JOINT_NAME_ALIASES.get(lab, lab)]
        if got != want:
            raise MotionDataError(
                f"{path}: joint {lab} connects {got[0]} -> {got[1]},"
                f" expected {want[0]} -> {want[1]}")


def _calibration(calib: dict, attrs: dict, seg_order: np.ndarray, joint_order: np.ndarray,
                 C: Optional[np.ndarray]) -> Optional[CalibrationFrame]:
    """The preferred calibration frame in model order (None if there is none)."""
    kinds = [k for k in CALIBRATION_KINDS_PREFERRED + ("first-frame",) if k in calib]
    if not kinds:
        return None
    kind = kinds[0]
    c = calib[kind]
    p = c["position"][seg_order]
    q = normalize_quaternions(c["orientation"][seg_order])
    if C is not None and kind != "tpose-isb":
        q = normalize_quaternions(_rotate_segments(q, C))
    if "jointAngle" in c:
        ja = np.radians(c["jointAngle"][joint_order])
    elif kind in ZERO_ANGLE_KINDS:
        ja = np.zeros((NUM_JOINTS, 3))
    else:
        ja = joint_angles_from_orientations(q)
    h_attr = attrs[kind].get("pelvisHeight")
    h = (float(h_attr) if h_attr is not None
         else pelvis_height_above_ground(p, ground_height(p)))
    return CalibrationFrame(kind=kind, p_WS=p, quat_WS=q, pelvis_height=h, joint_angles=ja)


def _consistency_deg(quat: np.ndarray, ja: np.ndarray, chunk: int = 2048) -> float:
    """Largest |joint_angles_from_orientations(quat) - ja| [deg], wrapped; in
    chunks of frames (over a whole 10 min take at once its rotation
    matrices and temporaries took ~1 GB)."""
    worst = np.float64(0.0)
    for i in range(0, len(quat), chunk):
        d = joint_angles_from_orientations(quat[i:i + chunk]) - ja[i:i + chunk]
        d = (d + np.pi) % (2 * np.pi) - np.pi
        worst = np.maximum(worst, np.max(np.abs(d)))  # a NaN anywhere stays NaN
    return float(np.degrees(worst))


# ----------------------------------------------------------------- writer

def _fmt(values: np.ndarray, digits: int = 12) -> str:
    """Space-separated numbers with `digits` significant digits."""
    f = f"%.{digits}g"
    return " ".join(f % v for v in np.asarray(values, dtype=float).ravel())


def _timecode(t: float) -> str:
    ms = int(round(t * 1000.0))
    h, rem = divmod(ms, 3_600_000)
    m, rem = divmod(rem, 60_000)
    s, ms = divmod(rem, 1000)
    return f"{h:02d}:{m:02d}:{s:02d}:{ms:03d}"


def write_mvnx(motion: HumanMotion, path: PathLike) -> Path:
    """Write `motion` as an MVNX v4 file; returns the path.

    Subject frameRate/segmentCount, the 23 segments (points: origin and the
    joint points, located from the calibration or first frame), the 22 joints
    (v4 names) with connectors, the calibration frame (with its jointAngle and
    a `pelvisHeight` attribute [m]) when the motion has one, then the normal
    frames: time [ms, fractional], index, ms, tc; orientation, position,
    jointAngle [deg], centerOfMass, footContacts when present. The subject
    carries a `groundZ` attribute [m]. Orientations are written in the segment
    frames of this package (those of MVNX v3; no tpose-isb frame is written,
    so read_mvnx applies no v4 arm alignment to them). 12 significant digits:
    read_mvnx(write_mvnx(m)) equals m to ~1e-11 relative.
    """
    path = Path(path)
    m = motion
    ref_p = m.calibration.p_WS if m.calibration is not None else m.p_WS[0]
    ref_R = quat_to_matrix(m.calibration.quat_WS if m.calibration is not None else m.quat_WS[0])
    start_ms = float(m.metadata.get("start_unix_ms", 0.0)) if m.metadata else 0.0
    out: list[str] = [
        '<?xml version="1.0" encoding="UTF-8"?>',
        '<mvnx xmlns="http://www.xsens.com/mvn/mvnx" version="4">',
        '\t<mvn version="icub_teleop" build="icub_teleop.motion.mvnx.write_mvnx"/>',
        f"\t<comment>{escape('written by icub_teleop from ' + m.source)}</comment>",
        f'\t<subject label="icub_teleop" frameRate={quoteattr(repr(float(m.rate_hz)))}'
        f' segmentCount="{NUM_SEGMENTS}" originalFilename={quoteattr(m.source)}'
        f' configuration="FullBody" groundZ={quoteattr(repr(float(m.ground_z)))}>',
        "\t\t<comment></comment>",
        "\t\t<segments>",
    ]
    points: dict[str, list[tuple[str, np.ndarray]]] = {s: [("pOrigin", np.zeros(3))]
                                                        for s in SEGMENT_NAMES}
    for jname, (parent, child) in zip(JOINT_NAMES, JOINT_SEGMENTS):
        label = _V4_NAME.get(jname, jname)
        ip, ic = SEGMENT_INDEX[parent], SEGMENT_INDEX[child]
        points[parent].append((label, ref_R[ip].T @ (ref_p[ic] - ref_p[ip])))
        points[child].append((label, np.zeros(3)))
    for i, seg in enumerate(SEGMENT_NAMES):
        out.append(f'\t\t\t<segment label="{seg}" id="{i + 1}">')
        out.append("\t\t\t\t<points>")
        for label, p in points[seg]:
            out.append(f'\t\t\t\t\t<point label="{label}"><pos_b>{_fmt(p)}</pos_b></point>')
        out.append("\t\t\t\t</points>")
        out.append("\t\t\t</segment>")
    out.append("\t\t</segments>")
    out.append("\t\t<joints>")
    for jname, (parent, child) in zip(JOINT_NAMES, JOINT_SEGMENTS):
        label = _V4_NAME.get(jname, jname)
        out.append(f'\t\t\t<joint label="{label}"><connector1>{parent}/{label}</connector1>'
                   f"<connector2>{child}/{label}</connector2></joint>")
    out.append("\t\t</joints>")
    if m.foot_contacts is not None:
        out.append("\t\t<footContactDefinition>")
        for i, name in enumerate(FOOT_CONTACT_NAMES):
            out.append(f'\t\t\t<contactDefinition label="{name}" index="{i}"/>')
        out.append("\t\t</footContactDefinition>")
    out.append(f'\t\t<frames segmentCount="{NUM_SEGMENTS}" sensorCount="0"'
               f' jointCount="{NUM_JOINTS}">')
    cal = m.calibration
    if cal is not None:
        out.append(f'\t\t\t<frame time="0" tc="00:00:00:000" ms="0" type={quoteattr(cal.kind)}'
                   f" pelvisHeight={quoteattr(repr(float(cal.pelvis_height)))}>")
        out.append(f"\t\t\t\t<orientation>{_fmt(cal.quat_WS)}</orientation>")
        out.append(f"\t\t\t\t<position>{_fmt(cal.p_WS)}</position>")
        if cal.joint_angles is not None:
            out.append(f"\t\t\t\t<jointAngle>{_fmt(np.degrees(cal.joint_angles))}</jointAngle>")
        out.append("\t\t\t</frame>")
    deg = np.degrees(m.joint_angles)
    for i in range(m.num_samples):
        t = float(m.t[i])
        ms = int(round(start_ms + 1000.0 * t))
        out.append(f'\t\t\t<frame time="{1000.0 * t:.6f}" index="{i}" tc="{_timecode(t)}"'
                   f' ms="{ms}" type="normal">')
        out.append(f"\t\t\t\t<orientation>{_fmt(m.quat_WS[i])}</orientation>")
        out.append(f"\t\t\t\t<position>{_fmt(m.p_WS[i])}</position>")
        out.append(f"\t\t\t\t<jointAngle>{_fmt(deg[i])}</jointAngle>")
        out.append(f"\t\t\t\t<centerOfMass>{_fmt(m.p_WCoM[i])}</centerOfMass>")
        if m.foot_contacts is not None:
            fc = " ".join("1" if c else "0" for c in m.foot_contacts[i])
            out.append(f"\t\t\t\t<footContacts>{fc}</footContacts>")
        out.append("\t\t\t</frame>")
    out += ["\t\t</frames>", "\t</subject>", "</mvnx>", ""]
    path.write_text("\n".join(out), encoding="utf-8")
    return path


__all__ = ["read_mvnx", "write_mvnx", "ground_height", "FOOT_SEGMENTS",
           "CALIBRATION_KINDS_PREFERRED"]
