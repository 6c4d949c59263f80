"""In-process A/B of a closed-loop scenario: a git revision of the package
against the working tree, in alternating chunks of simulated time.

    .venv/bin/python -m benchmarks.ab_closed_loop [--rev HEAD] [--scenario squat]
                                                  [--duration 7] [--chunk 0.25]

The revision's icub_teleop/, models/ and diagrams/ are exported as the
package `icub_teleop_rev` (ab_controller.export_revision); each version
builds its own teleop diagram of the scenario (no Meshcat, no plots) in its
own Simulator, and the two advance in turns of `chunk` simulated seconds
(the order reversed every turn) up to `duration` (the squat's 7 s by
default), so that both see the same machine. Prints each one's real-time factor, the wall-time ratio, and
whether either fell. Runs one after the other on this machine fall in
phases whose speed differs by up to 2x; this is how closed-loop changes are
judged.
"""

import argparse
import importlib
import sys
import tempfile
import time
from pathlib import Path

from pydrake.systems.analysis import ApplySimulatorConfig, Simulator

from .ab_controller import export_revision


def build(package: str, scenario: str):
    """(the simulator, initialised; the BuiltDiagram)."""
    sc = importlib.import_module(f"{package}.scenario").load_scenario(scenario)
    sc.log.replay_html = False
    sc.log.plots = False
    built = importlib.import_module(f"{package}.teleop_diagram").MakeTeleopDiagram(sc)
    sim = Simulator(built.diagram)
    ApplySimulatorConfig(sc.simulator_config, sim)
    sim.Initialize()
    return sim, built


def fell(package: str, built, sim) -> bool:
    slices = importlib.import_module(f"{package}.balance_monitor").SLICES
    mon = built.monitor
    b = mon.GetOutputPort("balance").Eval(mon.GetMyContextFromRoot(sim.get_context()))
    return bool(b[slices["fell"]][0] > 0.5)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--rev", default="HEAD", help="the revision to compare against (git)")
    ap.add_argument("--scenario", default="squat")
    ap.add_argument("--duration", type=float, default=7.0, help="simulated seconds")
    ap.add_argument("--chunk", type=float, default=0.25, help="simulated seconds per turn")
    args = ap.parse_args(argv)
    with tempfile.TemporaryDirectory() as tmp:
        rev_pkg = export_revision(args.rev, Path(tmp), ("icub_teleop", "models", "diagrams"))
        sys.path.insert(0, tmp)
        runs = {}
        for label, pkg in ((args.rev, rev_pkg), ("working tree", "icub_teleop")):
            sim, built = build(pkg, args.scenario)
            runs[label] = (pkg, sim, built)
        wall = {k: 0.0 for k in runs}
        labels = list(runs)
        t, turn = 0.0, 0
        while t < args.duration - 1e-9:
            t = min(t + args.chunk, args.duration)
            for k in (labels if turn % 2 == 0 else labels[::-1]):
                sim = runs[k][1]
                t0 = time.perf_counter()
                sim.AdvanceTo(t)
                wall[k] += time.perf_counter() - t0
            turn += 1
        print(f"{args.scenario}, {args.duration:g} s simulated each, turns of {args.chunk:g} s:")
        for k, (pkg, sim, built) in runs.items():
            print(f"  {k:>14}: real-time factor {args.duration / wall[k]:.3f}"
                  f"{'  FELL' if fell(pkg, built, sim) else ''}")
            built.close()
        a, b = labels
        print(f"  working tree / {args.rev} wall time: {wall[b] / wall[a]:.3f}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
