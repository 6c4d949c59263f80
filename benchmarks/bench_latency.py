"""4. Latency: from a datagram leaving `icub-teleop stream` on loopback to the
controller command that used it [ms], in live mode (the `live` scenario,
paced at real time, closed loop with the plant); baseline: the raw UDP
receive latency of the same samples in the same run.

`icub-teleop stream synthetic:squat --loop` runs in a subprocess; each
sample's type-25 time code is the sender's clock (time.time(), 1 ms
resolution: +-0.5 ms on both latencies, not on their difference). In the
simulation process: the MvnReceiver's arrival time of each sample (polled
every simulator step), the mapper update that mapped it (RetargetingMapper),
and the wall time at the end of the controller tick of the same instant
(DifferentialIkController), which is the first command computed from it
(the mapper's unrestricted update at t is applied before the controller's
discrete update at t reads it).
  end to end  = controller tick end - sender clock
  UDP receive = arrival - sender clock                      (the baseline)
  in process  = controller tick end - arrival               (exact)
Samples the controller never used (superseded between two ticks) are counted.
"""

import os
import shutil
import socket
import subprocess
import sys
import time

import numpy as np

from .common import log, quiet, ratio, stats

SECONDS_PER_DAY = 86400.0


def _free_udp_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def _stream_command(port: int) -> list[str]:
    exe = shutil.which("icub-teleop", path=os.path.dirname(sys.executable))
    base = [exe] if exe else [sys.executable, "-m", "icub_teleop.app.cli"]
    return base + ["stream", "synthetic:squat", "--loop", "--port", str(port)]


def _wrap(cls, name: str, record):
    f = getattr(cls, name)

    def wrapped(self, context, state, *a, **k):
        r = f(self, context, state, *a, **k)
        record(self, context, state)
        return r
    setattr(cls, name, wrapped)
    return f


def live_run(run_s: float, warmup_s: float, latch_lead_s: float | None = None,
             kinematic: bool = False) -> dict:
    """One live run; latch_lead_s sets mvn_source.latch_lead_s when the
    config has it (None: the scenario's); kinematic: no plant (the
    controller integrates its own model), so that the simulation keeps up
    with real time on a loaded machine."""
    from pydrake.systems.analysis import ApplySimulatorConfig, Simulator

    from icub_teleop.app.diagrams import MakeTeleopDiagram
    from icub_teleop.app.scenario import load_scenario
    from icub_teleop.control.controller import DifferentialIkController
    from icub_teleop.retargeting.mapper import RetargetingMapper

    port = _free_udp_port()
    sc = load_scenario("live")
    sc.motion.source = f"udp://127.0.0.1:{port}"
    sc.mvn_source.port = port
    sc.duration_s = run_s
    sc.log.replay_html = False
    sc.kinematic = kinematic
    if latch_lead_s is not None:
        if not hasattr(sc.mvn_source, "latch_lead_s"):
            return {"skipped": "MvnSourceConfig has no latch_lead_s"}
        sc.mvn_source.latch_lead_s = latch_lead_s
    mapped: dict[float, int] = {}  # mapper update time -> sample counter it mapped
    tick_end: dict[float, float] = {}  # controller tick time -> wall (time.time) at its end

    def on_map(self, context, state):
        # the state this update wrote (the context still holds the previous
        # tick's until the simulator applies it: reading it there matched
        # each mapper tick with the sample of the tick before, +1 period)
        s = state.get_abstract_state(self._state_index).get_value()
        if s.last_key is not None and s.frames_mapped != getattr(self, "_bench_n", -1):
            mapped[context.get_time()] = int(s.last_key[1])
        self._bench_n = s.frames_mapped

    def on_tick(self, context, state):
        tick_end[context.get_time()] = time.time()

    orig_map = _wrap(RetargetingMapper, "_update", on_map)
    orig_tick = _wrap(DifferentialIkController, "_tick", on_tick)
    sender = None
    try:
        built = MakeTeleopDiagram(sc)
        receiver = built.teleop.source.receiver
        arrivals: dict[int, tuple[float, float]] = {}
        offset = time.time() - time.monotonic()  # monotonic -> time.time

        def monitor(context):
            s = receiver.latest()
            if s is not None and s.sample_counter not in arrivals and s.clock_time_s is not None:
                arrivals[s.sample_counter] = (s.clock_time_s, s.arrival_time + offset)
            from pydrake.systems.framework import EventStatus

            return EventStatus.DidNothing()

        sim = Simulator(built.diagram)
        ApplySimulatorConfig(sc.simulator_config, sim)
        sim.set_monitor(monitor)
        sender = subprocess.Popen(_stream_command(port), stdout=subprocess.DEVNULL,
                                  stderr=subprocess.DEVNULL)
        if not receiver.wait_for_samples(10, timeout_s=20.0):
            return {"error": "no samples from icub-teleop stream within 20 s"}
        sim.Initialize()
        w0 = time.perf_counter()
        sim.AdvanceTo(run_s)
        wall = time.perf_counter() - w0
        stats_rx = receiver.stats
        built.close()
    finally:
        RetargetingMapper._update = orig_map
        DifferentialIkController._tick = orig_tick
        if sender is not None:
            sender.terminate()
            try:
                sender.wait(5)
            except subprocess.TimeoutExpired:
                sender.kill()
    e2e, udp, proc = [], [], []
    used = set()
    for t, counter in sorted(mapped.items()):
        if t < warmup_s or counter not in arrivals or t not in tick_end:
            continue
        clock, arrival = arrivals[counter]
        used.add(counter)
        e2e.append(_day_diff(tick_end[t], clock))
        proc.append(tick_end[t] - arrival)
    for counter, (clock, arrival) in arrivals.items():
        udp.append(_day_diff(arrival, clock))
    return {"latch_lead_s": latch_lead_s, "kinematic": kinematic, "run_s": run_s, "wall_s": wall,
            "rtf": run_s / wall, "samples_received": len(arrivals), "samples_used": len(used),
            "samples_not_used": len([c for c in arrivals if c not in used]),
            "e2e_ms": stats(np.array(e2e) * 1e3), "udp_ms": stats(np.array(udp) * 1e3),
            "in_process_ms": stats(np.array(proc) * 1e3),
            "receiver_stats": str(stats_rx),
            "_raw": {"e2e_ms": np.array(e2e) * 1e3, "udp_ms": np.array(udp) * 1e3,
                     "in_process_ms": np.array(proc) * 1e3}}


