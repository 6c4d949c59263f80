"""Fault injection specs (issue 9), reproducible from the command line.

A spec is a comma-separated list, e.g.
    "loss=0.1,dropout=0.5@3.0,reorder=0.05,duplicate=0.02,restart@4.0,seed=7"

Keys (probabilities in [0, 1], times in seconds of stream time, i.e. of the
motion time as sent, loops included):
- loss=P         each datagram is dropped with probability P
- duplicate=P    each datagram is sent twice with probability P
- reorder=P      each datagram is held back with probability P and sent after
                 1..reorder_depth later datagrams
- reorder_depth=N  (default 6, more than one sample's datagrams)
- dropout=D@T    nothing is sent for D seconds from time T (repeatable)
- restart@T      the sender restarts at time T: sample counter and time code
                 start again from 0 (repeatable)
- nan=P          per sample, with probability P one position of the pose
                 message is replaced by NaN (the receiver must reject it)
- jump=P         per sample, with probability P one joint angle is offset by
                 jump_deg (a physically impossible jump; decoders accept it)
- jump_deg=X     (default 90)
- seed=N         random seed (default 0): the same spec gives the same faults

`StreamFaultInjector(spec)` applies a spec to the datagrams of an
`MvnSender` (it is the sender's datagram hook).
"""

from __future__ import annotations

import dataclasses
import math
import struct
from dataclasses import dataclass
from typing import Optional

import numpy as np

from .protocol import HEADER_SIZE, JOINT_ANGLES, POSE_QUATERNION

_PROBABILITIES = ("loss", "duplicate", "reorder", "nan", "jump")
_ALIASES = {"dup": "duplicate", "drop": "loss"}


@dataclass(frozen=True)
class FaultSpec:
    """What faults to inject (see the module docstring for the syntax)."""

    loss: float = 0.0
    duplicate: float = 0.0
    reorder: float = 0.0
    reorder_depth: int = 6
    nan: float = 0.0
    jump: float = 0.0
    jump_deg: float = 90.0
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
        known = sorted(set(_PROBABILITIES) | {"reorder_depth", "jump_deg", "dropout",
                                              "restart", "seed"})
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
                    raise ValueError(f"fault spec {text!r}: {what!r} needs a number") from None
                if not math.isfinite(x):
                    raise ValueError(f"fault spec {text!r}: {what!r} is not finite")
                return x

            if key in _PROBABILITIES:
                p = number(value)
                if not 0.0 <= p <= 1.0 or at is not None:
                    raise ValueError(f"fault spec {text!r}: {entry!r} must be"
                                     f" {key}=P with P in [0, 1]")
                values[key] = p
            elif key == "dropout":
                if at is None:
                    raise ValueError(f"fault spec {text!r}: {entry!r} must be"
                                     f" dropout=DURATION@TIME")
                d, t0 = number(value), number(at)
                if d <= 0 or t0 < 0:
                    raise ValueError(f"fault spec {text!r}: {entry!r} needs a positive"
                                     f" duration and a time >= 0")
                dropouts.append((t0, d))
            elif key == "restart":
                if at is None or value:
                    raise ValueError(f"fault spec {text!r}: {entry!r} must be restart@TIME")
                t0 = number(at)
                if t0 < 0:
                    raise ValueError(f"fault spec {text!r}: {entry!r} needs a time >= 0")
                restarts.append(t0)
            elif key in ("reorder_depth", "seed"):
                x = number(value)
                if x != int(x) or x < (1 if key == "reorder_depth" else 0) or at is not None:
                    raise ValueError(f"fault spec {text!r}: {entry!r} needs an integer"
                                     f" >= {1 if key == 'reorder_depth' else 0}")
                values[key] = int(x)
            elif key == "jump_deg":
                values[key] = number(value)
            else:
                raise ValueError(f"fault spec {text!r}: unknown fault {key!r}"
                                 f" (known: {', '.join(known)})")
        return cls(dropouts=tuple(sorted(dropouts)), restarts=tuple(sorted(restarts)),
                   **values)

    def is_empty(self) -> bool:
        return not (any(getattr(self, k) > 0 for k in _PROBABILITIES)
                    or self.dropouts or self.restarts)

    def in_dropout(self, t: float) -> bool:
        return any(t0 <= t < t0 + d for t0, d in self.dropouts)

    def describe(self) -> str:
        """The spec in the syntax `parse` reads."""
        parts = [f"{k}={getattr(self, k):g}" for k in _PROBABILITIES if getattr(self, k) > 0]
        if self.reorder > 0 and self.reorder_depth != FaultSpec.reorder_depth:
            parts.append(f"reorder_depth={self.reorder_depth}")
        if self.jump > 0 and self.jump_deg != FaultSpec.jump_deg:
            parts.append(f"jump_deg={self.jump_deg:g}")
        parts += [f"dropout={d:g}@{t0:g}" for t0, d in self.dropouts]
        parts += [f"restart@{t0:g}" for t0 in self.restarts]
        if parts and self.seed:
            parts.append(f"seed={self.seed}")
        return ",".join(parts) or "none"


@dataclass
class FaultCounts:
    """What an injector did (datagrams unless said otherwise)."""

    datagrams_in: int = 0
    datagrams_out: int = 0
    lost: int = 0
    duplicated: int = 0
    reordered: int = 0
    dropout: int = 0  # datagrams not sent inside dropout windows
    dropout_samples: int = 0
    nan_samples: int = 0
    jump_samples: int = 0
    restarts: int = 0

    def as_dict(self) -> dict:
        return dataclasses.asdict(self)


_COUNTER = struct.Struct(">I")  # sample counter at byte 6, time code at byte 12


class StreamFaultInjector:
    """Datagram hook for MvnSender: `injector(datagrams, stream_time_s)` takes
    the datagrams of one sample and returns those to send now; `flush()`
    returns datagrams still held back (reordering) at the end of a stream.
    Seeded: the same spec and seed give the same faults."""

    def __init__(self, spec: FaultSpec, seed: Optional[int] = None):
        self.spec = spec
        self.rng = np.random.default_rng(spec.seed if seed is None else seed)
        self.counts = FaultCounts()
        self._held: list[list] = []  # [datagrams still to pass, bytes]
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
        if spec.nan > 0 and rng.random() < spec.nan:
            if self._corrupt(dgs, POSE_QUATERNION, 4, lambda x: float("nan")):
                n.nan_samples += 1
        if spec.jump > 0 and rng.random() < spec.jump:
            if self._corrupt(dgs, JOINT_ANGLES, 8, lambda x: x + spec.jump_deg):
                n.jump_samples += 1
        out: list[bytes] = []
        for d in dgs:
            out += self._release(1)
            if spec.loss > 0 and rng.random() < spec.loss:
                n.lost += 1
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
        n.datagrams_out += len(out)
        return out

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
        out = [h[1] for h in self._held]
        self._held = []
        self.counts.datagrams_out += len(out)
        return out

    def _corrupt(self, dgs: list[bytearray], message_type: int, float_offset: int,
                 change) -> bool:
        """Change one f32 of one item of the first datagram of `message_type`:
        the float at `float_offset` bytes into a random item."""
        tag = b"%02d" % message_type
        for d in dgs:
            if bytes(d[4:6]) == tag and d[11] > 0:
                size = (len(d) - HEADER_SIZE) // d[11]
                k = int(self.rng.integers(0, d[11]))
                at = HEADER_SIZE + k * size + float_offset
                (x,) = struct.unpack_from(">f", d, at)
                struct.pack_into(">f", d, at, change(x))
                return True
        return False
