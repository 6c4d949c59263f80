"""Run a scenario and write its run folder.

`run_scenario(scenario, out_dir)` builds the scenario's diagram
(diagrams.MakeDiagram) and simulates it for its duration in chunks of
`log.chunk_s` simulated seconds; after each chunk the loggers' samples go to
the run log and are cleared (run_log.drain_loggers), so that memory stays
flat whatever the run's length. Whatever ends the run (the end, SIGINT,
SIGTERM or SIGHUP, an exception in a system, a Simulator monitor such as
robustness.controller_hold_monitor; then summary.json has `completed:
false`, the `reason` and, for a signal, `signal`), the wrap-up writes,
atomically (run_folder) and with the stop signals held (endings.py):
  scenario.yaml  the resolved scenario (yaml_dump_typed), first of all
  log.mcap       the run log, written as the run goes (run_log.py)
  signals.npz    every logged signal, with `<name>.t` sample times, read
                 back from the log
  summary.json   figures of merit (`fell`, `completed`, ...: summary.py),
                 also attached to the log
  replay.html    a Meshcat recording made from the log (replay.py)
  *.png          plots (teleop runs: plots.py)
A kinematic replay with nothing to watch live runs the kinematic fast path
(kinematic.run_kinematic) instead of a Simulator; it writes the same files.

`cli_run` (`icub-teleop run`) checks the scenario, its flags, its input and
the --out folder before anything is built, and returns the exit code of
endings.py.
"""
import functools
import shutil
import signal
import sys
import time
import traceback
from pathlib import Path
from typing import Callable, Optional

import numpy as np
from pydrake.common.yaml import yaml_dump_typed
from pydrake.geometry import Meshcat, StartMeshcat
from pydrake.systems.analysis import ApplySimulatorConfig, Simulator

from .. import __version__
from ..errors import RunFolderError, ScenarioError, UsageError
from ..motion.faults import FaultSpec, check_replay_spec
from ..balance.support_planner import Phase
from ..motion.model import HumanMotion
from .diagrams import BuiltDiagram, MakeDiagram, MakeTeleopDiagram
from .endings import (
    EXIT_COMPLETED,
    EXIT_FAILED,
    EXIT_FELL,
    Stopped,
    exit_code_for_signal,
    install_stop_handlers,
    restore_handlers,
    signal_name,
    signals_held,
)
from .kinematic import run_kinematic
from .plots import make_plots
from .replay import SKELETON_METADATA, replay_html_from_log
from .run_folder import (
    atomic_write_bytes,
    atomic_write_json,
    atomic_write_npz,
    default_run_dir,
    make_folder,
)
from .run_log import LOG_FILE, RunLogWriter, drain_loggers, read_run_log, run_metadata
from .scenario import Scenario, load_scenario, load_scenario_motion
from .signal_fields import signal_fields
from .summary import balance_summary, progress_text, teleop_run_summary

__all__ = ["LIVE_BEHIND_RTF", "check_input", "collect_signals", "live_behind_real_time",
           "run_scenario"]

Builder = Callable[[Scenario, Optional[Meshcat]], BuiltDiagram]


def collect_signals(built: BuiltDiagram, context) -> dict[str, np.ndarray]:
    """Every logger's data (size, N) by signal name, and `<name>.t` its
    sample times [s]."""
    out = {}
    for name, logger in built.loggers.items():
        log = logger.FindLog(context)
        out[name] = log.data().copy()
        out[f"{name}.t"] = log.sample_times().copy()
    return out


def _uses_fast_path(scenario: Scenario, meshcat: Optional[Meshcat]) -> bool:
    """A kinematic replay with nothing to watch live: no Simulator needed."""
    return (scenario.kinematic and scenario.mode == "teleop" and not scenario.motion.is_live
            and meshcat is None)


