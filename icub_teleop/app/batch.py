"""`icub-teleop batch`: retarget whole motion-capture collections, each take
replayed on the robot and balance-checked, one take per task on Dask's
distributed scheduler.

    icub-teleop batch INPUT... --out DIR [--kinematic | --physics]
        [--workers N] [--scheduler tcp://HOST:PORT] [--scenario S] [--force]
        [--rate HZ] [--start S] [--end S] [--plots] [--memory-limit M] [--quiet]

Inputs (`discover_takes`): .mvnx and .bvh files, YARP-dump folders, folders
searched for those (recursively; a YARP dump is not searched inside), and
globs of any of them. A take's name is its path relative to the folder
given, or its own name when given itself; its outputs go to
DIR/takes/<name>/:
  scenario.yaml, summary.json, signals.npz  what `icub-teleop run S --input
      TAKE [--kinematic] [--start] [--end]` writes (app.run's check_input
      and run_scenario on the scenario the command line sets up,
      `scenario_for_take`), without the Meshcat replay and, unless --plots,
      the plots;
  trajectory.npz, motion.npz, gmr.pkl  the robot's motion for learners
      (app.exports);
  run.log  what the take's run logged (warnings, the URDF's repairs);
  take.json  the configuration hash, the input's identity and the index row.
DIR/index.csv (and DIR/index.parquet with pyarrow installed) has one row per
input, INDEX_COLUMNS; DIR/batch.json what the batch ran and its totals.

Cluster: by default a LocalCluster of --workers worker processes, one
thread each (Drake holds the GIL), scheduler and workers bound to
127.0.0.1, no dashboard. --scheduler submits to a running cluster instead
(dask-jobqueue, dask-kubernetes, `dask scheduler`: docs/batch.md); its
workers need the same icub_teleop and the same paths to the inputs and DIR.

Resuming: a take is skipped when its take.json holds the configuration hash
this batch computes (`config_hash`: the resolved base scenario, the take's
command-line overrides, the export rate, the input's content (SHA-256 of its
bytes, reused while its files' sizes and mtimes are unchanged), the versions
of icub_teleop, Drake and icub-models and the content of models/), and the
take's outcome was its own (ok, or an error of its input or its run); --force
redoes it. A take whose worker died, or whose task raised, is not recorded
as done and runs again next time.

Isolation: a corrupt or unsupported input gives its row status `error` and
the error `icub-teleop run` would print for it (check_input), a run that
does not complete the run's reason, and the batch goes on. A task that raises is retried once
(retries=1 on its future); a worker that dies while running a take is
replaced and the take retried once (the local scheduler's allowed-failures
is 1), then recorded as an error.

Exit code: 0 when the batch ran to its end, whatever the takes' outcomes;
2 when it could not run (no inputs, a bad flag or scenario: a UsageError or
ScenarioError), 130 on Ctrl-C (the index then lists what finished).
"""

import argparse
import copy
import csv
import functools
import gc
import glob
import hashlib
import importlib.metadata
import io
import json
import logging
import math
import os
import sys
import time
import traceback
import uuid
import warnings
from contextlib import contextmanager
from dataclasses import dataclass, field
from datetime import datetime, timezone
from pathlib import Path
from typing import Iterator, Optional

import dask
from distributed import Client, LocalCluster, as_completed
from distributed.scheduler import KilledWorker
from pydrake.common.yaml import yaml_dump_typed, yaml_load_typed
from tqdm import tqdm

from ..errors import IcubTeleopError, UsageError
from ..motion.yarp_dump import STREAMS
from ..paths import models_dir
from .exports import export_run
from .run import apply_cli_overrides, check_input, run_scenario
from .run_folder import atomic_write_bytes, atomic_write_json, make_folder
from .scenario import Scenario, load_scenario

__all__ = ["INDEX_COLUMNS", "BatchResult", "Take", "TakeSpec", "cli_batch", "config_hash",
           "discover_takes", "input_identity", "run_batch", "run_take", "scenario_for_take"]

MOTION_SUFFIXES = (".mvnx", ".bvh")
TAKE_FILE = "take.json"
INDEX_CSV = "index.csv"
INDEX_PARQUET = "index.parquet"
BATCH_FILE = "batch.json"

