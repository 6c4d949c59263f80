"""Run a scenario and write its run folder.

Every run writes, atomically (temp file + rename) and whatever happens
(normal end, Ctrl-C, an exception in a system, a monitor that stops the
simulation such as robustness.controller_hold_monitor; then summary.json has
`completed: false` and the `reason`, signals.npz what was logged so far):
  scenario.yaml  the resolved scenario (yaml_dump_typed)
  summary.json   figures of merit (`fell`, `completed`, ...)
  signals.npz    every logged signal, with `<name>.t` sample times
  replay.html    a self-contained Meshcat recording (when enabled)
  *.png          plots (teleop runs)
"""

import json
import os
import signal
import sys
import tempfile
import time
import traceback
from dataclasses import dataclass, field
from datetime import datetime, timezone
from pathlib import Path
from typing import Callable, Optional

import numpy as np
from pydrake.common.yaml import yaml_dump_typed
from pydrake.geometry import Meshcat, MeshcatVisualizer, MeshcatVisualizerParams, Role, StartMeshcat
from pydrake.systems.analysis import ApplySimulatorConfig, Simulator
from pydrake.systems.framework import Diagram, DiagramBuilder
from pydrake.systems.primitives import ConstantVectorSource, LogVectorOutput, VectorLogSink

from .balance_monitor import SLICES as BAL, BalanceMonitor
from .disturbance import BasePush
from .paths import logs_dir
from .robot import load_robot_config
from .scenario import Scenario, load_scenario
from .station import AddIcubStation, Station, desired_state_for


# ---------------------------------------------------------------- files
def atomic_write_bytes(path: Path, data: bytes) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    try:
        with os.fdopen(fd, "wb") as f:
            f.write(data)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise


def atomic_write_json(path: Path, obj) -> None:
    atomic_write_bytes(path, (json.dumps(obj, indent=2, default=_json_default) + "\n").encode())


def atomic_write_npz(path: Path, arrays: dict[str, np.ndarray]) -> None:
    import io

    buf = io.BytesIO()
    np.savez_compressed(buf, **arrays)
    atomic_write_bytes(path, buf.getvalue())


def _json_default(o):
    if isinstance(o, (np.floating, np.integer)):
        return o.item()
    if isinstance(o, np.ndarray):
        return o.tolist()
    if isinstance(o, Path):
        return str(o)
    raise TypeError(f"not JSON serialisable: {type(o)}")


def default_run_dir(name: str) -> Path:
    stamp = datetime.now(timezone.utc).strftime("%Y%m%dT%H%M%S.%fZ")
    return logs_dir() / f"{name}-{stamp}"


# ---------------------------------------------------------------- diagrams
@dataclass
class BuiltDiagram:
    """A diagram ready to simulate plus what the run needs to log it."""

    diagram: Diagram
    station: Station
    loggers: dict[str, VectorLogSink]
    visualizer: Optional[MeshcatVisualizer] = None
    meshcat: Optional[Meshcat] = None
    # teleop diagrams add their own summary figures from the signals
    summarize: Optional[Callable[[dict, "Scenario"], dict]] = None
    extras: dict = field(default_factory=dict)
    on_close: list = field(default_factory=list)  # callables (stop receivers…)


def add_meshcat_visualizer(builder: DiagramBuilder, station: Station, scenario: Scenario,
                           meshcat: Optional[Meshcat]):
    if meshcat is None:
        return None
    # a three-quarter view of the robot (and of the skeleton beside it)
    meshcat.SetCameraPose(camera_in_world=[1.6, -1.3, 1.0], target_in_world=[0.0, 0.3, 0.4])
    params = MeshcatVisualizerParams(
        publish_period=scenario.visualization.publish_period, role=Role.kIllustration,
        delete_on_initialization_event=True)
    return MeshcatVisualizer.AddToBuilder(builder, station.scene_graph, meshcat, params)


def add_balance_monitor(builder: DiagramBuilder, station: Station, scenario: Scenario
                        ) -> BalanceMonitor:
    plant = station.plant
    monitor = builder.AddSystem(BalanceMonitor(plant, station.icub, scenario.balance))
    builder.Connect(plant.get_state_output_port(), monitor.GetInputPort("plant_state"))
    builder.Connect(plant.get_contact_results_output_port(),
                    monitor.GetInputPort("contact_results"))
    return monitor


def add_pushes(builder: DiagramBuilder, station: Station, scenario: Scenario) -> None:
    if not scenario.pushes:
        return
    base = station.plant.GetBodyByName(station.icub.base_body_name,
                                       station.icub.model_instance)
    push = builder.AddSystem(BasePush(base.index(), scenario.pushes))
    builder.Connect(push.get_output_port(), station.plant.get_applied_spatial_force_input_port())


