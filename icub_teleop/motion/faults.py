"""Fault injection, reproducible from the command line.

A spec is a comma-separated list, e.g.
    "loss=0.1,dropout=0.5@3.0,reorder=0.05,duplicate=0.02,restart@4.0,seed=7"

Keys (probabilities in [0, 1], times in seconds of stream time, i.e. of the
motion time as sent from its first sample, loops included):

Stream faults
- loss=P         each datagram is dropped with probability P (replay: each
                 sample)
- duplicate=P    each datagram is sent twice with probability P
- reorder=P      each datagram is held back with probability P and sent after
                 1..reorder_depth later datagrams
- reorder_depth=N  (default 6, more than one sample's datagrams)
- burst=P        per sample, with probability P the sender stalls: this and
                 the next burst_len - 1 samples are held back and then sent
                 all at once (Wi-Fi bunching)
- burst_len=N    (default 12 samples, 50 ms at 240 Hz)
- dropout=D@T    nothing is sent for D seconds from time T (repeatable)
- restart@T      the sender restarts at time T: sample counter and time code
                 start again from 0 (repeatable)

Data faults (per sample, at most one per sample: their probabilities must sum
to at most 1)
- nan=P          one value is replaced by NaN (stream: a position of the
                 pose message)
- inf=P          one value is replaced by +-inf (stream: a joint angle)
- jump=P         one joint angle is offset by jump_deg, wrapped into
                 (-180, 180] deg (physically impossible; decoders accept it)
- jump_deg=X     (default 90; the mapper's default threshold is 30 deg per
                 240 Hz sample, scaled by the sample interval)
- quat=P         one segment quaternion is scaled by 1.5 (far from unit)
- far=P          one segment position is moved by far_m metres
- far_m=X        (default 5)

- seed=N         random seed (default 0): the same spec gives the same faults

Two injectors read a spec:
- `StreamFaultInjector(spec)`: the datagram hook of an `MvnSender`
  (`icub-teleop stream --fault`). The decoder rejects NaN, inf and non-unit
  quaternions (StreamStats.rejected); jumps and far segments reach the mapper.
- `apply_replay_faults(motion, spec, t_start)`: a `FaultyMotion` for the
  replay MvnSource (`icub-teleop run --fault`). HumanMotion refuses non-finite
  data on construction, so the clean recording is kept and the faults are
  applied when a sample is read (`FaultyMotion.frame(i)`): lost and dropped
  samples are never delivered (`index_at` skips them, the source goes stale),
  a restart re-bases the frames' time stamps and indices, data faults corrupt
  the frame handed out. duplicate, reorder and burst are datagram faults and
  only exist in the stream.
"""

from __future__ import annotations

import dataclasses
import math
import struct
from dataclasses import dataclass
from typing import Optional, Union

import numpy as np

from ..errors import FaultSpecError
from .model import HumanFrame, HumanMotion
from .protocol import HEADER_SIZE, JOINT_ANGLES, POSE_QUATERNION

_PROBABILITIES = ("loss", "duplicate", "reorder", "burst", "nan", "inf", "jump", "quat", "far")
# mutually exclusive per sample, drawn with one random number in this order
DATA_FAULTS = ("nan", "inf", "jump", "quat", "far")
STREAM_ONLY = ("duplicate", "reorder", "burst")
_INTEGERS = {"reorder_depth": 1, "burst_len": 1, "seed": 0}  # name -> minimum
_ALIASES = {"dup": "duplicate", "drop": "loss"}
QUAT_FAULT_SCALE = 1.5  # quat=P multiplies one quaternion by this


