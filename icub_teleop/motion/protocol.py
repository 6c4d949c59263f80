"""MVN real-time network streaming codec (UDP datagrams, big-endian).

Layouts are those of DESIGN.md §4. Every datagram is a 24-byte header

    "MXTP" + 2 ASCII digits (message type), sample counter u32,
    datagram counter u8 (bit 7: last datagram of the message; low 7 bits: index),
    number of items u8, time code u32 [ms], character ID u8,
    number of body segments u8 (23), number of props u8,
    number of finger segments u8, reserved 2 bytes, payload size u16

followed by `payload size` bytes of items. Decoded here:

- 02 pose (quaternion), 32 B/item: segment ID i32, position 3×f32 [m, Z-up],
  orientation 4×f32 (w, x, y, z);
- 01 pose (Euler), 28 B/item: segment ID i32, position 3×f32 [cm, Y-up],
  rotation 3×f32 [deg] (decoded to m and rad, left in MVN's Y-up frame);
- 20 joint angles, 20 B/item: parent point ID i32, child point ID i32,
  rotation 3×f32 [deg] (point ID = 256 × segment ID + local point ID);
- 24 centre of mass, 12 B: position 3×f32 [m];
- 25 time code: i32 length + ASCII "HH:MM:SS.mmm".

Other message types are skipped by their payload size (never guessed).

Layers, each usable alone:
- `encode_sample` / `decode_datagram`: pure functions, bytes <-> `Datagram`;
  `decode_datagram` raises `DatagramError` with a short machine-readable
  `reason`.
- `SampleAssembler`: reassembles the datagrams of one sample (split messages
  included) into a `StreamSample` (a `HumanFrame` in SI units plus stream
  metadata), and counts out-of-order, duplicate, lost and restarted streams.
- `StreamDecoder.handle_datagram(bytes)`: decode + assemble + count; never
  raises. This is the one entry point the UDP receiver thread uses.
"""

from __future__ import annotations

import dataclasses
import math
import re
import struct
from collections import OrderedDict
from dataclasses import dataclass, field
from typing import Iterable, Optional, Union

import numpy as np

from ..errors import ConfigError, DatagramError, MotionDataError
from .model import JOINT_SEGMENTS, NUM_JOINTS, NUM_SEGMENTS, SEGMENT_INDEX, HumanFrame

DEFAULT_PORT = 9763
MAGIC = b"MXTP"
HEADER_SIZE = 24
# magic, type digits, sample counter, datagram counter, item count, time code,
# character ID, body segments, props, finger segments, reserved, payload size.
_HEADER = struct.Struct(">4s2sIBBIBBBB2sH")
assert _HEADER.size == HEADER_SIZE

LAST_DATAGRAM_FLAG = 0x80
MAX_DATAGRAMS_PER_MESSAGE = 128  # the datagram index has 7 bits
MAX_ITEMS_PER_DATAGRAM = 255  # the item count is a u8
# Largest payload [bytes] in one datagram by default: a 1500-byte Ethernet
# frame minus IPv4 (20), UDP (8) and MVN (24) headers.
DEFAULT_MAX_PAYLOAD = 1448

POSE_EULER = 1
POSE_QUATERNION = 2
JOINT_ANGLES = 20
CENTER_OF_MASS = 24
TIME_CODE = 25
KNOWN_MESSAGE_TYPES = frozenset({POSE_EULER, POSE_QUATERNION, JOINT_ANGLES,
                                 CENTER_OF_MASS, TIME_CODE})
# What a sender streams by default (encode_sample sends the time code first,
# so that a receiver completing a sample already holds the sender's clock).
DEFAULT_MESSAGE_TYPES: tuple[int, ...] = (POSE_QUATERNION, JOINT_ANGLES,
                                          CENTER_OF_MASS, TIME_CODE)
REQUIRED_FOR_FRAME = frozenset({POSE_QUATERNION, JOINT_ANGLES, CENTER_OF_MASS})

POINTS_PER_SEGMENT = 256
# A quaternion whose norm is further than this from 1 is rejected. float32
# round-off of a unit quaternion is ~1e-7.
QUATERNION_NORM_TOL = 1e-2

_POSE_Q_DTYPE = np.dtype([("id", ">i4"), ("p", ">f4", 3), ("q", ">f4", 4)])
_POSE_E_DTYPE = np.dtype([("id", ">i4"), ("p", ">f4", 3), ("r", ">f4", 3)])
_JOINT_DTYPE = np.dtype([("parent", ">i4"), ("child", ">i4"), ("r", ">f4", 3)])
_COM_DTYPE = np.dtype([("p", ">f4", 3)])
_ITEM_DTYPES = {POSE_EULER: _POSE_E_DTYPE, POSE_QUATERNION: _POSE_Q_DTYPE,
                JOINT_ANGLES: _JOINT_DTYPE, CENTER_OF_MASS: _COM_DTYPE}
# per message type, the float fields checked for finite values
_FLOAT_FIELDS = {t: tuple(n for n in d.names if d[n].base.kind == "f")
                 for t, d in _ITEM_DTYPES.items()}
