"""Scenarios: one typed YAML file per experiment in diagrams/.

A `Scenario` embeds Drake's own configuration structs (MultibodyPlantConfig,
SimulatorConfig, VisualizationConfig) next to the project's sections, and is
loaded with `yaml_load_typed`, so a typo in a key is an error, not a silent
default. `load_scenario(name_or_path)` resolves a name in diagrams/ or a
path; `dump_scenario` writes the resolved scenario into a run folder.
"""

import dataclasses
from dataclasses import dataclass, field
from pathlib import Path
from typing import Optional

import numpy as np
from pydrake.common.yaml import yaml_dump_typed, yaml_load_typed
from pydrake.multibody.plant import MultibodyPlantConfig
from pydrake.systems.analysis import SimulatorConfig
from pydrake.visualization import VisualizationConfig

from ..balance.corrector import ZmpCorrectorConfig
from ..balance.monitor import BalanceConfig
from ..balance.support_phase import SupportPhaseConfig
from ..control.controller import (
    DifferentialIkConfig,
    load_controller_config,
    validate_config,
)
from ..errors import ScenarioError
from ..motion.edit import crop_motion
from ..motion.load import load_motion
from ..motion.model import HumanMotion
from ..motion.source import MvnSourceConfig
from ..motion.variants import apply_variant
from ..paths import diagrams_dir
from ..retargeting.retargeter import RetargetingConfig
from .disturbance import Push
from .meshcat_viz import TeleopVisualizerConfig
from .robustness import SafetyConfig


def _default_plant_config() -> MultibodyPlantConfig:
    """DESIGN's plant: 1 ms SAP, point contact at the sole corners.

    Unsampled output ports: the contact results the monitor reads are those
    of the step about to be taken from the current state, and the SAP solve
    they cache is reused by that step instead of being held in extra state."""
    return MultibodyPlantConfig(
        time_step=0.001, discrete_contact_approximation="sap",
        contact_model="point", penetration_allowance=0.001,
        use_sampled_output_ports=False)


def _default_simulator_config() -> SimulatorConfig:
    return SimulatorConfig(target_realtime_rate=0.0, publish_every_time_step=False)


def _default_visualization() -> VisualizationConfig:
    return VisualizationConfig(publish_period=1.0 / 32, publish_contacts=False,
                               publish_inertia=False, publish_proximity=False)


@dataclass
class LogConfig:
    """What the run writes.

    period_s: the signal loggers' sample period [s].
    chunk_s: the run log (log.mcap) is written in chunks of this much
      simulated time [s], each flushed to disk when complete (0 < chunk_s
      <= 1): after a crash the log holds everything but the last chunk.
    replay_html: write replay.html, made from the log after the run: the
      robot at the visualization's publish rate over the run's last
      replay_max_s [s] (all of a shorter run; `icub-teleop replay-html` makes
      any other window).
    plots: write the plots (teleoperation runs).
    stage_stamps: log the wall-clock time at which each stage handled the
      operator's sample (app/stage_stamps.py, signal `stage_stamps`):
      "live" (live runs only), "always" or "never".
    float32_signals: the signals whose channels store float32 (7
      significant digits: 0.1 µm at 1 m, 0.1 µrad at 1 rad, 0.03 mN at
      300 N), the others float64. By default the plant's state, the
      command, the balance monitor's figures and the measured support
      polygon: physical quantities whose further float64 digits are the
      simulation's own noise, which no compressor shrinks (the log's size
      by value type: docs/robustness.md). Clocks (stage_stamps: seconds
      since 1970) and counters stay float64. [] logs every signal bit for
      bit.
    """

    period_s: float = 0.004
    chunk_s: float = 0.25
    replay_html: bool = True
    replay_max_s: float = 120.0
    plots: bool = True
    stage_stamps: str = "live"
    float32_signals: list[str] = field(default_factory=lambda: [
        "plant_state", "q_cmd", "balance", "support_polygon"])