@dataclass(frozen=True)
class FaultSpec:
    """What faults to inject (see the module docstring for the syntax)."""

    loss: float = 0.0
    duplicate: float = 0.0
    reorder: float = 0.0
    reorder_depth: int = 6
    burst: float = 0.0
    burst_len: int = 12
    nan: float = 0.0
    inf: float = 0.0
    jump: float = 0.0
    jump_deg: float = 90.0
    quat: float = 0.0
    far: float = 0.0
    far_m: float = 5.0
    dropouts: tuple[tuple[float, float], ...] = ()  # (start [s], duration [s])
    restarts: tuple[float, ...] = ()  # [s]
    seed: int = 0

    @classmethod
    def parse(cls, text: Optional[str]) -> "FaultSpec":
        """Parse "key=value,key=value@time,key@time,..."; ValueError naming
        the bad entry."""
        values: dict = {}
        dropouts: list[tuple[float, float]] = []
        restarts: list[float] = []
        known = sorted(set(_PROBABILITIES) | set(_INTEGERS) | {"jump_deg", "far_m", "dropout",
                                                               "restart"})
        for raw in (text or "").split(","):
            entry = raw.strip()
            if not entry:
                continue
            key, _, value = entry.partition("=")
            at = None
            if "@" in (value or key):
                if value:
                    value, _, at = value.partition("@")
                else:
                    key, _, at = key.partition("@")
            key = _ALIASES.get(key.strip(), key.strip())

            def number(s, what=entry):
                try:
                    x = float(s)
                except (TypeError, ValueError):
                    raise FaultSpecError(f"fault spec {text!r}: {what!r} needs a number") from None
                if not math.isfinite(x):
                    raise FaultSpecError(f"fault spec {text!r}: {what!r} is not finite")
                return x

            if key in _PROBABILITIES:
                p = number(value)
                if not 0.0 <= p <= 1.0 or at is not None:
                    raise FaultSpecError(f"fault spec {text!r}: {entry!r} must be"
                                     f" {key}=P with P in [0, 1]")
                values[key] = p
            elif key == "dropout":
                if at is None:
                    raise FaultSpecError(f"fault spec {text!r}: {entry!r} must be"
                                     f" dropout=DURATION@TIME")
                d, t0 = number(value), number(at)
                if d <= 0 or t0 < 0:
                    raise FaultSpecError(f"fault spec {text!r}: {entry!r} needs a positive"
                                     f" duration and a time >= 0")
                dropouts.append((t0, d))
            elif key == "restart":
                if at is None or value:
                    raise FaultSpecError(f"fault spec {text!r}: {entry!r} must be restart@TIME")
                t0 = number(at)
                if t0 < 0:
                    raise FaultSpecError(f"fault spec {text!r}: {entry!r} needs a time >= 0")
                restarts.append(t0)
            elif key in _INTEGERS:
                x = number(value)
                if x != int(x) or x < _INTEGERS[key] or at is not None:
                    raise FaultSpecError(f"fault spec {text!r}: {entry!r} needs an integer"
                                     f" >= {_INTEGERS[key]}")
                values[key] = int(x)
            elif key in ("jump_deg", "far_m"):
                x = number(value)
                if x <= 0 or at is not None:
                    raise FaultSpecError(f"fault spec {text!r}: {entry!r} must be {key}=X, X > 0")
                values[key] = x
            else:
                raise FaultSpecError(f"fault spec {text!r}: unknown fault {key!r}"
                                 f" (known: {', '.join(known)})")
        if sum(values.get(k, 0.0) for k in DATA_FAULTS) > 1.0 + 1e-12:
            raise FaultSpecError(f"fault spec {text!r}: the data fault probabilities"
                             f" ({', '.join(DATA_FAULTS)}) must sum to at most 1")
        return cls(dropouts=tuple(sorted(dropouts)), restarts=tuple(sorted(restarts)),
                   **values)

    def is_empty(self) -> bool:
        return not (any(getattr(self, k) > 0 for k in _PROBABILITIES)
                    or self.dropouts or self.restarts)

    def has_data_faults(self) -> bool:
        return any(getattr(self, k) > 0 for k in DATA_FAULTS)

    def in_dropout(self, t: float) -> bool:
        return any(t0 <= t < t0 + d for t0, d in self.dropouts)

    def describe(self) -> str:
        """The spec in the syntax `parse` reads."""
        parts = [f"{k}={getattr(self, k):g}" for k in _PROBABILITIES if getattr(self, k) > 0]
        d = FaultSpec()
        for k, used in (("reorder_depth", self.reorder), ("burst_len", self.burst)):
            if used > 0 and getattr(self, k) != getattr(d, k):
                parts.append(f"{k}={getattr(self, k)}")
        for k, used in (("jump_deg", self.jump), ("far_m", self.far)):
            if used > 0 and getattr(self, k) != getattr(d, k):
                parts.append(f"{k}={getattr(self, k):g}")
        parts += [f"dropout={d:g}@{t0:g}" for t0, d in self.dropouts]
        parts += [f"restart@{t0:g}" for t0 in self.restarts]
        if parts and self.seed:
            parts.append(f"seed={self.seed}")
        return ",".join(parts) or "none"

    def draw_data_fault(self, rng: np.random.Generator) -> Optional[str]:
        """One data fault (DATA_FAULTS name) or None for a sample; draws one
        random number only when the spec has data faults."""
        if not self.has_data_faults():
            return None
        u = rng.random()
        acc = 0.0
        for k in DATA_FAULTS:
            acc += getattr(self, k)
            if u < acc:
                return k
        return None


