"""MakeTeleopDiagram: the whole teleoperation loop as one Drake diagram.

```
 MvnSource ─human_frame─▶ RetargetingMapper ─p_WCoM_desired, contact_mode─▶ SupportPhaseManager ─p_WCoM_desired─▶ ZmpCorrector ─p/v_WCoM_corrected─▶ DifferentialIkController ─desired_state─▶ plant (iCub + ground, SAP 1 ms, PD actuators)
                                  │ q_desired, base_ref ─────────────────────────────│── support_stack, feet_offset ──────────────────────────▶ │                                       │
 BalanceMonitor ◀─ contact results, state, support_mode ── com_state, feet_polygon ─▶ ZmpCorrector (margin_mode)   ◀──────────── plant_state ─────────────┘
```

The SupportPhaseManager (support_phase.py) turns the mapper's contact mode
into safe transitions to and from single support: it moves the CoM over
the stance foot before the BalanceMonitor's `feet_polygon` (the planned
stance feet, its `support_mode` output) shrinks to that sole, switches the
controller's stack and lifts the swing foot; in double support it passes
the mapper's CoM through unchanged.

With `scenario.kinematic` there is no physics: the controller integrates its
own configuration (open loop) and a KinematicRobot system turns it into the
"plant state" that everything else reads; the scene is drawn from it with
MultibodyPositionToGeometryPose. Used to retarget recordings fast.
"""

from dataclasses import dataclass, replace
from pathlib import Path
from typing import Optional

import numpy as np
from pydrake.geometry import Meshcat, SceneGraph
from pydrake.multibody.plant import MultibodyPlant
from pydrake.systems.framework import BasicVector, DiagramBuilder, LeafSystem
from pydrake.systems.primitives import LogVectorOutput

from .balance_monitor import SLICES as BAL, BalanceMonitor
from .diff_ik_controller import DifferentialIkController
from .meshcat_viz import TeleopVisualizer
from .motion.faults import apply_replay_faults
from .motion.load import load_motion
from .motion.model import HumanMotion
from .mvn_source import MvnSource
from .retargeting import RobotTargets
from .retargeting_mapper import RetargetingMapper
from .robustness import command_summary, controller_hold_monitor, input_summary
from .robot import JOINT_NAMES, AddIcub, IcubModel, joint_groups, load_robot_config
from .run import BuiltDiagram, add_balance_monitor, add_meshcat_visualizer, add_pushes
from .scenario import Scenario
from .start_posture import load_start_posture, set_default_start_posture
from .station import AddIcubStation, Station
from .support_phase import SupportPhaseManager, support_phase_summary
from .zmp_corrector import ZmpCorrector

UPPER_BODY_GROUPS = ("torso", "head", "left_arm", "right_arm")


def upper_body_indices() -> list[int]:
    return [JOINT_NAMES.index(n) for g in UPPER_BODY_GROUPS for n in joint_groups()[g]]


class KinematicRobot(LeafSystem):
    """Kinematic mode's stand-in for the plant: output `state` = [q, v] with q
    the controller's integrated configuration and v its joint speeds (base
    velocity zero)."""

    def __init__(self, plant: MultibodyPlant, icub: IcubModel):
        super().__init__()
        self.set_name("kinematic_robot")
        nq, nv = plant.num_positions(), plant.num_velocities()
        self._nq, self._nv = nq, nv
        self._v_index = icub.v_index
        self._q = self.DeclareVectorInputPort("configuration", nq)
        self._cmd = self.DeclareVectorInputPort("desired_state", 64)
        self.DeclareVectorOutputPort("state", nq + nv, self._calc)
        self.DeclareVectorOutputPort("position", nq, lambda c, o: o.SetFromVector(self._q.Eval(c)))

    def _calc(self, context, out: BasicVector):
        x = np.zeros(self._nq + self._nv)
        x[:self._nq] = self._q.Eval(context)
        x[self._nq + self._v_index] = self._cmd.Eval(context)[32:]
        out.SetFromVector(x)


