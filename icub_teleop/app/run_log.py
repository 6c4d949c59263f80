"""The run log: every logged signal streamed to disk as the run goes, and
read back (`load_run`).

The file is ``<run>/log.mcap``, MCAP (https://mcap.dev/spec), which Foxglove
and the ROS 2 tools read:
- one channel per signal, topic ``/<name>``, message encoding ``cdr``,
  schema encoding ``ros2msg``: ``float64 t`` (the sample's simulated time
  [s], exact) then one field per row of the signal, named, its unit in a
  comment, of the channel's value type: ``float64``, or ``float32`` for the
  signals `LogConfig.float32_signals` names (the values rounded to nearest,
  7 significant digits). The channel's metadata holds the same as JSON:
  ``names``, ``units`` (lists, one per row), ``rows`` and ``dtype``
  (``float64`` when absent).
- one message per sample; log and publish time = round(t * 1e9) [ns of
  simulated time].
- chunks compressed with zstd, each holding the samples of at most
  `LogConfig.chunk_s` (<= 1 s) of simulated time, written and flushed to
  the operating system as soon as they are complete (fsync at most once a
  second of wall time): after a crash or SIGKILL the file is readable up to
  its last complete chunk (`read_run_log` stops at a truncated tail).
- attachments: ``scenario.yaml`` (the resolved scenario) at the start,
  ``summary.json`` when the run ends; metadata ``run``: the package version,
  the scenario's name and the wall-clock start (UTC, ISO 8601).

`RunLogWriter` writes the file; `drain_loggers` moves the samples Drake's
VectorLogSinks hold into it and clears them, so that a run keeps at most one
chunk of samples in memory whatever its length. `read_run_log` reads
everything back, `load_run(run_dir)` the signals in the layout of
signals.npz: ``(rows, N)`` float64 arrays by name, ``<name>.t`` their sample
times [s]: bit for bit the values the loggers held, those of a float32
channel rounded to float32 (`as_logged` rounds signals held in memory the
same way).
"""

import json
import logging
import os
import queue
import re
import struct
import threading
import time
import zlib
from dataclasses import dataclass, field
from datetime import datetime, timezone
from pathlib import Path
from typing import Iterable, Optional, Sequence

import numpy as np
import zstandard
from mcap.data_stream import RecordBuilder
from mcap.exceptions import McapError
from mcap.opcode import Opcode
from mcap.records import (
    Attachment,
    AttachmentIndex,
    Channel,
    Chunk,
    ChunkIndex,
    DataEnd,
    Footer,
    Header,
    Metadata,
    MetadataIndex,
    Schema,
    Statistics,
    SummaryOffset,
)
from mcap.stream_reader import StreamReader, get_chunk_data_stream

from ..errors import RunFolderError

_log = logging.getLogger(__name__)
from .run_folder import json_default

__all__ = ["LOG_FILE", "ZSTD_LEVEL", "RunLog", "RunLogWriter", "SignalFields", "as_logged",
           "drain_loggers", "load_run", "read_run_log", "read_run_metadata", "write_signals"]

LOG_FILE = "log.mcap"
_MAGIC = bytes([137, 77, 67, 65, 80, 48, 13, 10])
_CDR_LE = b"\x00\x01\x00\x00"  # CDR encapsulation header, little-endian
_PREFIX = 1 + 8 + 2 + 4 + 8 + 8  # a message record's opcode, length, channel, sequence, times
ZSTD_LEVEL = 6  # the chunks' (on the writer thread); the size per level: docs/robustness.md
_QUEUE_CHUNKS = 8  # records waiting for the writer thread
_NS = 1e9


@dataclass
class SignalFields:
    """Names and units of a signal's rows (the schema's fields)."""

    names: list[str]
    units: list[str]

    @staticmethod
    def generic(rows: int) -> "SignalFields":
        return SignalFields([f"x{i}" for i in range(rows)], [""] * rows)


def _field_name(text: str, taken: set) -> str:
    """A ROS 2 message field name ([a-z][a-z0-9_]*, no double or trailing
    underscore), unique among `taken`."""
    s = re.sub(r"[^a-z0-9]+", "_", text.lower()).strip("_")
    s = re.sub(r"_+", "_", s) or "x"
    if not s[0].isalpha():
        s = "f_" + s
    name, k = s, 1
    while name in taken or name == "t":
        name, k = f"{s}_{k}", k + 1
    taken.add(name)
    return name


_VALUE_TYPES = {"float64": "<f8", "float32": "<f4"}  # ros2msg type -> numpy


