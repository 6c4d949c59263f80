"""Reader of the Xsens-to-YARP dumps (shared/data/yarp/<take>/).

A take is a folder with three streams, each `STREAM/data.log` (+ `info.log`)
written by its own yarpdatadumper. Every data line is
  `<envelope counter> <unix time [s]> <values...>`
(the counter is -1 in all the real dumps: no envelope):
- jointAngles: 66 values, 22 MVN joints x (x, y, z) [deg];
- pos: 161 values, 23 segments x (px py pz [m], qw qx qy qz), the quaternion
  multiplied by 180/pi by the streamer (norm 57.2958): normalised here;
- COM: 3 values, the body centre of mass [m].
`info.log` names the YARP port the dumper was connected to
(`/xsens/JointAngles`, `/xsens/PoseQuaternion`, `/xsens/COM`) and logs
[dis]connections; the reader checks the port and reports a disconnection that
falls inside the recorded span.

The three dumpers' clocks do not agree (in 5 of the 14 real takes the streams
start minutes apart). As the YARP player does, each stream is aligned on its
own first sample, then all are resampled onto one uniform time base over
their common span: linear interpolation for positions, CoM and joint angles
(unwrapped), normalised lerp for quaternions after a hemisphere fix.
Dropped-sample gaps are bridged by that interpolation and listed in
`metadata["gaps"]`.
"""

from __future__ import annotations

import re
import warnings
from pathlib import Path
from typing import Optional, Union

import numpy as np

from ..errors import MotionDataError
from .joint_angles import joint_angles_from_orientations
from .model import (
    NUM_JOINTS,
    NUM_SEGMENTS,
    CalibrationFrame,
    HumanMotion,
    normalize_quaternions,
    pelvis_height_above_ground,
)
from .mvnx import ground_height

PathLike = Union[str, Path]

# stream folder -> (YARP port, number of values after counter and time, layout)
STREAMS: dict[str, tuple[str, int, str]] = {
    "jointAngles": ("/xsens/JointAngles", 3 * NUM_JOINTS,
                    "22 joints x (x, y, z) [deg]"),
    "pos": ("/xsens/PoseQuaternion", 7 * NUM_SEGMENTS,
            "23 segments x (px py pz [m], qw qx qy qz x 180/pi)"),
    "COM": ("/xsens/COM", 3, "centre of mass x y z [m]"),
}
# A step longer than this many median steps (and > 50 ms) is a gap.
GAP_FACTOR = 4.0
GAP_MIN_S = 0.05
# Gaps at least this long also raise a warning.
GAP_WARN_S = 0.5
_INFO_LINE = re.compile(r"^\[([0-9.eE+-]+)\]\s+(\S+)\s+\[(\w+)\]")


def read_stream(path: PathLike, n_values: int, layout: str = "") -> tuple[np.ndarray, np.ndarray]:
    """One dumper's data.log -> (t [s] absolute, (N, n_values) values).

    Each line must hold exactly 2 + n_values numbers; the time must strictly
    increase. Raises MotionDataError naming the file and the line number.
    """
    path = Path(path)
    if not path.is_file():
        raise MotionDataError(f"{path}: missing YARP dump stream file")
    want = n_values + 2
    rows: list[list[str]] = []
    with path.open("r", encoding="utf-8", errors="replace") as fh:
        for lineno, line in enumerate(fh, start=1):
            parts = line.split()
            if not parts:
                continue
            if len(parts) != want:
                raise MotionDataError(
                    f"{path}: line {lineno} has {len(parts)} values, expected {want}"
                    f" (envelope counter, time [s], {layout or f'{n_values} values'})")
            rows.append(parts)
            rows[-1].append(str(lineno))
    if not rows:
        raise MotionDataError(f"{path}: no data lines")
    try:
        a = np.array(rows, dtype=float)
    except ValueError:
        for r in rows:
            for p in r[:-1]:
                try:
                    float(p)
                except ValueError:
                    raise MotionDataError(
                        f"{path}: line {r[-1]} has a non-numeric value {p!r}") from None
        raise
    lines = a[:, -1].astype(int)
    t = a[:, 1]
    values = a[:, 2:-1]
    bad = ~np.isfinite(a[:, :-1]).all(axis=1)
    if bad.any():
        raise MotionDataError(f"{path}: line {lines[bad][0]} has a non-finite value")
    dt = np.diff(t)
    if np.any(dt <= 0):
        i = int(np.argmax(dt <= 0)) + 1
        how = "repeats" if dt[i - 1] == 0 else "goes backwards"
        raise MotionDataError(
            f"{path}: time {how} at line {lines[i]} ({t[i - 1]:.6f} s then {t[i]:.6f} s)")
    return t, values