def _shift_motion(motion: HumanMotion, hold_s: float) -> HumanMotion:
    """The motion with its first sample repeated over [0, hold_s): the robot
    stands still before the operator starts moving."""
    if hold_s <= 0:
        return motion
    import dataclasses

    n_hold = max(1, int(round(hold_s * motion.rate_hz)))
    t_hold = np.arange(n_hold) * (hold_s / n_hold)

    def rep(a):
        return None if a is None else np.concatenate([np.repeat(a[:1], n_hold, axis=0), a])

    return dataclasses.replace(
        motion, t=np.concatenate([t_hold, motion.t - motion.t[0] + hold_s]),
        joint_angles=rep(motion.joint_angles), p_WS=rep(motion.p_WS),
        quat_WS=rep(motion.quat_WS), p_WCoM=rep(motion.p_WCoM),
        foot_contacts=rep(motion.foot_contacts))


def crop_motion(motion: HumanMotion, start_s: float, end_s: float) -> HumanMotion:
    """The samples with start_s <= t - t[0] <= end_s, time re-zeroed; no
    calibration (the window's first sample becomes the operator's start)."""
    import dataclasses

    rel = motion.t - motion.t[0]
    idx = np.nonzero((rel >= start_s) & (rel <= end_s))[0]
    if idx.size < 2:
        raise ValueError(f"{motion.source}: no samples between {start_s} s and {end_s} s "
                         f"(it lasts {motion.duration:.2f} s)")
    cut = motion.slice(int(idx[0]), int(idx[-1]) + 1)
    return dataclasses.replace(cut, t=cut.t - cut.t[0], calibration=None,
                               metadata={**motion.metadata, "window_s": [start_s, end_s]})


def load_scenario_motion(scenario: Scenario) -> Optional[HumanMotion]:
    m = scenario.motion
    if m.is_live:
        return None
    motion = load_motion(m.source, height=m.height_m, rate_hz=m.rate_hz)
    if m.start_s > 0 or m.end_s > 0:
        motion = crop_motion(motion, m.start_s, m.end_s or np.inf)
    if m.variant:  # a hostile variant (e.g. no_com_shift, issue 10)
        from .motion.variants import apply_variant

        motion = apply_variant(motion, m.variant)
    return motion  # clean: MakeTeleopDiagram injects scenario.motion.fault after the lead-in


def _live_address(source: str) -> tuple[str, int]:
    rest = source[len("udp://"):]
    host, _, port = rest.rpartition(":")
    if not host or not port.isdigit():
        raise ValueError(f"live input must be udp://HOST:PORT, got {source!r}")
    return host, int(port)


@dataclass
class TeleopSystems:
    source: MvnSource
    mapper: RetargetingMapper
    zmp: ZmpCorrector
    controller: DifferentialIkController
    monitor: BalanceMonitor
    motion: Optional[HumanMotion]
    support_phase: Optional[SupportPhaseManager] = None