def ros2msg_schema(name: str, fields: SignalFields, value_type: str = "float64") -> bytes:
    taken: set = set()
    lines = [f"# {name}: one sample of the signal; t is its simulated time",
             "float64 t  # s"]
    for label, unit in zip(fields.names, fields.units):
        fname = _field_name(label, taken)
        lines.append(f"{value_type} {fname}" + (f"  # {unit}" if unit else ""))
    return ("\n".join(lines) + "\n").encode()


def _message_dtype(rows: int, value_type: str = "float64") -> np.dtype:
    """One message record of a signal with `rows` rows of `value_type`
    (float64 or float32; CDR aligns each to its size, which t, 8 bytes after
    the encapsulation header, keeps), packed."""
    return np.dtype([("op", "u1"), ("len", "<u8"), ("ch", "<u2"), ("seq", "<u4"),
                     ("log_time", "<u8"), ("publish_time", "<u8"), ("cdr", "V4"),
                     ("t", "<f8"), ("x", _VALUE_TYPES[value_type], (rows,))])


def as_logged(signals: dict, float32_signals: Iterable[str]) -> dict:
    """signals ((rows, N) arrays by name, as signals.npz) with those named in
    float32_signals rounded to float32 as their channels store them (float64
    arrays); the others unchanged (the same objects)."""
    out = dict(signals)
    for name in float32_signals:
        if name in out:
            out[name] = np.asarray(out[name], dtype=np.float32).astype(np.float64)
    return out


@dataclass
class _Channel:
    id: int
    name: str
    rows: int
    dtype: np.dtype
    count: int = 0  # messages written
    value_type: str = "float64"