def _day_diff(unix_s: float, clock_of_day_s: float) -> float:
    d = (unix_s % SECONDS_PER_DAY) - clock_of_day_s
    return (d + SECONDS_PER_DAY / 2) % SECONDS_PER_DAY - SECONDS_PER_DAY / 2


CONFIGS = (  # (label, kinematic, latch lead [s] or None for the default)
    ("closed loop", False, None),
    ("closed loop, latched on the tick", False, 0.0),
    ("kinematic (no plant)", True, None),
)


def run(quick: bool = False) -> dict:
    from icub_teleop.app.scenario import load_scenario

    run_s = 4.0 if quick else 12.0
    repeats = 1 if quick else 2
    live = load_scenario("live")
    period_ms = live.controller.period_s * 1e3
    target = period_ms + 1.0
    default_lead = getattr(live.mvn_source, "latch_lead_s", None)
    rows, details = [], {"runs": [], "controller_period_ms": period_ms}
    with quiet():
        for label, kin, lead in CONFIGS:
            if lead is not None and default_lead is None:
                continue  # no latch lead in this version
            for _ in range(repeats):
                log(f"latency: live squat over loopback, {label}, {run_s} s")
                r = live_run(run_s, warmup_s=1.0, latch_lead_s=lead, kinematic=kin)
                r["config"] = label
                details["runs"].append(r)
    g = "4 latency"
    for label, kin, lead in CONFIGS:
        runs = [r for r in details["runs"] if r.get("config") == label and "_raw" in r]
        if not runs:
            continue
        e2e, udp, proc = (stats(np.concatenate([r["_raw"][k] for r in runs]))
                          for k in ("e2e_ms", "udp_ms", "in_process_ms"))
        rtf = stats([r["rtf"] for r in runs])
        lead_ms = (default_lead if lead is None else lead) * 1e3 if default_lead is not None else 0
        rows.append(dict(group=g, figure=f"datagram -> command, {label} (lead {lead_ms:g} ms)",
                         unit="ms", **{k: e2e[k] for k in ("median", "p10", "p90", "p99", "n")},
                         baseline=f"UDP receive {udp['median']:.2f}", ratio=ratio(e2e, udp),
                         target=f"median <= {target:g}", met=e2e["median"] <= target,
                         miss=None if e2e["median"] <= target else
                         f"+{e2e['median'] - target:.2f} ms",
                         note=f"RTF reached {rtf['median']:.2f}"))
        rows.append(dict(group=g, figure="  in process: arrival -> command", unit="ms",
                         **{k: proc[k] for k in ("median", "p10", "p90", "p99", "n")}))
        rows.append(dict(group=g, figure="  baseline: UDP receive", unit="ms",
                         **{k: udp[k] for k in ("median", "p10", "p90", "p99", "n")}))
    for r in details["runs"]:
        r.pop("_raw", None)
    return {"rows": rows, "details": details}