# The index: one row per input, the columns a learner filters on first; types for Parquet.
INDEX_COLUMNS = (
    ("take", "string"),  # the take's name (its path under the input folder)
    ("status", "string"),  # ok | error
    ("error", "string"),  # why, for an error ("" when ok)
    ("duration_s", "float64"),  # the replayed recording's first to last sample [s]
    ("frames", "int64"),  # its samples
    ("fell", "bool"),  # the robot fell (BalanceMonitor)
    ("zmp_inside_fraction", "float64"),  # of the ticks after the lead-in
    ("cop_min_margin_m", "float64"),  # the CoP's smallest margin in the support polygon [m]
    ("upper_body_rmse_deg", "float64"),  # retargeted vs robot upper-body joints [deg]
    ("wall_s", "float64"),  # the take's task, start to end [s]
    ("cpu_s", "float64"),  # the CPU time of the worker process over the task [s]
    ("input", "string"),  # the input's path
    ("mode", "string"),  # kinematic | physics
    ("completed", "bool"),  # the run reached its end
    ("fell_at_s", "float64"),  # [s] on the run's time base (lead-in included)
    ("max_foot_tilt_deg", "float64"),
    ("max_foot_slip_m", "float64"),
    ("com_drift_m", "float64"),
    ("zmp_min_margin_m", "float64"),
    ("rate_hz", "float64"),  # the recording's sample rate [Hz]
    ("realtime_factor", "float64"),  # simulated (or replayed) s per wall s of the run
    ("output", "string"),  # the take's folder, relative to DIR
    ("skipped", "bool"),  # done by an earlier batch with the same configuration
    ("config_hash", "string"),
)
_COLUMN_NAMES = tuple(name for name, _ in INDEX_COLUMNS)
_SUMMARY_COLUMNS = ("fell", "zmp_inside_fraction", "cop_min_margin_m", "upper_body_rmse_deg",
                    "completed", "fell_at_s", "max_foot_tilt_deg", "max_foot_slip_m",
                    "com_drift_m", "zmp_min_margin_m", "realtime_factor")


# ---------------------------------------------------------------- inputs
@dataclass(frozen=True)
class Take:
    """One input: its name (unique in the batch) and its absolute path (as
    given: symbolic links kept, so that the run's input_source is the path
    `icub-teleop run --input` would be given)."""

    name: str
    path: Path


def is_yarp_dump(folder: Path) -> bool:
    """A folder with any of the YARP dump's stream folders (jointAngles/,
    pos/, COM/): one take (an incomplete one fails as that take)."""
    return any((folder / stream).is_dir() for stream in STREAMS)


def _walk(folder: Path) -> Iterator[Path]:
    """The takes under a folder, in sorted order."""
    for root, dirs, files in os.walk(folder):
        root_p = Path(root)
        if is_yarp_dump(root_p):
            dirs[:] = []
            yield root_p
            continue
        dirs.sort()
        for f in sorted(files):
            if Path(f).suffix.lower() in MOTION_SUFFIXES:
                yield root_p / f


def discover_takes(inputs: list[str]) -> list[Take]:
    """The takes of the command line's INPUTs (files, folders, globs), in
    order, each path once. Raises UsageError for an input that does not
    exist, a glob that matches nothing, no take at all, or two takes with
    one name."""
    takes: list[Take] = []
    seen: set[Path] = set()

    def add(name: str, path: Path) -> None:
        r = path.resolve()  # one take per file, however reached; named as given
        if r not in seen:
            seen.add(r)
            takes.append(Take(name, Path(os.path.abspath(path))))

    for arg in inputs:
        p = Path(arg).expanduser()
        if p.exists():
            matches = [p]
        elif glob.has_magic(arg):
            matches = [Path(m) for m in sorted(glob.glob(os.path.expanduser(arg), recursive=True))]
            if not matches:
                raise UsageError(f"{arg}: the glob matches nothing")
        else:
            raise UsageError(f"{arg}: no such file or folder")
        for m in matches:
            if m.is_dir() and not is_yarp_dump(m):
                for path in _walk(m):
                    add(path.relative_to(m).as_posix(), path)
            else:
                add(m.name, m)
    if not takes:
        raise UsageError(f"no takes (.mvnx, .bvh files or YARP-dump folders) in {' '.join(inputs)}")
    names: dict[str, list[Path]] = {}
    for t in takes:
        names.setdefault(t.name, []).append(t.path)
    clash = {n: ps for n, ps in names.items() if len(ps) > 1}
    if clash:
        n, ps = next(iter(clash.items()))
        raise UsageError(f"{len(clash)} take name(s) given by more than one input, e.g. {n!r}: "
                         f"{', '.join(map(str, ps))}; give their common folder instead, so "
                         "that each take is named by its path under it")
    return takes