@dataclass
class FaultCounts:
    """What an injector did: datagrams unless said otherwise (samples: the
    *_samples fields, restarts, bursts; a replay counts samples throughout,
    `lost` included)."""

    datagrams_in: int = 0
    datagrams_out: int = 0
    lost: int = 0
    duplicated: int = 0
    reordered: int = 0
    dropout: int = 0  # datagrams not sent inside dropout windows
    dropout_samples: int = 0
    lost_samples: int = 0  # samples with at least one datagram lost (stream)
    nan_samples: int = 0
    inf_samples: int = 0
    jump_samples: int = 0
    quat_samples: int = 0
    far_samples: int = 0
    burst_samples: int = 0  # samples held back in bursts
    bursts: int = 0
    restarts: int = 0

    def as_dict(self) -> dict:
        return dataclasses.asdict(self)


_COUNTER = struct.Struct(">I")  # sample counter at byte 6, time code at byte 12
_F32 = struct.Struct(">f")


def _wrap_deg(x: float) -> float:
    """x [deg] wrapped into (-180, 180]."""
    return 180.0 - ((180.0 - x) % 360.0)


class StreamFaultInjector:
    """Datagram hook for MvnSender: `injector(datagrams, stream_time_s)` takes
    the datagrams of one sample and returns those to send now; `flush()`
    returns datagrams still held back (reordering, a burst) at the end of a
    stream. Seeded: the same spec and seed give the same faults."""

    def __init__(self, spec: FaultSpec, seed: Optional[int] = None):
        self.spec = spec
        self.rng = np.random.default_rng(spec.seed if seed is None else seed)
        self.counts = FaultCounts()
        self._held: list[list] = []  # [datagrams still to pass, bytes]
        self._burst: list[bytes] = []  # datagrams of a burst being held
        self._burst_left = 0  # samples still to hold in the current burst
        self._restarts_done = 0
        self._counter_offset = 0
        self._time_offset_ms = 0

    def __call__(self, datagrams: list[bytes], stream_time_s: float) -> list[bytes]:
        spec, rng, n = self.spec, self.rng, self.counts
        n.datagrams_in += len(datagrams)
        dgs = [bytearray(d) for d in datagrams]
        # Restart: from this sample on, counter and time code start from 0.
        while (self._restarts_done < len(spec.restarts)
               and stream_time_s >= spec.restarts[self._restarts_done]):
            self._restarts_done += 1
            n.restarts += 1
            if dgs:
                self._counter_offset = _COUNTER.unpack_from(dgs[0], 6)[0]
                self._time_offset_ms = _COUNTER.unpack_from(dgs[0], 12)[0]
        if self._counter_offset or self._time_offset_ms:
            for d in dgs:
                c = _COUNTER.unpack_from(d, 6)[0]
                tc = _COUNTER.unpack_from(d, 12)[0]
                _COUNTER.pack_into(d, 6, max(0, c - self._counter_offset))
                _COUNTER.pack_into(d, 12, max(0, tc - self._time_offset_ms))
        if spec.in_dropout(stream_time_s):
            n.dropout += len(dgs)
            n.dropout_samples += 1
            out = self._release(len(dgs))
            n.datagrams_out += len(out)
            return out
        fault = spec.draw_data_fault(rng)
        if fault is not None and self._corrupt_sample(dgs, fault):
            setattr(n, f"{fault}_samples", getattr(n, f"{fault}_samples") + 1)
        out: list[bytes] = []
        damaged = False
        for d in dgs:
            out += self._release(1)
            if spec.loss > 0 and rng.random() < spec.loss:
                n.lost += 1
                damaged = True
                continue
            copies = 2 if spec.duplicate > 0 and rng.random() < spec.duplicate else 1
            n.duplicated += copies - 1
            for _ in range(copies):
                if spec.reorder > 0 and rng.random() < spec.reorder:
                    n.reordered += 1
                    self._held.append([int(rng.integers(1, spec.reorder_depth + 1)),
                                       bytes(d)])
                else:
                    out.append(bytes(d))
        n.lost_samples += int(damaged)
        out = self._bunch(out)
        n.datagrams_out += len(out)
        return out

    def _bunch(self, out: list[bytes]) -> list[bytes]:
        """Burst: hold this sample's datagrams while a burst lasts; the last
        sample of the burst releases them all."""
        spec, n = self.spec, self.counts
        if self._burst_left == 0 and spec.burst > 0 and self.rng.random() < spec.burst:
            self._burst_left = spec.burst_len
            n.bursts += 1
        if self._burst_left == 0:
            return out
        self._burst_left -= 1
        self._burst += out
        if self._burst_left > 0:
            n.burst_samples += 1
            return []
        released, self._burst = self._burst, []
        return released

    def _release(self, passed: int) -> list[bytes]:
        """Count `passed` datagrams going by; return the held ones now due."""
        due, keep = [], []
        for h in self._held:
            h[0] -= passed
            (due if h[0] <= 0 else keep).append(h)
        self._held = keep
        return [h[1] for h in due]

    def flush(self) -> list[bytes]:
        """Datagrams still held back, to send at the end of the stream."""
        out = self._burst + [h[1] for h in self._held]
        self._held, self._burst, self._burst_left = [], [], 0
        self.counts.datagrams_out += len(out)
        return out

    def _corrupt_sample(self, dgs: list[bytearray], fault: str) -> bool:
        spec = self.spec
        if fault == "nan":  # a position x of the pose message
            return self._corrupt(dgs, POSE_QUATERNION, 4, 1, lambda v: [float("nan")])
        if fault == "inf":  # a joint angle x
            sign = 1.0 if self.rng.random() < 0.5 else -1.0
            return self._corrupt(dgs, JOINT_ANGLES, 8, 1, lambda v: [sign * math.inf])
        if fault == "jump":
            axis = int(self.rng.integers(0, 3))
            return self._corrupt(dgs, JOINT_ANGLES, 8 + 4 * axis, 1,
                                 lambda v: [_wrap_deg(v[0] + spec.jump_deg)])
        if fault == "quat":
            return self._corrupt(dgs, POSE_QUATERNION, 16, 4,
                                 lambda v: [QUAT_FAULT_SCALE * x for x in v])
        if fault == "far":
            u = _unit_vector(self.rng)
            return self._corrupt(dgs, POSE_QUATERNION, 4, 3,
                                 lambda v: [x + spec.far_m * ui for x, ui in zip(v, u)])
        raise ValueError(f"unknown data fault {fault!r}")

    def _corrupt(self, dgs: list[bytearray], message_type: int, float_offset: int,
                 count: int, change) -> bool:
        """Change `count` f32s of one item of the first datagram of
        `message_type`, from `float_offset` bytes into a random item."""
        tag = b"%02d" % message_type
        for d in dgs:
            if bytes(d[4:6]) == tag and d[11] > 0:
                size = (len(d) - HEADER_SIZE) // d[11]
                k = int(self.rng.integers(0, d[11]))
                at = HEADER_SIZE + k * size + float_offset
                values = [_F32.unpack_from(d, at + 4 * j)[0] for j in range(count)]
                for j, x in enumerate(change(values)):
                    _F32.pack_into(d, at + 4 * j, x)
                return True
        return False