def MakeTeleopDiagram(scenario: Scenario, meshcat: Optional[Meshcat] = None) -> BuiltDiagram:
    """The teleoperation diagram of `scenario` (see the module docstring)."""
    robot_cfg = load_robot_config(robot=scenario.robot)
    builder = DiagramBuilder()
    if scenario.kinematic:
        station = _AddKinematicStation(builder, robot_cfg)
    else:
        station = AddIcubStation(builder, scenario.plant_config, robot_cfg,
                                 base_height_offset_m=scenario.initial_base_height_offset_m)
    plant, icub = station.plant, station.icub

    # ---- source
    motion = load_scenario_motion(scenario)
    src_cfg = scenario.mvn_source
    if scenario.motion.is_live:
        if scenario.motion.fault:
            raise ValueError("--fault injects faults into a replayed recording; for a live"
                             " stream inject them at the sender: icub-teleop stream --fault")
        host, port = _live_address(scenario.motion.source)
        # the scenario's settings (drain, latch lead, ...) at the input's address
        src_cfg = replace(src_cfg, mode="live", host=host, port=port)
        source = builder.AddSystem(MvnSource(src_cfg))
        import sys

        print(f"live: listening for the MVN network stream on udp://{host}:"
              f"{source.receiver.port}", file=sys.stderr, flush=True)
    else:
        motion = _shift_motion(motion, scenario.motion.hold_start_s)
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
        builder.Connect(robot.GetOutputPort("position"), station.extras["to_pose"].get_input_port())
        monitor = builder.AddSystem(BalanceMonitor(plant, icub, scenario.balance))
        builder.Connect(state_port, monitor.GetInputPort("plant_state"))
    else:
        state_port = plant.get_state_output_port()
        builder.Connect(controller.GetOutputPort("desired_state"),
                        plant.get_desired_state_input_port(icub.model_instance))
        monitor = add_balance_monitor(builder, station, scenario)
        add_pushes(builder, station, scenario)
        builder.Connect(plant.get_contact_results_output_port(),
                        phases.GetInputPort("contact_results"))

    # every delivered sample, so that each one is checked (issue 9)
    builder.Connect(source.GetOutputPort("human_frames"), mapper.GetInputPort("human_frames"))
    # support phases: mapper -> manager -> corrector, monitor (polygon feet), controller
    for name in ("contact_mode", "p_WCoM_desired", "q_desired"):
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
    builder.Connect(mapper.GetOutputPort("q_desired"), controller.GetInputPort("q_desired"))
    builder.Connect(mapper.GetOutputPort("q_desired_rate"), controller.GetInputPort("q_desired_rate"))
    builder.Connect(mapper.GetOutputPort("base_ref"), controller.GetInputPort("base_ref"))
    builder.Connect(zmp.GetOutputPort("p_WCoM_corrected"), controller.GetInputPort("p_WCoM_ref"))
    builder.Connect(zmp.GetOutputPort("v_WCoM_corrected"), controller.GetInputPort("v_WCoM_ref"))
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
    loggers = {}
    for name, port in logged.items():
        loggers[name] = LogVectorOutput(port, builder, period)
        loggers[name].set_name(f"log_{name}")

    # ---- visualization
    viz = None
    if meshcat is not None:
        if scenario.kinematic:
            from pydrake.geometry import MeshcatVisualizer, MeshcatVisualizerParams, Role
            meshcat.SetCameraPose(camera_in_world=[1.6, -1.3, 1.0], target_in_world=[0.0, 0.3, 0.4])
            viz = MeshcatVisualizer.AddToBuilder(
                builder, station.scene_graph, meshcat,
                MeshcatVisualizerParams(publish_period=scenario.visualization.publish_period,
                                        role=Role.kIllustration))
        else:
            viz = add_meshcat_visualizer(builder, station, scenario, meshcat)
        human_start = None if motion is None else motion.start_frame()
        scale = targets.base_height / (motion.pelvis_height() if motion is not None else 1.0)
        tv = builder.AddSystem(TeleopVisualizer(
            meshcat, scenario.visualizer, human_start=human_start,
            ground_z=0.0 if motion is None else motion.ground_z,
            scale=scale if motion is not None else 0.55))
        builder.Connect(source.GetOutputPort("human_frame"), tv.GetInputPort("human_frame"))
        builder.Connect(mapper.GetOutputPort("p_WCoM_desired"), tv.GetInputPort("p_WCoM_desired"))
        builder.Connect(zmp.GetOutputPort("p_WCoM_corrected"), tv.GetInputPort("p_WCoM_corrected"))
        builder.Connect(monitor.GetOutputPort("com_state"), tv.GetInputPort("com_state"))
        builder.Connect(monitor.GetOutputPort("p_WZmp_lipm"), tv.GetInputPort("p_WZmp"))
        builder.Connect(monitor.GetOutputPort("support_polygon"), tv.GetInputPort("support_polygon"))

    diagram = builder.Build()
    diagram.set_name(f"icub_teleop_{scenario.name}")
    systems = TeleopSystems(source, mapper, zmp, controller, monitor, motion, phases)
    upper = upper_body_indices()

    def plots(out_dir: Path, signals: dict, summary: dict):
        from .plots import make_plots

        make_plots(out_dir, signals, summary, JOINT_NAMES, upper, list(icub.q_index))

    def progress(root_context) -> str:
        b = monitor.GetOutputPort("balance").Eval(monitor.GetMyContextFromRoot(root_context))
        m = b[BAL["polygon_margin_zmp"]][0]
        return f"ZMP margin {m * 1000:6.1f} mm" if np.isfinite(m) else "ZMP margin   n/a"

    def summarize(signals: dict, sc: Scenario) -> dict:
        out = teleop_summary(signals, sc, icub)
        t = signals["q_cmd.t"]
        reached = (float(t[-1]) if t.size else 0.0) - max(sc.motion.hold_start_s, 0.0)
        out["input"].update(input_summary(signals, source, until_s=reached))
        out["command"] = command_summary(signals, icub.q_lower, icub.q_upper, icub.v_limit,
                                         sc.safety, list(JOINT_NAMES))
        return out

    extras = {"plots": plots, "progress": progress, "systems": systems,
              "monitor": controller_hold_monitor(controller, scenario.safety)}
    if motion is not None:
        extras["auto_duration_s"] = float(motion.t[-1] - motion.t[0]) + 0.5
    built = BuiltDiagram(diagram, station, loggers, viz, meshcat, summarize=summarize,
                         extras=extras)
    built.on_close.append(source.close)
    return built


