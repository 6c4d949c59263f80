"""The benchmarks: `python -m benchmarks` or `icub-teleop bench`.

    python -m benchmarks [--out FILE.json] [--only tick,closed_loop,...] [--quick]
                         [--markdown FILE.md]

Runs the benchmarks, prints a table and writes a JSON report
(default logs/bench-<UTC>.json): every figure's median, p10, p90 (p99 where
a target asks for it) over repeated runs or ticks, and its ratio against its
baseline measured in the same process and the same run.

  tick         1. controller tick (mapper + ZMP QP + HQP), per stage; IK vs pink
  closed_loop  2. closed-loop real-time factor, controller period and contact
               sweeps, the plant alone as baseline; cProfile of the squat
  kinematic    3. kinematic retargeting throughput [frames/s] vs the diagram
  latency      4. datagram -> controller command in live mode vs UDP receive
  scaling      5. tick vs tasks and levels; load time and memory vs length
  batch        6. `icub-teleop batch`: frames/s and takes/hour, 1 and 2 workers

Benchmarks are scripts, never tests: on this shared machine absolute times
move with the load, which the report records (loadavg) next to the numbers.
"""

import argparse
import importlib
import json
import sys
import time
import traceback
from datetime import datetime, timezone
from pathlib import Path
from typing import Optional

import numpy as np

from .common import fmt, log, machine

BENCHMARKS = {
    "tick": "benchmarks.bench_tick",
    "closed_loop": "benchmarks.bench_closed_loop",
    "kinematic": "benchmarks.bench_kinematic",
    "latency": "benchmarks.bench_latency",
    "scaling": "benchmarks.bench_scaling",
    "batch": "benchmarks.bench_batch",
}
COLUMNS = ("figure", "unit", "median", "p10", "p90", "p99", "baseline", "ratio", "target",
           "met")


def _json_default(o):
    if isinstance(o, (np.floating, np.integer)):
        return o.item()
    if isinstance(o, np.bool_):
        return bool(o)
    if isinstance(o, np.ndarray):
        return o.tolist()
    if isinstance(o, Path):
        return str(o)
    return str(o)


def _cells(row: dict) -> list[str]:
    met = row.get("met")
    verdict = "" if met is None else ("met" if met else f"MISSED {row.get('miss') or ''}".strip())
    if row.get("note"):
        verdict = (verdict + " " if verdict else "") + f"({row['note']})"
    return [str(row.get("figure", "")), str(row.get("unit", "")),
            fmt(row.get("median")), fmt(row.get("p10")), fmt(row.get("p90")),
            fmt(row.get("p99")) if row.get("p99") is not None else "",
            str(row.get("baseline") or ""),
            fmt(row.get("ratio")) if row.get("ratio") is not None else "",
            str(row.get("target") or ""), verdict]


def table(rows: list[dict]) -> str:
    """The rows as a plain-text table."""
    cells = [list(COLUMNS)] + [_cells(r) for r in rows]
    widths = [max(len(c[i]) for c in cells) for i in range(len(COLUMNS))]
    lines = []
    group = None
    for k, c in enumerate(cells):
        if k and rows[k - 1].get("group") != group:
            group = rows[k - 1].get("group")
            lines.append(f"-- {group}")
        lines.append("  ".join(x.ljust(w) if i in (0, 1, 6, 8, 9) else x.rjust(w)
                               for i, (x, w) in enumerate(zip(c, widths))).rstrip())
    return "\n".join(lines)


def markdown(rows: list[dict]) -> str:
    """The rows as a markdown table (README)."""
    head = ["figure", "unit", "median", "p10", "p90", "p99", "baseline (same run)", "ratio",
            "target", ""]
    out = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for r in rows:
        c = _cells(r)
        c[0] = c[0].replace("  ", "&nbsp;&nbsp;", 1) if c[0].startswith("  ") else f"**{c[0]}**"
        out.append("| " + " | ".join(x.replace("|", "/") for x in c) + " |")
    return "\n".join(out)


def run(names: list[str], quick: bool) -> dict:
    report: dict = {"machine": machine(), "quick": quick, "benchmarks": names,
                    "started_utc": datetime.now(timezone.utc).isoformat(), "results": {}}
    t0 = time.perf_counter()
    for name in names:
        log(f"== {name}")
        t = time.perf_counter()
        try:
            mod = importlib.import_module(BENCHMARKS[name])
            res = mod.run(quick=quick)
        except Exception as e:  # one broken benchmark does not cost the others
            res = {"rows": [dict(group=name, figure=f"{name}: failed", note=f"{type(e).__name__}: {e}")],
                   "error": traceback.format_exc()}
            log(res["error"])
        res["wall_s"] = time.perf_counter() - t
        report["results"][name] = res
    report["duration_s"] = time.perf_counter() - t0
    report["rows"] = [r for n in names for r in report["results"][n]["rows"]]
    return report


def default_out() -> Path:
    from icub_teleop.paths import logs_dir

    stamp = datetime.now(timezone.utc).strftime("%Y%m%dT%H%M%SZ")
    return logs_dir() / f"bench-{stamp}.json"


def cli_bench(args) -> int:
    """`icub-teleop bench [--out] [--only] [--quick] [--markdown]`."""
    names = list(BENCHMARKS) if not args.only else [n.strip() for n in args.only.split(",") if n.strip()]
    unknown = [n for n in names if n not in BENCHMARKS]
    if unknown:
        raise ValueError(f"unknown benchmark(s) {unknown}; known: {', '.join(BENCHMARKS)}")
    report = run(names, bool(args.quick))
    cmd = "icub-teleop bench" + (f" --only {','.join(names)}" if args.only else "") + \
        (" --quick" if args.quick else "")
    report["command"] = cmd
    out = Path(args.out) if args.out else default_out()
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps(report, indent=1, default=_json_default) + "\n")
    print(table(report["rows"]))
    m = report["machine"]
    print(f"\n{m['nproc']} cores, {m['cpu_model']}, load {m['loadavg_at_start']}, "
          f"Python {m['python']}, Drake {m['drake']}; {report['duration_s']:.0f} s")
    print(f"report: {out}")
    md = getattr(args, "markdown", None)
    if md:
        Path(md).write_text(markdown(report["rows"]) + "\n")
        print(f"markdown table: {md}")
    return 0


def main(argv: Optional[list[str]] = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m benchmarks", description=__doc__.splitlines()[0])
    ap.add_argument("--out", default=None, help="report path (default logs/bench-<UTC>.json)")
    ap.add_argument("--only", default=None, help=f"comma-separated: {','.join(BENCHMARKS)}")
    ap.add_argument("--quick", action="store_true", help="fewer repetitions, shorter runs")
    ap.add_argument("--markdown", default=None, help="also write the table as markdown here")
    return cli_bench(ap.parse_args(argv))


if __name__ == "__main__":
    sys.exit(main())