def _files_of(path: Path) -> list[Path]:
    if path.is_dir():
        return sorted(p for p in path.rglob("*") if p.is_file())
    return [path] if path.is_file() else []


def input_identity(path: Path, previous: Optional[dict] = None) -> dict:
    """The input's identity: its files (path under it, size, mtime_ns) and
    the SHA-256 of their names and bytes. previous: an earlier identity of
    the same input; its SHA-256 is reused when the files' list is unchanged
    (the bytes are not read again)."""
    path = Path(path)
    files = _files_of(path)
    base = path if path.is_dir() else path.parent
    listing = [[f.relative_to(base).as_posix(), st.st_size, st.st_mtime_ns]
                for f, st in ((f, f.stat()) for f in files)]
    if previous and previous.get("files") == listing and previous.get("sha256"):
        return {"files": listing, "sha256": previous["sha256"]}
    h = hashlib.sha256()
    for f, (rel, _, _) in zip(files, listing):
        h.update(rel.encode() + b"\0")
        with open(f, "rb") as fh:
            for chunk in iter(functools.partial(fh.read, 1 << 20), b""):
                h.update(chunk)
        h.update(b"\0")
    return {"files": listing, "sha256": h.hexdigest()}


@functools.lru_cache(maxsize=1)
def software_identity() -> dict:
    """The versions and model files every result depends on."""
    versions = {}
    for dist in ("icub_teleop", "drake", "icub-models"):
        try:
            versions[dist] = importlib.metadata.version(dist)
        except importlib.metadata.PackageNotFoundError:
            versions[dist] = None
    h = hashlib.sha256()
    for f in sorted(models_dir().glob("*")):
        if f.is_file():
            h.update(f.name.encode() + b"\0" + f.read_bytes() + b"\0")
    return {"versions": versions, "models_sha256": h.hexdigest()}


# ---------------------------------------------------------------- one take
@dataclass(frozen=True)
class TakeSpec:
    """What a worker needs to run one take (plain values: it is pickled).

    base_scenario_yaml: the scenario as loaded (yaml_dump_typed), before the
    take's overrides: input, kinematic (None: the scenario's own; True
    --kinematic; False --physics), start_s / end_s (None: unset), plots."""

    take: str
    input: str
    out_dir: str
    base_scenario_yaml: str
    kinematic: Optional[bool] = None
    start_s: Optional[float] = None
    end_s: Optional[float] = None
    plots: bool = False
    rate_hz: Optional[float] = None
    config_hash: str = ""
    identity: dict = field(default_factory=dict)
    output: str = ""  # the take's folder relative to DIR

    def overrides(self) -> dict:
        return {"input": self.input, "kinematic": self.kinematic, "start_s": self.start_s,
                "end_s": self.end_s, "plots": self.plots}


@functools.lru_cache(maxsize=4)
def _base_scenario(text: str) -> Scenario:
    """The base scenario of a batch, parsed once per process."""
    return yaml_load_typed(schema=Scenario, data=text)


def scenario_for_take(base: Scenario, input_path: str, *, kinematic: Optional[bool] = None,
                      start_s: Optional[float] = None, end_s: Optional[float] = None,
                      plots: bool = False) -> Scenario:
    """The scenario `icub-teleop run` sets up for `--input input_path`
    (`--kinematic` when kinematic is True, `--start`, `--end`): app.run's
    apply_cli_overrides on a copy of base; kinematic False (--physics) then
    turns the scenario's own kinematic mode off; log.plots = plots (the
    Meshcat replay is left out by the caller: run_scenario(record_html=False))."""
    sc = copy.deepcopy(base)
    args = argparse.Namespace(input=input_path, kinematic=bool(kinematic), start=start_s,
                              end=end_s)
    apply_cli_overrides(sc, args)
    if kinematic is False:
        sc.kinematic = False
    sc.log.plots = bool(plots)
    sc.validate()
    return sc