def _AddKinematicStation(builder: DiagramBuilder, robot_cfg) -> Station:
    """A plant for kinematics and geometry only (not simulated): the scene is
    posed from q by MultibodyPositionToGeometryPose."""
    from pydrake.multibody.plant import MultibodyPlant as _MBP
    from pydrake.systems.rendering import MultibodyPositionToGeometryPose

    scene_graph = builder.AddSystem(SceneGraph())
    scene_graph.set_name("scene_graph")
    plant = _MBP(0.0)
    plant.set_name("plant")
    plant.RegisterAsSourceForSceneGraph(scene_graph)
    instance = AddIcub(plant, scene_graph, robot_cfg)
    plant.Finalize()
    icub = IcubModel.from_plant(plant, instance, robot_cfg)
    posture = load_start_posture(robot_cfg.robot)
    set_default_start_posture(plant, icub, posture)
    to_pose = builder.AddSystem(MultibodyPositionToGeometryPose(plant))
    to_pose.set_name("to_geometry_pose")
    builder.Connect(to_pose.get_output_port(), scene_graph.get_source_pose_port(plant.get_source_id()))
    return Station(plant, scene_graph, icub, posture, posture.X_WB(),
                   extras={"to_pose": to_pose})


# ---------------------------------------------------------------- summary
def _stats_ms(x: np.ndarray) -> dict:
    x = x[np.isfinite(x)]
    if x.size == 0:
        return {"median": None, "p99": None}
    return {"median": float(np.median(x)), "p90": float(np.percentile(x, 90)),
            "p99": float(np.percentile(x, 99)), "max": float(x.max())}


