"""MVN network stream over UDP: a receiver and a sender.

- `MvnReceiver`: listens on a UDP port and always holds the latest complete
  sample (a `StreamSample`: the HumanFrame plus its arrival time on
  time.monotonic()) and the recent ones, numbered in arrival order
  (`samples_after`: every sample, none skipped, for a reader slower than the
  stream). Every datagram goes through `handle_datagram`, which never
  raises: problems are counted in `stats`. Two ways to drain the socket:
  `drain="thread"`, a thread blocked on it decodes each datagram as it
  comes; `drain="reader"`, the reader's own calls (`poll`, `latest`,
  `samples_after`) decode what is queued, and a watchdog thread drains only
  when no reader came for `idle_drain_s`. A thread woken per datagram
  (~1000/s for an MVN stream: four messages per sample) takes the GIL from
  the simulation that often; the reader mode gives the simulation its core
  back (docs/performance.md). Arrival times are the kernel's
  receive time stamps (SO_TIMESTAMPNS, Linux) where available, so a sample
  decoded later still has the age it had when it arrived.
- `MvnSender`: sends a HumanMotion as an MVN network streamer would, at its
  real rate (speed factor, loop), through an optional datagram hook (fault
  injection, icub_teleop.motion.faults).
- `cli_stream`: the `icub-teleop stream` subcommand.
"""

from __future__ import annotations

import dataclasses
import itertools
import math
import socket
import struct
import sys
import threading
import time
from collections import deque
from dataclasses import dataclass
from typing import Callable, Iterable, Optional, Protocol

from ..errors import ConfigError, UsageError
from .faults import FaultSpec, StreamFaultInjector
from .load import load_motion
from .model import HumanFrame, HumanMotion
from .protocol import (
    DEFAULT_MAX_PAYLOAD,
    DEFAULT_MESSAGE_TYPES,
    DEFAULT_PORT,
    REQUIRED_FOR_FRAME,
    StreamDecoder,
    StreamSample,
    StreamStats,
    clock_time_of_day,
    encode_sample,
)

_MAX_DATAGRAM = 65535
DRAIN_MODES = ("thread", "reader")
# Linux: SO_TIMESTAMPNS (asm-generic/socket.h; not in Python's socket
# module): each datagram carries its kernel receive time (struct timespec)
_SO_TIMESTAMPNS = 35
_TIMESPEC = struct.Struct("qq")


class KernelStampClock:
    """Kernel receive stamps (CLOCK_REALTIME) on time.monotonic(), in order.

    The offset realtime - monotonic is measured from the tightest of a few
    (monotonic, time, monotonic) brackets and refreshed every `refresh_s`
    (so a step of the wall clock is followed within it), not per datagram:
    a thread preempted between the two clock reads of a per-datagram offset
    (seen under load: 0.36 ms) made a later datagram's arrival earlier than
    the one before it. Converted stamps are never later than now and never
    earlier than the last one returned."""

    TRIES = 3

    def __init__(self, refresh_s: float = 1.0, monotonic=time.monotonic,
                 realtime=time.time) -> None:
        self.refresh_s = float(refresh_s)
        self._monotonic, self._realtime = monotonic, realtime
        self._offset = 0.0
        self._measured_at = -math.inf
        self._last = -math.inf

    def _measure(self) -> None:
        best = math.inf
        for _ in range(self.TRIES):
            m0 = self._monotonic()
            r = self._realtime()
            m1 = self._monotonic()
            if m1 - m0 < best:
                best, self._offset = m1 - m0, r - 0.5 * (m0 + m1)
        self._measured_at = m1

    def arrival(self, stamp_realtime_s: float, now: float) -> float:
        """The monotonic arrival [s] of a datagram stamped stamp_realtime_s
        [s, CLOCK_REALTIME] and read at now [s, monotonic]."""
        if now - self._measured_at >= self.refresh_s:
            self._measure()
        t = min(now, max(stamp_realtime_s - self._offset, self._last))
        self._last = t
        return t