assert (_POSE_Q_DTYPE.itemsize, _POSE_E_DTYPE.itemsize, _JOINT_DTYPE.itemsize,
        _COM_DTYPE.itemsize) == (32, 28, 20, 12)

_TIME_CODE_RE = re.compile(rb"\A(\d{2}):(\d{2}):(\d{2})\.(\d{3})\Z")
SECONDS_PER_DAY = 86400.0

# (parent segment ID, child segment ID) -> joint index in JOINT_NAMES order.
JOINT_INDEX_BY_SEGMENT_IDS: dict[tuple[int, int], int] = {
    (SEGMENT_INDEX[p] + 1, SEGMENT_INDEX[c] + 1): j
    for j, (p, c) in enumerate(JOINT_SEGMENTS)
}


def _local_point_ids() -> tuple[np.ndarray, np.ndarray]:
    """Point IDs the encoder writes for each joint: on the parent segment the
    k-th joint point (local ID k + 1), on the child its origin (local ID 0)."""
    parent, child, seen = [], [], {}
    for p, c in JOINT_SEGMENTS:
        pid, cid = SEGMENT_INDEX[p] + 1, SEGMENT_INDEX[c] + 1
        seen[pid] = seen.get(pid, 0) + 1
        parent.append(POINTS_PER_SEGMENT * pid + seen[pid])
        child.append(POINTS_PER_SEGMENT * cid)
    return np.array(parent), np.array(child)


JOINT_PARENT_POINT_IDS, JOINT_CHILD_POINT_IDS = _local_point_ids()


# ---------------------------------------------------------------- data types


@dataclass(frozen=True)
class DatagramHeader:
    """The 24-byte header, decoded. time_code_ms: the sample's time [ms]."""

    message_type: int
    sample_counter: int
    datagram_index: int
    is_last: bool
    num_items: int
    time_code_ms: int
    character_id: int
    num_body_segments: int
    num_props: int
    num_finger_segments: int
    payload_size: int


@dataclass(frozen=True)
class PoseQuaternionItems:
    """Type 02. segment_ids (n,); p_WS (n, 3) [m], Z-up; quat_WS (n, 4) (w, x, y, z)."""

    segment_ids: np.ndarray
    p_WS: np.ndarray
    quat_WS: np.ndarray


@dataclass(frozen=True)
class PoseEulerItems:
    """Type 01, in MVN's Y-up streaming frame (not converted to Z-up).
    segment_ids (n,); position (n, 3) [m]; rotation (n, 3) [rad] as sent."""

    segment_ids: np.ndarray
    position: np.ndarray
    rotation: np.ndarray


@dataclass(frozen=True)
class JointAngleItems:
    """Type 20. parent/child point IDs (n,); joint_index (n,) index in
    JOINT_NAMES or -1 for a pair the model does not know; angles (n, 3) [rad]."""

    parent_point_ids: np.ndarray
    child_point_ids: np.ndarray
    joint_index: np.ndarray
    angles: np.ndarray


@dataclass(frozen=True)
class CenterOfMassItem:
    """Type 24. p_WCoM (3,) [m]."""

    p_WCoM: np.ndarray


@dataclass(frozen=True)
class TimeCodeItem:
    """Type 25. text "HH:MM:SS.mmm"; seconds: the same as seconds of the day [s]."""

    text: str
    seconds: float


Payload = Union[PoseQuaternionItems, PoseEulerItems, JointAngleItems,
                CenterOfMassItem, TimeCodeItem]


@dataclass(frozen=True)
class Datagram:
    """A decoded datagram; payload is None for a message type skipped unread.
    digest: hash of the raw bytes (tells a duplicate from a different
    datagram with the same counters)."""

    header: DatagramHeader
    payload: Optional[Payload]
    digest: int = 0

    @property
    def known(self) -> bool:
        return self.payload is not None


@dataclass(frozen=True)
class StreamSample:
    """One complete sample received from the stream.

    frame: the operator, SI (rad, m); frame.index = sample counter,
      frame.t = time code [s]. Fields of message types the sample did not
      carry are NaN (only possible with a reduced required set).
    time_code_ms: the header time code [ms] (the sender's motion time).
    clock_time_s: the sender's clock from the type-25 message [s of the day],
      or None if that message was not received before the sample completed.
    first_arrival_time, arrival_time: time.monotonic() [s] when the first and
      the completing datagram of the sample arrived (None when fed without).
    """

    frame: HumanFrame
    sample_counter: int
    character_id: int
    time_code_ms: int
    clock_time_s: Optional[float]
    first_arrival_time: Optional[float]
    arrival_time: Optional[float]


