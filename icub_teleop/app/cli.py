"""The `icub-teleop` command line (DESIGN.md §6: keep these names).

Each subcommand's work lives in its module; this file only parses arguments
and turns the package's own errors (`IcubTeleopError`: about the user's
input) into one line ``icub-teleop: error: ...`` and exit code 2, as
argparse does for a usage error. Any other exception is a bug: it keeps its
traceback. ICUB_TELEOP_DEBUG=1 re-raises the package's errors too.
"""

from __future__ import annotations

import argparse
import importlib
import logging
import os
import signal
import sys
from pathlib import Path

import yaml

from .. import __version__
from ..errors import IcubTeleopError, UsageError
from ..paths import diagrams_dir
from .endings import (
    EXIT_USAGE,
    Stopped,
    exit_code_for_signal,
    install_stop_handlers,
    restore_handlers,
    restore_sigint,
    signal_name,
)


def scenario_descriptions() -> list[tuple[str, str]]:
    """(name, the first line of its description) of every scenario in
    diagrams/, read as plain YAML (no Drake import: `--help` stays quick)."""
    out = []
    for path in sorted(diagrams_dir().glob("*.yaml")):
        try:
            doc = yaml.safe_load(path.read_text()) or {}
            text = str(doc.get("description", "") or "") if isinstance(doc, dict) else ""
        except (OSError, yaml.YAMLError):
            text = "(unreadable)"
        out.append((path.stem, text.strip().splitlines()[0] if text.strip() else ""))
    return out


def _scenarios_epilog() -> str:
    rows = scenario_descriptions()
    if not rows:
        return f"no scenarios found in {diagrams_dir()}"
    width = max(len(name) for name, _ in rows)
    lines = [f"scenarios (in {diagrams_dir()}):"]
    lines += [f"  {name:<{width}}  {text}" for name, text in rows]
    return "\n".join(lines)


