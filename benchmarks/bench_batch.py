"""`icub-teleop batch` throughput: frames/s and takes/hour with 1 and 2 local
workers, kinematic and physics, on the real takes of ../shared/data/yarp;
what a take costs besides its loop, and what the scheduler costs per task.

    python -m benchmarks.bench_batch [--quick] [--out FILE.json]

Rows (each one batch, run_batch with --force, so every take runs):
  kinematic, N workers  the YARP takes, whole (quick: 4 of them)
  physics, N workers    4 takes, each its first 1.0 s (lead-in and tail
                        included: 2.0 s simulated per take)
  per take              the task's wall time minus its run's loop (summary
                        wall_s): loading, the robot model, the balance replay,
                        the exports, the files
  cluster               a LocalCluster of N workers up and down (no tasks)
  scheduler             per no-op task, 1 worker: submitted together
                        (throughput) and one after another (round trip)
frames/s: recording frames retargeted per wall second of the whole batch
(cluster start and stop included); takes/hour likewise. CPU per take: the
worker process's CPU time over the task (index column cpu_s), what a take
costs a core it has to itself. The 2-worker rows share this machine's 2
cores with whatever else runs (the report records the load average).
"""

import argparse
import json
import logging
import sys
import tempfile
import time
from pathlib import Path
from typing import Optional

from distributed import wait

from icub_teleop.app.batch import dask_client, run_batch

from .common import fmt, log, machine, quiet, stats

YARP = Path(__file__).resolve().parents[2] / "shared" / "data" / "yarp"
PHYSICS_TAKES = ("N-squat", "N-knee", "N-shift", "Tsquat")
PHYSICS_WINDOW_S = 1.0


def _noop(x):
    return x


def _takes(quick: bool) -> list[str]:
    takes = sorted(str(p) for p in YARP.iterdir() if p.is_dir())
    return takes[:4] if quick else takes


def _one_batch(inputs: list[str], out: Path, *, kinematic: bool, workers: int,
               end_s: Optional[float]) -> dict:
    w = time.perf_counter()
    res = run_batch(inputs, out, kinematic=kinematic, workers=workers, end_s=end_s, force=True,
                    quiet=True)
    wall = time.perf_counter() - w
    ok = [r for r in res.rows if r["status"] == "ok"]
    frames = sum(r["frames"] or 0 for r in ok)
    motion_s = sum(r["duration_s"] or 0.0 for r in ok)
    overhead, loop, per_take = [], [], []
    for r in ok:
        summary = json.loads((out / r["output"] / "summary.json").read_text())
        loop.append(summary["wall_s"])
        overhead.append(r["wall_s"] - summary["wall_s"])
        per_take.append({"take": r["take"], "frames": r["frames"], "duration_s": r["duration_s"],
                         "simulated_s": summary.get("simulated_s"), "wall_s": r["wall_s"],
                         "cpu_s": r["cpu_s"], "loop_wall_s": summary["wall_s"],
                         "fast_path": bool(summary.get("kinematic_fast_path"))})
    cpu = sum(r["cpu_s"] for r in ok)
    return {"wall_s": wall, "takes": len(res.rows), "ok": len(ok), "frames": frames,
            "cpu_s": cpu, "frames_per_cpu_s": frames / cpu, "motion_s_per_cpu_s": motion_s / cpu,
            "task_cpu_s": [r["cpu_s"] for r in ok], "per_take": per_take,
            "motion_s": motion_s, "frames_per_s": frames / wall,
            "takes_per_hour": len(ok) / wall * 3600.0, "task_wall_s": [r["wall_s"] for r in ok],
            "loop_wall_s": loop, "per_take_overhead_s": overhead,
            "errors": [(r["take"], r["error"]) for r in res.errors]}


def _cluster_up_down(workers: int) -> float:
    w = time.perf_counter()
    with dask_client(None, workers):
        pass
    return time.perf_counter() - w


def _scheduler_overhead(n: int) -> dict:
    with dask_client(None, 1) as client:
        client.submit(_noop, -1, pure=False).result()  # warm
        w = time.perf_counter()
        wait([client.submit(_noop, i, pure=False) for i in range(n)])
        together = (time.perf_counter() - w) / n
        rt = []
        for i in range(min(n, 50)):
            w = time.perf_counter()
            client.submit(_noop, i, pure=False).result()
            rt.append(time.perf_counter() - w)
    return {"per_task_together_ms": together * 1e3, "round_trip_ms": stats([x * 1e3 for x in rt])}