class RunLogWriter:
    """Writes log.mcap (see the module docstring). One run loop calls it; a
    thread of its own compresses the chunks and writes the file, in the
    order of the calls. flush() hands a chunk over once the one before it is
    in the file: the file is at most one chunk behind the run loop (a slow
    disk slows the run down, it never grows the memory).

    add_signal(name, rows, fields, value_type): declare a signal (before its
      first write), its rows float64 or float32; add_signals: several;
    write(name, t, data): t (N,) [s], data (rows, N): appended to the chunk
      in progress;
    flush(): the chunk in progress written and flushed (call it at most
      every chunk_s of simulated time);
    attach(name, media_type, data): an attachment;
    close(summary): the last chunk, summary.json attached, the index and the
      footer (a file without them is still readable, up to its last chunk).
    """

    def __init__(self, path: Path, *, scenario_yaml: Optional[str] = None,
                 metadata: Optional[dict] = None, fsync_period_s: float = 1.0,
                 zstd_level: int = ZSTD_LEVEL):
        self.path = Path(path)
        self._zstd_level = int(zstd_level)
        self._f = open(self.path, "wb")
        self._channels: dict[str, _Channel] = {}
        self._schemas: list[Schema] = []
        self._channel_records: list[Channel] = []
        # written by the writer thread, read after it has finished
        self._chunk_indexes: list[ChunkIndex] = []
        self._attachment_indexes: list[AttachmentIndex] = []
        self._metadata_indexes: list[MetadataIndex] = []
        self._pending: list[bytes] = []
        self._pending_t = [None, None]  # log times [ns] of the chunk in progress
        self._counts: dict[int, int] = {}
        self._stats_t = [None, None]
        self._messages = 0
        self._fsync_period_s = fsync_period_s
        self._last_fsync = time.monotonic()
        self._error: Optional[BaseException] = None
        self._chunk_written = threading.Event()  # the last chunk handed over is in the file
        self._chunk_written.set()
        self._queue: queue.Queue = queue.Queue(maxsize=_QUEUE_CHUNKS)
        self._thread = threading.Thread(target=self._run, name="run-log-writer", daemon=True)
        self.closed = False
        self._thread.start()
        self._submit(self._write_raw, _MAGIC)
        self._submit(self._write_record, Header(profile="", library="icub_teleop run log"), None)
        if metadata:
            self.add_metadata("run", metadata)
        if scenario_yaml is not None:
            self.attach("scenario.yaml", "application/yaml", scenario_yaml.encode())
        self._submit(self._sync, False)

    # ---- the writer thread: owns the file
    def _run(self) -> None:
        self._compress = zstandard.ZstdCompressor(level=self._zstd_level)  # this thread's
        while True:
            item = self._queue.get()
            if item is None:
                return
            fn, args = item
            if self._error is not None:
                continue
            try:
                fn(*args)
            except BaseException as e:  # reported by the next call of the run loop
                self._error = e

    def _submit(self, fn, *args) -> None:
        if self._error is not None:
            raise RuntimeError(f"{self.path}: the run log could not be written: "
                               f"{type(self._error).__name__}: {self._error}") from self._error
        self._queue.put((fn, args))

    def _write_raw(self, data: bytes) -> None:
        self._f.write(data)

    def _write_record(self, record, index_list) -> None:
        rb = RecordBuilder()
        record.write(rb)
        raw = rb.end()
        offset = self._f.tell()
        self._f.write(raw)
        if isinstance(record, Metadata):
            self._metadata_indexes.append(MetadataIndex(offset=offset, length=len(raw),
                                                        name=record.name))
        elif isinstance(record, Attachment):
            self._attachment_indexes.append(AttachmentIndex(
                offset=offset, length=len(raw), create_time=record.create_time,
                log_time=record.log_time, data_size=len(record.data), name=record.name,
                media_type=record.media_type))

    def _write_chunk(self, parts: list, t0: int, t1: int) -> None:
        raw = b"".join(parts)
        data = self._compress.compress(raw)
        chunk = Chunk(compression="zstd", data=data, message_start_time=t0,
                      message_end_time=t1, uncompressed_crc=zlib.crc32(raw),
                      uncompressed_size=len(raw))
        rb = RecordBuilder()
        chunk.write(rb)
        record = rb.end()
        offset = self._f.tell()
        self._f.write(record)
        self._chunk_indexes.append(ChunkIndex(
            message_start_time=t0, message_end_time=t1, chunk_start_offset=offset,
            chunk_length=len(record), message_index_offsets={}, message_index_length=0,
            compression="zstd", compressed_size=len(data), uncompressed_size=len(raw)))
        self._sync(False)
        self._chunk_written.set()

    def _sync(self, force: bool) -> None:
        """Flush to the operating system (enough for a crash or SIGKILL);
        fsync when forced or after fsync_period_s (a power cut)."""
        self._f.flush()
        now = time.monotonic()
        if force or now - self._last_fsync >= self._fsync_period_s:
            os.fsync(self._f.fileno())
            self._last_fsync = now

    # ---- the run loop's calls
    def add_signal(self, name: str, rows: int, fields: Optional[SignalFields] = None,
                   value_type: str = "float64") -> None:
        if name in self._channels:
            return
        if value_type not in _VALUE_TYPES:
            raise ValueError(f"signal {name}: value type {value_type!r}, expected one of "
                             f"{sorted(_VALUE_TYPES)}")
        fields = fields if fields is not None and len(fields.names) == rows \
            else SignalFields.generic(rows)
        schema = Schema(id=len(self._schemas) + 1, name=f"icub_teleop/{name}",
                        encoding="ros2msg", data=ros2msg_schema(name, fields, value_type))
        channel = Channel(id=len(self._channel_records) + 1, topic=f"/{name}",
                          message_encoding="cdr", schema_id=schema.id,
                          metadata={"signal": name, "rows": str(rows),
                                    "names": json.dumps(fields.names),
                                    "units": json.dumps(fields.units),
                                    "dtype": value_type})
        self._submit(self._write_record, schema, None)
        self._submit(self._write_record, channel, None)
        self._schemas.append(schema)
        self._channel_records.append(channel)
        self._channels[name] = _Channel(channel.id, name, rows,
                                        _message_dtype(rows, value_type), value_type=value_type)
        self._counts[channel.id] = 0

    def add_signals(self, rows: dict, fields: Optional[dict] = None,
                    float32_signals: Iterable[str] = ()) -> None:
        """add_signal for each name -> rows of `rows`: its fields from
        `fields` (by name; generic when absent), float32 if named in
        float32_signals (LogConfig.float32_signals), else float64."""
        fields = fields or {}
        float32 = set(float32_signals)
        unknown = sorted(float32 - set(rows))
        if unknown:  # a misspelt name would silently log float64
            _log.warning("LogConfig.float32_signals names %s, which this run does not log "
                         "(it logs %s)", ", ".join(unknown), ", ".join(sorted(rows)))
        for name, n in rows.items():
            self.add_signal(name, int(n), fields.get(name),
                            "float32" if name in float32 else "float64")

    def add_metadata(self, name: str, data: dict) -> None:
        record = Metadata(name=name, metadata={str(k): str(v) for k, v in data.items()})
        self._submit(self._write_record, record, None)

    def attach(self, name: str, media_type: str, data: bytes, t_s: float = 0.0) -> None:
        record = Attachment(create_time=int(time.time() * _NS), log_time=int(round(t_s * _NS)),
                            name=name, media_type=media_type, data=data)
        self._submit(self._write_record, record, None)

    def write(self, name: str, t: np.ndarray, data: np.ndarray) -> None:
        """Samples of signal `name`: t (N,) [s], data (rows, N)."""
        t = np.asarray(t, dtype=float)
        n = t.size
        if n == 0:
            return
        ch = self._channels.get(name)
        if ch is None:
            self.add_signal(name, int(np.shape(data)[0]))
            ch = self._channels[name]
        rec = np.empty(n, dtype=ch.dtype)
        rec["op"] = int(Opcode.MESSAGE)
        rec["len"] = ch.dtype.itemsize - 9
        rec["ch"] = ch.id
        rec["seq"] = (np.arange(ch.count, ch.count + n) % 2**32).astype(np.uint32)
        ns = np.rint(t * _NS).astype(np.uint64)
        rec["log_time"] = ns
        rec["publish_time"] = ns
        rec["cdr"] = np.frombuffer(_CDR_LE, dtype="V4")[0]
        rec["t"] = t
        rec["x"] = np.asarray(data, dtype=float).T  # rounded to nearest into a float32 channel
        ch.count += n
        self._counts[ch.id] += n
        self._messages += n
        self._pending.append(rec.tobytes())
        lo, hi = int(ns.min()), int(ns.max())
        for box in (self._pending_t, self._stats_t):
            box[0] = lo if box[0] is None else min(box[0], lo)
            box[1] = hi if box[1] is None else max(box[1], hi)

    def flush(self) -> None:
        """Hand the chunk in progress (if any) to the writer thread, once the
        previous one is in the file."""
        if self._pending:
            parts, self._pending = self._pending, []
            t0, t1 = self._pending_t
            self._pending_t = [None, None]
            while not self._chunk_written.wait(0.5):
                if self._error is not None or not self._thread.is_alive():
                    break
            self._chunk_written.clear()
            self._submit(self._write_chunk, parts, t0, t1)

    def sync(self) -> None:
        """Wait until everything handed over so far is in the file."""
        done = threading.Event()
        self._submit(done.set)
        done.wait()
        self._submit(lambda: None)  # raises the writer thread's error, if any

    def _finish(self) -> None:
        self._queue.put(None)
        self._thread.join()

    def close(self, summary: Optional[dict] = None) -> None:
        """The last chunk, summary.json (when given), then DataEnd, the
        summary section (schemas, channels, statistics, indexes) and the
        footer."""
        if self.closed:
            return
        self.flush()
        if summary is not None:
            self.attach("summary.json", "application/json",
                        json.dumps(summary, indent=2, default=json_default).encode())
        self._finish()
        self.closed = True
        try:
            if self._error is not None:
                raise RuntimeError(f"{self.path}: the run log could not be written: "
                                   f"{type(self._error).__name__}: {self._error}")
            self._write_summary_section()
        finally:
            self._f.close()

    def _write_summary_section(self) -> None:
        self._write_record(DataEnd(data_section_crc=0), None)
        summary_start = self._f.tell()
        rb = RecordBuilder()
        offsets = []

        def group(opcode, records):
            start = rb.count
            for r in records:
                r.write(rb)
            offsets.append(SummaryOffset(group_opcode=opcode, group_start=summary_start + start,
                                         group_length=rb.count - start))

        group(Opcode.SCHEMA, self._schemas)
        group(Opcode.CHANNEL, self._channel_records)
        group(Opcode.STATISTICS, [Statistics(
            message_count=self._messages, schema_count=len(self._schemas),
            channel_count=len(self._channel_records),
            attachment_count=len(self._attachment_indexes),
            metadata_count=len(self._metadata_indexes), chunk_count=len(self._chunk_indexes),
            message_start_time=self._stats_t[0] or 0, message_end_time=self._stats_t[1] or 0,
            channel_message_counts=dict(self._counts))])
        group(Opcode.CHUNK_INDEX, self._chunk_indexes)
        group(Opcode.ATTACHMENT_INDEX, self._attachment_indexes)
        group(Opcode.METADATA_INDEX, self._metadata_indexes)
        offset_start = summary_start + rb.count
        for o in offsets:
            o.write(rb)
        data = rb.end()
        crc = zlib.crc32(data)
        crc = zlib.crc32(bytes([Opcode.FOOTER]) + (20).to_bytes(8, "little")
                         + summary_start.to_bytes(8, "little")
                         + offset_start.to_bytes(8, "little"), crc)
        self._f.write(data)
        self._write_record(Footer(summary_start=summary_start,
                                  summary_offset_start=offset_start, summary_crc=crc), None)
        self._f.write(_MAGIC)
        self._sync(True)

    def abandon(self) -> None:
        """Close the file as it is, without its index and footer (its
        complete chunks stay readable)."""
        if not self.closed:
            self.flush()
            self._finish()
            self.closed = True
            self._f.close()