def teleop_summary(signals: dict, scenario: Scenario, icub: IcubModel) -> dict:
    """The figures of merit of a teleoperation run (issue 7's summary keys)."""
    out: dict = {"zmp_correction": bool(scenario.zmp.enabled), "kinematic": scenario.kinematic,
                 "input_source": scenario.motion.source}
    b = signals["balance"].T
    tb = signals["balance.t"]
    active = tb >= min(scenario.motion.hold_start_s, tb[-1])  # after the lead-in
    zmp_margin = b[:, BAL["polygon_margin_zmp"]][:, 0]
    cop_margin = b[:, BAL["polygon_margin_cop"]][:, 0]
    settle = tb >= 0.05  # the first ticks are before contact settles
    sel = settle & active
    out["zmp_inside_fraction"] = float(np.mean(zmp_margin[sel] >= 0.0)) if sel.any() else None
    out["zmp_min_margin_m"] = float(np.min(zmp_margin[sel])) if sel.any() else None
    out["cop_min_margin_m"] = float(np.min(cop_margin[sel])) if sel.any() else None
    # upper-body tracking: retargeted (mapper) vs measured joints
    upper = upper_body_indices()
    qd = signals["q_desired"][upper]
    x = signals["plant_state"]
    qm = x[np.asarray(icub.q_index)[upper]]
    n = min(qd.shape[1], qm.shape[1])
    err = np.degrees(qd[:, :n] - qm[:, :n])
    out["upper_body_rmse_deg"] = float(np.sqrt(np.mean(err ** 2)))
    out["upper_body_rmse_deg_per_joint"] = {
        JOINT_NAMES[j]: float(np.sqrt(np.mean(e ** 2))) for j, e in zip(upper, err)}
    # CoM: corrected reference vs measured
    cc = signals["com_corrected"]
    m = min(cc.shape[1], b.shape[0])
    out["com_rmse_m"] = float(np.sqrt(np.mean(np.sum((cc[:, :m].T - b[:m, BAL["p_WCoM"]][:, :2]) ** 2, axis=1))))
    # the corrector's input: the mapper's CoM, or the support phases' plan
    cd = signals.get("com_planned", signals["com_desired"])
    out["com_correction_max_m"] = float(np.max(np.linalg.norm(cd - cc, axis=0)))
    # controller tick time (status layout: DifferentialIkController.status_names)
    st = signals["controller_status"]
    L = (st.shape[0] - 3) // 2
    out["controller_tick_ms"] = _stats_ms(st[2 * L])
    out["controller_fallbacks"] = int(st[2 * L + 1, -1])
    out["controller_levels"] = L
    zs = signals["zmp_status"]
    out["zmp_constraint_active_fraction"] = float(np.mean(zs[0] > 0.5))
    out["zmp_fallbacks"] = int(zs[2, -1])
    out["zmp_solve_ms"] = _stats_ms(zs[3])
    ss = signals["source_status"]
    fresh = ss[1] > 0.5
    stale_periods = int(np.sum(np.diff(fresh.astype(int)) == -1))
    ms = signals["mapper_status"]
    out["input"] = {
        "samples_used": int(ms[0, -1]), "rejected": int(ms[1, -1]),
        "stale_periods": stale_periods,
        "stale_fraction": float(1.0 - np.mean(fresh)),
    }
    out["joints_clamped"] = {JOINT_NAMES[j]: int(c) for j, c in
                             enumerate(signals["clamp_counts"][:, -1]) if c > 0}
    if "support_phase" in signals:
        out["support_phase"] = support_phase_summary(signals)
    out["q_index"] = [int(i) for i in icub.q_index]
    return out


# ---------------------------------------------------------------- CLI
def cli_diagram(args) -> int:
    from .scenario import load_scenario
    from .paths import diagrams_dir

    scenario = load_scenario(args.scenario)
    scenario.log.replay_html = False
    built = MakeTeleopDiagram(scenario)
    dot = built.diagram.GetGraphvizString(max_depth=1)
    out = Path(args.out) if args.out else diagrams_dir() / "teleop.svg"
    import pydot

    (graph,) = pydot.graph_from_dot_data(dot)
    out.write_bytes(graph.create_svg())
    print(f"wrote {out}")
    for close in built.on_close:
        close()
    return 0