def run_scenario(scenario: Scenario, out_dir: Optional[Path] = None, *,
                 meshcat: Optional[Meshcat] = None, record_html: Optional[bool] = None,
                 progress: bool = True, build: Optional[Builder] = None,
                 motion: Optional[HumanMotion] = None) -> dict:
    """Build, simulate for scenario.duration_s and write the run folder.
    Returns the summary (also written to summary.json).

    build: the diagram builder (default diagrams.MakeDiagram). Without one, a
    kinematic replay without meshcat runs the kinematic fast path, unless the
    recording leaves double support with single-support stacks configured
    (the fast path runs the double-support stack only): then the kinematic
    diagram. motion: the scenario's recording when already loaded
    (check_input), handed to the default builders."""
    if build is None and _uses_fast_path(scenario, meshcat):
        summary = run_kinematic(scenario, out_dir, record_html=record_html, progress=progress,
                                motion=motion)
        if summary is not None:
            return summary
        if progress:
            print("  the recording leaves double support: running the kinematic diagram",
                  file=sys.stderr, flush=True)
        build = functools.partial(MakeTeleopDiagram, motion=motion)
    elif build is None:
        build = functools.partial(MakeDiagram, motion=motion)
    out_dir = Path(out_dir) if out_dir else default_run_dir(scenario.name)
    make_folder(out_dir)
    scenario_yaml = yaml_dump_typed(scenario)
    atomic_write_bytes(out_dir / "scenario.yaml", scenario_yaml.encode())
    record_html = scenario.log.replay_html if record_html is None else record_html
    summary: dict = {"scenario": scenario.name, "completed": False, "reason": None,
                     "run_dir": str(out_dir)}
    built = None
    simulator = None
    writer = None
    wall0 = time.perf_counter()
    t_sim = 0.0
    previous_handlers = install_stop_handlers()
    try:
        built = build(scenario, meshcat)
        writer = RunLogWriter(out_dir / LOG_FILE, scenario_yaml=scenario_yaml,
                              metadata=run_metadata(scenario.name, __version__))
        fields = signal_fields(built.station.plant,
                               built.teleop.controller if built.teleop is not None else None)
        writer.add_signals({name: logger.get_input_port().size()
                            for name, logger in built.loggers.items()},
                           fields, scenario.log.float32_signals)
        if built.skeleton is not None:
            writer.add_metadata(SKELETON_METADATA, built.skeleton.to_metadata())
        simulator = Simulator(built.diagram)
        ApplySimulatorConfig(scenario.simulator_config, simulator)
        if built.simulator_monitor is not None:
            simulator.set_monitor(built.simulator_monitor)
        simulator.Initialize()
        wall0 = time.perf_counter()
        t_end = scenario.duration_s or (built.duration_s or 0.0)
        if not t_end > 0:
            raise ScenarioError(f"scenario {scenario.name}: duration 0 needs a recording")
        t_nominal = t_end
        t_wait_end = t_end + (scenario.landing_wait_s if not scenario.duration_s else 0.0)
        chunk = scenario.log.chunk_s
        last_print = 0.0
        context = simulator.get_context()
        while True:
            while context.get_time() < t_end - 1e-9:
                simulator.AdvanceTo(min(t_end, context.get_time() + chunk))
                drain_loggers(built.loggers, context, writer)
                writer.flush()
                t_sim = context.get_time()
                now = time.perf_counter()
                if progress and now - last_print > 1.0:
                    last_print = now
                    _print_progress(t_sim, t_end, now - wall0, built, simulator)
            if t_end >= t_wait_end - 1e-9 or not foot_off_the_ground(built, context):
                break
            t_end = min(t_wait_end, t_end + chunk)  # the recording's end: wait for the landing
        if t_end > t_nominal + 1e-9:
            summary["landing_wait_s"] = t_end - t_nominal
        t_sim = context.get_time()
        summary["completed"] = True
    except KeyboardInterrupt:
        _stopped_by(summary, signal.SIGINT)
    except Stopped as e:
        _stopped_by(summary, e.signum)
    except Exception as e:  # a system threw: keep what was logged
        summary["reason"] = f"{type(e).__name__}: {e}"
        summary["traceback"] = traceback.format_exc()
    finally:
        with signals_held() as held:  # a second Ctrl-C cannot cut a file in half
            try:
                _wrap_up(summary, scenario, out_dir, built, simulator, writer, wall0, t_sim,
                         record_html)
            finally:
                if built is not None:
                    built.close()
        if held:  # noted, the files being whole
            summary["signals_during_wrap_up"] = [signal_name(s) for s in held]
            atomic_write_json(out_dir / "summary.json", summary)
        restore_handlers(previous_handlers)
    return summary


def foot_off_the_ground(built, context) -> bool:
    """Whether the support phases have a foot off the ground (not DOUBLE)."""
    phases = built.teleop.support_phase if built.teleop is not None else None
    if phases is None:
        return False
    sub = phases.GetMyContextFromRoot(context)
    return phases.state(sub).phase != Phase.DOUBLE


def _stopped_by(summary: dict, signum: int) -> None:
    summary["reason"] = f"interrupted ({signal_name(signum)})"
    summary["signal"] = signal_name(signum)


