"""The diagrams a scenario runs, built from its configs, with typed handles.

`MakeDiagram(scenario, meshcat)` builds `MakeStandDiagram` (the PD actuators
hold the start posture) or `MakeTeleopDiagram` (the whole teleoperation
loop) and returns a `BuiltDiagram`: the diagram, its station, its loggers by
signal name and, for teleoperation, the systems (`TeleopSystems`) that the
run's summary, progress line and safety monitor read.

The teleoperation diagram:

```
 MvnSource ─human_frame─▶ RetargetingMapper ─p_WCoM_desired, contact_mode─▶ SupportPhaseManager ─p_WCoM_desired─▶ ZmpCorrector ─p/v_WCoM_command──▶ DifferentialIkController ─desired_state─▶ plant (iCub + ground, SAP 1 ms, PD actuators)
                                  │ q_desired, base_ref ────────────────────────────▶│── support_stack, feet_offset, q_desired, base_ref ─────▶ │                                       │
 BalanceMonitor ◀─ contact results, state, support_mode ── com_state, feet_polygon ─▶ ZmpCorrector (margin_mode)   ◀──────────── plant_state ─────────────┘
```

The SupportPhaseManager (balance/support_phase.py) turns the mapper's contact mode
into safe transitions to and from single support: it moves the CoM over
the stance foot before the BalanceMonitor's `feet_polygon` (the planned
stance feet, its `support_mode` output) shrinks to that sole, switches the
controller's stack and lifts the swing foot; it moderates the controller's
posture and base references outside double support (bounded speed and
acceleration, the base no higher than at the start); in double support it
passes the mapper's CoM and references through unchanged.

With `scenario.kinematic` there is no physics: the controller integrates its
own configuration (open loop) and a KinematicRobot system turns it into the
"plant state" that everything else reads; the scene is drawn from it with
MultibodyPositionToGeometryPose (robot.station.AddKinematicStation). The
kinematic fast path (app/kinematic.py) computes the same signals without a
Simulator.
"""

import sys
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Callable, Optional

import pydot
from pydrake.geometry import Meshcat, MeshcatVisualizer, MeshcatVisualizerParams, Role
from pydrake.systems.framework import Diagram, DiagramBuilder, EventStatus
from pydrake.systems.primitives import (
    ConstantVectorSource,
    LogVectorOutput,
    VectorLogSink,
)

from ..balance.corrector import ZmpCorrector
from ..balance.monitor import BalanceMonitor
from ..balance.support_phase import SupportPhaseManager
from ..control.controller import DifferentialIkController
from ..motion.edit import shift_motion
from ..motion.faults import apply_replay_faults
from ..motion.model import HumanMotion
from ..motion.source import MvnSource
from ..paths import diagrams_dir, installed
from ..retargeting.mapper import RetargetingMapper
from ..retargeting.targets import RobotTargets, start_frame
from ..robot.icub import load_robot_config
from ..robot.kinematic_robot import KinematicRobot
from ..robot.station import (
    AddIcubStation,
    AddKinematicStation,
    Station,
    desired_state_for,
)
from .disturbance import BasePush
from .human_segments import HumanSegments
from .meshcat_viz import SkeletonView, TeleopVisualizer, set_default_camera
from .robustness import controller_hold_monitor
from .scenario import Scenario, load_scenario, load_scenario_motion
from .stage_stamps import StageStamps

__all__ = ["BuiltDiagram", "MakeDiagram", "MakeStandDiagram", "MakeTeleopDiagram",
           "TeleopSystems"]


@dataclass
class TeleopSystems:
    """The teleoperation diagram's systems, for whoever reads their state."""

    source: MvnSource
    mapper: RetargetingMapper
    zmp: ZmpCorrector
    controller: DifferentialIkController
    monitor: BalanceMonitor
    support_phase: SupportPhaseManager
    motion: Optional[HumanMotion]  # the replayed recording (lead-in included); None live


@dataclass
class BuiltDiagram:
    """A diagram ready to simulate and what the run needs around it.

    loggers: the logged signals by name (the keys of signals.npz).
    monitor: the balance monitor (every scenario has one).
    skeleton: how the operator's skeleton is drawn (teleop; the run log's
      `skeleton` metadata, for replay.html), or None.
    teleop: the teleoperation systems (None for `stand`).
    duration_s: the scenario's length when its duration_s is 0: the
      replayed recording with its lead-in, plus 0.5 s (None: no recording).
    simulator_monitor: a Simulator monitor stopping a run that cannot go on
      (robustness.controller_hold_monitor), or None.
    closers: called once when the run ends (a live source's receiver).
    """

    diagram: Diagram
    station: Station
    loggers: dict[str, VectorLogSink]
    monitor: BalanceMonitor
    visualizer: Optional[MeshcatVisualizer] = None
    meshcat: Optional[Meshcat] = None
    teleop: Optional[TeleopSystems] = None
    duration_s: Optional[float] = None
    simulator_monitor: Optional[Callable[..., EventStatus]] = None
    closers: list[Callable[[], None]] = field(default_factory=list)
    skeleton: Optional[SkeletonView] = None

    def close(self) -> None:
        """Run every closer once, whatever each one raises."""
        closers, self.closers = self.closers, []
        for close in closers:
            try:
                close()
            except Exception:
                pass