def _add_run(sub):
    p = sub.add_parser("run", help="run a scenario (simulation or kinematic)",
                       epilog=_scenarios_epilog(),
                       formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("scenario", help="a scenario name in diagrams/ or a YAML path")
    p.add_argument("--input", dest="input", default=None,
                   help="motion source: .mvnx, .bvh, a YARP-dump folder, "
                        "synthetic:MOTION, or udp://HOST:PORT (live)")
    p.add_argument("--duration", type=float, default=None,
                   help="simulated seconds (default: the motion's length)")
    p.add_argument("--out", default=None, help="run folder (default logs/<scenario>-<UTC>)")
    p.add_argument("--meshcat", action="store_true", help="open Meshcat and print its URL")
    p.add_argument("--no-zmp-correction", action="store_true",
                   help="disable the ZMP correction (pass-through), for ablations")
    p.add_argument("--kinematic", action="store_true",
                   help="no physics: integrate the controller's own model (fast retargeting: "
                        "a plain loop at the recording's rate; with --meshcat the kinematic "
                        "diagram, to watch it)")
    p.add_argument("--fault", default=None,
                   help="inject faults into the replayed source, e.g. nan=0.01,jump=0.005")
    p.add_argument("--start", type=float, default=None,
                   help="replay the recording from this time [s] (its operator start)")
    p.add_argument("--end", type=float, default=None, help="... to this time [s]")
    p.add_argument("--quiet", action="store_true", help="no progress line")
    p.add_argument("--overwrite", action="store_true",
                   help="replace the run folder --out names if it holds a run (refused otherwise)")
    p.add_argument("--fail-on-fall", action="store_true",
                   help="exit with code 3 when the robot fell (default: 0 for a completed run)")
    p.set_defaults(func="icub_teleop.app.run:cli_run")


def _add_stream(sub):
    p = sub.add_parser("stream", help="send a recording as an Xsens MVN network streamer")
    p.add_argument("src", help=".mvnx, .bvh, YARP-dump folder or synthetic:MOTION")
    p.add_argument("--host", default="127.0.0.1")
    p.add_argument("--port", type=int, default=9763)
    p.add_argument("--speed", type=float, default=1.0, help="playback speed factor")
    p.add_argument("--loop", action="store_true", help="loop the recording forever")
    p.add_argument("--fault", default=None,
                   help="fault injection, e.g. loss=0.1,dropout=0.5@3.0,reorder=0.05")
    p.add_argument("--character-id", type=int, default=0)
    p.set_defaults(func="icub_teleop.motion.udp:cli_stream")


def _add_synth(sub):
    p = sub.add_parser("synth", help="write a synthetic operator's motion as MVNX")
    p.add_argument("motion", help="n_pose, squat, hip_roll, grasp, arms, one_foot, fall_back")
    p.add_argument("--out", required=True, help="output .mvnx file")
    p.add_argument("--height", type=float, default=1.75, help="operator body height [m]")
    p.add_argument("--rate", type=float, default=240.0, help="sample rate [Hz]")
    p.set_defaults(func="icub_teleop.motion.synthetic:cli_synth")


def _add_diagram(sub):
    p = sub.add_parser("diagram", help="render the teleoperation diagram to diagrams/teleop.svg")
    p.add_argument("--scenario", default="squat")
    p.add_argument("--out", default=None, help="output .svg (default diagrams/teleop.svg of the checkout, "
                        "./teleop.svg when installed)")
    p.set_defaults(func="icub_teleop.app.diagrams:cli_diagram")


def _add_plot(sub):
    p = sub.add_parser("plot", help="(re)make the plots of a run folder from its log (and, for "
                                    "a run that was killed, its summary.json and signals.npz)")
    p.add_argument("run_dir")
    p.set_defaults(func="icub_teleop.app.plots:cli_plot")


def _add_replay_html(sub):
    p = sub.add_parser("replay-html", help="make replay.html (Meshcat) from a run's log, "
                                           "for any window of it")
    p.add_argument("run_dir")
    p.add_argument("--start", type=float, default=None,
                   help="from this simulated time [s] (default: the run's last "
                        "log.replay_max_s seconds)")
    p.add_argument("--end", type=float, default=None, help="to this time [s] (default: the end)")
    p.add_argument("--fps", type=float, default=None,
                   help="frames per second (default: the scenario's visualization rate)")
    p.add_argument("--out", default=None, help="output .html (default RUN/replay.html)")
    p.set_defaults(func="icub_teleop.app.replay:cli_replay_html")


def _add_compare(sub):
    p = sub.add_parser("compare", help="run scenarios with and without the ZMP correction, "
                                       "or recordings (--input) in the ablation's modes, "
                                       "side by side (tables and Fig. 5/6-style plots)")
    p.add_argument("scenarios", nargs="*", help="default: squat hip_roll grasp fall_back; "
                                                "with --input: the one scenario the "
                                                "recordings run on (default replay)")
    p.add_argument("--input", nargs="+", default=None, metavar="REC",
                   help="recordings (.mvnx, .bvh, YARP-dump folders), each run in every mode")
    p.add_argument("--modes", default=None,
                   help="with --input: comma-separated modes (default correction,"
                        "no_correction,raw,paper_stack; also raw_paper_stack, "
                        "raw_paper_feet_line, raw_paper_com_weight_1, raw_kinematic, "
                        "com_feedback, com_feedback_planned)")
    p.add_argument("--speed", type=float, default=1.0,
                   help="with --input: play the recordings this many times faster")
    p.add_argument("--start", type=float, default=None, help="with --input: window start [s]")
    p.add_argument("--end", type=float, default=None, help="with --input: window end [s]")
    p.add_argument("--kinematic", action="store_true", help="with --input: no physics")
    p.add_argument("--jobs", type=int, default=1, help="with --input: runs in parallel")
    p.add_argument("--resume", action="store_true",
                   help="with --input: reuse a run folder holding the same scenario's summary")
    p.add_argument("--existing-only", action="store_true",
                   help="with --input: run nothing; the tables of the run folders already "
                        "in --out (a comparison stopped part-way)")
    p.add_argument("--update-doc", default=None, metavar="MD",
                   help="with --input: also write results.md between the compare markers "
                        "of this markdown file (e.g. docs/results.md)")
    p.add_argument("--doc-block", default=None, metavar="NAME",
                   help="with --update-doc: the named block <!-- compare:NAME:begin --> "
                        "... <!-- compare:NAME:end --> (default: compare:begin/end)")
    p.add_argument("--out", default=None, help="folder (default logs/compare-<UTC>)")
    p.add_argument("--quiet", action="store_true")
    p.set_defaults(func="icub_teleop.app.compare:cli_compare")


def _add_batch(sub):
    p = sub.add_parser("batch", help="retarget a collection of recordings, one Dask task "
                                     "per take, into a dataset with an index")
    p.add_argument("inputs", nargs="+", metavar="INPUT",
                   help=".mvnx / .bvh files, YARP-dump folders, folders of them, globs")
    p.add_argument("--out", required=True, help="output folder (index.csv, takes/<take>/)")
    mode = p.add_mutually_exclusive_group()
    mode.add_argument("--kinematic", action="store_true",
                      help="no physics (the kinematic fast path)")
    mode.add_argument("--physics", action="store_true",
                      help="the simulation with contact (default: the scenario's own mode)")
    p.add_argument("--workers", type=int, default=None,
                   help="local worker processes (default: the cores available)")
    p.add_argument("--scheduler", default=None,
                   help="tcp://HOST:PORT of a running Dask scheduler (instead of local workers)")
    p.add_argument("--scenario", default="replay", help="a teleop scenario name or YAML path")
    p.add_argument("--force", action="store_true", help="redo takes already done")
    p.add_argument("--rate", type=float, default=None,
                   help="trajectory and export rate [Hz] (default: the controller's)")
    p.add_argument("--start", type=float, default=None, help="replay each take from [s]")
    p.add_argument("--end", type=float, default=None, help="... to [s]")
    p.add_argument("--plots", action="store_true", help="also write each take's plots")
    p.add_argument("--memory-limit", default=None,
                   help="per local worker, e.g. 4GiB (default: the memory over the workers)")
    p.add_argument("--quiet", action="store_true", help="no progress line")
    p.set_defaults(func="icub_teleop.app.batch:cli_batch")


def _add_bench(sub):
    p = sub.add_parser("bench", help="run the benchmarks (writes a JSON report)")
    p.add_argument("--out", default=None, help="report path (default logs/bench-<UTC>.json)")
    p.add_argument("--only", default=None, help="comma-separated benchmark names")
    p.add_argument("--quick", action="store_true", help="fewer repetitions")
    p.add_argument("--markdown", default=None, help="also write the table as markdown here")
    p.set_defaults(func="icub_teleop.app.cli:_bench")


def _bench(args) -> int:
    """`icub-teleop bench`: benchmarks/__main__.py of the source checkout
    (not part of the installed package)."""
    root = Path(__file__).resolve().parents[2]
    if not (root / "benchmarks" / "__main__.py").is_file():
        raise UsageError("the benchmarks come with the source checkout (benchmarks/), "
                        f"not found next to {Path(__file__).parent}")
    if str(root) not in sys.path:
        sys.path.insert(0, str(root))
    return _resolve("benchmarks.__main__:cli_bench")(args)


def make_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="icub-teleop",
        description="Whole-body retargeting of Xsens MVN motion onto iCub (Drake).")
    parser.add_argument("--version", action="version",
                        version=f"icub-teleop {__version__}")
    sub = parser.add_subparsers(dest="command", required=True)
    for add in (_add_run, _add_stream, _add_synth, _add_diagram, _add_plot, _add_replay_html,
                _add_compare, _add_batch, _add_bench):
        add(sub)
    return parser