def _unit_vector(rng: np.random.Generator) -> np.ndarray:
    v = rng.normal(size=3)
    return v / max(float(np.linalg.norm(v)), 1e-12)


# ---------------------------------------------------------------- replay
@dataclass(frozen=True)
class ReplayFaultPlan:
    """The faults of a replay, decided once per sample (seeded).

    delivered: (N,) bool, the sample reaches the source (not lost, not in a
      dropout). fault: (N,) DATA_FAULTS name or "" per sample. where: (N,)
      a random draw per sample (which value/segment/axis). direction: (N, 3)
      unit vectors (far). restart_from: (N,) index of the sample the time
      base restarted at (-1: none). stream_time: (N,) [s] sample time minus
      the first sample's minus t_start (faults apply at >= 0).
    """

    spec: FaultSpec
    delivered: np.ndarray
    fault: np.ndarray
    where: np.ndarray
    direction: np.ndarray
    restart_from: np.ndarray
    stream_time: np.ndarray

    def counts(self, until_s: Optional[float] = None) -> FaultCounts:
        """What the plan injects into samples up to stream time until_s [s]
        (default all): lost, dropout_samples and *_samples count samples."""
        sel = self.stream_time >= 0.0
        if until_s is not None:
            sel &= self.stream_time <= until_s + 1e-9
        dropout = np.array([self.spec.in_dropout(float(s)) for s in self.stream_time])
        n = FaultCounts()
        n.dropout_samples = int(np.sum(sel & dropout))
        n.lost = n.lost_samples = int(np.sum(sel & ~dropout & ~self.delivered))
        ok = sel & self.delivered
        for k in DATA_FAULTS:
            setattr(n, f"{k}_samples", int(np.sum(ok & (self.fault == k))))
        restarts = np.unique(self.restart_from[sel & (self.restart_from >= 0)])
        n.restarts = int(restarts.size)
        return n


