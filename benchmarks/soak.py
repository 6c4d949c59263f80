"""Soak: a long live session, its memory and its files (not a test).

    python -m benchmarks.soak [--minutes 30] [--sample-s 10] [--out DIR]
                              [--scenario live] [--speed 1] [--kinematic]
    python -m benchmarks.soak --scenario stand --no-stream ...   (no input)

`icub-teleop stream synthetic:squat --loop` sends the synthetic operator on
loopback UDP; `icub-teleop run live --input udp://127.0.0.1:PORT` follows it
(with --kinematic: the kinematic diagram, no physics, which keeps up with
real time on a slower machine) for --minutes of wall time, then gets SIGTERM (the clean ending under test)
and the stream SIGINT. Every --sample-s seconds the resident set size (RSS,
/proc/PID/status VmRSS) of both processes and the log's size are sampled.

Reports (DIR/soak.json and a markdown table on stdout):
- RSS of the run: at 1 minute and at the end, the growth between them and
  the slope of a least-squares line through the samples after the first
  minute [MB/min]; the same for the stream;
- the log: log.mcap's size per hour of simulated time and per hour of wall
  time, at the scenario's log rate (log.period_s);
- replay.html's size (the last log.replay_max_s of the run) and the
  wrap-up's wall time after SIGTERM;
- the run's summary (completed: false, reason: interrupted (SIGTERM)).
Targets: RSS growth under 20 MB over the session, a log of at most
1 GB per hour at the default log rate.
"""

import argparse
import json
import os
import shutil
import signal
import socket
import subprocess
import sys
import time
from datetime import datetime, timezone
from pathlib import Path

import numpy as np

from .common import machine


def _rss_mb(pid: int) -> float:
    try:
        for line in Path(f"/proc/{pid}/status").read_text().splitlines():
            if line.startswith("VmRSS:"):
                return float(line.split()[1]) / 1024.0
    except OSError:
        pass
    return float("nan")


def _free_udp_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def _cli() -> list[str]:
    exe = shutil.which("icub-teleop", path=os.path.dirname(sys.executable))
    return [exe] if exe else [sys.executable, "-m", "icub_teleop.app.cli"]


def _trend(t_s: np.ndarray, mb: np.ndarray, after_s: float) -> dict:
    sel = (t_s >= after_s) & np.isfinite(mb)
    if sel.sum() < 2:
        return {"at_1min_mb": None, "end_mb": None, "growth_mb": None, "slope_mb_per_min": None}
    slope = float(np.polyfit(t_s[sel] / 60.0, mb[sel], 1)[0])
    first, last = mb[sel][0], mb[sel][-1]
    return {"at_1min_mb": float(first), "end_mb": float(last), "growth_mb": float(last - first),
            "max_mb": float(mb[sel].max()), "slope_mb_per_min": slope}


def soak(minutes: float, sample_s: float, out: Path, scenario: str, speed: float,
         kinematic: bool = False, stream_input: bool = True) -> dict:
    out.mkdir(parents=True, exist_ok=True)
    run_dir = out / "run"
    if run_dir.exists():
        shutil.rmtree(run_dir)
    port = _free_udp_port()
    env = dict(os.environ, PYTHONUNBUFFERED="1")
    err = open(out / "run.stderr", "wb")
    source = ["--input", f"udp://127.0.0.1:{port}"] if stream_input else []
    run = subprocess.Popen(_cli() + ["run", scenario, *source,
                                     "--duration", "1e6", "--out", str(run_dir)]
                           + (["--kinematic"] if kinematic else []),
                           stdout=subprocess.PIPE, stderr=err, env=env)
    deadline = time.monotonic() + 300
    while not (run_dir / "log.mcap").exists():  # the diagram is built, the receiver bound
        if run.poll() is not None or time.monotonic() > deadline:
            raise RuntimeError(f"the live run did not start: {(out / 'run.stderr').read_text()}")
        time.sleep(0.2)
    stream = subprocess.Popen(_cli() + ["stream", "synthetic:squat", "--loop", "--port",
                                        str(port), "--speed", str(speed)] if stream_input else
                              [sys.executable, "-c", "import time; time.sleep(1e9)"],
                              stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, env=env)
    t0 = time.monotonic()
    rows = []
    try:
        while time.monotonic() - t0 < minutes * 60.0:
            if run.poll() is not None:
                raise RuntimeError(f"the run ended early: {(out / 'run.stderr').read_text()[-2000:]}")
            rows.append((time.monotonic() - t0, _rss_mb(run.pid), _rss_mb(stream.pid),
                         (run_dir / "log.mcap").stat().st_size))
            print(f"  {rows[-1][0] / 60:6.1f} min  run RSS {rows[-1][1]:7.1f} MB  "
                  f"stream RSS {rows[-1][2]:6.1f} MB  log {rows[-1][3] / 1e6:8.1f} MB",
                  file=sys.stderr, flush=True)
            time.sleep(sample_s)
        wall_session = time.monotonic() - t0
        w = time.monotonic()
        run.send_signal(signal.SIGTERM)
        run.communicate(timeout=1800)
        wrap_up_s = time.monotonic() - w
    finally:
        for p in (run, stream):
            if p.poll() is None:
                p.send_signal(signal.SIGINT)
                try:
                    p.communicate(timeout=30)
                except subprocess.TimeoutExpired:
                    p.kill()
        err.close()
    a = np.asarray(rows, dtype=float)
    summary = json.loads((run_dir / "summary.json").read_text())
    sim_s = float(summary.get("simulated_s") or 0.0)
    log_bytes = (run_dir / "log.mcap").stat().st_size
    html = run_dir / "replay.html"
    report = {
        "when_utc": datetime.now(timezone.utc).isoformat(), "machine": machine(),
        "command": " ".join(sys.argv), "scenario": scenario, "kinematic": kinematic,
        "minutes": minutes,
        "sample_s": sample_s, "stream_speed": speed, "wall_session_s": wall_session,
        "simulated_s": sim_s, "realtime_factor": summary.get("realtime_factor"),
        "run_rss": _trend(a[:, 0], a[:, 1], 60.0),
        "stream_rss": _trend(a[:, 0], a[:, 2], 60.0),
        "log_bytes": log_bytes,
        "log_gb_per_sim_hour": log_bytes / sim_s * 3600 / 1e9 if sim_s > 0 else None,
        "log_gb_per_wall_hour": log_bytes / wall_session * 3600 / 1e9,
        "replay_html_mb": html.stat().st_size / 1e6 if html.is_file() else None,
        "wrap_up_s": wrap_up_s, "exit_code": run.returncode,
        "completed": summary.get("completed"), "reason": summary.get("reason"),
        "samples": [{"t_s": r[0], "run_rss_mb": r[1], "stream_rss_mb": r[2], "log_bytes": r[3]}
                    for r in rows],
    }
    (out / "soak.json").write_text(json.dumps(report, indent=2) + "\n")
    return report