def config_hash(base_scenario_yaml: str, overrides: dict, identity: dict,
                rate_hz: Optional[float]) -> str:
    """SHA-256 of everything a take's outputs depend on (module docstring)."""
    key = {"scenario": base_scenario_yaml, "overrides": overrides,
           "input_sha256": identity.get("sha256"), "rate_hz": rate_hz, **software_identity()}
    return hashlib.sha256(json.dumps(key, sort_keys=True).encode()).hexdigest()


_TAKE_LOGGERS = ("icub_teleop", "drake", "py.warnings")


@contextmanager
def _take_log(path: Path) -> Iterator[None]:
    """The package's, Drake's and Python's warnings logged to `path` alone
    while a take runs (one take at a time per worker process)."""
    handler = logging.FileHandler(path, mode="w")
    handler.setFormatter(logging.Formatter("%(levelname)s %(name)s: %(message)s"))
    saved = []
    for name in _TAKE_LOGGERS:
        lg = logging.getLogger(name)
        saved.append((lg, lg.level, lg.propagate))
        lg.addHandler(handler)
        lg.setLevel(logging.INFO)
        lg.propagate = False
    logging.captureWarnings(True)
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("default")
            yield
    finally:
        logging.captureWarnings(False)
        for lg, level, propagate in saved:
            lg.removeHandler(handler)
            lg.setLevel(level)
            lg.propagate = propagate
        handler.close()


def _finite(v) -> Optional[float]:
    if v is None or isinstance(v, bool):
        return v
    try:
        f = float(v)
    except (TypeError, ValueError):
        return None
    return f if math.isfinite(f) else None


def _base_row(spec: TakeSpec, mode: str) -> dict:
    row = {name: None for name in _COLUMN_NAMES}
    row.update(take=spec.take, input=spec.input, mode=mode, output=spec.output,
               config_hash=spec.config_hash, skipped=False, error="")
    return row


def _mode_of(spec: TakeSpec, scenario: Optional[Scenario]) -> str:
    if scenario is not None:
        return "kinematic" if scenario.kinematic else "physics"
    return {True: "kinematic", False: "physics"}.get(spec.kinematic, "")


def run_take(spec: TakeSpec) -> dict:
    """One take on a worker: the run (app.run.run_scenario, as the command
    line's), its exports, take.json; returns its index row. Raises only on
    a bug of ours (Dask then retries the task once)."""
    w0, c0 = time.perf_counter(), time.process_time()
    out = Path(spec.out_dir)
    make_folder(out)
    (out / TAKE_FILE).unlink(missing_ok=True)  # not done until written again
    sc = scenario_for_take(_base_scenario(spec.base_scenario_yaml), spec.input,
                           kinematic=spec.kinematic, start_s=spec.start_s, end_s=spec.end_s,
                           plots=spec.plots)
    row = _base_row(spec, _mode_of(spec, sc))
    exported: dict = {}
    with _take_log(out / "run.log"):
        try:  # the input, checked and loaded as `icub-teleop run` does before building
            motion = check_input(sc)
        except IcubTeleopError as e:  # a corrupt or unsupported input: the take's error
            row.update(status="error", error=f"{type(e).__name__}: {e}", completed=False)
            logging.getLogger("icub_teleop").error("%s", row["error"])
            motion = None
        if motion is not None:
            row.update(frames=int(motion.num_samples), rate_hz=float(motion.rate_hz),
                       duration_s=float(motion.t[-1] - motion.t[0]))
            summary = run_scenario(sc, out, record_html=False, progress=False, motion=motion)
            for k in _SUMMARY_COLUMNS:
                v = summary.get(k)
                row[k] = v if isinstance(v, bool) or v is None else _finite(v)
            row["status"], row["error"] = "ok", ""
            if not summary.get("completed"):
                row["status"] = "error"
                row["error"] = str(summary.get("reason") or "the run did not complete")
            else:
                try:
                    exported = export_run(out, sc, summary, spec.rate_hz,
                                          motion_duration_s=row["duration_s"])
                except Exception as e:  # the run's files stay; the row says what failed
                    row["status"] = "error"
                    row["error"] = f"exports: {type(e).__name__}: {e}"
                    logging.getLogger("icub_teleop").error("%s\n%s", row["error"],
                                                           traceback.format_exc())
    row["wall_s"] = time.perf_counter() - w0
    row["cpu_s"] = time.process_time() - c0
    atomic_write_json(out / TAKE_FILE, {
        "config_hash": spec.config_hash, "input": spec.input, "identity": spec.identity,
        "overrides": spec.overrides(), "rate_hz": spec.rate_hz, "exports": exported,
        "software": software_identity(), "row": row})
    return row