def check_replay_spec(spec: FaultSpec) -> None:
    """Raises FaultSpecError when `spec` holds network (datagram) faults,
    which only a stream can take."""
    bad = [k for k in STREAM_ONLY if getattr(spec, k) > 0]
    if bad:
        raise FaultSpecError(f"fault spec {spec.describe()!r}: {', '.join(bad)} are network"
                             f" (datagram) faults; inject them into a stream with"
                             f" `icub-teleop stream --fault` and run with --input udp://...")


def plan_replay_faults(motion: HumanMotion, spec: FaultSpec, t_start: float = 0.0
                       ) -> ReplayFaultPlan:
    """Decide the faults of each sample of `motion`; times of the spec count
    from the first sample plus t_start [s] (a lead-in is never faulted; the
    first sample is always delivered clean)."""
    check_replay_spec(spec)
    rng = np.random.default_rng(spec.seed)
    n = motion.num_samples
    s = np.asarray(motion.t, dtype=float) - float(motion.t[0]) - float(t_start)
    delivered = np.ones(n, dtype=bool)
    fault = np.full(n, "", dtype=object)
    where = rng.random(n)
    direction = np.array([_unit_vector(rng) for _ in range(n)]) if spec.far > 0 \
        else np.zeros((n, 3))
    restart_from = np.full(n, -1, dtype=np.int64)
    for k in range(1, n):
        if s[k] < 0.0:
            continue
        if spec.in_dropout(float(s[k])) or (spec.loss > 0 and rng.random() < spec.loss):
            delivered[k] = False
            continue
        fault[k] = spec.draw_data_fault(rng) or ""
    for t_r in spec.restarts:
        k0 = int(np.searchsorted(s, t_r, side="left"))
        if 0 < k0 < n:
            restart_from[k0:] = k0
    return ReplayFaultPlan(spec, delivered, fault.astype(str), where, direction,
                           restart_from, s)