def read_info(path: PathLike) -> list[tuple[float, str, str]]:
    """A dumper's info.log -> [(unix time [s], port, event)], event
    'connected' / 'disconnected'. Missing file -> []."""
    path = Path(path)
    if not path.is_file():
        return []
    events = []
    for line in path.read_text(encoding="utf-8", errors="replace").splitlines():
        m = _INFO_LINE.match(line.strip())
        if m:
            events.append((float(m.group(1)), m.group(2), m.group(3)))
    return events


def _gaps(t: np.ndarray) -> list[tuple[float, float]]:
    """(start [s, aligned], length [s]) of the steps that are gaps."""
    if t.size < 3:
        return []
    dt = np.diff(t)
    thr = max(GAP_FACTOR * float(np.median(dt)), GAP_MIN_S)
    return [(float(t[i] - t[0]), float(dt[i])) for i in np.flatnonzero(dt > thr)]


def _hemisphere_fix(q: np.ndarray) -> np.ndarray:
    """(N, S, 4): flip signs so that consecutive samples have q_i . q_{i-1} >= 0."""
    q = q.copy()
    dots = np.einsum("nsk,nsk->ns", q[1:], q[:-1])
    flips = np.cumprod(np.where(dots < 0, -1.0, 1.0), axis=0)
    q[1:] *= flips[..., None]
    return q


def _interp(t_new: np.ndarray, t: np.ndarray, v: np.ndarray) -> np.ndarray:
    """Linear interpolation of every column of v (N, ...) onto t_new."""
    flat = v.reshape(v.shape[0], -1)
    out = np.empty((t_new.size, flat.shape[1]))
    for j in range(flat.shape[1]):
        out[:, j] = np.interp(t_new, t, flat[:, j])
    return out.reshape((t_new.size,) + v.shape[1:])