class DatagramHook(Protocol):
    """Called with the datagrams of one sample and the stream time [s];
    returns the datagrams to send now. May have `flush() -> list[bytes]`."""

    def __call__(self, datagrams: list[bytes], stream_time_s: float) -> list[bytes]: ...


class MvnReceiver:
    """Receives an MVN stream on a UDP socket in a background thread.

    host, port: address to bind (port 0: an ephemeral port, see `.port`).
    character_id: the character (suit) to accept; None accepts the first seen.
    required_types: message types a sample needs to be complete.
    history: keep the last `history` samples (0: only the latest), see
      `samples()`.
    poll_s: socket timeout [s]: how promptly `stop()` returns.
    recent: how many samples `samples_after` can return (older ones are
      counted in `recent_overflow` when a reader falls that far behind).
    drain: "thread" or "reader" (see the module docstring); idle_drain_s:
      in reader mode, the watchdog drains when no reader came for this [s].
    The socket is bound in the constructor (errors surface there); the
    thread runs between `start()` and `stop()`, or inside a `with` block.
    """

    def __init__(self, host: str = "127.0.0.1", port: int = DEFAULT_PORT,
                 character_id: Optional[int] = None, *,
                 required_types: Iterable[int] = REQUIRED_FOR_FRAME,
                 history: int = 0, poll_s: float = 0.05,
                 receive_buffer_bytes: int = 4 * 1024 * 1024, recent: int = 1024,
                 drain: str = "thread", idle_drain_s: float = 0.02):
        if drain not in DRAIN_MODES:
            raise ConfigError(f"drain must be one of {DRAIN_MODES}, got {drain!r}")
        self.drain = drain
        self.idle_drain_s = float(idle_drain_s)
        self._drain_lock = threading.Lock()  # one drainer at a time, in order
        self._last_drain = -math.inf
        self._decoder = StreamDecoder(character_id, required_types)
        self._lock = threading.Condition()
        self._latest: Optional[StreamSample] = None
        self._history: Optional[deque[StreamSample]] = (
            deque(maxlen=history) if history > 0 else None)
        self._recent: deque[tuple[int, StreamSample]] = deque(maxlen=max(1, recent))
        self._sequence = 0  # samples completed so far (the newest one's number)
        self._stop = threading.Event()
        self._thread: Optional[threading.Thread] = None
        self.socket_errors = 0
        self.recent_overflow = 0
        sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        try:
            sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
            try:
                sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, receive_buffer_bytes)
            except OSError:
                pass  # the system's maximum applies
            self._kernel_stamps = False
            self._stamp_clock = KernelStampClock()
            if sys.platform.startswith("linux"):
                try:
                    sock.setsockopt(socket.SOL_SOCKET, _SO_TIMESTAMPNS, 1)
                    self._kernel_stamps = True
                except OSError:
                    pass
            sock.bind((host, port))
            # reader mode: non-blocking (with a timeout Python waits for
            # data up to it before every recv, MSG_DONTWAIT or not)
            sock.settimeout(poll_s if drain == "thread" else 0.0)
        except OSError:
            sock.close()
            raise
        self._sock = sock
        self.host, self.port = sock.getsockname()[:2]

    # -- lifecycle
    def start(self) -> "MvnReceiver":
        if self._thread is None:
            if self._sock is None:
                raise RuntimeError("MvnReceiver was stopped; make a new one")
            self._thread = threading.Thread(
                target=self._run, name=f"MvnReceiver:{self.port}", daemon=True)
            self._thread.start()
        return self

    def stop(self, timeout_s: float = 2.0) -> None:
        """Stop the thread and close the socket (idempotent)."""
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout_s)
        if self._sock is not None:
            self._sock.close()
            self._sock = None

    close = stop

    @property
    def running(self) -> bool:
        return self._thread is not None and self._thread.is_alive()

    def __enter__(self) -> "MvnReceiver":
        return self.start()

    def __exit__(self, *exc) -> None:
        self.stop()

    def _receive(self, sock: socket.socket, flags: int = 0) -> tuple[bytes, float]:
        """One datagram from sock and its arrival time [s, time.monotonic()]:
        the kernel's time stamp when the socket has them, else now."""
        if not self._kernel_stamps:
            return sock.recv(_MAX_DATAGRAM, flags), time.monotonic()
        data, ancillary, _, _ = sock.recvmsg(_MAX_DATAGRAM, 64, flags)
        now = time.monotonic()
        for level, kind, payload in ancillary:
            if level == socket.SOL_SOCKET and kind == _SO_TIMESTAMPNS and \
                    len(payload) >= _TIMESPEC.size:
                sec, nsec = _TIMESPEC.unpack_from(payload)
                return data, self._stamp_clock.arrival(sec + nsec * 1e-9, now)
        return data, now

    def _run(self) -> None:
        if self.drain == "reader":
            while not self._stop.wait(self.idle_drain_s):
                if time.monotonic() - self._last_drain >= self.idle_drain_s:
                    self._drain_queued()
            return
        sock = self._sock
        while not self._stop.is_set():
            try:
                data, arrival = self._receive(sock)
            except socket.timeout:
                continue
            except OSError:
                if self._stop.is_set():
                    break
                with self._lock:
                    self.socket_errors += 1
                self._stop.wait(0.01)
                continue
            self.handle_datagram(data, arrival)

    def _drain_queued(self) -> int:
        """Decode every datagram queued on the socket (reader mode); returns
        how many."""
        n = 0
        # never blocks: a drain under way (the watchdog's, or a reader's in
        # another thread) delivers the same datagrams; waiting for it here
        # could deadlock with a reader holding self._lock (wait_until)
        if not self._drain_lock.acquire(blocking=False):
            return 0
        try:
            self._last_drain = time.monotonic()
            sock = self._sock
            while sock is not None and not self._stop.is_set():
                try:
                    data, arrival = self._receive(sock, socket.MSG_DONTWAIT)
                except (BlockingIOError, InterruptedError, socket.timeout):
                    break
                except OSError:
                    with self._lock:
                        self.socket_errors += 1
                    break
                self.handle_datagram(data, arrival)
                n += 1
        finally:
            self._drain_lock.release()
        return n

    def poll(self) -> int:
        """Reader mode: decode what the socket holds now (0 in thread mode,
        where the thread does it); returns the datagrams decoded."""
        if self.drain != "reader" or self._thread is None:
            return 0
        return self._drain_queued()

    # -- data
    def handle_datagram(self, data: bytes,
                        arrival_time: Optional[float] = None) -> list[StreamSample]:
        """Decode one datagram and update the latest sample; never raises.
        arrival_time: time.monotonic() [s] (default now)."""
        if arrival_time is None:
            arrival_time = time.monotonic()
        with self._lock:
            samples = self._decoder.handle_datagram(data, arrival_time)
            if samples:
                self._latest = samples[-1]
                if self._history is not None:
                    self._history.extend(samples)
                for s in samples:
                    self._sequence += 1
                    self._recent.append((self._sequence, s))
            self._lock.notify_all()
        return samples

    def samples_after(self, sequence: int) -> tuple[list[StreamSample], int]:
        """The samples completed after sample number `sequence` (0: from the
        first), oldest first, and the newest number. Samples numbered past
        the `recent` buffer are gone (counted in recent_overflow)."""
        self.poll()
        with self._lock:
            newest = self._sequence
            if newest <= sequence:
                return [], newest
            # numbers are consecutive: the one after `sequence` sits at
            # len - (newest - sequence) (no scan of the whole buffer: ~0.16
            # ms per latch in a cProfile of a live run)
            recent = self._recent
            start = max(0, len(recent) - (newest - sequence))
            out = [s for _, s in itertools.islice(recent, start, None)]
            self.recent_overflow += max(0, newest - sequence - len(out))
            return out, newest

    def latest(self) -> Optional[StreamSample]:
        """The newest complete sample (with its arrival time), or None."""
        self.poll()
        with self._lock:
            return self._latest

    def samples(self) -> list[StreamSample]:
        """The last `history` samples received, oldest first."""
        with self._lock:
            return list(self._history or ())

    @property
    def character_id(self) -> Optional[int]:
        """The character accepted: the filter, else the first one that
        completed a sample (None until then)."""
        with self._lock:
            return self._decoder.assembler.character_id

    @property
    def stats(self) -> StreamStats:
        """A snapshot of the counters."""
        with self._lock:
            return self._decoder.stats.copy()

    def wait_until(self, predicate: Callable[["MvnReceiver"], bool],
                   timeout_s: float) -> bool:
        """Block until predicate(self) is true (checked after each datagram)
        or timeout_s [s] passes; returns the predicate's last value."""
        deadline = time.monotonic() + timeout_s
        with self._lock:
            while True:
                # The predicate may call latest()/stats: the lock is re-entrant.
                if predicate(self):
                    return True
                remaining = deadline - time.monotonic()
                if remaining <= 0:
                    return False
                self._lock.wait(min(remaining, 0.1))

    def wait_for_samples(self, n: int, timeout_s: float) -> bool:
        """Block until n samples in total have completed (or timeout_s [s])."""
        return self.wait_until(lambda r: r._decoder.stats.samples >= n, timeout_s)