def MakeStandDiagram(scenario: Scenario, meshcat: Optional[Meshcat] = None) -> BuiltDiagram:
    """The `stand` scenario: the PD actuators hold the start posture."""
    builder = DiagramBuilder()
    station = AddIcubStation(builder, scenario.plant_config,
                             load_robot_config(robot=scenario.robot),
                             base_height_offset_m=scenario.initial_base_height_offset_m)
    icub = station.icub
    hold = builder.AddSystem(ConstantVectorSource(
        desired_state_for(icub, station.posture.joint_vector())))
    hold.set_name("start_posture")
    builder.Connect(hold.get_output_port(),
                    station.plant.get_desired_state_input_port(icub.model_instance))
    monitor = add_balance_monitor(builder, station, scenario)
    add_pushes(builder, station, scenario)
    period = scenario.log.period_s
    loggers = {
        "balance": LogVectorOutput(monitor.GetOutputPort("balance"), builder, period),
        "contact_mask": LogVectorOutput(monitor.GetOutputPort("contact_mask"), builder, period),
        "support_polygon": LogVectorOutput(
            monitor.GetOutputPort("support_polygon_vertices"), builder, period),
        "plant_state": LogVectorOutput(station.plant.get_state_output_port(), builder, period),
    }
    for name, logger in loggers.items():
        logger.set_name(f"log_{name}")
    viz = add_meshcat_visualizer(builder, station, scenario, meshcat)
    diagram = builder.Build()
    diagram.set_name(f"icub_{scenario.name}")
    return BuiltDiagram(diagram, station, loggers, viz, meshcat)


# ---------------------------------------------------------------- summary
def balance_summary(signals: dict, scenario: Scenario) -> dict:
    """Figures every run reports, from the balance monitor's log."""
    b = signals.get("balance")
    if b is None or b.shape[1] == 0:
        return {"fell": None}
    b = b.T  # (N, STATE_SIZE)
    com = b[:, BAL["p_WCoM"]]
    return {
        "fell": bool(b[-1, BAL["fell"]][0] > 0.5),
        "fell_at_s": (float(signals["balance.t"][np.argmax(b[:, BAL["fell"]][:, 0] > 0.5)])
                      if np.any(b[:, BAL["fell"]] > 0.5) else None),
        "max_foot_tilt_deg": float(np.degrees(b[:, BAL["foot_tilt"]].max())),
        "max_foot_slip_m": float(b[:, BAL["foot_slip"]].max()),
        "com_drift_m": float(np.linalg.norm(com[:, :2] - com[0, :2], axis=1).max()),
        "base_height_drop_m": float(b[0, BAL["base_height"]][0] - b[:, BAL["base_height"]].min()),
        "final_base_height_m": float(b[-1, BAL["base_height"]][0]),
        "min_contacts": int(b[:, BAL["num_contacts"]].min()),
    }


def collect_signals(built: BuiltDiagram, context) -> dict[str, np.ndarray]:
    out = {}
    for name, logger in built.loggers.items():
        log = logger.FindLog(context)
        out[name] = log.data().copy()
        out[f"{name}.t"] = log.sample_times().copy()
    return out


# ---------------------------------------------------------------- running
class _Interrupted(Exception):
    pass