def run(quick: bool = False) -> dict:
    logging.getLogger("distributed").setLevel(logging.WARNING)
    rows: list[dict] = []
    raw: dict = {}
    if not YARP.is_dir():
        return {"rows": [dict(group="batch", figure="batch: skipped",
                              note=f"no recordings at {YARP}")]}
    kin_takes = _takes(quick)
    phys_takes = [str(YARP / t) for t in PHYSICS_TAKES]
    with tempfile.TemporaryDirectory(prefix="bench_batch_") as tmp, quiet():
        for workers in (1, 2):
            raw[f"cluster_{workers}"] = _cluster_up_down(workers)
            log(f"  cluster of {workers}: {raw[f'cluster_{workers}']:.1f} s up and down")
        for mode, inputs, end_s in (("kinematic", kin_takes, None),
                                    ("physics", phys_takes, PHYSICS_WINDOW_S)):
            for workers in (1, 2):
                log(f"  {mode}, {workers} worker(s): {len(inputs)} takes")
                r = _one_batch(inputs, Path(tmp) / f"{mode}-{workers}",
                               kinematic=mode == "kinematic", workers=workers, end_s=end_s)
                raw[f"{mode}_{workers}"] = r
                log(f"    {r['frames_per_s']:.0f} frames/s, {r['takes_per_hour']:.0f} takes/h, "
                    f"{r['wall_s']:.1f} s")
        raw["scheduler"] = _scheduler_overhead(100 if quick else 300)
    for mode in ("kinematic", "physics"):
        for workers in (1, 2):
            r = raw[f"{mode}_{workers}"]
            g = f"batch {mode}"
            label = f"{workers} worker{'s' if workers > 1 else ''}"
            rows += [
                dict(group=g, figure=f"{mode}, {label}: frames/s", unit="frames/s",
                     median=r["frames_per_s"],
                     note=f"{r['ok']}/{r['takes']} takes, {r['frames']} frames, "
                          f"{r['motion_s']:.0f} s of motion, {r['wall_s']:.0f} s"),
                dict(group=g, figure=f"{mode}, {label}: takes/hour", unit="takes/h",
                     median=r["takes_per_hour"]),
            ]
            s = stats(r["task_cpu_s"])
            rows.append(dict(group=g, figure=f"  {label}: CPU per take", unit="s",
                             median=s["median"], p10=s["p10"], p90=s["p90"],
                             note=f"{r['frames_per_cpu_s']:.0f} frames and "
                                  f"{r['motion_s_per_cpu_s']:.2f} s of motion per CPU s"))
            s = stats(r["per_take_overhead_s"])
            rows.append(dict(group=g, figure=f"  {label}: per take besides its loop", unit="s",
                             median=s["median"], p10=s["p10"], p90=s["p90"]))
            s = stats(r["loop_wall_s"])
            rows.append(dict(group=g, figure=f"  {label}: the run's loop per take", unit="s",
                             median=s["median"], p10=s["p10"], p90=s["p90"]))
    for workers in (1, 2):
        rows.append(dict(group="batch cluster", figure=f"LocalCluster of {workers}: up and down",
                         unit="s", median=raw[f"cluster_{workers}"]))
    sch = raw["scheduler"]
    rows.append(dict(group="batch cluster", figure="scheduler: per no-op task, submitted together",
                     unit="ms", median=sch["per_task_together_ms"]))
    rt = sch["round_trip_ms"]
    rows.append(dict(group="batch cluster", figure="scheduler: no-op task round trip", unit="ms",
                     median=rt["median"], p10=rt["p10"], p90=rt["p90"]))
    return {"rows": rows, "raw": raw}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="python -m benchmarks.bench_batch",
                                 description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="4 kinematic takes, fewer no-op tasks")
    ap.add_argument("--out", default=None, help="also write the report (JSON) here")
    args = ap.parse_args(argv)
    report = {"machine": machine(), "quick": args.quick, **run(quick=args.quick)}
    for r in report["rows"]:
        extra = " ".join(f"{k} {fmt(r[k])}" for k in ("p10", "p90") if r.get(k) is not None)
        print(f"{r['figure']:<52} {fmt(r.get('median')):>10} {r.get('unit', '')}  {extra}"
              f"{'  (' + r['note'] + ')' if r.get('note') else ''}")
    m = report["machine"]
    print(f"\n{m['nproc']} cores, {m['cpu_model']}, load {m['loadavg_at_start']}")
    if args.out:
        Path(args.out).write_text(json.dumps(report, indent=1, default=str) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
