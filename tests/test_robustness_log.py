"""The log always survives: Ctrl-C to the `icub-teleop run`
process, an exception in a system, and a controller that cannot solve each
end the run with summary.json (`completed: false` and the reason) and a
readable signals.npz of everything logged so far."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import time
from pathlib import Path

import numpy as np
import pytest
from pydrake.systems.framework import DiagramBuilder, LeafSystem
from pydrake.systems.primitives import ConstantVectorSource, LogVectorOutput
from robustness_helpers import REPO, WAIT_S, cli, env

from icub_teleop.app.diagrams import BuiltDiagram, add_balance_monitor
from icub_teleop.app.robustness import SafetyConfig, controller_hold_monitor
from icub_teleop.app.run import run_scenario
from icub_teleop.app.scenario import load_scenario
from icub_teleop.control.controller import (
    DifferentialIkController,
    load_controller_config,
)
from icub_teleop.robot.icub import load_robot_config
from icub_teleop.robot.station import AddIcubStation, desired_state_for

pytestmark = pytest.mark.slow


def assert_readable_log(run_dir: Path, summary: dict) -> dict:
    """summary.json and signals.npz parse; every signal has its samples up
    to the time the run stopped; no temp file is left behind."""
    on_disk = json.loads((run_dir / "summary.json").read_text())
    assert on_disk["completed"] is False and on_disk["reason"] == summary["reason"]
    signals = dict(np.load(run_dir / "signals.npz"))
    names = [k for k in signals if not k.endswith(".t")]
    assert names and all(f"{k}.t" in signals for k in names)
    t_stop = on_disk["simulated_s"]
    for k in names:
        t = signals[f"{k}.t"]
        assert signals[k].shape[1] == t.size > 0
        # logged up to the stop: within 10 ms, or one sample period of a
        # slower signal (human_segments, at the skeleton's 1/32 s)
        period = float(np.median(np.diff(t))) if t.size > 1 else 0.0
        assert t[-1] <= t_stop + 1e-9 and t[-1] >= t_stop - max(0.01, period + 1e-9), k
    assert not [f for f in os.listdir(run_dir) if f.endswith(".tmp")]
    return signals


def test_ctrl_c_to_the_cli_leaves_summary_and_signals(tmp_path):
    out = tmp_path / "run"
    proc = subprocess.Popen(cli("run", "squat", "--duration", "30", "--out", str(out)),
                            cwd=REPO, env=env(), stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE)
    try:
        os.set_blocking(proc.stderr.fileno(), False)
        err = b""
        deadline = time.monotonic() + 120.0
        while b"t = " not in err:  # the progress line: the simulation runs
            assert proc.poll() is None and time.monotonic() < deadline, err.decode()
            time.sleep(0.1)
            err += proc.stderr.read() or b""
        time.sleep(0.5)
        proc.send_signal(signal.SIGINT)
        stdout, rest = proc.communicate(timeout=WAIT_S)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.communicate()
    err = (err + rest).decode()
    assert proc.returncode == 130, err  # 128 + SIGINT
    assert "Traceback" not in err and "run did not complete: interrupted (SIGINT)" in err
    summary = json.loads((out / "summary.json").read_text())
    assert summary["reason"] == "interrupted (SIGINT)"
    assert 0.0 < summary["simulated_s"] < 30.0
    signals = assert_readable_log(out, summary)
    assert "q_cmd" in signals and "balance" in signals and summary["fell"] is False
    assert (out / "scenario.yaml").is_file()


class Breaks(LeafSystem):
    """A system whose periodic update raises at t >= at_s [s] (e.g. a
    reader that hits a bug)."""

    def __init__(self, at_s: float):
        super().__init__()
        self.DeclareVectorOutputPort("y", 1, lambda c, o: o.SetFromVector([c.get_time()]))
        self.DeclarePeriodicPublishEvent(0.01, 0.0, self._check)
        self.at_s = at_s

    def _check(self, context):
        if context.get_time() >= self.at_s:
            raise RuntimeError(f"sensor driver crashed at {context.get_time():.2f} s")


def standing_diagram(scenario, extra=None, controller_ref=None, safety=None, handles=None):
    """The real iCub station standing, plus `extra` (a system to add) or the
    DifferentialIkController with q_desired from `controller_ref` (32,)
    (put in handles["controller"] when handles is a dict)."""
    b = DiagramBuilder()
    station = AddIcubStation(b, scenario.plant_config, load_robot_config(robot=scenario.robot))
    plant, icub = station.plant, station.icub
    monitor = add_balance_monitor(b, station, scenario)
    loggers = {"balance": LogVectorOutput(monitor.GetOutputPort("balance"), b, 0.004),
               "plant_state": LogVectorOutput(plant.get_state_output_port(), b, 0.004)}
    hold_monitor = None
    if controller_ref is None:
        hold = b.AddSystem(ConstantVectorSource(
            desired_state_for(icub, station.posture.joint_vector())))
        b.Connect(hold.get_output_port(), plant.get_desired_state_input_port(icub.model_instance))
    else:
        ctrl = b.AddSystem(DifferentialIkController(plant, icub, load_controller_config()))
        ref = b.AddSystem(ConstantVectorSource(np.asarray(controller_ref, dtype=float)))
        b.Connect(ref.get_output_port(), ctrl.GetInputPort("q_desired"))
        b.Connect(plant.get_state_output_port(), ctrl.GetInputPort("plant_state"))
        b.Connect(ctrl.GetOutputPort("desired_state"),
                  plant.get_desired_state_input_port(icub.model_instance))
        loggers["controller_status"] = LogVectorOutput(ctrl.GetOutputPort("status"), b, 0.004)
        hold_monitor = controller_hold_monitor(ctrl, safety)
        if handles is not None:
            handles["controller"] = ctrl
    if extra is not None:
        b.AddSystem(extra)
    return BuiltDiagram(b.Build(), station, loggers, monitor,
                        simulator_monitor=hold_monitor)


def _stand(duration_s: float):
    sc = load_scenario("stand")
    sc.duration_s = duration_s
    sc.log.replay_html = False
    sc.log.plots = False
    return sc


def test_an_exception_in_a_system_leaves_summary_and_signals(tmp_path):
    sc = _stand(2.0)
    summary = run_scenario(sc, tmp_path / "run", progress=False,
                           build=lambda s, m: standing_diagram(s, extra=Breaks(0.3)))
    assert summary["completed"] is False
    assert "sensor driver crashed at 0.30 s" in summary["reason"]
    assert "RuntimeError" in summary["traceback"]
    assert summary["simulated_s"] == pytest.approx(0.3, abs=0.01)
    assert_readable_log(tmp_path / "run", summary)
    assert summary["fell"] is False


def test_a_controller_that_cannot_solve_holds_then_stops_the_run_with_the_log(tmp_path):
    """q_desired from a broken upstream system (NaN): every tick is held
    (the last safe command, counted); after safety.abort_after_held_s the
    run stops, completed: false with the reason, the log intact. With a
    finite reference the same diagram runs to the end."""
    sc = _stand(1.0)
    safety = SafetyConfig(abort_after_held_s=0.2)
    built = {}

    def build(s, m, ref):
        return standing_diagram(s, controller_ref=ref, safety=safety, handles=built)

    summary = run_scenario(sc, tmp_path / "nan", progress=False,
                           build=lambda s, m: build(s, m, np.full(32, np.nan)))
    assert summary["completed"] is False
    assert "held its last safe command" in summary["reason"]
    assert summary["simulated_s"] == pytest.approx(0.2, abs=0.01)
    signals = assert_readable_log(tmp_path / "nan", summary)
    ctrl = built["controller"]
    held = signals["controller_status"][ctrl.status_names().index("fallback_count")]
    assert held[-1] >= 50 and np.all(np.diff(held) >= 0)
    # nothing unsafe was sent: the robot stood still in its start posture
    assert summary["fell"] is False and summary["com_drift_m"] < 0.005

    finite = run_scenario(sc, tmp_path / "finite", progress=False,
                          build=lambda s, m: build(s, m, _start_joints(s)))
    assert finite["completed"], finite["reason"]


def _start_joints(scenario) -> np.ndarray:
    from icub_teleop.robot.start_posture import load_start_posture

    return load_start_posture(scenario.robot).joint_vector()


def test_fault_injection_into_a_live_run_is_refused_with_one_line(tmp_path):
    proc = subprocess.run(cli("run", "live", "--fault", "nan=0.1", "--duration", "1",
                              "--out", str(tmp_path / "run")),
                          cwd=REPO, env=env(), capture_output=True, text=True, timeout=120)
    assert proc.returncode == 2 and "Traceback" not in proc.stderr
    assert "icub-teleop stream --fault" in proc.stderr
    assert not (tmp_path / "run").exists()
