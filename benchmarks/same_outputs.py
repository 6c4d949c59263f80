"""Same outputs: every scenario run at an older revision and at the working
tree, their summaries and signals compared.

    .venv/bin/python -m benchmarks.same_outputs --rev REV [--against REV2]
        [--scenarios NAME ...] [--take PATH] [--out DIR] [--duration S] [--tol 1e-9]
        [--timeout S] [--compare-only]

REV's icub_teleop/, models/ and diagrams/ are exported (git archive) into
DIR/_rev_src; each case then runs twice as a subprocess of this same
Python, once with PYTHONPATH at the export and once at the working tree,
through each side's own command line (the flat layout's `python -m
icub_teleop.cli`, the subpackages' `python -m icub_teleop.app.cli`), one
run at a time, into DIR/rev/CASE and DIR/tree/CASE. Each side runs its own
diagrams/CASE.yaml, with plots and replay.html turned off (DIR/scenarios/).
--against REV2 compares REV with another revision instead of the working
tree (exported into DIR/_against_src, runs in DIR/against/CASE): the
commits between two revisions can be bisected without checking them out.

Cases (default: all but live):
  every scenario in diagrams/ (stand, squat, hip_roll, grasp, fall_back,
    one_foot, one_foot_sudden, ...), `replay` on the real take --take;
  replay_kinematic  `run replay --kinematic --input TAKE` (the fast path);
  live  (only when named) `icub-teleop stream synthetic:squat --loop` on a
    loopback port and `run live` on it for --live-duration seconds. A live
    run is paced by the wall clock and reads datagrams as they arrive, so
    its outputs differ between any two runs: it is compared and reported,
    never counted as a difference.

Compared: summary.json, every key recursively (numbers to --tol, anything
else for equality; a key only the newer side has is listed as new, one
only the revision has is a difference), and signals.npz, every array
(shapes equal, largest absolute difference <= --tol, NaN equal to NaN),
except the wall-clock figures listed in SUMMARY_EXCLUDED and
SIGNAL_EXCLUDED. The exit codes of the two runs must agree too.

Writes DIR/report.md (per case: identical, the same within --tol, or the
largest difference per differing key and array) and DIR/report.json;
exits 1 when a case differs beyond --tol (live excepted), 0 otherwise.
The physics runs take minutes each on a loaded machine; --duration S
shortens every run for a quick check.
"""

import argparse
import json
import math
import os
import shutil
import socket
import subprocess
import sys
import tempfile
import time
from dataclasses import dataclass, field
from datetime import datetime, timezone
from pathlib import Path
from typing import Any, Optional

import numpy as np
import yaml

from . import revision

# summary.json keys that are wall-clock figures (or where the run was written),
# never compared; a key ending in `_ms` is a timing [ms] (with its sub-keys)
SUMMARY_EXCLUDED = {
    "wall_s": "wall-clock seconds of the run",
    "realtime_factor": "simulated over wall-clock seconds",
    "total_wall_s": "wall-clock seconds of the kinematic run, setup included",
    "frames_per_s": "kinematic frames per wall-clock second",
    "run_dir": "the run folder (DIR/rev/... against DIR/tree/...)",
    "warnings": "only its entries about the real-time factor (they quote it); the "
                "others are compared",
    "*_ms": "wall-clock timings in ms (controller_tick_ms, zmp_solve_ms, ...)",
}
# signals.npz: rows of arrays that are wall-clock timings; name -> (rows of
# an array of n rows, reason). Arrays whose name ends in `_ms` are timings too.
SIGNAL_EXCLUDED = {
    "controller_status": (lambda n: [n - 3],
                          "row 2 L (of 2 L + 3): the controller's tick time [ms]"),
    "zmp_status": (lambda n: [3], "row 3 (of 4): the ZMP QP's solve time [ms]"),
}
INFORMATIONAL = {"live": "a live run is paced by the wall clock and reads datagrams as "
                         "they arrive: no two runs agree"}
DEFAULT_TAKE = Path("/work/shared/data/yarp/N-squat")


@dataclass
class Side:
    name: str  # "rev", and "tree" (or "against" for --against)
    source: str  # the git revision, or revision.TREE
    root: Path  # what PYTHONPATH points at (holds icub_teleop/, models/, diagrams/)
    cli: str = ""  # the module `python -m` runs

    def env(self) -> dict:
        env = dict(os.environ)
        env["PYTHONPATH"] = os.pathsep.join([str(self.root)] + (
            [env["PYTHONPATH"]] if env.get("PYTHONPATH") else []))
        env["MPLBACKEND"] = "Agg"
        env.pop("ICUB_TELEOP_DEBUG", None)
        return env


