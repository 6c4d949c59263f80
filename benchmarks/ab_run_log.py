"""In-process A/B of the run log's cost: the same scenario's diagram twice,
one with its loggers holding every sample in memory (as before the log),
one drained into a RunLogWriter after every chunk (as run_scenario does),
advancing in alternating chunks of simulated time (the order reversed every
turn), so that both see the same machine.

    .venv/bin/python -m benchmarks.ab_run_log [--scenario squat] [--duration 4]
                                              [--chunk 0.25] [--out DIR]

Prints each one's wall time and the ratio logged / in memory (with the
drain, the record building and the hand-over to the writer thread; the
thread's compression runs beside it). --aa: both in memory, for the noise.
"""

import argparse
import tempfile
import time
from pathlib import Path

from pydrake.systems.analysis import ApplySimulatorConfig, Simulator

from icub_teleop.app.diagrams import MakeDiagram
from icub_teleop.app.run_log import LOG_FILE, RunLogWriter, drain_loggers
from icub_teleop.app.scenario import load_scenario
from icub_teleop.app.signal_fields import signal_fields


def _setup(scenario: str, duration: float):
    sc = load_scenario(scenario)
    sc.duration_s = duration
    sc.log.replay_html = False
    sc.log.plots = False
    built = MakeDiagram(sc)
    sim = Simulator(built.diagram)
    ApplySimulatorConfig(sc.simulator_config, sim)
    sim.Initialize()
    return sim, built


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scenario", default="squat")
    ap.add_argument("--duration", type=float, default=4.0, help="simulated seconds")
    ap.add_argument("--chunk", type=float, default=0.25, help="simulated seconds per turn")
    ap.add_argument("--aa", action="store_true", help="A/A: no log on either side")
    ap.add_argument("--out", default=None, help="folder of the log (default a temp folder)")
    args = ap.parse_args(argv)
    with tempfile.TemporaryDirectory() as tmp:
        folder = Path(args.out or tmp)
        folder.mkdir(parents=True, exist_ok=True)
        runs = {"in memory": _setup(args.scenario, args.duration),
                "logged": _setup(args.scenario, args.duration)}
        sim, built = runs["logged"]
        writer = None
        if not args.aa:
            writer = RunLogWriter(folder / LOG_FILE)
            fields = signal_fields(built.station.plant,
                                   built.teleop.controller if built.teleop else None)
            writer.add_signals({name: logger.get_input_port().size()
                                for name, logger in built.loggers.items()},
                               fields, load_scenario(args.scenario).log.float32_signals)
        wall = {k: 0.0 for k in runs}
        order = list(runs)
        t = 0.0
        while t < args.duration - 1e-9:
            t = min(args.duration, t + args.chunk)
            for label in order:
                sim, built = runs[label]
                w = time.perf_counter()
                sim.AdvanceTo(t)
                if label == "logged" and writer is not None:
                    drain_loggers(built.loggers, sim.get_context(), writer)
                    writer.flush()
                wall[label] += time.perf_counter() - w
            order.reverse()
        if writer is not None:
            w = time.perf_counter()
            writer.close()
            close_s = time.perf_counter() - w
        for label, (sim, built) in runs.items():
            built.close()
            print(f"{label:10s} wall {wall[label]:7.2f} s   real-time factor "
                  f"{args.duration / wall[label]:.3f}")
        print(f"ratio logged / in memory: {wall['logged'] / wall['in memory']:.3f}"
              + (" (A/A)" if args.aa else f"; the writer's close: {close_s:.2f} s"))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