@dataclass
class SendStats:
    """What a sender sent. elapsed_s: wall-clock time streaming [s]."""

    samples: int = 0
    datagrams: int = 0
    bytes: int = 0
    send_errors: int = 0
    loops: int = 0  # complete passes through the motion
    elapsed_s: float = 0.0
    interrupted: bool = False

    def as_dict(self) -> dict:
        return dataclasses.asdict(self)


class MvnSender:
    """Sends frames as an Xsens MVN network streamer (unconnected UDP socket).

    hook: optional DatagramHook (e.g. faults.StreamFaultInjector) applied to
      each sample's datagrams before they are sent.
    """

    def __init__(self, host: str = "127.0.0.1", port: int = DEFAULT_PORT,
                 character_id: int = 0, *,
                 message_types: Iterable[int] = DEFAULT_MESSAGE_TYPES,
                 max_payload: int = DEFAULT_MAX_PAYLOAD,
                 hook: Optional[DatagramHook] = None):
        if not 0 < port < 65536:
            raise ConfigError(f"destination port must be 1..65535, got {port}")
        if not 0 <= character_id <= 255:
            raise ConfigError(f"character ID must be 0..255, got {character_id}")
        self.address = (host, port)
        self.character_id = character_id
        self.message_types = tuple(message_types)
        self.max_payload = max_payload
        self.hook = hook
        self.stats = SendStats()
        self._sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)

    def close(self) -> None:
        if self._sock is not None:
            self._sock.close()
            self._sock = None

    def __enter__(self) -> "MvnSender":
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def send_datagrams(self, datagrams: Iterable[bytes]) -> int:
        """Send raw datagrams (no hook); returns how many went out."""
        sent = 0
        for d in datagrams:
            try:
                self._sock.sendto(d, self.address)
            except OSError:
                self.stats.send_errors += 1
                continue
            sent += 1
            self.stats.datagrams += 1
            self.stats.bytes += len(d)
        return sent

    def send_frame(self, frame: HumanFrame, sample_counter: int, *,
                   time_code_ms: Optional[int] = None,
                   stream_time_s: Optional[float] = None) -> int:
        """Encode and send one sample (through the hook); returns the number
        of datagrams sent. stream_time_s: time given to the hook (default
        the time code)."""
        datagrams = encode_sample(
            frame, sample_counter, character_id=self.character_id,
            time_code_ms=time_code_ms, clock_time_s=clock_time_of_day(time.time()),
            message_types=self.message_types, max_payload=self.max_payload)
        if self.hook is not None:
            if stream_time_s is None:
                stream_time_s = (frame.t if time_code_ms is None else time_code_ms / 1000.0)
            datagrams = self.hook(datagrams, stream_time_s)
        self.stats.samples += 1
        return self.send_datagrams(datagrams)

    def flush(self) -> int:
        """Send what the hook still holds back (end of stream)."""
        flush = getattr(self.hook, "flush", None)
        return self.send_datagrams(flush()) if flush is not None else 0

    def stream(self, motion: HumanMotion, *, speed: float = 1.0, loop: bool = False,
               stop: Optional[threading.Event] = None, first_counter: int = 0,
               max_loops: Optional[int] = None,
               on_sent: Optional[Callable[[int, float], None]] = None) -> SendStats:
        """Send the whole motion paced at its time stamps divided by `speed`
        (loop: again and again, counters and time codes continuing).

        Sample i of pass k goes out at start + (k P + t_i - t_0) / speed on
        time.monotonic(), with P = duration + 1 / rate_hz; its header time
        code is (k P + t_i - t_0) [ms]. Returns when done, when `stop` is set,
        or after `max_loops` passes; KeyboardInterrupt propagates (stats are
        kept in self.stats). on_sent(sample_counter, time.monotonic()) is
        called after each sample is sent (latency measurements).
        """
        if not (speed > 0 and speed < float("inf")):
            raise ConfigError(f"speed must be a positive number, got {speed}")
        stop = stop if stop is not None else threading.Event()
        t = motion.t - motion.t[0]
        period = motion.duration + 1.0 / motion.rate_hz
        passes = max_loops if max_loops is not None else (None if loop else 1)
        st = self.stats
        start = time.monotonic()
        counter = first_counter
        k = 0
        try:
            while (passes is None or k < passes) and not stop.is_set():
                for i in range(motion.num_samples):
                    stream_time = k * period + float(t[i])
                    delay = start + stream_time / speed - time.monotonic()
                    if delay > 0 and stop.wait(delay):
                        break
                    if stop.is_set():
                        break
                    self.send_frame(motion.frame(i), counter % 2**32,
                                    time_code_ms=int(round(stream_time * 1000.0)),
                                    stream_time_s=stream_time)
                    if on_sent is not None:
                        on_sent(counter, time.monotonic())
                    counter += 1
                else:
                    k += 1
                    st.loops += 1
            self.flush()
        except KeyboardInterrupt:
            st.interrupted = True
            raise
        finally:
            st.elapsed_s = time.monotonic() - start
        return st