def add_meshcat_visualizer(builder: DiagramBuilder, station: Station, scenario: Scenario,
                           meshcat: Optional[Meshcat]):
    if meshcat is None:
        return None
    set_default_camera(meshcat)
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
    return BuiltDiagram(diagram, station, loggers, monitor, viz, meshcat)


def MakeTeleopDiagram(scenario: Scenario, meshcat: Optional[Meshcat] = None, *,
                      motion: Optional[HumanMotion] = None) -> BuiltDiagram:
    """The teleoperation diagram of `scenario` (see the module docstring).

    motion: the recording `load_scenario_motion(scenario)` returns, when the
    caller has loaded it already (None: loaded here)."""
    robot_cfg = load_robot_config(robot=scenario.robot)
    builder = DiagramBuilder()
    if scenario.kinematic:
        station = AddKinematicStation(builder, robot_cfg)
    else:
        station = AddIcubStation(builder, scenario.plant_config, robot_cfg,
                                 base_height_offset_m=scenario.initial_base_height_offset_m)
    plant, icub = station.plant, station.icub

    # ---- source
    if motion is None:
        motion = load_scenario_motion(scenario)
    src_cfg = scenario.mvn_source
    if scenario.motion.is_live:
        host, port = scenario.motion.live_address()
        # the scenario's settings (drain, latch lead, ...) at the input's address
        src_cfg = replace(src_cfg, mode="live", host=host, port=port)
        source = builder.AddSystem(MvnSource(src_cfg))
        print(f"live: listening for the MVN network stream on udp://{host}:"
              f"{source.receiver.port}", file=sys.stderr, flush=True)
    else:
        motion = shift_motion(motion, scenario.motion.hold_start_s)
        replay = motion
        if scenario.motion.fault:  # applied as samples are read (motion.faults.FaultyMotion)
            replay = apply_replay_faults(motion, scenario.motion.fault,
                                         t_start=max(scenario.motion.hold_start_s, 0.0))
        source = builder.AddSystem(MvnSource(src_cfg, replay))
    source.set_name("mvn_source")

    # ---- mapper, ZMP corrector, controller
    targets = RobotTargets.from_plant(plant, icub, station.posture)
    mapper = builder.AddSystem(RetargetingMapper.for_motion(targets, motion, scenario.retargeting))
    mapper.set_name("retargeting_mapper")
    zmp = builder.AddSystem(ZmpCorrector(scenario.zmp, default_polygon=targets.support))
    zmp.set_name("zmp_corrector")
    controller = builder.AddSystem(DifferentialIkController(plant, icub, scenario.controller))
    controller.set_name("diff_ik_controller")
    phases = builder.AddSystem(SupportPhaseManager(
        plant, icub, targets.q_start, scenario.support_phase, scenario.zmp,
        single_support_available=scenario.controller.has_single_support()))

    if scenario.kinematic:
        robot = builder.AddSystem(KinematicRobot(plant, icub))
        builder.Connect(controller.GetOutputPort("configuration"), robot.GetInputPort("configuration"))
        builder.Connect(controller.GetOutputPort("desired_state"), robot.GetInputPort("desired_state"))
        state_port = robot.GetOutputPort("state")
        builder.Connect(robot.GetOutputPort("position"), station.to_geometry_pose.get_input_port())
        monitor = builder.AddSystem(BalanceMonitor(plant, icub, scenario.balance))
        builder.Connect(state_port, monitor.GetInputPort("plant_state"))
    else:
        state_port = plant.get_state_output_port()
        builder.Connect(controller.GetOutputPort("desired_state"),
                        plant.get_desired_state_input_port(icub.model_instance))
        monitor = add_balance_monitor(builder, station, scenario)
        # the angular momentum's ZMP shift: of the robot's dynamics (the
        # kinematic robot has none; its corrector goes without)
        builder.Connect(monitor.GetOutputPort("zmp_angular_offset"),
                        zmp.GetInputPort("zmp_offset"))
        builder.Connect(controller.GetOutputPort("configuration"),
                        monitor.GetInputPort("reference_configuration"))
        add_pushes(builder, station, scenario)
        builder.Connect(plant.get_contact_results_output_port(),
                        phases.GetInputPort("contact_results"))

    # every delivered sample, so that each one is checked
    builder.Connect(source.GetOutputPort("human_frames"), mapper.GetInputPort("human_frames"))
    # support phases: mapper -> manager -> corrector, monitor (polygon feet), controller
    for name in ("contact_mode", "p_WCoM_desired", "q_desired", "q_desired_rate", "base_ref"):
        builder.Connect(mapper.GetOutputPort(name), phases.GetInputPort(name))
    builder.Connect(state_port, phases.GetInputPort("plant_state"))
    builder.Connect(monitor.GetOutputPort("com_state"), phases.GetInputPort("com_state"))
    builder.Connect(monitor.GetOutputPort("contact_mask"), phases.GetInputPort("contact_mask"))
    for name in ("p_WCoM_corrected", "v_WCoM_corrected"):
        builder.Connect(zmp.GetOutputPort(name), phases.GetInputPort(name))
    builder.Connect(controller.GetOutputPort("configuration"),
                    phases.GetInputPort("controller_configuration"))
    builder.Connect(phases.GetOutputPort("support_mode"), monitor.GetInputPort("contact_mode"))
    builder.Connect(phases.GetOutputPort("p_WCoM_desired"), zmp.GetInputPort("p_WCoM_desired"))
    builder.Connect(phases.GetOutputPort("margin_mode"), zmp.GetInputPort("margin_mode"))
    for name in ("support_stack", "feet_offset", "feet_offset_rate"):
        builder.Connect(phases.GetOutputPort(name), controller.GetInputPort(name))
    builder.Connect(monitor.GetOutputPort("com_state"), zmp.GetInputPort("com_state_measured"))
    builder.Connect(monitor.GetOutputPort("feet_polygon"), zmp.GetInputPort("support_polygon"))
    # the posture and base references: the mapper's, moderated by the support
    # phases outside double support (passed through in it)
    for name in ("q_desired", "q_desired_rate", "base_ref"):
        builder.Connect(phases.GetOutputPort(name), controller.GetInputPort(name))
    builder.Connect(zmp.GetOutputPort("p_WCoM_command"), controller.GetInputPort("p_WCoM_ref"))
    builder.Connect(zmp.GetOutputPort("v_WCoM_command"), controller.GetInputPort("v_WCoM_ref"))
    builder.Connect(state_port, controller.GetInputPort("plant_state"))

    # ---- loggers
    period = scenario.log.period_s
    logged = {
        "human_q": mapper.GetOutputPort("human_q"),
        "q_desired": mapper.GetOutputPort("q_desired"),
        "base_ref": mapper.GetOutputPort("base_ref"),
        "contact_mode": mapper.GetOutputPort("contact_mode"),
        "mapper_status": mapper.GetOutputPort("status"),
        "mapper_rejections": mapper.GetOutputPort("rejections"),
        "mapper_input": mapper.GetOutputPort("input_status"),
        "clamp_counts": mapper.GetOutputPort("clamp_counts"),
        "com_desired": mapper.GetOutputPort("p_WCoM_desired"),
        "com_planned": phases.GetOutputPort("p_WCoM_desired"),
        "support_phase": phases.GetOutputPort("support_phase"),
        "zmp_polygon": phases.GetOutputPort("zmp_polygon_vertices"),
        "com_corrected": zmp.GetOutputPort("p_WCoM_corrected"),
        "com_velocity_corrected": zmp.GetOutputPort("v_WCoM_corrected"),
        "zmp_corrector": zmp.GetOutputPort("p_WZmp"),
        "zmp_status": zmp.GetOutputPort("status"),
        "q_cmd": controller.GetOutputPort("desired_state"),
        "controller_status": controller.GetOutputPort("status"),
        "source_status": source.GetOutputPort("status"),
        "balance": monitor.GetOutputPort("balance"),
        "contact_mask": monitor.GetOutputPort("contact_mask"),
        "support_polygon": monitor.GetOutputPort("support_polygon_vertices"),
        "plant_state": state_port,
    }
    if scenario.log.stage_stamps == "always" or (scenario.log.stage_stamps == "live"
                                                 and scenario.motion.is_live):
        # added after every other system: its handlers run after theirs
        lead = src_cfg.latch_lead_s if scenario.motion.is_live else 0.0
        stamps = builder.AddSystem(StageStamps(
            source_period_s=src_cfg.period_s,
            source_offset_s=src_cfg.period_s - lead if lead > 0 else 0.0,
            mapper_period_s=scenario.retargeting.period_s,
            controller_period_s=scenario.controller.period_s, live=scenario.motion.is_live))
        builder.Connect(source.GetOutputPort("status"), stamps.GetInputPort("source_status"))
        logged["stage_stamps"] = stamps.GetOutputPort("stamps")
    loggers = {}
    for name, port in logged.items():
        loggers[name] = LogVectorOutput(port, builder, period)
        loggers[name].set_name(f"log_{name}")
    # the operator's segments, at the skeleton's drawing period (replay.html)
    segments = builder.AddSystem(HumanSegments())
    builder.Connect(source.GetOutputPort("human_frame"), segments.GetInputPort("human_frame"))
    loggers["human_segments"] = LogVectorOutput(segments.GetOutputPort("segments"), builder,
                                                scenario.visualizer.period_s)
    loggers["human_segments"].set_name("log_human_segments")
    skeleton = skeleton_view(scenario, motion, targets)

    # ---- visualization
    viz = None
    if meshcat is not None:
        if scenario.kinematic:
            set_default_camera(meshcat)
            viz = MeshcatVisualizer.AddToBuilder(
                builder, station.scene_graph, meshcat,
                MeshcatVisualizerParams(publish_period=scenario.visualization.publish_period,
                                        role=Role.kIllustration))
        else:
            viz = add_meshcat_visualizer(builder, station, scenario, meshcat)
        tv = builder.AddSystem(TeleopVisualizer(meshcat, scenario.visualizer, skeleton=skeleton))
        builder.Connect(source.GetOutputPort("human_frame"), tv.GetInputPort("human_frame"))
        builder.Connect(mapper.GetOutputPort("p_WCoM_desired"), tv.GetInputPort("p_WCoM_desired"))
        builder.Connect(zmp.GetOutputPort("p_WCoM_corrected"), tv.GetInputPort("p_WCoM_corrected"))
        builder.Connect(monitor.GetOutputPort("com_state"), tv.GetInputPort("com_state"))
        builder.Connect(monitor.GetOutputPort("p_WZmp_lipm"), tv.GetInputPort("p_WZmp"))
        builder.Connect(monitor.GetOutputPort("support_polygon"), tv.GetInputPort("support_polygon"))

    diagram = builder.Build()
    diagram.set_name(f"icub_teleop_{scenario.name}")
    systems = TeleopSystems(source, mapper, zmp, controller, monitor, phases, motion)
    return BuiltDiagram(
        diagram, station, loggers, monitor, viz, meshcat, teleop=systems,
        duration_s=None if motion is None else float(motion.t[-1] - motion.t[0]) + 0.5,
        simulator_monitor=controller_hold_monitor(controller, scenario.safety),
        closers=[source.close], skeleton=skeleton)