def _wrap_up(summary: dict, scenario: Scenario, out_dir: Path, built, simulator,
             writer: Optional[RunLogWriter], wall0: float, t_sim: float,
             record_html: bool) -> None:
    """The run folder from the log: the last samples drained, the log read
    back (signals.npz), the summary (summary.json, and attached to the log,
    which is then closed), replay.html and the plots. Each part that fails
    is noted in the summary; none costs the others."""
    wall = time.perf_counter() - wall0
    if simulator is not None:
        t_sim = simulator.get_context().get_time()
    summary["simulated_s"] = t_sim
    summary["wall_s"] = wall
    summary["realtime_factor"] = t_sim / wall if wall > 0 else None
    behind = live_behind_real_time(scenario, summary["realtime_factor"])
    if behind:
        summary.setdefault("warnings", []).append(behind)
        print(f"\nicub-teleop: warning: {behind}", file=sys.stderr, flush=True)
    signals = {}
    if writer is not None:
        # the signals first: a summary that fails never costs the log
        try:
            if simulator is not None:
                drain_loggers(built.loggers, simulator.get_context(), writer)
            writer.flush()
            writer.sync()
            signals = read_run_log(writer.path).signals
            atomic_write_npz(out_dir / "signals.npz", signals)
        except Exception as e:
            summary["signals_error"] = f"{type(e).__name__}: {e}"
        parts = (lambda: balance_summary(signals, scenario),
                 lambda: teleop_run_summary(built, signals, scenario))
        for part in parts if signals else ():
            try:
                summary.update(part())
            except Exception as e:  # never lose the log over a summary bug
                summary["summary_error"] = f"{type(e).__name__}: {e}"
        try:
            writer.close(summary)
        except Exception as e:
            summary["log_error"] = f"{type(e).__name__}: {e}"
    atomic_write_json(out_dir / "summary.json", summary)
    if signals and record_html:
        try:
            html = replay_html_from_log(out_dir, scenario, signals=signals)
            if html is not None:
                atomic_write_bytes(out_dir / "replay.html", html.encode())
        except Exception as e:
            summary["replay_error"] = f"{type(e).__name__}: {e}"
            atomic_write_json(out_dir / "summary.json", summary)
    if built is not None and built.teleop is not None and scenario.log.plots and signals:
        try:
            make_plots(out_dir, signals, summary)
        except Exception as e:
            summary["plot_error"] = f"{type(e).__name__}: {e}"
            atomic_write_json(out_dir / "summary.json", summary)


LIVE_BEHIND_RTF = 0.95  # a live run below this real-time factor gets a warning


def live_behind_real_time(scenario: Scenario, realtime_factor: Optional[float]
                          ) -> Optional[str]:
    """A warning when a live run's simulation fell behind real time, else None.

    The operator moves in real time; a simulation at a real-time factor r < 1
    receives 1/r seconds of their motion per simulated second, so the robot is
    asked to move 1/r times faster than they did and lags or cannot follow.
    A replay is unaffected (it plays the recording in simulated time)."""
    if not scenario.motion.is_live or realtime_factor is None:
        return None
    if not realtime_factor < LIVE_BEHIND_RTF:
        return None
    return (f"the live simulation ran at {realtime_factor:.2f}x real time: the operator's "
            f"motion reached the robot {1.0 / max(realtime_factor, 1e-9):.1f}x faster in "
            f"simulated time than it was made, and the robot lags it (--kinematic, or a "
            f"faster machine, keeps up)")


def _print_progress(t_sim, t_end, wall, built: BuiltDiagram, simulator) -> None:
    rtf = t_sim / wall if wall > 0 else float("nan")
    msg = f"\r  t = {t_sim:6.2f} / {t_end:.2f} s   realtime x{rtf:5.2f}"
    try:
        extra = progress_text(built, simulator.get_context())
    except Exception:
        extra = None
    if extra:
        msg += "   " + extra
    print(msg, end="", file=sys.stderr, flush=True)


def check_input(scenario: Scenario) -> Optional[HumanMotion]:
    """What a run reads, checked before anything is built, so that bad input
    fails in a moment with its own error: a live source's address, the fault
    spec, and the recording, loaded (windowed and varied as the scenario
    says). Returns the recording (None: live, or a scenario without one)."""
    if scenario.mode != "teleop":
        return None
    if scenario.motion.is_live:
        scenario.motion.live_address()
        return None
    if scenario.motion.fault:
        check_replay_spec(FaultSpec.parse(scenario.motion.fault))
    return load_scenario_motion(scenario)