def _failure_row(spec: TakeSpec, message: str) -> dict:
    row = _base_row(spec, _mode_of(spec, None))
    row.update(status="error", error=message)
    return row


# ---------------------------------------------------------------- the index
def _csv_value(v) -> str:
    if v is None:
        return ""
    if isinstance(v, float):
        return repr(v)
    return str(v)


def write_index(out: Path, rows: list[dict]) -> list[Path]:
    """DIR/index.csv (and index.parquet with pyarrow), atomically; returns
    the paths written."""
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(_COLUMN_NAMES)
    for r in rows:
        w.writerow([_csv_value(r.get(c)) for c in _COLUMN_NAMES])
    atomic_write_bytes(out / INDEX_CSV, buf.getvalue().encode())
    written = [out / INDEX_CSV]
    try:
        import pyarrow as pa  # optional
        import pyarrow.parquet as pq
    except ImportError:
        return written
    types = {"string": pa.string(), "bool": pa.bool_(), "int64": pa.int64(),
             "float64": pa.float64()}
    schema = pa.schema([(name, types[kind]) for name, kind in INDEX_COLUMNS])
    table = pa.Table.from_pylist([{c: r.get(c) for c in _COLUMN_NAMES} for r in rows],
                                 schema=schema)
    sink = pa.BufferOutputStream()
    pq.write_table(table, sink)
    atomic_write_bytes(out / INDEX_PARQUET, sink.getvalue().to_pybytes())
    written.append(out / INDEX_PARQUET)
    return written


# ---------------------------------------------------------------- the batch
@dataclass
class BatchResult:
    """What a batch did: the index rows (input order) and its counts."""

    out_dir: Path
    rows: list[dict]
    ran: int
    skipped: int
    wall_s: float
    index_files: list[Path]
    scheduler: str = ""
    workers: list[str] = field(default_factory=list)  # the workers' addresses

    @property
    def errors(self) -> list[dict]:
        return [r for r in self.rows if r["status"] != "ok"]

    @property
    def ok(self) -> int:
        return sum(1 for r in self.rows if r["status"] == "ok")


def _read_take_file(folder: Path) -> Optional[dict]:
    try:
        return json.loads((folder / TAKE_FILE).read_text())
    except (OSError, ValueError):
        return None


def _plan(takes: list[Take], out: Path, base_yaml: str, *, kinematic, start_s, end_s, plots,
          rate_hz, force: bool) -> tuple[list[TakeSpec], dict[str, dict]]:
    """The specs to run and the rows of the takes skipped (done before with
    the same configuration)."""
    specs, skipped = [], {}
    for take in takes:
        folder = out / "takes" / take.name
        previous = _read_take_file(folder)
        identity = input_identity(take.path, (previous or {}).get("identity"))
        spec = TakeSpec(take=take.name, input=str(take.path), out_dir=str(folder),
                        base_scenario_yaml=base_yaml, kinematic=kinematic, start_s=start_s,
                        end_s=end_s, plots=plots, rate_hz=rate_hz,
                        identity=identity, output=folder.relative_to(out).as_posix())
        h = config_hash(base_yaml, spec.overrides(), identity, rate_hz)
        spec = TakeSpec(**{**spec.__dict__, "config_hash": h})
        if (not force and previous and previous.get("config_hash") == h
                and isinstance(previous.get("row"), dict)):
            skipped[take.name] = {**previous["row"], "skipped": True}
        else:
            specs.append(spec)
    return specs, skipped