def drain_loggers(loggers: dict, context, writer: Optional[RunLogWriter],
                  keep: Optional[dict] = None) -> None:
    """Move every VectorLogSink's samples (loggers: by signal name) into
    `writer` (and, when given, append them to `keep`: name -> list of
    (t, data)), then clear the sink's log: memory holds at most what was
    logged since the previous drain."""
    for name, logger in loggers.items():
        log = logger.FindMutableLog(context)
        if log.num_samples() == 0:
            continue
        t = log.sample_times()
        data = log.data()
        if writer is not None:
            writer.write(name, t, data)
        if keep is not None:
            keep.setdefault(name, []).append((t.copy(), data.copy()))
        log.Clear()


def write_signals(writer: RunLogWriter, signals: dict, chunk_s: float) -> None:
    """Signals held in memory ((rows, N) and `<name>.t`, as signals.npz)
    into `writer`, one chunk per chunk_s [s] of simulated time (a signal not
    declared with add_signal before: float64, generic names)."""
    names = [k for k in signals if not k.endswith(".t")]
    for name in names:
        writer.add_signal(name, int(signals[name].shape[0]))
    ends = [float(signals[f"{k}.t"][-1]) for k in names if signals[f"{k}.t"].size]
    t_end = max(ends) if ends else 0.0
    k = 0
    while True:
        lo, hi = k * chunk_s, (k + 1) * chunk_s
        for name in names:
            t = signals[f"{name}.t"]
            sel = (t >= lo) & (t < hi) if k else t < hi
            if sel.any():
                writer.write(name, t[sel], signals[name][:, sel])
        writer.flush()
        if hi > t_end:
            break
        k += 1