@dataclass
class StreamStats:
    """Counters of a stream decoder (all since construction).

    datagrams: handled; accepted + unknown_type + sum(rejected) == datagrams.
    rejected: malformed datagrams by DatagramError reason.
    unknown_type: well-formed datagrams of a message type not decoded (skipped).
    samples: complete samples emitted.
    out_of_order: datagrams of a sample older than the newest emitted one
      (or different bytes under a finished sample's counters), dropped; that
      sample was counted lost.
    duplicates: datagrams received twice (same bytes), dropped.
    lost: sample counters skipped between consecutive emitted samples.
    restarts: sender restarts detected (counter went back and stayed back).
    other_character: datagrams of a character that is not the selected one.
    incomplete: samples abandoned with some but not all required parts.
    bad_samples: samples or parts rejected at assembly, by reason
      (missing_segments, duplicate_segments, missing_joints, duplicate_joints,
      inconsistent_part, conflicting_part).
    late_parts: parts of an already finished sample (e.g. a time code after
      its sample completed), ignored.
    """

    datagrams: int = 0
    bytes: int = 0
    accepted: int = 0
    unknown_type: int = 0
    rejected: dict[str, int] = field(default_factory=dict)
    samples: int = 0
    out_of_order: int = 0
    duplicates: int = 0
    lost: int = 0
    restarts: int = 0
    other_character: int = 0
    incomplete: int = 0
    bad_samples: dict[str, int] = field(default_factory=dict)
    late_parts: int = 0

    @property
    def rejected_total(self) -> int:
        return sum(self.rejected.values())

    def count_rejected(self, reason: str) -> None:
        self.rejected[reason] = self.rejected.get(reason, 0) + 1

    def count_bad_sample(self, reason: str) -> None:
        self.bad_samples[reason] = self.bad_samples.get(reason, 0) + 1

    def copy(self) -> "StreamStats":
        return dataclasses.replace(self, rejected=dict(self.rejected),
                                   bad_samples=dict(self.bad_samples))

    def as_dict(self) -> dict:
        d = dataclasses.asdict(self)
        d["rejected_total"] = self.rejected_total
        return d


# ------------------------------------------------------------------ encoding


def encode_header(message_type: int, sample_counter: int, datagram_index: int,
                  is_last: bool, num_items: int, time_code_ms: int,
                  character_id: int, payload_size: int, *,
                  num_body_segments: int = NUM_SEGMENTS, num_props: int = 0,
                  num_finger_segments: int = 0) -> bytes:
    """The 24-byte header. Raises ValueError on out-of-range fields."""
    if not 0 <= message_type <= 99:
        raise ValueError(f"message type {message_type} is not two digits")
    if not 0 <= sample_counter < 2**32:
        raise ValueError(f"sample counter {sample_counter} is not a u32")
    if not 0 <= datagram_index < MAX_DATAGRAMS_PER_MESSAGE:
        raise ValueError(f"datagram index {datagram_index} does not fit 7 bits")
    if not 0 <= time_code_ms < 2**32:
        raise ValueError(f"time code {time_code_ms} ms is not a u32")
    if not 0 <= character_id <= 255:
        raise ValueError(f"character ID {character_id} is not a u8")
    if not 0 <= payload_size <= 0xFFFF:
        raise ValueError(f"payload of {payload_size} B does not fit a u16")
    return _HEADER.pack(
        MAGIC, b"%02d" % message_type, sample_counter,
        datagram_index | (LAST_DATAGRAM_FLAG if is_last else 0), num_items,
        time_code_ms, character_id, num_body_segments, num_props,
        num_finger_segments, b"\0\0", payload_size)