# ---------------------------------------------------------------- CLI
# what a run folder holds (anything else in an --out folder: not a run's)
_RUN_FILES = ("scenario.yaml", "summary.json", "signals.npz", LOG_FILE, "replay.html")


def _is_run_file(name: str) -> bool:
    return name in _RUN_FILES or name.endswith((".png", ".tmp"))


def prepare_out_dir(out: Optional[Path], overwrite: bool) -> None:
    """--out: a folder that does not exist or is empty is used as it is; one
    that holds a run is refused (RunFolderError, the folder untouched),
    unless `overwrite`: then it is replaced. A folder holding anything but a
    run's files is never replaced; a symlink to a run folder stays, its
    target's run is replaced."""
    if out is None or not out.exists():
        return
    if not out.is_dir():
        raise RunFolderError(f"--out {out}: exists and is not a folder")
    entries = sorted(p.name for p in out.iterdir())
    if not entries:
        return
    if not overwrite:
        raise RunFolderError(f"--out {out}: the folder is not empty ({', '.join(entries[:4])}"
                             f"{', ...' if len(entries) > 4 else ''}); give a new folder, or "
                             "--overwrite to replace that run")
    foreign = [e for e in entries if not _is_run_file(e)]
    if foreign:
        raise RunFolderError(f"--out {out}: not a run folder (it holds {', '.join(foreign[:4])}"
                             f"{', ...' if len(foreign) > 4 else ''}); --overwrite replaces a "
                             "run folder only")
    shutil.rmtree(out.resolve())


def run_exit_code(summary: dict, fail_on_fall: bool = False) -> int:
    """The command's exit code for a run's summary (endings.py)."""
    if summary.get("completed"):
        return EXIT_FELL if fail_on_fall and summary.get("fell") else EXIT_COMPLETED
    sig = summary.get("signal")
    if sig:
        return exit_code_for_signal(getattr(signal.Signals, sig, signal.SIGINT))
    return EXIT_FAILED


def cli_run(args) -> int:
    """`icub-teleop run`: the scenario, its flags, its input and the run
    folder are checked (check_input, prepare_out_dir) before the plant is
    built; the exit code says how the run ended (endings.py)."""
    scenario = load_scenario(args.scenario)
    if args.duration is not None:
        if not args.duration > 0:
            raise UsageError("--duration must be > 0")
        scenario.duration_s = args.duration
    overrides = apply_cli_overrides(scenario, args)
    overrides["motion"] = check_input(scenario)
    out_dir = Path(args.out) if args.out else None
    prepare_out_dir(out_dir, getattr(args, "overwrite", False))
    meshcat = None
    if args.meshcat:
        meshcat = StartMeshcat()
        print(f"Meshcat: {meshcat.web_url()}", flush=True)
    summary = run_scenario(scenario, out_dir, meshcat=meshcat, progress=not args.quiet,
                           **overrides)
    if not args.quiet:
        print(file=sys.stderr)
    run_dir = Path(summary["run_dir"])
    keys = ("completed", "fell", "zmp_inside_fraction", "max_foot_tilt_deg",
            "max_foot_slip_m", "com_drift_m", "upper_body_rmse_deg", "realtime_factor")
    print(f"run folder: {run_dir}")
    for k in keys:
        if k in summary:
            v = summary[k]
            print(f"  {k}: {v:.4g}" if isinstance(v, float) else f"  {k}: {v}")
    for f in ("summary.json", LOG_FILE, "signals.npz", "replay.html"):
        if (run_dir / f).exists():
            print(f"  {f}: {run_dir / f}")
    plots = sorted(p.name for p in run_dir.glob("*.png"))
    if plots:
        print(f"  plots: {', '.join(plots)}")
    if meshcat is not None and sys.stdin.isatty() and summary.get("signal") is None:
        input(f"Meshcat stays open at {meshcat.web_url()}; press Enter to quit. ")
    code = run_exit_code(summary, getattr(args, "fail_on_fall", False))
    if not summary["completed"]:
        print(f"icub-teleop: run did not complete: {summary['reason']}", file=sys.stderr)
    elif code == EXIT_FELL:
        print(f"icub-teleop: the robot fell at {summary.get('fell_at_s')} s (--fail-on-fall)",
              file=sys.stderr)
    return code


def apply_cli_overrides(scenario: Scenario, args) -> dict:
    """Scenario changes from CLI flags beyond --duration (teleop flags are
    handled by the teleop scenario sections when present)."""
    hook = getattr(scenario, "apply_cli", None)
    if hook is not None:
        hook(args)
    return {}