# ------------------------------------------------------------------ reading
@dataclass
class RunLog:
    """What a log.mcap holds.

    signals: (rows, N) arrays by name and `<name>.t` [s] (signals.npz's layout);
    fields: names and units of each signal's rows;
    value_types: each signal's channel value type ("float64", "float32");
    attachments: by name (scenario.yaml, summary.json when the run ended);
    metadata: by record name;
    complete: the file has its footer (the run's wrap-up closed it);
    t_end_s: the last sample time of any signal [s] (None: no sample).
    """

    signals: dict = field(default_factory=dict)
    fields: dict = field(default_factory=dict)
    value_types: dict = field(default_factory=dict)
    attachments: dict = field(default_factory=dict)
    metadata: dict = field(default_factory=dict)
    complete: bool = False
    t_end_s: Optional[float] = None

    def summary(self) -> Optional[dict]:
        raw = self.attachments.get("summary.json")
        return json.loads(raw) if raw is not None else None


def _parse_chunk(data: bytes, channels: dict, out: dict, wanted) -> None:
    """Append the messages of one decompressed chunk to out[name] (lists of
    (k, rows + 1) arrays: t then the rows); runs of consecutive messages of
    one channel are read as one numpy view."""
    p, n = 0, len(data)
    while p + 9 <= n:
        op = data[p]
        length = int.from_bytes(data[p + 1:p + 9], "little")
        rec = 9 + length
        if op != Opcode.MESSAGE or p + 11 > n:
            p += rec
            continue
        cid = int.from_bytes(data[p + 9:p + 11], "little")
        ch = channels.get(cid)
        if ch is None or ch.dtype.itemsize != rec:
            p += rec
            continue
        kmax = (n - p) // rec
        view = np.frombuffer(data, dtype=ch.dtype, count=kmax, offset=p)
        ok = (view["op"] == Opcode.MESSAGE) & (view["len"] == length) & (view["ch"] == cid)
        k = kmax if ok.all() else int(np.argmin(ok))
        if wanted is None or ch.name in wanted:
            block = np.empty((k, ch.rows + 1))
            block[:, 0] = view["t"][:k]
            block[:, 1:] = view["x"][:k]
            out.setdefault(ch.name, []).append(block)
        p += k * rec