@contextmanager
def dask_client(scheduler: Optional[str], workers: int,
                memory_limit: Optional[str] = None) -> Iterator[Client]:
    """A client of the cluster at `scheduler`, or of a new LocalCluster of
    `workers` single-threaded worker processes on 127.0.0.1 (no dashboard;
    a worker that dies running a task: the task retried once).

    The caller's garbage is collected first, on the caller's thread: the
    client's event-loop thread would otherwise run the cyclic collector on
    it (Drake objects of an earlier simulation in the same process), and a
    process aborted so in the test suite ("Fatal Python error: Aborted",
    garbage-collecting in the client's thread)."""
    gc.collect()
    if scheduler:
        client = Client(scheduler)
        try:
            yield client
        finally:
            client.close()
        return
    with dask.config.set({"distributed.scheduler.allowed-failures": 1}):
        # the scheduler's HTTP server (health, metrics) cannot be turned off:
        # loopback, on a free port
        cluster = LocalCluster(n_workers=workers, threads_per_worker=1, processes=True,
                               host="127.0.0.1", dashboard_address="127.0.0.1:0",
                               worker_dashboard_address=None,
                               memory_limit=memory_limit or "auto",
                               silence_logs=logging.ERROR)
    try:
        client = Client(cluster)
        try:
            yield client
        finally:
            client.close()
    finally:
        # a worker whose interpreter takes over the nanny's 4 s to tear down
        # after the last take is killed; that is the end, not a failure
        nanny = logging.getLogger("distributed.nanny")
        level = nanny.level
        nanny.setLevel(logging.ERROR)
        try:
            cluster.close()
        finally:
            nanny.setLevel(level)


@contextmanager
def _quiet_dask() -> Iterator[None]:
    """Dask's own INFO chatter (workers starting, connections) off the
    console while the batch runs; its warnings stay."""
    lg = logging.getLogger("distributed")
    level = lg.level
    lg.setLevel(logging.WARNING)
    try:
        yield
    finally:
        lg.setLevel(level)


def _progress(total: int, quiet: bool) -> tqdm:
    return tqdm(total=total, unit="take", file=sys.stderr, disable=quiet or total == 0,
                dynamic_ncols=True, smoothing=0.0,
                bar_format="{n_fmt}/{total_fmt} takes{postfix} | {elapsed} elapsed, "
                           "ETA {remaining}")