@dataclass
class Run:
    exit_code: Optional[int]
    wall_s: float
    out: Path
    log: Path


@dataclass
class Comparison:
    case: str
    command: str
    runs: dict = field(default_factory=dict)  # side name -> Run
    differences: list = field(default_factory=list)  # (what, key, detail, max_abs)
    within_tol: list = field(default_factory=list)  # (what, key, max_abs), 0 < max_abs <= tol
    first_change: list = field(default_factory=list)  # (t [s], signal, rows) of the first change
    new_keys: list = field(default_factory=list)  # in the tree only
    compared: int = 0  # numbers compared
    bit_identical: bool = True
    max_abs: float = 0.0
    error: str = ""

    @property
    def informational(self) -> bool:
        return self.case in INFORMATIONAL

    def status(self, tol: float) -> str:
        if self.error:
            return "FAILED"
        if self.differences:
            return "differs (informational)" if self.informational else "DIFFERS"
        if self.bit_identical:
            return "identical"
        return f"the same within {tol:g}"


# ---- comparing -----------------------------------------------------------------

def _excluded_key(key: str) -> bool:
    return (key in SUMMARY_EXCLUDED and key != "warnings") or key.endswith("_ms")


def _without_realtime(warnings: Any) -> Any:
    """A summary's warnings without those about the real-time factor."""
    if not isinstance(warnings, list):
        return warnings
    return [w for w in warnings if not (isinstance(w, str) and "real time" in w)]


def _is_number(v: Any) -> bool:
    return isinstance(v, (int, float)) and not isinstance(v, bool)


def _num_diff(a: float, b: float) -> float:
    """|a - b|, 0 for equal infinities and for NaN against NaN, inf for NaN
    against a number."""
    if a == b or (math.isnan(a) and math.isnan(b)):
        return 0.0
    if math.isnan(a) or math.isnan(b):
        return math.inf
    return abs(a - b)


def compare_summary(a: Any, b: Any, cmp: Comparison, tol: float, path: str = "") -> None:
    """Every key of summary a (the revision) against b (the newer side), into cmp."""
    if isinstance(a, dict) and isinstance(b, dict):
        for k in a:
            p = f"{path}.{k}" if path else k
            if _excluded_key(k):
                continue
            if k not in b:
                cmp.differences.append(("summary", p, "missing in the newer side", math.inf))
            elif k == "warnings":
                compare_summary(_without_realtime(a[k]), _without_realtime(b[k]), cmp, tol, p)
            else:
                compare_summary(a[k], b[k], cmp, tol, p)
        cmp.new_keys += [f"{path}.{k}" if path else k for k in b
                         if k not in a and not _excluded_key(k)]
        return
    if isinstance(a, list) and isinstance(b, list):
        if len(a) != len(b):
            cmp.differences.append(("summary", path, f"length {len(a)} -> {len(b)}", math.inf))
            return
        if a and all(_is_number(x) for x in a) and all(_is_number(x) for x in b):
            d = max(_num_diff(float(x), float(y)) for x, y in zip(a, b))
            _count_number(cmp, "summary", path, d, tol, a != b, len(a))
            return
        for i, (x, y) in enumerate(zip(a, b)):
            compare_summary(x, y, cmp, tol, f"{path}[{i}]")
        return
    if _is_number(a) and _is_number(b):
        _count_number(cmp, "summary", path, _num_diff(float(a), float(b)), tol, a != b, 1)
        return
    if a != b or type(a) is not type(b):
        cmp.bit_identical = False
        cmp.differences.append(("summary", path, f"{a!r} -> {b!r}", math.inf))


def _count_number(cmp: Comparison, what: str, key: str, d: float, tol: float,
                  changed: bool, n: int, detail: str = "") -> None:
    cmp.compared += n
    if changed:
        cmp.bit_identical = False
    if d > cmp.max_abs:
        cmp.max_abs = d
    if d > tol:
        cmp.differences.append((what, key, detail, d))
    elif d > 0:
        cmp.within_tol.append((what, key, d))