def encode_message(message_type: int, items: np.ndarray | bytes,
                   sample_counter: int, *, time_code_ms: int, character_id: int = 0,
                   max_payload: int = DEFAULT_MAX_PAYLOAD,
                   num_body_segments: int = NUM_SEGMENTS) -> list[bytes]:
    """Datagrams of one message: `items` is a structured array of the type's
    item dtype (split over several datagrams when the payload would exceed
    max_payload [bytes]) or, for variable-size types, the raw payload bytes
    (never split)."""
    if isinstance(items, (bytes, bytearray)):
        chunks = [(1, bytes(items))]
    else:
        # Always big-endian on the wire (numpy may hand back native order,
        # e.g. after np.concatenate of structured arrays).
        dtype = _ITEM_DTYPES.get(message_type, items.dtype.newbyteorder(">"))
        items = np.asarray(items).astype(dtype, copy=False)
        size = items.dtype.itemsize
        per = min(MAX_ITEMS_PER_DATAGRAM, max_payload // size)
        if per < 1:
            raise ValueError(f"max_payload {max_payload} B is smaller than one"
                             f" {size}-byte item of type {message_type:02d}")
        chunks = [(len(items[i:i + per]), items[i:i + per].tobytes())
                  for i in range(0, len(items), per)] or [(0, b"")]
    if len(chunks) > MAX_DATAGRAMS_PER_MESSAGE:
        raise ValueError(f"message type {message_type:02d} needs {len(chunks)}"
                         f" datagrams, more than {MAX_DATAGRAMS_PER_MESSAGE}")
    out = []
    for k, (n, payload) in enumerate(chunks):
        header = encode_header(message_type, sample_counter, k, k == len(chunks) - 1,
                               n, time_code_ms, character_id, len(payload),
                               num_body_segments=num_body_segments)
        out.append(header + payload)
    return out


def pose_quaternion_items(p_WS: np.ndarray, quat_WS: np.ndarray,
                          segment_ids: Optional[np.ndarray] = None) -> np.ndarray:
    """Type-02 items from (n, 3) positions [m] and (n, 4) quaternions."""
    n = len(p_WS)
    items = np.zeros(n, _POSE_Q_DTYPE)
    items["id"] = np.arange(1, n + 1) if segment_ids is None else segment_ids
    items["p"] = p_WS
    items["q"] = quat_WS
    return items


def pose_euler_items(position_m: np.ndarray, rotation_rad: np.ndarray,
                     segment_ids: Optional[np.ndarray] = None) -> np.ndarray:
    """Type-01 items from (n, 3) positions [m] and rotations [rad] (both in
    MVN's Y-up frame), written in cm and degrees."""
    n = len(position_m)
    items = np.zeros(n, _POSE_E_DTYPE)
    items["id"] = np.arange(1, n + 1) if segment_ids is None else segment_ids
    items["p"] = np.asarray(position_m) * 100.0
    items["r"] = np.degrees(rotation_rad)
    return items


def joint_angle_items(joint_angles: np.ndarray) -> np.ndarray:
    """Type-20 items from the (22, 3) joint angles [rad], JOINT_NAMES order."""
    items = np.zeros(NUM_JOINTS, _JOINT_DTYPE)
    items["parent"] = JOINT_PARENT_POINT_IDS
    items["child"] = JOINT_CHILD_POINT_IDS
    items["r"] = np.degrees(joint_angles)
    return items


def center_of_mass_items(p_WCoM: np.ndarray) -> np.ndarray:
    items = np.zeros(1, _COM_DTYPE)
    items["p"] = np.reshape(p_WCoM, (1, 3))
    return items


def format_time_code(seconds: float) -> str:
    """Seconds [s] (of the day, wrapped) as "HH:MM:SS.mmm"."""
    ms = int(round(seconds * 1000.0)) % int(SECONDS_PER_DAY * 1000)
    h, rest = divmod(ms, 3_600_000)
    m, rest = divmod(rest, 60_000)
    s, ms = divmod(rest, 1000)
    return f"{h:02d}:{m:02d}:{s:02d}.{ms:03d}"


def time_code_payload(seconds: float) -> bytes:
    text = format_time_code(seconds).encode("ascii")
    return struct.pack(">i", len(text)) + text


def encode_sample(frame: HumanFrame, sample_counter: int, *, character_id: int = 0,
                  time_code_ms: Optional[int] = None,
                  clock_time_s: Optional[float] = None,
                  message_types: Iterable[int] = DEFAULT_MESSAGE_TYPES,
                  max_payload: int = DEFAULT_MAX_PAYLOAD) -> list[bytes]:
    """The datagrams of one sample, one message per type (a message split
    over several datagrams when its payload exceeds max_payload [bytes]).

    time_code_ms: header time code [ms], default round(frame.t * 1000).
    clock_time_s: the type-25 time code [s of the day], default the header
      time code (a sender passes its clock, see `clock_time_of_day`).
    The time code (25) is sent first when requested, then the other types in
    the order given. Type 01 cannot be made from a frame (ValueError).
    """
    if time_code_ms is None:
        time_code_ms = int(round(frame.t * 1000.0))
    if clock_time_s is None:
        clock_time_s = time_code_ms / 1000.0
    arrays = (frame.joint_angles, frame.p_WS, frame.quat_WS, frame.p_WCoM)
    shapes = ((NUM_JOINTS, 3), (NUM_SEGMENTS, 3), (NUM_SEGMENTS, 4), (3,))
    for a, s in zip(arrays, shapes):
        if np.shape(a) != s:
            raise ValueError(f"frame field of shape {np.shape(a)}, expected {s}")
    if not frame.is_finite():
        raise MotionDataError(f"frame {frame.index} has non-finite values; not sent")
    types = list(dict.fromkeys(message_types))
    if TIME_CODE in types:
        types.remove(TIME_CODE)
        types.insert(0, TIME_CODE)
    common = dict(time_code_ms=time_code_ms, character_id=character_id,
                  max_payload=max_payload)
    out: list[bytes] = []
    for mt in types:
        if mt == POSE_QUATERNION:
            items = pose_quaternion_items(frame.p_WS, frame.quat_WS)
        elif mt == JOINT_ANGLES:
            items = joint_angle_items(frame.joint_angles)
        elif mt == CENTER_OF_MASS:
            items = center_of_mass_items(frame.p_WCoM)
        elif mt == TIME_CODE:
            items = time_code_payload(clock_time_s)
        else:
            raise ValueError(f"cannot encode message type {mt:02d} from a frame"
                             f" (supported: 02, 20, 24, 25)")
        out += encode_message(mt, items, sample_counter, **common)
    return out


# ------------------------------------------------------------------ decoding


def decode_header(data: bytes) -> DatagramHeader:
    """The header of a datagram; raises DatagramError (short_header,
    bad_magic, bad_message_type, payload_size_mismatch)."""
    if len(data) < HEADER_SIZE:
        raise DatagramError("short_header", f"{len(data)} B < {HEADER_SIZE} B")
    (magic, digits, counter, dg_counter, n_items, time_code, char_id, n_body,
     n_props, n_fingers, _reserved, payload_size) = _HEADER.unpack_from(data)
    if magic != MAGIC:
        raise DatagramError("bad_magic", repr(magic))
    if not (48 <= digits[0] <= 57 and 48 <= digits[1] <= 57):
        raise DatagramError("bad_message_type", repr(digits))
    if payload_size != len(data) - HEADER_SIZE:
        raise DatagramError("payload_size_mismatch",
                            f"header says {payload_size} B, got {len(data) - HEADER_SIZE} B")
    return DatagramHeader(
        message_type=int(digits), sample_counter=counter,
        datagram_index=dg_counter & ~LAST_DATAGRAM_FLAG,
        is_last=bool(dg_counter & LAST_DATAGRAM_FLAG), num_items=n_items,
        time_code_ms=time_code, character_id=char_id, num_body_segments=n_body,
        num_props=n_props, num_finger_segments=n_fingers, payload_size=payload_size)


def _items(h: DatagramHeader, payload: bytes) -> np.ndarray:
    dtype = _ITEM_DTYPES[h.message_type]
    if h.num_items < 1 or len(payload) != h.num_items * dtype.itemsize:
        raise DatagramError(
            "bad_item_size", f"type {h.message_type:02d}: {h.num_items} items of"
            f" {dtype.itemsize} B in {len(payload)} B")
    items = np.frombuffer(payload, dtype=dtype, count=h.num_items)
    for name in _FLOAT_FIELDS[h.message_type]:
        if not np.isfinite(items[name]).all():
            raise DatagramError("non_finite", f"type {h.message_type:02d} {name}")
    return items


def _check_segment_ids(h: DatagramHeader, ids: np.ndarray, reason: str) -> None:
    n_max = h.num_body_segments + h.num_props + h.num_finger_segments
    if ids.min() < 1 or ids.max() > n_max:  # ids: at least one (num_items >= 1)
        raise DatagramError(reason, f"segment IDs outside 1..{n_max}")


def decode_datagram(data: bytes) -> Datagram:
    """Decode one datagram (SI units out). Unknown message types come back
    with payload None. Raises DatagramError with a reason among short_header,
    bad_magic, bad_message_type, payload_size_mismatch, segment_count,
    bad_item_size, non_finite, bad_segment_id, bad_point_id, bad_quaternion,
    bad_time_code."""
    data = bytes(data)
    h = decode_header(data)
    mt = h.message_type
    if mt not in KNOWN_MESSAGE_TYPES:
        return Datagram(h, None, hash(data))
    return Datagram(h, _decode_known(h, data), hash(data))


_JOINT_INDEX_MEMO: dict[bytes, np.ndarray] = {}


def _joint_indices(parent_seg: np.ndarray, child_seg: np.ndarray) -> np.ndarray:
    """(n,) JOINT_NAMES index of each (parent, child) segment ID pair, -1 for
    a pair the model does not know; memoised on the IDs (a stream sends the
    same skeleton in every sample). Read-only."""
    key = parent_seg.tobytes() + child_seg.tobytes()
    joint = _JOINT_INDEX_MEMO.get(key)
    if joint is None:
        get = JOINT_INDEX_BY_SEGMENT_IDS.get
        joint = np.array([get(p, -1) for p in zip(parent_seg.tolist(), child_seg.tolist())],
                         dtype=np.int64)
        joint.setflags(write=False)
        if len(_JOINT_INDEX_MEMO) >= 16:
            _JOINT_INDEX_MEMO.clear()
        _JOINT_INDEX_MEMO[key] = joint
    return joint


def _decode_known(h: DatagramHeader, data: bytes) -> Payload:
    """The payload of a datagram of a known type; raises DatagramError."""
    mt = h.message_type
    if h.num_body_segments != NUM_SEGMENTS:
        raise DatagramError("segment_count", f"{h.num_body_segments} body segments,"
                            f" expected {NUM_SEGMENTS}")
    payload = data[HEADER_SIZE:]
    if mt == TIME_CODE:
        if h.num_items != 1 or len(payload) < 4:
            raise DatagramError("bad_item_size", f"time code: {h.num_items} items"
                                f" in {len(payload)} B")
        (length,) = struct.unpack_from(">i", payload)
        if length != len(payload) - 4:
            raise DatagramError("bad_item_size", f"time code of {length} B in"
                                f" {len(payload) - 4} B")
        match = _TIME_CODE_RE.match(payload[4:])
        if match is None:
            raise DatagramError("bad_time_code", repr(payload[4:40]))
        hh, mm, ss, ms = (int(g) for g in match.groups())
        if hh > 23 or mm > 59 or ss > 59:
            raise DatagramError("bad_time_code", payload[4:].decode("ascii"))
        return TimeCodeItem(payload[4:].decode("ascii"),
                            hh * 3600.0 + mm * 60.0 + ss + ms / 1000.0)
    items = _items(h, payload)
    if mt == POSE_QUATERNION:
        ids = items["id"].astype(np.int64)
        _check_segment_ids(h, ids, "bad_segment_id")
        quat = items["q"].astype(float)
        # np.linalg.norm(quat, axis=1) by its own formula, without its overhead
        if (np.abs(np.sqrt(np.add.reduce(quat * quat, axis=1)) - 1.0)
                > QUATERNION_NORM_TOL).any():
            raise DatagramError("bad_quaternion", "orientation far from unit norm")
        return PoseQuaternionItems(ids, items["p"].astype(float), quat)
    if mt == POSE_EULER:
        ids = items["id"].astype(np.int64)
        _check_segment_ids(h, ids, "bad_segment_id")
        return PoseEulerItems(ids, items["p"].astype(float) / 100.0,
                              np.radians(items["r"].astype(float)))
    if mt == JOINT_ANGLES:
        parent = items["parent"].astype(np.int64)
        child = items["child"].astype(np.int64)
        parent_seg = parent // POINTS_PER_SEGMENT
        child_seg = child // POINTS_PER_SEGMENT
        _check_segment_ids(h, parent_seg, "bad_point_id")
        _check_segment_ids(h, child_seg, "bad_point_id")
        joint = _joint_indices(parent_seg, child_seg)
        return JointAngleItems(parent, child, joint, np.radians(items["r"].astype(float)))
    # CENTER_OF_MASS
    if h.num_items != 1:
        raise DatagramError("bad_item_size", f"centre of mass: {h.num_items} items")
    return CenterOfMassItem(items["p"][0].astype(float))


# ---------------------------------------------------------------- assembling


class _SampleError(Exception):
    def __init__(self, reason: str):
        super().__init__(reason)
        self.reason = reason


class _Parts:
    """The datagrams received so far of one sample, by message type."""

    def __init__(self, arrival_time: Optional[float]):
        self.first_arrival = arrival_time
        self.by_type: dict[int, dict[int, Datagram]] = {}
        self.last_index: dict[int, int] = {}
        self.num_datagrams = 0

    def add(self, dg: Datagram) -> str:
        """"ok", "duplicate" (the same bytes again), "conflict" (another
        datagram with the same counters) or "inconsistent" (split indices
        disagree)."""
        h = dg.header
        parts = self.by_type.setdefault(h.message_type, {})
        if h.datagram_index in parts:
            return "duplicate" if parts[h.datagram_index].digest == dg.digest else "conflict"
        last = self.last_index.get(h.message_type)
        if h.is_last:
            if last is not None or any(i > h.datagram_index for i in parts):
                return "inconsistent"
            self.last_index[h.message_type] = h.datagram_index
        elif last is not None and h.datagram_index > last:
            return "inconsistent"
        parts[h.datagram_index] = dg
        self.num_datagrams += 1
        return "ok"

    def has(self, message_type: int) -> bool:
        last = self.last_index.get(message_type)
        return last is not None and len(self.by_type[message_type]) == last + 1

    def complete(self, required: frozenset[int]) -> bool:
        return all(self.has(t) for t in required)

    def digests(self) -> dict[tuple[int, int], int]:
        return {(t, i): d.digest for t, parts in self.by_type.items()
                for i, d in parts.items()}

    def payloads(self, message_type: int) -> list:
        parts = self.by_type[message_type]
        return [parts[i].payload for i in sorted(parts)]

    def header(self) -> DatagramHeader:
        """The header of the first complete message (pose first)."""
        for t in (POSE_QUATERNION, JOINT_ANGLES, CENTER_OF_MASS, TIME_CODE, *self.by_type):
            if self.has(t):
                return self.by_type[t][0].header
        raise _SampleError("no_complete_message")


def _frame_from_parts(parts: _Parts, sample_counter: int) -> HumanFrame:
    """A HumanFrame from the message parts of one sample (NaN where a type is
    absent); raises _SampleError."""
    nan = np.nan
    p_WS = np.full((NUM_SEGMENTS, 3), nan)
    quat_WS = np.full((NUM_SEGMENTS, 4), nan)
    joint_angles = np.full((NUM_JOINTS, 3), nan)
    p_WCoM = np.full(3, nan)
    if parts.has(POSE_QUATERNION):
        seen = np.zeros(NUM_SEGMENTS, dtype=np.int64)
        for item in parts.payloads(POSE_QUATERNION):
            body = item.segment_ids <= NUM_SEGMENTS  # props and fingers follow
            idx = item.segment_ids[body] - 1
            seen += np.bincount(idx, minlength=NUM_SEGMENTS)  # np.add.at(seen, idx, 1)
            p_WS[idx] = item.p_WS[body]
            quat_WS[idx] = item.quat_WS[body]
        if seen.max() > 1:
            raise _SampleError("duplicate_segments")
        if seen.min() == 0:
            raise _SampleError("missing_segments")
    if parts.has(JOINT_ANGLES):
        seen = np.zeros(NUM_JOINTS, dtype=np.int64)
        for item in parts.payloads(JOINT_ANGLES):
            known = item.joint_index >= 0
            idx = item.joint_index[known]
            seen += np.bincount(idx, minlength=NUM_JOINTS)  # np.add.at(seen, idx, 1)
            joint_angles[idx] = item.angles[known]
        if seen.max() > 1:
            raise _SampleError("duplicate_joints")
        if seen.min() == 0:
            raise _SampleError("missing_joints")
    if parts.has(CENTER_OF_MASS):
        p_WCoM = parts.payloads(CENTER_OF_MASS)[0].p_WCoM
    h = parts.header()
    return HumanFrame(t=h.time_code_ms / 1000.0, joint_angles=joint_angles,
                      p_WS=p_WS, quat_WS=quat_WS, p_WCoM=p_WCoM,
                      foot_contacts=None, index=int(sample_counter))


class _CharacterStream:
    """Assembly state of one character's stream (see SampleAssembler)."""

    def __init__(self, owner: "SampleAssembler"):
        self.owner = owner
        self.newest: Optional[int] = None
        self.pending: dict[int, _Parts] = {}
        self.behind: dict[int, _Parts] = {}
        self.finished: OrderedDict[int, dict[tuple[int, int], int]] = OrderedDict()

    def push(self, dg: Datagram, arrival_time: Optional[float]) -> list[StreamSample]:
        h = dg.header
        st = self.owner.stats
        c = h.sample_counter
        key = (h.message_type, h.datagram_index)
        finished = self.finished.get(c)
        if finished is not None:
            seen = finished.get(key)
            if seen is None:
                finished[key] = dg.digest
                st.late_parts += 1
                return []
            if seen == dg.digest:
                st.duplicates += 1
                return []
            # Same counters, other content: a restarted sender, or junk.
            return self._push_behind(dg, arrival_time)
        if self.newest is not None and c < self.newest:
            return self._push_behind(dg, arrival_time)
        parts = self.pending.get(c)
        if parts is None:
            if len(self.pending) >= self.owner.max_pending:
                del self.pending[next(iter(self.pending))]
                st.incomplete += 1
            parts = self.pending[c] = _Parts(arrival_time)
        result = parts.add(dg)
        if result == "duplicate":
            st.duplicates += 1
            return []
        if result in ("inconsistent", "conflict"):
            st.count_bad_sample("inconsistent_part" if result == "inconsistent"
                                else "conflicting_part")
            return []
        if parts.complete(self.owner.required):
            return self._finish(c, arrival_time)
        return []

    def _push_behind(self, dg: Datagram, arrival_time: Optional[float]) -> list[StreamSample]:
        st = self.owner.stats
        required = self.owner.required
        c = dg.header.sample_counter
        parts = self.behind.get(c)
        if parts is None:
            if len(self.behind) >= self.owner.max_pending:
                del self.behind[next(iter(self.behind))]
            parts = self.behind[c] = _Parts(arrival_time)
        result = parts.add(dg)
        if result == "duplicate":
            st.duplicates += 1
            return []
        st.out_of_order += 1
        if result != "ok":
            return []
        complete = [k for k, p in self.behind.items() if p.complete(required)]
        if len(complete) < self.owner.restart_samples:
            return []
        # The sender restarted: what arrived behind is the new stream.
        st.restarts += 1
        st.out_of_order -= sum(p.num_datagrams for p in self.behind.values())
        st.incomplete += len(self.pending)
        behind = dict(sorted(self.behind.items()))
        self.newest = None
        self.behind = {}
        self.finished.clear()
        self.pending = behind
        out: list[StreamSample] = []
        for k in list(behind):
            p = self.pending.get(k)
            if p is not None and p.complete(required):
                out += self._finish(k, arrival_time)
        return out

    def _finish(self, c: int, arrival_time: Optional[float]) -> list[StreamSample]:
        st = self.owner.stats
        parts = self.pending.pop(c)
        self.finished[c] = parts.digests()
        while len(self.finished) > self.owner.history:
            self.finished.popitem(last=False)
        try:
            frame = _frame_from_parts(parts, c)
        except _SampleError as e:
            st.count_bad_sample(e.reason)
            return []
        if self.newest is not None and c > self.newest + 1:
            st.lost += c - self.newest - 1
        self.newest = c
        for k in [k for k in self.pending if k < c]:
            del self.pending[k]
            st.incomplete += 1
        self.behind.clear()
        st.samples += 1
        clock = parts.payloads(TIME_CODE)[0].seconds if parts.has(TIME_CODE) else None
        h = parts.header()
        return [StreamSample(frame=frame, sample_counter=c, character_id=h.character_id,
                             time_code_ms=h.time_code_ms, clock_time_s=clock,
                             first_arrival_time=parts.first_arrival,
                             arrival_time=arrival_time)]


class SampleAssembler:
    """Reassembles decoded datagrams into complete samples.

    Parts are keyed by (character ID, sample counter, message type, datagram
    index); a sample is emitted as soon as every message of `required_types`
    has all its datagrams. Rules (counted in `stats`, see StreamStats):
    - character_id: only that character is accepted. None: every character
      is assembled until one completes a sample; from then on only that one
      is accepted (so one stray datagram cannot capture the filter).
    - a datagram of a finished sample: a duplicate if seen before, else a
      late part; of an unfinished sample older than the newest emitted one:
      out of order, dropped. Emitting counter c after n counts c - n - 1 lost.
    - restart: when `restart_samples` complete samples have arrived behind
      the newest emitted one with none emitted meanwhile, the sender has
      restarted its counter: the state resets and those samples are emitted
      in order (their datagrams are then no longer counted out of order).
      A single stray old datagram never triggers a reset. (A restart whose
      new counter lands ahead of the old one is seen as lost samples.)
    - at most `max_pending` unfinished samples are kept per character (the
      oldest-started is abandoned, counted incomplete); `history` finished
      counters are remembered for duplicate detection.
    """

    MAX_CANDIDATE_CHARACTERS = 8

    def __init__(self, character_id: Optional[int] = None,
                 required_types: Iterable[int] = REQUIRED_FOR_FRAME, *,
                 max_pending: int = 32, restart_samples: int = 2,
                 history: int = 256, stats: Optional[StreamStats] = None):
        self.required = frozenset(required_types)
        if not self.required or not self.required <= {POSE_QUATERNION, JOINT_ANGLES,
                                                      CENTER_OF_MASS, TIME_CODE}:
            raise ConfigError(f"required types must be a non-empty subset of"
                             f" 02, 20, 24, 25, got {sorted(self.required)}")
        self.character_id_filter = character_id
        self.max_pending = max(1, max_pending)
        self.restart_samples = max(1, restart_samples)
        self.history = max(1, history)
        self.stats = stats if stats is not None else StreamStats()
        self._character: Optional[int] = character_id
        self._streams: dict[int, _CharacterStream] = {}

    def reset(self) -> None:
        """Forget the stream (keeps the counters and the character accepted)."""
        self._streams.clear()

    @property
    def character_id(self) -> Optional[int]:
        """The character accepted (None until one completes a sample when
        unfiltered)."""
        return self._character

    @property
    def newest_counter(self) -> Optional[int]:
        s = self._streams.get(self._character) if self._character is not None else None
        return None if s is None else s.newest

    def push(self, dg: Datagram, arrival_time: Optional[float] = None) -> list[StreamSample]:
        """Feed one decoded datagram; returns the samples it completes (usually
        none or one, several after a restart), oldest first."""
        if dg.payload is None:
            return []
        char = dg.header.character_id
        if self._character is not None and char != self._character:
            self.stats.other_character += 1
            return []
        stream = self._streams.get(char)
        if stream is None:
            if len(self._streams) >= self.MAX_CANDIDATE_CHARACTERS:
                del self._streams[next(iter(self._streams))]
            stream = self._streams[char] = _CharacterStream(self)
        out = stream.push(dg, arrival_time)
        if out and self._character is None:
            self._character = char
            self._streams = {char: stream}
        return out


class StreamDecoder:
    """Bytes in, complete samples out, every problem counted in `stats`.

    `handle_datagram` never raises: malformed datagrams are counted in
    stats.rejected by reason; an unexpected internal error (a bug) is counted
    as rejected["internal_error"] instead of escaping. Not thread-safe: the
    caller serialises calls (MvnReceiver holds a lock).
    """

    def __init__(self, character_id: Optional[int] = None,
                 required_types: Iterable[int] = REQUIRED_FOR_FRAME, **assembler_kwargs):
        self.stats = StreamStats()
        self.assembler = SampleAssembler(character_id, required_types,
                                         stats=self.stats, **assembler_kwargs)

    def handle_datagram(self, data: bytes,
                        arrival_time: Optional[float] = None) -> list[StreamSample]:
        """Decode and assemble one datagram; returns the samples it completes."""
        st = self.stats
        st.datagrams += 1
        try:
            st.bytes += len(data)
            dg = decode_datagram(data)
        except DatagramError as e:
            st.count_rejected(e.reason)
            return []
        except Exception:  # noqa: BLE001 - a bug must not kill the receiver
            st.count_rejected("internal_error")
            return []
        if dg.payload is None:
            st.unknown_type += 1
            return []
        st.accepted += 1
        try:
            return self.assembler.push(dg, arrival_time)
        except Exception:  # noqa: BLE001
            st.count_bad_sample("internal_error")
            return []


def clock_time_of_day(unix_time_s: float) -> float:
    """Seconds of the (UTC) day [s] of a time.time() value: what a sender
    writes in the type-25 time code."""
    return math.fmod(unix_time_s, SECONDS_PER_DAY)


def clock_latency_s(sample: StreamSample, unix_time_s: float) -> Optional[float]:
    """Age [s] of a sample by the sender's type-25 clock at `unix_time_s`
    (time.time() on the same clock; 1 ms resolution), or None without one."""
    if sample.clock_time_s is None:
        return None
    d = clock_time_of_day(unix_time_s) - sample.clock_time_s
    return (d + SECONDS_PER_DAY / 2) % SECONDS_PER_DAY - SECONDS_PER_DAY / 2