def read_run_log(path: Path, names: Optional[Iterable[str]] = None) -> RunLog:
    """Everything in a log.mcap, up to its last complete record (a file cut
    short by a crash or SIGKILL reads up to its last chunk). names: only
    these signals (default all)."""
    wanted = None if names is None else set(names)
    out = RunLog()
    channels: dict = {}
    blocks: dict = {}
    with open(path, "rb") as f:
        reader = StreamReader(f, skip_magic=False, emit_chunks=True, record_size_limit=None)
        try:
            for record in reader.records:
                if isinstance(record, Channel):
                    rows = int(record.metadata.get("rows", "0"))
                    name = record.metadata.get("signal", record.topic.lstrip("/"))
                    vt = record.metadata.get("dtype", "float64")
                    if vt not in _VALUE_TYPES:
                        continue  # not a channel of ours: its messages are skipped
                    channels[record.id] = _Channel(record.id, name, rows,
                                                   _message_dtype(rows, vt), value_type=vt)
                    names_ = json.loads(record.metadata.get("names", "[]"))
                    units = json.loads(record.metadata.get("units", "[]"))
                    out.fields[name] = SignalFields(names_, units)
                    out.value_types[name] = vt
                    if wanted is None or name in wanted:
                        blocks.setdefault(name, [])
                elif isinstance(record, Chunk):
                    stream, size = get_chunk_data_stream(record, validate_crc=True)
                    _parse_chunk(stream.read(size), channels, blocks, wanted)
                elif isinstance(record, Attachment):
                    out.attachments[record.name] = record.data
                elif isinstance(record, Metadata):
                    out.metadata[record.name] = dict(record.metadata)
                elif isinstance(record, (DataEnd, Footer)):
                    out.complete = out.complete or isinstance(record, Footer)
                    if isinstance(record, DataEnd):
                        break  # the summary section repeats what was read
        except (McapError, EOFError, ValueError, OSError, struct.error, zstandard.ZstdError):
            pass  # a truncated tail: everything before it was read
    t_end = None
    for cid, ch in channels.items():
        if ch.name not in blocks:
            continue
        parts = blocks[ch.name]
        block = np.concatenate(parts) if parts else np.empty((0, ch.rows + 1))
        out.signals[ch.name] = np.ascontiguousarray(block[:, 1:].T)
        out.signals[f"{ch.name}.t"] = block[:, 0].copy()
        if block.shape[0]:
            t_end = max(t_end or -np.inf, float(block[-1, 0]))
    out.t_end_s = t_end
    if not out.complete:
        out.complete = _has_footer(path)
    return out


def read_run_metadata(path: Path) -> dict[str, dict]:
    """The metadata records of a log.mcap by name, without decompressing
    its chunks (up to a truncated tail, as read_run_log)."""
    out: dict = {}
    with open(path, "rb") as f:
        reader = StreamReader(f, skip_magic=False, emit_chunks=True, record_size_limit=None)
        try:
            for record in reader.records:
                if isinstance(record, Metadata):
                    out[record.name] = dict(record.metadata)
                elif isinstance(record, DataEnd):
                    break
        except (McapError, EOFError, ValueError, OSError, struct.error):
            pass
    return out


def _has_footer(path: Path) -> bool:
    with open(path, "rb") as f:
        f.seek(0, os.SEEK_END)
        if f.tell() < 2 * len(_MAGIC):
            return False
        f.seek(-len(_MAGIC), os.SEEK_END)
        return f.read() == _MAGIC


def load_run(run_dir, names: Optional[Sequence[str]] = None) -> dict[str, np.ndarray]:
    """The signals of a run folder, as signals.npz holds them: (rows, N)
    arrays by name and `<name>.t` their sample times [s]. Read from its
    log.mcap (up to its last complete chunk), else from its signals.npz.
    names: only these signals (default all)."""
    run_dir = Path(run_dir)
    log = run_dir / LOG_FILE
    if log.is_file():
        return read_run_log(log, names).signals
    npz = run_dir / "signals.npz"
    if not npz.is_file():
        raise RunFolderError(f"{run_dir}: neither {LOG_FILE} nor signals.npz (is it a run "
                             "folder?)")
    with np.load(npz) as z:
        keys = z.files if names is None else [k for n in names for k in (n, f"{n}.t")]
        return {k: z[k] for k in keys if k in z.files}


def run_metadata(scenario_name: str, version: str) -> dict:
    return {"package": "icub_teleop", "version": version, "scenario": scenario_name,
            "started_utc": datetime.now(timezone.utc).isoformat()}