def markdown(r: dict) -> str:
    def f(x, fmt="{:.2f}"):
        return "n/a" if x is None else fmt.format(x)
    run, st = r["run_rss"], r["stream_rss"]
    return "\n".join([
        f"| soak: `python -m benchmarks.soak {' '.join(r['command'].split()[1:])}` | value |",
        "| --- | --- |",
        f"| wall session / simulated | {r['wall_session_s'] / 60:.1f} min / "
        f"{r['simulated_s'] / 60:.1f} min (RTF {f(r['realtime_factor'])}) |",
        f"| run RSS at 1 min -> end | {f(run['at_1min_mb'], '{:.1f}')} -> "
        f"{f(run['end_mb'], '{:.1f}')} MB (growth {f(run['growth_mb'], '{:.1f}')} MB, "
        f"slope {f(run['slope_mb_per_min'], '{:.3f}')} MB/min) |",
        f"| stream RSS at 1 min -> end | {f(st['at_1min_mb'], '{:.1f}')} -> "
        f"{f(st['end_mb'], '{:.1f}')} MB (slope {f(st['slope_mb_per_min'], '{:.3f}')} MB/min) |",
        f"| log.mcap | {r['log_bytes'] / 1e6:.1f} MB: {f(r['log_gb_per_sim_hour'])} GB per "
        f"simulated hour, {f(r['log_gb_per_wall_hour'])} GB per wall hour |",
        f"| replay.html | {f(r['replay_html_mb'], '{:.1f}')} MB |",
        f"| SIGTERM -> exit | code {r['exit_code']}, wrap-up {r['wrap_up_s']:.1f} s, "
        f"completed {r['completed']}, {r['reason']} |",
    ])


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--minutes", type=float, default=30.0, help="wall-clock session length")
    p.add_argument("--sample-s", type=float, default=10.0, help="RSS sample period [s]")
    p.add_argument("--out", default=None, help="folder (default logs/soak-<UTC>)")
    p.add_argument("--scenario", default="live")
    p.add_argument("--speed", type=float, default=1.0, help="the stream's playback speed")
    p.add_argument("--kinematic", action="store_true", help="run live --kinematic (no physics)")
    p.add_argument("--no-stream", action="store_true",
                   help="no input stream (a scenario that reads none, e.g. stand)")
    args = p.parse_args(argv)
    signal.signal(signal.SIGINT, signal.default_int_handler)  # also as a background job
    stamp = datetime.now(timezone.utc).strftime("%Y%m%dT%H%M%SZ")
    out = Path(args.out) if args.out else Path("logs") / f"soak-{stamp}"
    report = soak(args.minutes, args.sample_s, out, args.scenario, args.speed, args.kinematic,
                  stream_input=not args.no_stream)
    print(markdown(report))
    print(f"report: {out / 'soak.json'}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