def _array_diff(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """|a - b| elementwise, 0 where equal (infinities too) or both NaN, inf
    where only one is NaN."""
    a, b = a.astype(float), b.astype(float)
    with np.errstate(invalid="ignore"):
        d = np.abs(a - b)
    same = (a == b) | (np.isnan(a) & np.isnan(b))
    d[same] = 0.0
    d[np.isnan(d)] = np.inf
    return d


def compare_signals(A: dict, B: dict, cmp: Comparison, tol: float) -> None:
    """Every array of signals A (the revision) against B (the newer side), into cmp."""
    for name in A:
        if name.endswith("_ms"):
            continue
        if name not in B:
            cmp.differences.append(("signals", name, "missing in the newer side", math.inf))
            continue
        a, b = A[name], B[name]
        if a.shape != b.shape:
            cmp.differences.append(("signals", name, f"shape {a.shape} -> {b.shape}", math.inf))
            continue
        if a.dtype.kind not in "biuf" or b.dtype.kind not in "biuf":
            if not np.array_equal(a, b):
                cmp.differences.append(("signals", name, "values differ", math.inf))
            continue
        d = _array_diff(a, b)
        if name in SIGNAL_EXCLUDED and d.ndim == 2:
            d[SIGNAL_EXCLUDED[name][0](d.shape[0])] = 0.0
        changed = bool(d.any())
        m = float(d.max()) if d.size else 0.0
        t = B.get(f"{name}.t")
        if changed and d.ndim == 2 and t is not None and t.shape == (d.shape[1],):
            col = int(np.flatnonzero(d.any(axis=0))[0])
            cmp.first_change.append((float(t[col]), name, np.flatnonzero(d[:, col])))
        detail = ""
        if m > tol and d.ndim == 2:
            rows = np.flatnonzero(d.max(axis=1) > tol)
            col = int(np.flatnonzero((d > tol).any(axis=0))[0])
            when = f" from t = {float(t[col]):.4g} s" if t is not None and t.shape == (
                d.shape[1],) else f" from column {col}"
            worst = int(np.argmax(d.max(axis=1)))
            names = _row_names(name, d.shape[0])
            detail = (f"{rows.size} of {d.shape[0]} rows > tol (worst row {worst}"
                      f"{f' {names[worst]}' if names else ''}: rows {_ranges(rows)}){when}")
        _count_number(cmp, "signals", name, m, tol, changed, d.size, detail)
    cmp.new_keys += [f"signals:{n}" for n in B if n not in A]


def _row_names(name: str, n: int) -> list:
    """Names of the rows of signal `name` where the working tree says them
    (the balance monitor's SLICES), else []."""
    if name != "balance":
        return []
    try:
        slices = revision.symbol("icub_teleop", "SLICES")
    except (ImportError, AttributeError, KeyError, RuntimeError):
        return []
    names = [""] * n
    for field_name, s in slices.items():
        for i in range(s.start, min(s.stop, n)):
            names[i] = field_name if s.stop - s.start == 1 else f"{field_name}[{i - s.start}]"
    return names if all(names) else []


def _ranges(idx: np.ndarray) -> str:
    out, start, prev = [], None, None
    for i in list(idx) + [None]:
        if start is None:
            start = prev = i
        elif i is not None and i == prev + 1:
            prev = i
        else:
            out.append(f"{start}" if start == prev else f"{start}-{prev}")
            start = prev = i
    return ", ".join(out[:8]) + (", ..." if len(out) > 8 else "")


def compare_runs(cmp: Comparison, tol: float) -> None:
    ra, rb = cmp.runs["rev"], next(r for k, r in cmp.runs.items() if k != "rev")
    if ra.exit_code != rb.exit_code:
        cmp.differences.append(("run", "exit code", f"{ra.exit_code} -> {rb.exit_code}",
                                math.inf))
    for f in ("summary.json", "signals.npz"):
        missing = [s for s, r in cmp.runs.items() if not (r.out / f).is_file()]
        if missing:
            cmp.error = (cmp.error + "; " if cmp.error else "") + \
                f"no {f} from {', '.join(missing)} (see the logs)"
    if cmp.error:
        return
    compare_summary(json.loads((ra.out / "summary.json").read_text()),
                    json.loads((rb.out / "summary.json").read_text()), cmp, tol)
    with np.load(ra.out / "signals.npz") as A, np.load(rb.out / "signals.npz") as B:
        compare_signals(dict(A), dict(B), cmp, tol)


# ---- running -------------------------------------------------------------------

def _scenario_file(side: Side, name: str, into: Path) -> Path:
    """side's diagrams/NAME.yaml with plots and replay.html off (when its
    Scenario has those switches), written into `into`."""
    text = (side.root / "diagrams" / f"{name}.yaml").read_text()
    layout = revision.layout_of(side.root / "icub_teleop")
    scenario_py = side.root / "icub_teleop" / (
        "app/scenario.py" if layout == "subpackages" else "scenario.py")
    if "replay_html" in scenario_py.read_text():
        try:
            data = yaml.safe_load(text) or {}
            data.setdefault("log", {}).update({"replay_html": False, "plots": False})
            text = yaml.safe_dump(data, sort_keys=False)
        except yaml.YAMLError:  # Drake's tags (!Variant): add the section as text
            if not any(line.startswith("log:") for line in text.splitlines()):
                text += "\nlog:\n  replay_html: false\n  plots: false\n"
    into.mkdir(parents=True, exist_ok=True)
    out = into / f"{name}.yaml"
    out.write_text(text)
    return out


def _free_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def run_case(side: Side, case: str, args, out_dir: Path) -> tuple[Run, str]:
    """One run of `case` by `side`'s command line; (the run, the command)."""
    scenario = "replay" if case == "replay_kinematic" else case
    yaml_path = _scenario_file(side, scenario, out_dir / "scenarios" / side.name)
    run_out = out_dir / side.name / case
    if run_out.exists():
        shutil.rmtree(run_out)
    log = out_dir / side.name / f"{case}.log"
    log.parent.mkdir(parents=True, exist_ok=True)
    cmd = [sys.executable, "-m", side.cli, "run", str(yaml_path), "--out", str(run_out),
           "--quiet"]
    if case in ("replay", "replay_kinematic"):
        cmd += ["--input", str(args.take)]
    if case == "replay_kinematic":
        cmd += ["--kinematic"]
    stream = None
    if case == "live":
        port = _free_port()
        cmd += ["--input", f"udp://127.0.0.1:{port}", "--duration", f"{args.live_duration:g}"]
        stream_cmd = [sys.executable, "-m", side.cli, "stream", "synthetic:squat", "--port",
                      str(port), "--loop"]
    elif args.duration is not None:
        cmd += ["--duration", f"{args.duration:g}"]
    t0 = time.perf_counter()
    with open(log, "w") as f:
        f.write(" ".join(cmd) + "\n")
        f.flush()
        try:
            if case == "live":
                stream = subprocess.Popen(stream_cmd, cwd=side.root, env=side.env(),
                                          stdout=f, stderr=subprocess.STDOUT)
                time.sleep(2.0)  # the sender up before the receiver waits for it
            p = subprocess.run(cmd, cwd=side.root, env=side.env(), stdout=f,
                               stderr=subprocess.STDOUT, timeout=args.timeout)
            code: Optional[int] = p.returncode
        except subprocess.TimeoutExpired:
            f.write(f"\nsame_outputs: timed out after {args.timeout} s\n")
            code = None
        finally:
            if stream is not None:
                stream.terminate()
                try:
                    stream.wait(timeout=10)
                except subprocess.TimeoutExpired:
                    stream.kill()
    shown = " ".join(["python", "-m", side.cli, "run", case if case != "replay_kinematic"
                      else "replay"] + cmd[cmd.index("--quiet") + 1:])
    run = Run(code, time.perf_counter() - t0, run_out, log)
    log.with_suffix(".json").write_text(json.dumps(
        {"exit_code": code, "wall_s": run.wall_s, "command": shown}))
    return run, shown


def earlier_run(side: Side, case: str, out_dir: Path) -> tuple[Run, str]:
    """The run of `case` by `side` that an earlier call left in out_dir."""
    log = out_dir / side.name / f"{case}.log"
    meta = json.loads(log.with_suffix(".json").read_text())
    return Run(meta["exit_code"], meta["wall_s"], out_dir / side.name / case, log), \
        meta["command"]


def _check_import(side: Side) -> None:
    """The side's subprocess imports the side's package, not another one."""
    p = subprocess.run([sys.executable, "-c", "import icub_teleop; print(icub_teleop.__file__)"],
                       cwd=side.root, env=side.env(), capture_output=True, text=True,
                       check=True)
    got = Path(p.stdout.strip()).resolve()
    if not got.is_relative_to(side.root.resolve()):
        raise SystemExit(f"same_outputs: {side.name} imports {got}, not its own "
                         f"package under {side.root}")


def cases_of(side: Side) -> list[str]:
    return sorted(p.stem for p in (side.root / "diagrams").glob("*.yaml"))


# ---- the report ----------------------------------------------------------------

def _fmt(d: float) -> str:
    return "inf" if math.isinf(d) else f"{d:.3g}"


def write_report(path: Path, comparisons: list, sides: dict, args, skipped: dict) -> None:
    tol = args.tol
    layout = {k: revision.layout_of(s.root / "icub_teleop") for k, s in sides.items()}
    duration = "each scenario its own" if args.duration is None else f"{args.duration:g} s"
    lines = [
        "# Same outputs",
        "",
        f"`python -m benchmarks.same_outputs {' '.join(args.argv)}`",
        "",
        f"- revision: {revision.describe(args.rev)}, layout {layout['rev']} (DIR/rev)",
        f"- against: {revision.describe(args.against or revision.TREE)}, layout "
        f"{layout[args.bname]} (DIR/{args.bname})",
        f"- tolerance: largest absolute difference <= {tol:g}",
        f"- duration: {duration}; replayed take: {args.take}",
        f"- run at {datetime.now(timezone.utc):%Y-%m-%d %H:%M} UTC",
        "",
        "| case | result | numbers compared | largest numeric difference "
        f"| exit codes (rev, {args.bname}) | wall s (rev, {args.bname}) |",
        "|---|---|---|---|---|---|",
    ]
    for c in comparisons:
        ra, rb = c.runs.get("rev"), c.runs.get(args.bname)
        lines.append(
            f"| {c.case} | {c.status(tol)} | {c.compared} | {_fmt(c.max_abs)} | "
            f"{ra.exit_code if ra else '-'}, {rb.exit_code if rb else '-'} | "
            f"{ra.wall_s:.0f}, {rb.wall_s:.0f} |" if ra and rb else
            f"| {c.case} | {c.status(tol)} | - | - | - | - |")
    for name, why in skipped.items():
        lines.append(f"| {name} | skipped: {why} | - | - | - | - |")
    lines += ["", "Not compared (wall-clock figures):", ""]
    lines += [f"- summary `{k}`: {v}" for k, v in SUMMARY_EXCLUDED.items()]
    lines += [f"- signals `{k}` {v[1]}" for k, v in SIGNAL_EXCLUDED.items()]
    lines += ["- signals `*_ms`: wall-clock timings"]
    for c in comparisons:
        if not (c.differences or c.error or c.new_keys or c.within_tol):
            continue
        lines += ["", f"## {c.case}: {c.status(tol)}", "", f"`{c.command}`", ""]
        if c.error:
            lines += [f"- error: {c.error}"]
        if c.informational:
            lines += [f"- informational: {INFORMATIONAL[c.case]}"]
        diffs = sorted(c.differences, key=lambda x: -x[3])
        if diffs:
            lines += ["| in | key | largest difference | detail |", "|---|---|---|---|"]
            lines += [f"| {w} | `{k}` | {_fmt(d)} | {det} |" for w, k, det, d in diffs[:60]]
            if len(diffs) > 60:
                lines.append(f"| ... | {len(diffs) - 60} more | | |")
        if c.first_change:
            t0 = min(x[0] for x in c.first_change)
            first = sorted((n, r) for t, n, r in c.first_change if t == t0)
            lines += ["", f"First change (any bit): t = {t0:.4g} s in " + ", ".join(
                f"`{n}` rows {_ranges(r)}" for n, r in first)]
        if c.within_tol:
            w = sorted(c.within_tol, key=lambda x: -x[2])
            lines += ["", "Not bit-identical, within the tolerance: " + ", ".join(
                f"{k} `{n}` {_fmt(d)}" for k, n, d in w[:12]) + (
                f", and {len(w) - 12} more" if len(w) > 12 else "")]
        if c.new_keys:
            lines += ["", f"New in the newer side (not compared): "
                          f"{', '.join(f'`{k}`' for k in c.new_keys)}"]
    path.write_text("\n".join(lines) + "\n")


def main(argv=None) -> int:
    argv = sys.argv[1:] if argv is None else list(argv)
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--rev", required=True, help="the older revision (git)")
    ap.add_argument("--against", default=None,
                    help="compare with this revision (git) instead of the working tree")
    ap.add_argument("--scenarios", nargs="*", default=None,
                    help="cases (default: every scenario in diagrams/ but live, "
                         "and replay_kinematic)")
    ap.add_argument("--take", type=Path, default=DEFAULT_TAKE,
                    help="the real recording replay and replay_kinematic replay")
    ap.add_argument("--out", type=Path, default=None,
                    help="folder (default logs/same_outputs-<UTC>)")
    ap.add_argument("--duration", type=float, default=None,
                    help="simulated seconds of every run (default: each scenario's own)")
    ap.add_argument("--live-duration", type=float, default=5.0,
                    help="simulated seconds of the live case")
    ap.add_argument("--tol", type=float, default=1e-9)
    ap.add_argument("--timeout", type=float, default=3600.0, help="per run [s]")
    ap.add_argument("--keep-export", action="store_true",
                    help="keep DIR/_rev_src (and DIR/_against_src)")
    ap.add_argument("--compare-only", action="store_true",
                    help="compare the runs an earlier call left in --out, run nothing")
    args = ap.parse_args(argv)
    args.argv = argv
    args.bname = "against" if args.against else "tree"
    if args.compare_only and not args.out:
        ap.error("--compare-only needs --out DIR of an earlier call")
    out = args.out or revision.REPO / "logs" / \
        f"same_outputs-{datetime.now(timezone.utc):%Y%m%dT%H%M%SZ}"
    out.mkdir(parents=True, exist_ok=True)
    # the export runs from DIR/_rev_src; a comparison alone exports into a
    # folder of its own (an earlier call may still be running from DIR/_rev_src)
    scratch = tempfile.TemporaryDirectory() if args.compare_only else None
    roots = {}
    for name, source in (("rev", args.rev), ("against", args.against)):
        if source is None:
            continue
        roots[name] = Path(scratch.name) / name if scratch else out / f"_{name}_src"
        if roots[name].exists():
            shutil.rmtree(roots[name])
        revision.export(source, roots[name])
    sides = {"rev": Side("rev", args.rev, roots["rev"]),
             args.bname: Side(args.bname, args.against or revision.TREE,
                              roots.get("against", revision.REPO))}
    for s in sides.values():
        s.cli = revision.cli_module(s.root / "icub_teleop")
        _check_import(s)
    in_both = set(cases_of(sides["rev"])) & set(cases_of(sides[args.bname]))
    skipped = {}
    if args.scenarios:
        cases = list(args.scenarios)
    else:
        cases = [c for c in cases_of(sides[args.bname]) if c != "live"] + ["replay_kinematic"]
        skipped["live"] = INFORMATIONAL["live"] + " (run it with --scenarios live)"
    for c in [c for c in cases if c not in in_both and c != "replay_kinematic"]:
        cases.remove(c)
        skipped[c] = "not a scenario of both revisions"
    if any(c in ("replay", "replay_kinematic") for c in cases) and not args.take.exists():
        for c in ("replay", "replay_kinematic"):
            if c in cases:
                cases.remove(c)
                skipped[c] = f"no take at {args.take}"
    comparisons = []
    for i, case in enumerate(cases):
        cmp = Comparison(case, "")
        order = ("rev", args.bname) if i % 2 == 0 else (args.bname, "rev")
        for name in order:
            if args.compare_only:
                run, shown = earlier_run(sides[name], case, out)
            else:
                print(f"same_outputs: {case} at {name} ...", file=sys.stderr, flush=True)
                run, shown = run_case(sides[name], case, args, out)
            cmp.runs[name] = run
            if name != "rev":
                cmp.command = shown
        compare_runs(cmp, args.tol)
        comparisons.append(cmp)
        print(f"same_outputs: {case}: {cmp.status(args.tol)} (largest difference "
              f"{_fmt(cmp.max_abs)})", file=sys.stderr, flush=True)
        write_report(out / "report.md", comparisons, sides, args, skipped)
    write_report(out / "report.md", comparisons, sides, args, skipped)
    (out / "report.json").write_text(json.dumps({
        "rev": revision.describe(args.rev),
        "against": revision.describe(args.against or revision.TREE),
        "tol": args.tol, "skipped": skipped,
        "cases": [{"case": c.case, "status": c.status(args.tol), "compared": c.compared,
                   "max_abs": c.max_abs if math.isfinite(c.max_abs) else "inf",
                   "error": c.error, "new_keys": c.new_keys,
                   "exit_codes": {k: r.exit_code for k, r in c.runs.items()},
                   "differences": [{"in": w, "key": k, "detail": det,
                                    "max_abs": d if math.isfinite(d) else "inf"}
                                   for w, k, det, d in c.differences]}
                  for c in comparisons]}, indent=1))
    if scratch is not None:
        scratch.cleanup()
    elif not args.keep_export:
        for root in roots.values():
            shutil.rmtree(root, ignore_errors=True)
    print((out / "report.md").read_text())
    bad = [c.case for c in comparisons if (c.differences or c.error) and not c.informational]
    return 1 if bad else 0


if __name__ == "__main__":
    raise SystemExit(main())