def read_yarp_dump(folder: PathLike, rate_hz: Optional[float] = None, *,
                   calibration_kind: Optional[str] = None) -> HumanMotion:
    """Read one take folder into a HumanMotion.

    rate_hz: the output rate [Hz]; default the jointAngles stream's mean rate
      ((N-1) / span). calibration_kind: kind of the first frame, which stands
      for the calibration pose (default "npose" for takes named N*, "tpose"
      for T*, else "first-frame"); its joint angles are the measured ones.
    ground_z = lowest foot/toe segment z of the first frame; the pelvis height
    is measured above it. Raises MotionDataError naming the file.
    """
    folder = Path(folder)
    if not folder.is_dir():
        raise MotionDataError(f"{folder}: not a YARP dump folder")
    raw: dict[str, tuple[np.ndarray, np.ndarray]] = {}
    info: dict = {"format": "yarp-dump", "take": folder.name, "streams": {}}
    for name, (port, n_values, layout) in STREAMS.items():
        data = folder / name / "data.log"
        t, v = read_stream(data, n_values, layout)
        events = read_info(folder / name / "info.log")
        ports = {p for _, p, _ in events}
        if ports and port not in ports:
            raise MotionDataError(
                f"{folder / name / 'info.log'}: the dumper was connected to"
                f" {sorted(ports)}, expected {port} for the {name} stream")
        inside = [(round(float(tt - t[0]), 3), ev) for tt, _, ev in events
                  if ev == "disconnected" and t[0] <= tt <= t[-1]]
        gaps = _gaps(t)
        for start, length in gaps:
            if length >= GAP_WARN_S:
                warnings.warn(f"{data}: no sample for {length:.2f} s at t={start:.2f} s"
                              " (bridged by interpolation)", stacklevel=2)
        info["streams"][name] = {
            "samples": int(t.size), "start_unix_s": float(t[0]),
            "span_s": float(t[-1] - t[0]),
            "mean_rate_hz": float((t.size - 1) / (t[-1] - t[0])) if t.size > 1 else 0.0,
            "median_rate_hz": float(1.0 / np.median(np.diff(t))) if t.size > 1 else 0.0,
            "gaps": gaps, "disconnections_inside": inside}
        raw[name] = (t - t[0], v)

    t_j, ja_deg = raw["jointAngles"]
    t_p, pos = raw["pos"]
    t_c, com = raw["COM"]
    span = min(t_j[-1], t_p[-1], t_c[-1])
    if rate_hz is None:
        if t_j.size < 2:
            raise MotionDataError(f"{folder}: a single jointAngles sample, no rate")
        rate_hz = (t_j.size - 1) / t_j[-1]
    if not (np.isfinite(rate_hz) and rate_hz > 0):
        raise MotionDataError(f"{folder}: rate must be positive, got {rate_hz}")
    n = int(np.floor(span * rate_hz + 1e-9)) + 1
    t = np.arange(n) / rate_hz

    # joint angles: unwrap (degrees) so interpolation never crosses +-180
    ja_unwrapped = np.unwrap(ja_deg, period=360.0, axis=0)
    ja = _interp(t, t_j, ja_unwrapped)
    ja = (ja + 180.0) % 360.0 - 180.0
    joint_angles = np.radians(ja).reshape(n, NUM_JOINTS, 3)
    pos = pos.reshape(-1, NUM_SEGMENTS, 7)
    q_raw = pos[..., 3:]
    norms = np.linalg.norm(q_raw, axis=-1)
    if np.any(norms == 0):
        i = int(np.argwhere(norms == 0)[0][0])
        raise MotionDataError(f"{folder / 'pos' / 'data.log'}: zero quaternion in sample {i}")
    q = _hemisphere_fix(q_raw / norms[..., None])
    quat = normalize_quaternions(_interp(t, t_p, q))
    p_WS = _interp(t, t_p, pos[..., :3])
    p_WCoM = _interp(t, t_c, com)

    kind = calibration_kind
    if kind is None:
        kind = {"N": "npose", "T": "tpose"}.get(folder.name[:1], "first-frame")
    ground_z = ground_height(p_WS[0])
    calibration = CalibrationFrame(
        kind=kind, p_WS=p_WS[0].copy(), quat_WS=quat[0].copy(),
        pelvis_height=pelvis_height_above_ground(p_WS[0], ground_z),
        joint_angles=joint_angles[0].copy())
    jq = joint_angles_from_orientations(quat)
    d = np.degrees((jq - joint_angles + np.pi) % (2 * np.pi) - np.pi)
    info.update(
        quaternion_scale=float(np.median(norms)),
        common_span_s=float(span),
        # How well the pos stream's orientations reproduce the jointAngles
        # stream after the first-sample alignment: ~0.001 deg when the
        # dumpers shared a clock, 0.1-0.3 deg when they did not (a residual
        # lag of up to ~0.2 s between the streams).
        orientation_vs_joint_angle_median_deg=float(np.median(np.abs(d))),
        start_unix_ms=1000.0 * info["streams"]["jointAngles"]["start_unix_s"])
    return HumanMotion(
        t=t, joint_angles=joint_angles, p_WS=p_WS, quat_WS=quat, p_WCoM=p_WCoM,
        source=str(folder), rate_hz=float(rate_hz), foot_contacts=None,
        calibration=calibration, ground_z=ground_z, metadata=info)


__all__ = ["read_yarp_dump", "read_stream", "read_info", "STREAMS"]