@dataclass
class MotionInput:
    """Where the operator's motion comes from.

    source: a path (.mvnx, .bvh, a YARP-dump folder), `synthetic:NAME` (the
      built-in synthetic operator) or `udp://HOST:PORT` (live MVN stream).
    height_m, rate_hz: the synthetic operator's body height and sample rate.
    fault: fault injection into the replayed samples (icub_teleop.motion.faults
      spec, e.g. "nan=0.01,jump=0.005"); "" = none.
    hold_start_s: the motion starts after this lead-in [s] (the robot holds
      the start posture while the simulation settles).
    start_s, end_s: a window of the recording [s on its own time base]; the
      window's first sample is the operator's start (eq. 2, 8) and its
      calibration is dropped (it belongs to the whole take).
    variant: a hostile variant of the motion (icub_teleop.motion.variants,
      e.g. "no_com_shift": the operator's CoM never moves); "" = none.
    """

    source: str = "synthetic:squat"
    height_m: float = 1.75
    rate_hz: float = 240.0
    fault: str = ""
    hold_start_s: float = 0.5
    start_s: float = 0.0  # replay only the recording from this time [s] ...
    end_s: float = 0.0  # ... to this one (0: to its end); the start frame is then the operator's start
    variant: str = ""

    @property
    def is_live(self) -> bool:
        return self.source.startswith("udp://")

    def live_address(self) -> tuple[str, int]:
        """(host, port) of a live source `udp://HOST:PORT`."""
        host, _, port = self.source[len("udp://"):].rpartition(":")
        if not self.is_live or not host or not port.isdigit():
            raise ScenarioError(f"live input must be udp://HOST:PORT, got {self.source!r}")
        return host, int(port)


@dataclass
class Scenario:
    """One experiment. `mode` is "stand" (PD holds the start posture) or
    "teleop" (the whole retargeting diagram). `kinematic` (teleop only): no
    physics, the controller integrates its own model (fast retargeting)."""

    name: str = "stand"
    description: str = ""
    mode: str = "stand"
    robot: str = "iCubNancy01"
    duration_s: float = 5.0  # [s]; 0 (teleop replay): the whole motion + lead-in + 0.5 s
    # duration_s 0: past that end the run goes on while the robot has a foot
    # off the ground (the support phases not DOUBLE), at most this long [s]:
    # a foot the operator put down shortly before the recording ends lands
    landing_wait_s: float = 3.0
    initial_base_height_offset_m: float = 0.0  # > 0 drops the robot from that high
    plant_config: MultibodyPlantConfig = field(default_factory=_default_plant_config)
    simulator_config: SimulatorConfig = field(default_factory=_default_simulator_config)
    visualization: VisualizationConfig = field(default_factory=_default_visualization)
    balance: BalanceConfig = field(default_factory=BalanceConfig)
    log: LogConfig = field(default_factory=LogConfig)
    pushes: list[Push] = field(default_factory=list)
    kinematic: bool = False
    requires_input: bool = False  # the scenario needs --input (e.g. replay)
    motion: MotionInput = field(default_factory=MotionInput)
    mvn_source: MvnSourceConfig = field(default_factory=MvnSourceConfig)
    retargeting: RetargetingConfig = field(default_factory=RetargetingConfig)
    zmp: ZmpCorrectorConfig = field(default_factory=ZmpCorrectorConfig)
    # contact transitions to and from single support
    support_phase: SupportPhaseConfig = field(default_factory=SupportPhaseConfig)
    # default: models/controller.yaml (one source of truth for the stack)
    controller: DifferentialIkConfig = field(default_factory=load_controller_config)
    visualizer: TeleopVisualizerConfig = field(default_factory=TeleopVisualizerConfig)
    # velocity-step limit of the summary, stop on a controller that cannot solve
    safety: SafetyConfig = field(default_factory=SafetyConfig)

    def apply_cli(self, args) -> None:
        """--input, --no-zmp-correction, --kinematic, --fault."""
        if getattr(args, "input", None):
            self.motion.source = args.input
            self.requires_input = False
            if self.motion.is_live:
                self.mvn_source.mode = "live"
            elif self.mvn_source.mode == "live":
                self.mvn_source.mode = "replay"
        if getattr(args, "no_zmp_correction", False):
            self.zmp.enabled = False
        if getattr(args, "kinematic", False):
            self.kinematic = True
        if getattr(args, "fault", None):
            self.motion.fault = args.fault
        if getattr(args, "start", None) is not None:
            self.motion.start_s = args.start
        if getattr(args, "end", None) is not None:
            self.motion.end_s = args.end
        if self.mode == "teleop" and self.requires_input:
            raise ScenarioError(f"scenario {self.name} needs --input PATH (an .mvnx, "
                                ".bvh or YARP-dump folder, or udp://HOST:PORT)")
        self.validate()

    def validate(self) -> None:
        if self.mode not in ("stand", "teleop"):
            raise ScenarioError(f"scenario {self.name}: mode must be stand or teleop, "
                                f"got {self.mode!r}")
        if not (self.duration_s > 0 or (self.duration_s == 0 and self.mode == "teleop"
                                        and not self.motion.is_live)):
            raise ScenarioError(f"scenario {self.name}: duration_s must be > 0 (or 0 for "
                                "'the whole recording' in a replayed teleop scenario)")
        if not self.landing_wait_s >= 0:
            raise ScenarioError(f"scenario {self.name}: landing_wait_s must be >= 0, "
                                f"got {self.landing_wait_s}")
        if not self.plant_config.time_step > 0:
            raise ScenarioError(f"scenario {self.name}: plant_config.time_step must be > 0 "
                                "(the plant is discrete)")
        if self.balance.period_s <= 0 or self.log.period_s <= 0:
            raise ScenarioError(f"scenario {self.name}: periods must be > 0")
        if self.log.stage_stamps not in ("live", "always", "never"):
            raise ScenarioError(f"scenario {self.name}: log.stage_stamps must be live, always "
                                f"or never, got {self.log.stage_stamps!r}")
        if not 0 < self.log.chunk_s <= 1.0 or not self.log.replay_max_s > 0:
            raise ScenarioError(f"scenario {self.name}: need 0 < log.chunk_s <= 1 s and "
                                f"log.replay_max_s > 0, got {self.log.chunk_s}, "
                                f"{self.log.replay_max_s}")
        m = self.motion
        if m.start_s < 0 or m.end_s < 0 or (m.end_s and m.end_s <= m.start_s):
            raise ScenarioError(f"scenario {self.name}: need 0 <= motion.start_s < motion.end_s "
                                f"(or end_s 0), got {m.start_s}, {m.end_s}")
        if self.motion.is_live and self.motion.fault:
            raise ScenarioError(f"scenario {self.name}: motion.fault (--fault) injects faults "
                                "into a replayed recording; for a live stream inject them at "
                                "the sender: icub-teleop stream --fault")
        if self.kinematic and self.mode != "teleop":
            raise ScenarioError(f"scenario {self.name}: kinematic mode needs mode: teleop")
        try:
            self.mvn_source.validate()
            self.retargeting.validate()
            self.zmp.validate()
            self.safety.validate()
            self.balance.validate()
            self.support_phase.validate()
            validate_config(self.controller, f"scenario {self.name}: controller")
        except ValueError as e:
            raise ScenarioError(str(e)) from None