def run_batch(inputs: list[str], out_dir: Path, *, scenario: str = "replay",
              kinematic: Optional[bool] = None, workers: Optional[int] = None,
              scheduler: Optional[str] = None, force: bool = False,
              rate_hz: Optional[float] = None, start_s: Optional[float] = None,
              end_s: Optional[float] = None, plots: bool = False,
              memory_limit: Optional[str] = None, quiet: bool = False) -> BatchResult:
    """Run every take of `inputs` (discover_takes) into out_dir (module
    docstring). Raises UsageError / ScenarioError before any take runs when
    the batch cannot run; KeyboardInterrupt after writing the index of what
    finished."""
    w0 = time.perf_counter()
    started = datetime.now(timezone.utc).isoformat()
    if rate_hz is not None and not (math.isfinite(rate_hz) and rate_hz > 0):
        raise UsageError(f"--rate must be > 0 Hz, got {rate_hz}")
    if workers is not None and workers < 1:
        raise UsageError(f"--workers must be >= 1, got {workers}")
    takes = discover_takes(inputs)
    base = load_scenario(scenario)
    if base.mode != "teleop":
        raise UsageError(f"scenario {base.name} is mode {base.mode!r}: batch replays "
                         "recordings with a teleop scenario (default: replay)")
    base_yaml = yaml_dump_typed(base)
    # the command line's errors before any take runs: the first take's scenario
    first = scenario_for_take(_base_scenario(base_yaml), str(takes[0].path), kinematic=kinematic,
                              start_s=start_s, end_s=end_s, plots=plots)
    if first.motion.is_live:
        raise UsageError("batch replays recordings, not live streams")
    out = Path(out_dir).expanduser().resolve()
    make_folder(out)
    specs, skipped = _plan(takes, out, base_yaml, kinematic=kinematic, start_s=start_s,
                           end_s=end_s, plots=plots, rate_hz=rate_hz, force=force)
    done: dict[str, dict] = dict(skipped)
    n_workers = workers or len(os.sched_getaffinity(0))
    address = ""
    worker_addresses: list[str] = []
    if not quiet:
        where = "" if scheduler else f" on {n_workers} local worker(s)"
        print(f"batch: {len(takes)} takes: {len(skipped)} skipped (done before with this "
              f"configuration), {len(specs)} to run{where}", file=sys.stderr, flush=True)
    mode = "kinematic" if first.kinematic else "physics"

    def finish(index_only: bool = False) -> BatchResult:
        rows = [done[t.name] for t in takes if t.name in done]
        files = write_index(out, rows)
        result = BatchResult(out, rows, ran=len(done) - len(skipped), skipped=len(skipped),
                             wall_s=time.perf_counter() - w0, index_files=files,
                             scheduler=address, workers=worker_addresses)
        frames = sum(r["frames"] or 0 for r in rows if not r.get("skipped"))
        atomic_write_json(out / BATCH_FILE, {
            "inputs": list(inputs), "scenario": scenario, "mode": mode,
            "workers": None if scheduler else n_workers, "scheduler": address,
            "worker_addresses": worker_addresses,
            "started_utc": started, "wall_s": result.wall_s, "finished": not index_only,
            "takes": len(takes), "ran": result.ran, "skipped": result.skipped,
            "ok": result.ok, "errors": len(result.errors), "frames_run": frames,
            "frames_per_s": frames / result.wall_s if result.wall_s > 0 else None,
            "index": [str(f) for f in files], **software_identity()})
        return result

    if not specs:
        return finish()
    try:
        with _quiet_dask(), dask_client(scheduler, n_workers, memory_limit) as client:
            address = client.scheduler.address
            if not scheduler:  # a local cluster's workers are all up (a remote one's join later)
                worker_addresses[:] = sorted(client.scheduler_info()["workers"])
            futures = {}
            for spec in specs:
                size = sum(f[1] for f in spec.identity.get("files", []))
                fut = client.submit(run_take, spec, retries=1, pure=False, priority=size,
                                    key=f"icub-take-{spec.config_hash[:12]}-{uuid.uuid4().hex[:8]}")
                futures[fut] = spec
            failed = frames = 0
            t_run = time.perf_counter()
            with _progress(len(specs), quiet) as bar:
                for fut in as_completed(futures):
                    spec = futures[fut]
                    try:
                        row = fut.result()
                    except KilledWorker as e:
                        row = _failure_row(spec, f"the worker running it died, also on its "
                                                 f"retry (KilledWorker: {e})")
                    except Exception as e:  # our task raised, also on its retry
                        row = _failure_row(spec, f"{type(e).__name__}: {e}")
                    done[spec.take] = row
                    failed += row["status"] != "ok"
                    frames += row["frames"] or 0
                    rate = frames / max(time.perf_counter() - t_run, 1e-9)
                    bar.set_postfix_str(f"{failed} failed, {rate:,.0f} frames/s", refresh=False)
                    bar.update(1)
    except KeyboardInterrupt:
        finish(index_only=True)
        raise
    return finish()


# ---------------------------------------------------------------- CLI
def cli_batch(args) -> int:
    """`icub-teleop batch`: exit 0 when the batch ran (whatever the takes'
    outcomes); a UsageError or ScenarioError (exit 2) when it could not."""
    kinematic = True if args.kinematic else (False if args.physics else None)
    result = run_batch(args.inputs, Path(args.out), scenario=args.scenario,
                       kinematic=kinematic, workers=args.workers, scheduler=args.scheduler,
                       force=args.force, rate_hz=args.rate, start_s=args.start,
                       end_s=args.end, plots=args.plots, memory_limit=args.memory_limit,
                       quiet=args.quiet)
    n = len(result.rows)
    print(f"batch: {n} takes: {result.ok} ok, {len(result.errors)} error, "
          f"{result.skipped} skipped (done before with this configuration; --force redoes "
          f"them), {result.wall_s:.1f} s")
    for f in result.index_files:
        print(f"  index: {f}")
    print(f"  takes: {result.out_dir / 'takes'}/<take>/ (summary.json, trajectory.npz, "
          "motion.npz, gmr.pkl)")
    for r in result.errors:
        print(f"  error: {r['take']}: {r['error']}")
    return 0