def cli_stream(args) -> int:
    """`icub-teleop stream SRC [--host] [--port] [--speed] [--loop] [--fault]
    [--character-id]`: one status line at start, a summary at the end;
    Ctrl-C ends the stream cleanly."""
    if not args.speed > 0:
        raise UsageError(f"--speed must be positive, got {args.speed}")
    spec = FaultSpec.parse(args.fault) if args.fault else FaultSpec()
    motion = load_motion(args.src)
    injector = None if spec.is_empty() else StreamFaultInjector(spec)
    sender = MvnSender(args.host, args.port, args.character_id, hook=injector)
    print(f"icub-teleop stream: {motion.source}: {motion.num_samples} samples at"
          f" {motion.rate_hz:g} Hz ({motion.duration:.2f} s) -> udp://{args.host}:{args.port}"
          f" character {args.character_id}, speed {args.speed:g}"
          f"{', looping (Ctrl-C to stop)' if args.loop else ''}"
          f"{', faults ' + spec.describe() if injector else ''}", flush=True)
    try:
        sender.stream(motion, speed=args.speed, loop=args.loop)
    except KeyboardInterrupt:
        pass
    finally:
        sender.close()
    st = sender.stats
    line = (f"icub-teleop stream: sent {st.samples} samples ({st.datagrams} datagrams,"
            f" {st.bytes} B) in {st.elapsed_s:.2f} s, {st.loops} complete pass(es)")
    if st.send_errors:
        line += f", {st.send_errors} send errors"
    if injector is not None:
        c = injector.counts
        line += (f"; injected: {c.lost} lost, {c.duplicated} duplicated, {c.reordered}"
                 f" reordered, {c.dropout} in dropouts, {c.bursts} bursts,"
                 f" {c.nan_samples} NaN, {c.inf_samples} inf, {c.jump_samples} jumps,"
                 f" {c.quat_samples} quaternions, {c.far_samples} far, {c.restarts} restarts"
                 f" (datagrams; samples: {c.lost_samples} lost, {c.dropout_samples} in"
                 f" dropouts, {c.burst_samples} held in bursts)")
    if st.interrupted:
        line += " (interrupted)"
    print(line, flush=True)
    return 0