def scenario_names() -> list[str]:
    return sorted(p.stem for p in diagrams_dir().glob("*.yaml"))


def resolve_scenario_path(name_or_path: str) -> Path:
    p = Path(name_or_path)
    if p.suffix in (".yaml", ".yml") or p.is_file():
        if not p.is_file():
            raise ScenarioError(f"scenario file {p} does not exist")
        return p
    candidate = diagrams_dir() / f"{name_or_path}.yaml"
    if candidate.is_file():
        return candidate
    raise ScenarioError(f"unknown scenario {name_or_path!r}; known: "
                        f"{', '.join(scenario_names())} (or give a YAML path)")


def load_scenario(name_or_path: str) -> Scenario:
    path = resolve_scenario_path(name_or_path)
    try:
        scenario = yaml_load_typed(schema=Scenario, filename=str(path))
    except Exception as e:  # yaml_load_typed raises several kinds
        raise ScenarioError(f"{path}: {type(e).__name__}: {e}") from None
    scenario.validate()
    return scenario


def dump_scenario(scenario: Scenario, path: Path) -> None:
    path.write_text(yaml_dump_typed(scenario))


def replace(scenario: Scenario, **changes) -> Scenario:
    s = dataclasses.replace(scenario, **changes)
    s.validate()
    return s


def load_scenario_motion(scenario: Scenario) -> Optional[HumanMotion]:
    """The recording `scenario.motion` replays, windowed and varied as it
    says (None for a live source). The lead-in and the fault injection are
    the diagram's (MakeTeleopDiagram: after the lead-in, as samples are read)."""
    m = scenario.motion
    if m.is_live:
        return None
    motion = load_motion(m.source, height=m.height_m, rate_hz=m.rate_hz)
    if m.start_s > 0 or m.end_s > 0:
        motion = crop_motion(motion, m.start_s, m.end_s or np.inf)
    if m.variant:
        motion = apply_variant(motion, m.variant)
    return motion
