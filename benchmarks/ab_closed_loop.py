"""In-process A/B of a closed-loop scenario: a git revision of the package
against the working tree (or against itself, A/A), in alternating chunks
of simulated time.

    .venv/bin/python -m benchmarks.ab_closed_loop [--rev HEAD] [--aa | --against REV2]
                                   [--scenario squat] [--duration 7] [--chunk 0.25]

A is the revision --rev (a git revision, or `tree`), exported with its
models/ and diagrams/ as the package `icub_teleop_a` (revision.py: either
layout, flat or subpackages); B is the working tree's icub_teleop (or with
--against REV2 that revision, exported as `icub_teleop_b`), or with --aa a
second copy of A, so that the ratio shows the tool's own noise. Each builds
its own teleop diagram of the scenario (no Meshcat, no plots) in its own
Simulator with the run's Simulator monitor, and the two advance in turns of
`chunk` simulated seconds (the order reversed every turn) up to `duration`
(the squat's 7 s by default), so that both see the same machine. Prints each
one's real-time factor, the wall-time ratio B / A and the ratio of the
thread's CPU time (it moves less with the other jobs on the machine),
whether either fell, and the largest difference of their final plant states
(0: they simulate the same). Runs one after the other on this machine fall
in phases whose speed differs by up to 2x; this is how closed-loop changes
are judged.
"""

import argparse
import tempfile
import time
from pathlib import Path

import numpy as np
from pydrake.systems.analysis import ApplySimulatorConfig, Simulator

from . import revision


def build(package: str, scenario: str):
    """(the simulator, initialised; the BuiltDiagram) of `package`'s scenario."""
    sc = revision.symbol(package, "load_scenario")(scenario)
    sc.log.replay_html = False
    sc.log.plots = False
    built = revision.symbol(package, "MakeTeleopDiagram")(sc)
    sim = Simulator(built.diagram)
    ApplySimulatorConfig(sc.simulator_config, sim)
    # the run's own Simulator monitor (it stops a run whose controller cannot solve)
    monitor = getattr(built, "simulator_monitor", None) or \
        getattr(built, "extras", {}).get("monitor")
    if monitor is not None:
        sim.set_monitor(monitor)
    sim.Initialize()
    return sim, built


# what a BuiltDiagram holds: typed fields now, an `extras` dict and an
# `on_close` list in revisions before the typed BuiltDiagram
def balance_monitor(built):
    return built.monitor if hasattr(built, "monitor") else built.extras["systems"].monitor


def close(built) -> None:
    if hasattr(built, "close"):
        built.close()
    else:
        for c in built.on_close:
            c()


def fell(package: str, built, sim) -> bool:
    slices = revision.symbol(package, "SLICES")
    mon = balance_monitor(built)
    b = mon.GetOutputPort("balance").Eval(mon.GetMyContextFromRoot(sim.get_context()))
    return bool(b[slices["fell"]][0] > 0.5)


def plant_state(built, sim) -> np.ndarray:
    plant = built.station.plant
    return plant.GetPositionsAndVelocities(plant.GetMyContextFromRoot(sim.get_context()))


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    revision.add_ab_arguments(ap)
    ap.add_argument("--scenario", default="squat")
    ap.add_argument("--duration", type=float, default=7.0, help="simulated seconds")
    ap.add_argument("--chunk", type=float, default=0.25, help="simulated seconds per turn")
    args = ap.parse_args(argv)
    with tempfile.TemporaryDirectory() as tmp:
        pa, pb, la, lb = revision.load_ab(args, Path(tmp))
        runs = {}
        for label, pkg in ((la, pa), (lb, pb)):
            sim, built = build(pkg, args.scenario)
            runs[label] = (pkg, sim, built)
        wall = {k: 0.0 for k in runs}
        cpu = {k: 0.0 for k in runs}
        labels = list(runs)
        t, turn = 0.0, 0
        while t < args.duration - 1e-9:
            t = min(t + args.chunk, args.duration)
            for k in (labels if turn % 2 == 0 else labels[::-1]):
                sim = runs[k][1]
                t0, c0 = time.perf_counter(), time.thread_time()
                sim.AdvanceTo(t)
                wall[k] += time.perf_counter() - t0
                cpu[k] += time.thread_time() - c0
            turn += 1
        print(revision.describe_ab(args))
        print(f"{args.scenario}, {args.duration:g} s simulated each, turns of {args.chunk:g} s:")
        for k, (pkg, sim, built) in runs.items():
            fall = "  FELL" if fell(pkg, built, sim) else ""
            print(f"  {k:>16}: real-time factor {args.duration / wall[k]:.3f} (per CPU "
                  f"second {args.duration / cpu[k]:.3f}){fall}")
        xa, xb = (plant_state(runs[k][2], runs[k][1]) for k in labels)
        d = float(np.abs(xa - xb).max()) if xa.shape == xb.shape else float("inf")
        for _, _, built in runs.values():
            close(built)
        print(f"  B / A wall time: {wall[lb] / wall[la]:.3f}, CPU time {cpu[lb] / cpu[la]:.3f}; "
              f"largest final plant-state difference {d:.2e}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