class FaultyMotion:
    """A recording seen through a ReplayFaultPlan, for the replay MvnSource:
    `t`, `num_samples`, `rate_hz`, `duration`, `index_at(t)` (the last
    *delivered* sample at or before t), `frame(i)` (sample i with its data
    fault and restart applied), `delivered` (N,) bool. `motion` is the clean
    recording (the mapper's start and the viewer use it); other attributes
    are read from it."""

    def __init__(self, motion: HumanMotion, plan: ReplayFaultPlan):
        self.motion = motion
        self.plan = plan
        self.delivered = plan.delivered
        self._delivered_idx = np.flatnonzero(plan.delivered)

    def __getattr__(self, name):  # t, rate_hz, duration, start_frame, ...
        return getattr(self.motion, name)

    @property
    def num_samples(self) -> int:
        return self.motion.num_samples

    def index_at(self, t: float) -> int:
        i = self.motion.index_at(t)
        j = int(np.searchsorted(self._delivered_idx, i, side="right")) - 1
        return int(self._delivered_idx[max(j, 0)])

    def frame(self, i: int) -> HumanFrame:
        f = self.motion.frame(i)
        p = self.plan
        k0 = int(p.restart_from[i])
        if k0 >= 0:
            f = dataclasses.replace(f, t=float(f.t - self.motion.t[k0]), index=int(i - k0))
        kind = str(p.fault[i])
        if not kind:
            return f
        w = float(p.where[i])
        ja, pos, quat, com = (np.array(a, dtype=float) for a in
                              (f.joint_angles, f.p_WS, f.quat_WS, f.p_WCoM))
        spec = p.spec
        if kind in ("nan", "inf"):
            flat = [ja.reshape(-1), pos.reshape(-1), quat.reshape(-1), com]
            sizes = np.cumsum([a.size for a in flat])
            j = min(int(w * sizes[-1]), int(sizes[-1]) - 1)
            a = int(np.searchsorted(sizes, j, side="right"))
            jj = j - (int(sizes[a - 1]) if a else 0)
            flat[a][jj] = math.nan if kind == "nan" else (math.inf if jj % 2 else -math.inf)
        elif kind == "jump":
            j = min(int(w * ja.size), ja.size - 1)
            v = ja.reshape(-1)
            v[j] = math.radians(_wrap_deg(math.degrees(v[j]) + spec.jump_deg))
        elif kind == "quat":
            quat[min(int(w * quat.shape[0]), quat.shape[0] - 1)] *= QUAT_FAULT_SCALE
        elif kind == "far":
            pos[min(int(w * pos.shape[0]), pos.shape[0] - 1)] += spec.far_m * p.direction[i]
        return dataclasses.replace(f, joint_angles=ja, p_WS=pos, quat_WS=quat, p_WCoM=com)


def apply_replay_faults(motion: HumanMotion, spec: Union[str, FaultSpec],
                        t_start: float = 0.0) -> FaultyMotion:
    """`motion` with the faults of `spec` (a FaultSpec or its text), for the
    replay MvnSource; spec times count from the first sample + t_start [s]."""
    if not isinstance(spec, FaultSpec):
        spec = FaultSpec.parse(spec)
    return FaultyMotion(motion, plan_replay_faults(motion, spec, t_start))