def _resolve(spec: str):
    module, func = spec.split(":")
    return getattr(importlib.import_module(module), func)


def error_line(e: BaseException) -> str:
    """The one line the command prints for one of the package's errors."""
    return "icub-teleop: error: " + " ".join(str(e).split())


def main(argv=None) -> int:
    restore_sigint()  # a script's background job starts with SIGINT ignored
    previous = install_stop_handlers()  # SIGTERM, SIGHUP: a clean stop, as SIGINT
    try:
        args = make_parser().parse_args(argv)
        logging.basicConfig(level=logging.INFO, format="%(name)s: %(message)s")
        try:
            rc = _resolve(args.func)(args)
        except KeyboardInterrupt:
            print("icub-teleop: interrupted", file=sys.stderr)
            return exit_code_for_signal(signal.SIGINT)
        except Stopped as e:
            print(f"icub-teleop: stopped by {signal_name(e.signum)}", file=sys.stderr)
            return exit_code_for_signal(e.signum)
        except IcubTeleopError as e:
            if os.environ.get("ICUB_TELEOP_DEBUG"):
                raise
            print(error_line(e), file=sys.stderr)
            return EXIT_USAGE  # as argparse for a usage error
        return int(rc or 0)
    finally:
        restore_handlers(previous)


if __name__ == "__main__":
    sys.exit(main())