def run_scenario(scenario: Scenario, out_dir: Optional[Path] = None, *,
                 meshcat: Optional[Meshcat] = None, record_html: Optional[bool] = None,
                 progress: bool = True, build: Optional[Callable] = None) -> dict:
    """Build, simulate for scenario.duration_s and write the run folder.
    Returns the summary (also written to summary.json). A kinematic replay
    without meshcat (and without a custom `build`) runs the kinematic fast
    path instead (icub_teleop.kinematic.run_kinematic)."""
    if (build is None and scenario.kinematic and scenario.mode == "teleop"
            and not scenario.motion.is_live and meshcat is None):
        # no physics and nothing to watch live: the kinematic fast path (a
        # plain loop at the recording's rate; the diagram draws with --meshcat)
        from .kinematic import run_kinematic

        return run_kinematic(scenario, out_dir, record_html=record_html, progress=progress)
    out_dir = Path(out_dir) if out_dir else default_run_dir(scenario.name)
    out_dir.mkdir(parents=True, exist_ok=True)
    atomic_write_bytes(out_dir / "scenario.yaml", yaml_dump_typed(scenario).encode())
    record_html = scenario.log.replay_html if record_html is None else record_html
    if record_html and meshcat is None:
        meshcat = _offline_meshcat()
    if build is None:
        if scenario.mode == "stand":
            build = MakeStandDiagram
        else:
            from .teleop_diagram import MakeTeleopDiagram as build
    summary: dict = {"scenario": scenario.name, "completed": False, "reason": None,
                     "run_dir": str(out_dir)}
    built = None
    simulator = None
    wall0 = time.perf_counter()
    t_sim = 0.0
    previous_sigint = signal.getsignal(signal.SIGINT)
    try:
        built = build(scenario, meshcat)
        simulator = Simulator(built.diagram)
        ApplySimulatorConfig(scenario.simulator_config, simulator)
        if built.extras.get("monitor") is not None:  # e.g. robustness.controller_hold_monitor
            simulator.set_monitor(built.extras["monitor"])
        if built.visualizer is not None and record_html:
            built.visualizer.StartRecording(False)
        simulator.Initialize()
        wall0 = time.perf_counter()
        t_end = scenario.duration_s or built.extras.get("auto_duration_s", 0.0)
        if not t_end > 0:
            raise ValueError(f"scenario {scenario.name}: duration 0 needs a recording")
        chunk = 0.25
        last_print = 0.0
        while simulator.get_context().get_time() < t_end - 1e-9:
            simulator.AdvanceTo(min(t_end, simulator.get_context().get_time() + chunk))
            t_sim = simulator.get_context().get_time()
            now = time.perf_counter()
            if progress and now - last_print > 1.0:
                last_print = now
                _print_progress(t_sim, t_end, now - wall0, built, simulator)
        t_sim = simulator.get_context().get_time()
        summary["completed"] = True
    except KeyboardInterrupt:
        summary["reason"] = "interrupted (SIGINT)"
    except Exception as e:  # a system threw: keep what was logged
        summary["reason"] = f"{type(e).__name__}: {e}"
        summary["traceback"] = traceback.format_exc()
    finally:
        signal.signal(signal.SIGINT, signal.SIG_IGN)  # let the log be written
        try:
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
            if built is not None and simulator is not None:
                # the signals first: a summary that fails never costs the log
                try:
                    signals = collect_signals(built, simulator.get_context())
                    atomic_write_npz(out_dir / "signals.npz", signals)
                except Exception as e:
                    summary["signals_error"] = f"{type(e).__name__}: {e}"
                parts = [lambda: balance_summary(signals, scenario)]
                if built.summarize is not None:
                    parts.append(lambda: built.summarize(signals, scenario))
                for part in parts if signals else ():
                    try:
                        summary.update(part())
                    except Exception as e:  # never lose the log over a summary bug
                        summary["summary_error"] = f"{type(e).__name__}: {e}"
            atomic_write_json(out_dir / "summary.json", summary)
            if built is not None and built.visualizer is not None and record_html:
                try:
                    built.visualizer.StopRecording()
                    built.visualizer.PublishRecording()
                    atomic_write_bytes(out_dir / "replay.html",
                                       built.meshcat.StaticHtml().encode())
                except Exception as e:
                    summary["replay_error"] = f"{type(e).__name__}: {e}"
                    atomic_write_json(out_dir / "summary.json", summary)
            if built is not None and scenario.log.plots and "plots" in built.extras:
                try:
                    built.extras["plots"](out_dir, signals, summary)
                except Exception as e:
                    summary["plot_error"] = f"{type(e).__name__}: {e}"
                    atomic_write_json(out_dir / "summary.json", summary)
        finally:
            for close in (built.on_close if built is not None else []):
                try:
                    close()
                except Exception:
                    pass
            signal.signal(signal.SIGINT, previous_sigint)
    return summary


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


def _print_progress(t_sim, t_end, wall, built, simulator):
    rtf = t_sim / wall if wall > 0 else float("nan")
    msg = f"\r  t = {t_sim:6.2f} / {t_end:.2f} s   realtime x{rtf:5.2f}"
    extra = built.extras.get("progress")
    if extra is not None:
        try:
            msg += "   " + extra(simulator.get_context())
        except Exception:
            pass
    print(msg, end="", file=sys.stderr, flush=True)


def _offline_meshcat() -> Optional[Meshcat]:
    """A Meshcat server for recording only (no browser needed)."""
    try:
        from pydrake.geometry import MeshcatParams

        return Meshcat(MeshcatParams(host="localhost", port=None))
    except Exception:
        return None


# ---------------------------------------------------------------- CLI
def cli_run(args) -> int:
    from .cli import UserError

    scenario = load_scenario(args.scenario)
    if args.duration is not None:
        if not args.duration > 0:
            raise UserError("--duration must be > 0")
        scenario.duration_s = args.duration
    overrides = apply_cli_overrides(scenario, args)
    meshcat = None
    if args.meshcat:
        meshcat = StartMeshcat()
        print(f"Meshcat: {meshcat.web_url()}", flush=True)
    out_dir = Path(args.out) if args.out else None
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
    for f in ("summary.json", "signals.npz", "replay.html"):
        if (run_dir / f).exists():
            print(f"  {f}: {run_dir / f}")
    plots = sorted(p.name for p in run_dir.glob("*.png"))
    if plots:
        print(f"  plots: {', '.join(plots)}")
    if meshcat is not None and sys.stdin.isatty():
        input(f"Meshcat stays open at {meshcat.web_url()}; press Enter to quit. ")
    if not summary["completed"]:
        print(f"icub-teleop: run did not complete: {summary['reason']}", file=sys.stderr)
        return 1
    return 0


def apply_cli_overrides(scenario: Scenario, args) -> dict:
    """Scenario changes from CLI flags beyond --duration (teleop flags are
    handled by the teleop scenario sections when present)."""
    hook = getattr(scenario, "apply_cli", None)
    if hook is not None:
        hook(args)
    return {}