def skeleton_view(scenario: Scenario, motion: Optional[HumanMotion],
                  targets: RobotTargets) -> SkeletonView:
    """How the operator of `motion` (None: live) is drawn: scaled by the
    robot's base height over the operator's N-pose pelvis height, placed by
    the start frame the mapper takes (live: the first frame drawn, at the
    default scale)."""
    if motion is None:
        return SkeletonView.make(scenario.visualizer)
    return SkeletonView.make(scenario.visualizer,
                             start_frame(motion, scenario.retargeting.human_start),
                             motion.ground_z, targets.base_height / motion.pelvis_height())


def MakeDiagram(scenario: Scenario, meshcat: Optional[Meshcat] = None, *,
                motion: Optional[HumanMotion] = None) -> BuiltDiagram:
    """The diagram of `scenario`'s mode: stand or teleop (`motion`: the
    recording already loaded, as MakeTeleopDiagram takes it)."""
    if scenario.mode == "stand":
        return MakeStandDiagram(scenario, meshcat)
    return MakeTeleopDiagram(scenario, meshcat, motion=motion)


# ---------------------------------------------------------------- CLI
def cli_diagram(args) -> int:
    """`icub-teleop diagram`: the teleoperation diagram as SVG (Graphviz)."""
    scenario = load_scenario(args.scenario)
    scenario.log.replay_html = False
    built = MakeTeleopDiagram(scenario)
    dot = built.diagram.GetGraphvizString(max_depth=1)
    default = Path.cwd() if installed() else diagrams_dir()  # never into site-packages
    out = Path(args.out) if args.out else default / "teleop.svg"
    (graph,) = pydot.graph_from_dot_data(dot)
    out.write_bytes(graph.create_svg())
    print(f"wrote {out}")
    built.close()
    return 0
