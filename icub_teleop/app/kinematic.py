"""Kinematic retargeting, fast: a recording -> the robot's joint trajectories,
no physics and no Drake Simulator.

`retarget_kinematic(motion, scenario)` computes what the kinematic teleop
diagram (`MakeTeleopDiagram` with `scenario.kinematic`) computes, as a plain
loop over the controller ticks that calls the pure pieces directly: the
source's `ReplayLatch`, the mapper's `MapperTick`, `ZmpCorrection.tick`
and the controller's `DifferentialIk.tick` (the LeafSystem's own tick).
Every period of the scenario is set to one tick T (`with_periods`), by
default the recording's own sample period, so that each tick consumes one
frame. What it leaves out: the diagram's loggers, the full BalanceMonitor
(only the CoM and the feet polygon the corrector reads are computed) and the
SupportPhaseManager, which in double support passes the mapper's CoM through
one tick late and its posture and base references unchanged, and commands
nothing else (the corrector's measured CoM feedback, a single-support
offset, stays zero).

Tick k at t_k = k T follows the diagram's event order (unrestricted updates,
then discrete updates, each computed from the state before them):
  1. source: latches frame_at(t_0 + t_k) and the samples new since its last
     latch (MvnSource's ReplayLatch; a FaultyMotion's lost samples left out);
  2. mapper: maps the samples of the previous latch in order, then smooths
     (RetargetingMapper's MapperTick);
  3. support phases (DOUBLE): the planned CoM = the mapper's previous CoM
     (support_planner.double_support_com);
  4. robot: CoM at the controller's configuration q_k, the polygon of both
     soles' corners (held while they move less than 0.1 mm: BalanceMonitor's
     feet polygon);
  5. ZMP corrector: the planned CoM of step 3 on the polygon of step 4;
  6. controller: DifferentialIk.tick with the mapper's references of step 2
     and the corrector's output of the previous tick, on the double-support
     stack (support_stack and feet_offset unconnected: 0 and the anchors).
Row 0 of every output is the state after initialization (t = 0), row k + 1
the state after tick k (t = (k + 1) T): the layout of the diagram's loggers
at log period T. Double support only: `run_kinematic` falls back to the
diagram when the recording leaves double support and the controller has
single-support stacks.

`run_kinematic` (`icub-teleop run ... --kinematic`) writes the run folder
from it: signals.npz with the diagram's signal names, and the
BalanceMonitor's signals from the real BalanceMonitor replayed over the
result (`balance_signals`), so that the summary and the plots are the
diagram's. tests/test_kinematic.py keeps it equal to the diagram, signal for
signal.
"""

import copy
import math
import signal
import sys
import time
import traceback
from dataclasses import dataclass
from pathlib import Path
from typing import Optional

import numpy as np
from pydrake.common.yaml import yaml_dump_typed
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import BasicVector, DiagramBuilder, LeafSystem
from pydrake.systems.primitives import LogVectorOutput

from .. import __version__
from ..balance.correction import CorrectorState, ZmpCorrection
from ..balance.monitor import BalanceMonitor
from ..balance.support_planner import double_support_com
from ..control.controller import DifferentialIkController
from ..control.differential_ik import DifferentialIkInputs
from ..errors import ScenarioError
from ..geometry import polygon
from ..motion.edit import shift_motion
from ..motion.faults import apply_replay_faults
from ..motion.model import HumanMotion
from ..motion.source import LatchedSample, ReplayLatch
from ..retargeting.joint_map import JointMap, load_joint_map
from ..retargeting.mapper import MapperTick
from ..retargeting.targets import RobotTargets
from ..robot.icub import load_robot_config
from ..robot.kinematic_robot import kinematic_state
from ..robot.start_posture import load_start_posture
from ..robot.station import MakeKinematicPlant
from .diagrams import skeleton_view
from .endings import (
    Stopped,
    install_stop_handlers,
    restore_handlers,
    signal_name,
    signals_held,
)
from .human_segments import SEGMENT_ROWS, segment_row
from .plots import make_plots
from .replay import SKELETON_METADATA, replay_html_from_log
from .run_folder import (
    atomic_write_bytes,
    atomic_write_json,
    atomic_write_npz,
    default_run_dir,
    make_folder,
)
from .run_log import LOG_FILE, RunLogWriter, as_logged, run_metadata, write_signals
from .scenario import Scenario, load_scenario_motion
from .signal_fields import signal_fields
from .summary import balance_summary, teleop_summary

__all__ = ["KinematicSetup", "balance_signals", "retarget_kinematic", "run_kinematic",
           "with_periods"]


def with_periods(scenario: Scenario, period_s: float, *, monitor: bool = True) -> Scenario:
    """A copy of `scenario` with the controller, mapper, ZMP corrector,
    support phase manager and MvnSource periods set to period_s [s]; with
    `monitor`, also the balance monitor's and the loggers'."""
    if not (math.isfinite(period_s) and period_s > 0):
        raise ValueError(f"period must be > 0 s, got {period_s}")
    s = copy.deepcopy(scenario)
    s.controller.period_s = period_s
    s.retargeting.period_s = period_s
    s.zmp.period_s = period_s
    s.mvn_source.period_s = period_s
    phases = getattr(s, "support_phase", None)  # the support phase manager ticks with them
    if phases is not None and hasattr(phases, "period_s"):
        phases.period_s = period_s
    if monitor:
        s.balance.period_s = period_s
        s.log.period_s = period_s
    s.validate()
    return s


def _tick_period(scenario: Scenario) -> float:
    periods = {scenario.controller.period_s, scenario.retargeting.period_s,
               scenario.zmp.period_s, scenario.mvn_source.period_s, scenario.balance.period_s}
    if len(periods) != 1:
        raise ValueError("retarget_kinematic needs one period for the controller, mapper, ZMP "
                         f"corrector, source and balance monitor (with_periods), got {sorted(periods)}")
    return periods.pop()


@dataclass
class KinematicSetup:
    """What the loop needs, built once per scenario (`KinematicSetup.make`)."""

    plant: object
    icub: object
    targets: RobotTargets
    controller: DifferentialIkController
    # the compiled joint map of the scenario's retargeting.joint_map (its
    # path, "" for models/joint_map.yaml): read once, not on every run
    joint_map: Optional[JointMap] = None
    joint_map_path: str = ""

    @staticmethod
    def make(scenario: Scenario) -> "KinematicSetup":
        robot_cfg = load_robot_config(robot=scenario.robot)
        plant, icub = MakeKinematicPlant(robot_cfg)
        targets = RobotTargets.from_plant(plant, icub, load_start_posture(robot_cfg.robot))
        controller = DifferentialIkController(plant, icub, scenario.controller)
        path = scenario.retargeting.joint_map or ""
        return KinematicSetup(plant, icub, targets, controller, load_joint_map(path or None), path)

    def joint_map_for(self, scenario: Scenario) -> Optional[JointMap]:
        """The compiled joint map when the scenario names the same file
        (None: the mapper reads the scenario's own)."""
        return self.joint_map if (scenario.retargeting.joint_map or "") == self.joint_map_path \
            else None


def _needs_single_support(result: dict[str, np.ndarray], scenario: Scenario) -> bool:
    """Whether the recording leaves double support while the controller has
    single-support stacks (which the diagram switches to; this loop not)."""
    has = getattr(scenario.controller, "has_single_support", None)
    phases = getattr(scenario, "support_phase", None)
    enabled = phases is None or bool(getattr(phases, "enabled", True))
    return bool(enabled and has is not None and has() and np.any(result["contact_mode"] != 0))


def _auto_end(motion: HumanMotion, scenario: Scenario) -> float:
    """The diagram's run length [s]: scenario.duration_s, or (0) the motion
    with its lead-in plus 0.5 s (MakeTeleopDiagram's auto_duration_s)."""
    if scenario.duration_s > 0:
        return float(scenario.duration_s)
    return float(motion.t[-1] - motion.t[0]) + 0.5


def retarget_kinematic(motion: HumanMotion, scenario: Scenario, *,
                       period_s: Optional[float] = None, end_s: Optional[float] = None,
                       setup: Optional[KinematicSetup] = None,
                       shift: bool = True) -> dict[str, np.ndarray]:
    """Retarget `motion` kinematically (see the module docstring).

    period_s: the tick T [s] every period is set to (default 1 / motion.rate_hz;
      None with the scenario's periods already equal: pass period_s=...).
    end_s: run length [s] (default: as the diagram, `_auto_end`).
    shift: prepend the scenario's lead-in (motion.hold_start_s), as the diagram.
    Returns arrays, row 0 after initialization, row k + 1 after tick k:
      t (K+1,) [s]; q (K+1, nq) the controller's configuration; q_cmd, v_cmd
      (K+1, 32) [rad, rad/s]; q_desired, q_desired_rate (K+1, 32); base_ref
      (K+1, 4); p_WCoM_desired, p_WCoM_corrected, v_WCoM_corrected, p_WZmp
      (K+1, 2) [m, m/s]; contact_mode (K+1,); human_q (K+1, 66);
      mapper_status (K+1, 3); clamp_counts (K+1, 32); zmp_status (K+1, 4);
      controller_status (K+1, 2 L + 3); source_status (K+1, 3); p_WCoM
      (K+1, 3) the robot's CoM at q [m]; human_segments_t (M,) [s] the
      multiples of the skeleton's period (visualizer.period_s) and
      human_segments (M, 73) the frame latched there (human_segments.py),
      as the diagram logs them; and per tick (K,) the wall times
      [ms] mapper_ms, zmp_ms, controller_ms, tick_ms, jacobian_ms, level_ms
      (K, L), and tick_cpu_ms, the tick's thread CPU time [ms].
    """
    T = float(period_s) if period_s is not None else 1.0 / float(motion.rate_hz)
    sc = with_periods(scenario, T)
    if shift:
        motion = shift_motion(motion, sc.motion.hold_start_s)
    replay = motion
    if sc.motion.fault:  # as MakeTeleopDiagram: after the lead-in, as samples are read
        replay = apply_replay_faults(motion, sc.motion.fault,
                                     t_start=max(sc.motion.hold_start_s, 0.0) if shift else 0.0)
    if setup is None:
        setup = KinematicSetup.make(sc)
    elif setup.controller.dt != T:
        raise ValueError(f"setup's controller period {setup.controller.dt} s != tick {T} s")
    t_end = float(end_s) if end_s is not None else _auto_end(motion, sc)
    K = int(math.floor(t_end / T + 1e-9))
    return _Loop(setup, sc, motion, replay, T).run(K)


class _Loop:
    """The tick loop's state and arrays (one run)."""

    def __init__(self, setup: KinematicSetup, sc: Scenario, motion: HumanMotion,
                 replay, T: float) -> None:
        self.s, self.sc, self.m, self.replay, self.T = setup, sc, motion, replay, T
        self.ik = setup.controller.ik  # the controller's tick, run here as in the diagram
        self.kin = self.ik.kin
        self.icub = setup.icub
        self.hqp = self.ik.hqp  # the double-support cascade
        # the source's replay latch and the mapper's tick, as MvnSource and
        # RetargetingMapper run them
        self.latch = ReplayLatch(replay, sc.mvn_source.timeout_s)
        self.mapper = MapperTick.for_motion(setup.targets, motion, sc.retargeting,
                                            setup.joint_map_for(sc))
        self.zmp = ZmpCorrection(sc.zmp)
        self.default_polygon = setup.targets.support
        inst = self.icub.model_instance
        plant = setup.plant
        self.soles = [plant.GetFrameByName(n, inst) for n in self.icub.sole_frame_names]
        self.p_SC = np.asarray(self.icub.p_SC)
        self._feet_hull = polygon.HeldHull()  # BalanceMonitor's rule

    # ---- the robot's side the ZMP corrector reads (BalanceMonitor's rules)
    def _feet_polygon(self) -> Optional[polygon.SupportPolygon]:
        """Hull of both soles' corners (double support) at the kinematics'
        configuration, held while no corner moved 0.1 mm (BalanceMonitor's
        polygon.HeldHull)."""
        pts = []
        for sole in self.soles:
            R, p = self.kin.frame_pose(sole)
            pts.append((self.p_SC @ R.T + p)[:, :2])
        self._feet_hull = self._feet_hull.update(np.vstack(pts))
        return self._feet_hull.polygon

    def _com_state(self, v_joints: np.ndarray) -> np.ndarray:
        """(6,) p_WCoM [m], v_WCoM [m/s] at the kinematics' configuration,
        the base at rest and the joints at v_joints (KinematicRobot's state)."""
        J = self.kin.com_jacobian()
        return np.concatenate([self.kin.com_position(), J[:, 6:] @ v_joints])

    def run(self, K: int) -> dict[str, np.ndarray]:
        T, kin = self.T, self.kin
        L = self.ik.num_levels
        nq = self.s.plant.num_positions()
        n = K + 1
        A = self._A = {
            "t": np.arange(n) * T, "q": np.zeros((n, nq)), "q_cmd": np.zeros((n, 32)),
            "v_cmd": np.zeros((n, 32)), "q_desired": np.zeros((n, 32)),
            "q_desired_rate": np.zeros((n, 32)), "base_ref": np.zeros((n, 4)),
            "p_WCoM_desired": np.zeros((n, 2)), "p_WCoM_planned": np.zeros((n, 2)),
            "p_WCoM_corrected": np.zeros((n, 2)), "v_WCoM_corrected": np.zeros((n, 2)),
            "p_WZmp": np.zeros((n, 2)), "contact_mode": np.zeros(n),
            "human_q": np.zeros((n, 66)), "mapper_status": np.zeros((n, 3)),
            "mapper_rejections": None, "mapper_input": np.zeros((n, 5)),
            "clamp_counts": np.zeros((n, 32)), "zmp_status": np.zeros((n, 4)),
            "controller_status": np.zeros((n, 2 * L + 3)), "source_status": np.zeros((n, 3)),
            "p_WCoM": np.zeros((n, 3)),
            "mapper_ms": np.zeros(K), "zmp_ms": np.zeros(K), "controller_ms": np.zeros(K),
            "tick_ms": np.zeros(K), "tick_cpu_ms": np.zeros(K), "jacobian_ms": np.zeros(K),
            "level_ms": np.zeros((K, self.hqp.num_levels)),
        }
        m, replay = self.m, self.replay

        # ---- initialization: unrestricted events, then discrete ones, each
        # from the state before them (Simulator.Initialize)
        q = self.s.plant.GetPositions(self.s.plant.CreateDefaultContext()).copy()
        ik = self.ik
        ctrl_state = ik.initial_state(q)  # the controller's initialization at q
        q, cmd, status = ctrl_state.q, ctrl_state.command, ctrl_state.status
        ctrl_in = DifferentialIkInputs()
        mapper_tick, latch = self.mapper.tick, self.latch.latch
        rstate, sstate = self.mapper.initial_state()
        # the support phases in DOUBLE: the mapper's CoM, one tick behind
        p_planned = double_support_com(sstate.refs.p_WCoM_desired)
        src = self.latch.initial(replay.frame(0))
        src_frames = src.frames  # what the mapper reads: the previous latch's
        src = latch(0.0, src)
        rstate, sstate = mapper_tick(rstate, sstate, src_frames, 0.0)
        m_state = self._com_state(cmd[32:])
        zs = self.zmp.initialize(CorrectorState(), p_planned, m_state)
        A["mapper_rejections"] = np.zeros((n, len(rstate.rejections)))
        self._record(0, q, cmd, rstate, sstate, p_planned, zs, status, src, 0.0)
        A["p_WCoM"][0] = kin.com_position()

        for k in range(K):
            t = k * T
            c0 = time.thread_time()
            w0 = time.perf_counter()
            # unrestricted: source, mapper (the previous latch's samples),
            # support phases (the mapper's previous CoM), monitor (q_k)
            src_frames = src.frames
            src = latch(t, src)
            p_planned = double_support_com(sstate.refs.p_WCoM_desired)
            rstate, sstate = mapper_tick(rstate, sstate, src_frames, t)
            w1 = time.perf_counter()
            kin.set_positions(q)
            m_state = self._com_state(cmd[32:])
            A["p_WCoM"][k] = m_state[:3]  # the robot's CoM at q_k (row k's q)
            poly = self._feet_polygon()
            if poly is None:
                poly = self.default_polygon
            # discrete: ZMP corrector (the planned CoM), controller (the
            # mapper's new references, the corrector's previous output)
            zs_prev = zs
            zs = self.zmp.tick(zs, p_planned, m_state, poly)
            w2 = time.perf_counter()
            refs = sstate.refs
            ctrl_in.q_desired, ctrl_in.q_desired_rate = refs.q_desired, refs.q_desired_rate
            ctrl_in.base_ref = refs.base_ref
            ctrl_in.p_WCoM_ref, ctrl_in.v_WCoM_ref = zs_prev.p_WCoM, zs_prev.v_WCoM
            ctrl_state, res = ik.tick(ctrl_state, ctrl_in, t)
            q, cmd, status = ctrl_state.q, ctrl_state.command, ctrl_state.status
            w3 = time.perf_counter()
            A["tick_cpu_ms"][k] = (time.thread_time() - c0) * 1e3
            self._record(k + 1, q, cmd, rstate, sstate, p_planned, zs, status, src,
                         (k + 1) * T)  # the row's time, when the loggers read it
            A["mapper_ms"][k] = (w1 - w0) * 1e3
            A["zmp_ms"][k] = (w2 - w1) * 1e3
            A["controller_ms"][k] = (w3 - w2) * 1e3
            A["tick_ms"][k] = (w3 - w0) * 1e3
            if res is not None:
                A["jacobian_ms"][k] = res.jacobian_ms
                A["level_ms"][k] = res.level_ms
        # the robot's CoM at the last row's q (the others: each tick's own)
        kin.set_positions(A["q"][K])
        A["p_WCoM"][K] = kin.com_position()
        A["frames"] = np.array(m.num_samples)
        A["human_segments_t"], A["human_segments"] = self._segments(A["t"],
                                                                    A["source_status"][:, 2])
        return A

    def _segments(self, t: np.ndarray, index: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """The diagram's `human_segments` log: at each multiple s of the
        skeleton's period, the frame latched in the row a logger at s reads
        (the first row at or after s: the state before the tick at s), from
        that row's latched index."""
        P = float(self.sc.visualizer.period_s)
        ts = np.arange(int(math.floor(float(t[-1]) / P + 1e-9)) + 1) * P
        rows = np.minimum(np.searchsorted(t, ts, side="left"), len(t) - 1)
        frames = {}
        out = np.empty((len(ts), SEGMENT_ROWS))
        for k, j in enumerate(rows):
            i = int(index[j])
            if i not in frames:
                frames[i] = segment_row(self.replay.frame(max(i, 0)))
            out[k] = frames[i]
        return ts, out

    def _record(self, j: int, q, cmd, rstate, sstate, p_planned, zs, status,
                src: LatchedSample, now: float) -> None:
        A = self._A
        o, refs = rstate.output, sstate.refs
        A["q"][j] = q
        A["q_cmd"][j] = cmd[:32]
        A["v_cmd"][j] = cmd[32:]
        A["q_desired"][j] = refs.q_desired
        A["q_desired_rate"][j] = refs.q_desired_rate
        A["base_ref"][j] = refs.base_ref
        A["p_WCoM_desired"][j] = refs.p_WCoM_desired
        A["p_WCoM_planned"][j] = p_planned
        A["contact_mode"][j] = o.contact_mode
        A["human_q"][j] = o.human_q
        A["mapper_status"][j] = (rstate.frames_mapped, rstate.frames_rejected,
                                 0.0 if rstate.start is None else 1.0)
        A["mapper_rejections"][j] = rstate.rejections
        since = (now - rstate.good_now) if math.isfinite(rstate.good_now) else math.inf
        A["mapper_input"][j] = (float(sstate.mode), sstate.weight, since, float(sstate.holds),
                                float(sstate.blends))
        A["clamp_counts"][j] = rstate.clamp_counts
        A["p_WCoM_corrected"][j] = zs.p_WCoM
        A["v_WCoM_corrected"][j] = zs.v_WCoM
        A["p_WZmp"][j] = zs.p_WZmp
        A["zmp_status"][j] = (float(zs.constraint_active), float(zs.solve_ok),
                              float(zs.fallback_count), zs.solve_time_ms)
        A["controller_status"][j] = status
        A["source_status"][j] = (src.age_s, 1.0 if src.fresh else 0.0, float(src.index))


# ---------------------------------------------------------------- run folder
# retarget_kinematic's arrays -> the diagram's logged signals (name, key, rows)
_SIGNALS = (
    ("human_q", "human_q"), ("q_desired", "q_desired"), ("base_ref", "base_ref"),
    ("mapper_status", "mapper_status"), ("clamp_counts", "clamp_counts"),
    ("mapper_rejections", "mapper_rejections"), ("mapper_input", "mapper_input"),
    ("com_desired", "p_WCoM_desired"), ("com_planned", "p_WCoM_planned"),
    ("com_corrected", "p_WCoM_corrected"),
    ("com_velocity_corrected", "v_WCoM_corrected"), ("zmp_corrector", "p_WZmp"),
    ("zmp_status", "zmp_status"), ("controller_status", "controller_status"),
    ("source_status", "source_status"),
)


def plant_states(result: dict[str, np.ndarray], setup: KinematicSetup) -> np.ndarray:
    """(K+1, nq + nv) KinematicRobot's state per row: [q, v] with the base at
    rest and the joints at v_cmd."""
    return kinematic_state(result["q"], result["v_cmd"], setup.icub.v_index,
                           setup.plant.num_velocities())


def to_signals(result: dict[str, np.ndarray], setup: KinematicSetup) -> dict[str, np.ndarray]:
    """The diagram's signal names and layout ((size, N) plus `<name>.t`) of
    a retarget_kinematic result (the balance monitor's: `balance_signals`)."""
    t = result["t"]
    out: dict[str, np.ndarray] = {}
    for name, key in _SIGNALS:
        out[name] = np.asarray(result[key], dtype=float).reshape(len(t), -1).T.copy()
    out["contact_mode"] = result["contact_mode"][None, :].copy()
    out["q_cmd"] = np.hstack([result["q_cmd"], result["v_cmd"]]).T.copy()
    out["plant_state"] = plant_states(result, setup).T.copy()
    for name in list(out):
        out[f"{name}.t"] = t.copy()
    if "human_segments" in result:  # at the skeleton's period, not every row
        out["human_segments"] = np.asarray(result["human_segments"], dtype=float).T.copy()
        out["human_segments.t"] = np.asarray(result["human_segments_t"], dtype=float).copy()
    return out


def balance_signals(result: dict[str, np.ndarray], scenario: Scenario,
                    setup: KinematicSetup) -> dict[str, np.ndarray]:
    """The BalanceMonitor's logged signals (balance, contact_mask,
    support_polygon) for a retarget_kinematic result: the real monitor, fed
    row by row (zero-order hold) with the kinematic state and contact mode it
    sees in the diagram, simulated at the tick period."""
    t = np.asarray(result["t"], dtype=float)
    x = plant_states(result, setup)
    mode = np.asarray(result["contact_mode"], dtype=float)

    class _Replay(LeafSystem):
        def __init__(self) -> None:
            super().__init__()
            self.DeclareVectorOutputPort("state", x.shape[1], self._state)
            self.DeclareVectorOutputPort("contact_mode", 1, self._mode)

        @staticmethod
        def _row(context) -> int:
            j = int(np.searchsorted(t, context.get_time(), side="right")) - 1
            return min(max(j, 0), len(t) - 1)

        def _state(self, context, out: BasicVector) -> None:
            out.SetFromVector(x[self._row(context)])

        def _mode(self, context, out: BasicVector) -> None:
            out.SetFromVector(mode[self._row(context)][None])

    builder = DiagramBuilder()
    replay = builder.AddSystem(_Replay())
    monitor = builder.AddSystem(BalanceMonitor(setup.plant, setup.icub, scenario.balance))
    builder.Connect(replay.GetOutputPort("state"), monitor.GetInputPort("plant_state"))
    builder.Connect(replay.GetOutputPort("contact_mode"), monitor.GetInputPort("contact_mode"))
    loggers = {name: LogVectorOutput(monitor.GetOutputPort(port), builder, scenario.log.period_s)
               for name, port in (("balance", "balance"), ("contact_mask", "contact_mask"),
                                  ("support_polygon", "support_polygon_vertices"))}
    diagram = builder.Build()
    sim = Simulator(diagram)
    sim.Initialize()
    sim.AdvanceTo(float(t[-1]))
    ctx = sim.get_context()
    out = {}
    for name, logger in loggers.items():
        log = logger.FindLog(ctx)
        out[name] = log.data().copy()
        out[f"{name}.t"] = log.sample_times().copy()
    return out


def run_kinematic(scenario: Scenario, out_dir=None, *, record_html: Optional[bool] = None,
                  progress: bool = True, motion: Optional[HumanMotion] = None) -> dict:
    """`icub-teleop run ... --kinematic`: retarget the scenario's recording
    with retarget_kinematic at its own sample rate and write the run folder
    (scenario.yaml with the periods used, summary.json, signals.npz with the
    diagram's signal names, plots, replay.html when enabled). Returns the
    summary. summary['realtime_factor'] is recording seconds per wall second
    of the retargeting loop; frames_per_s its frames per wall second.
    Returns None, having written only scenario.yaml, when the recording
    leaves double support and the controller has single-support stacks:
    the fast path runs the double-support stack only, and the caller runs
    the kinematic diagram (run.run_scenario does). motion: the recording
    load_scenario_motion(scenario) returns, when already loaded."""
    out_dir = Path(out_dir) if out_dir else default_run_dir(scenario.name)
    make_folder(out_dir)
    record_html = scenario.log.replay_html if record_html is None else record_html
    summary: dict = {"scenario": scenario.name, "completed": False, "reason": None,
                     "run_dir": str(out_dir), "kinematic_fast_path": True}
    wall0 = time.perf_counter()
    writer = None
    previous_handlers = install_stop_handlers()
    atomic_write_bytes(out_dir / "scenario.yaml",  # replaced by the one run, below
                       yaml_dump_typed(scenario).encode())
    try:
        if motion is None:
            motion = load_scenario_motion(scenario)
        if motion is None:
            raise ScenarioError(f"scenario {scenario.name}: the kinematic fast path replays a "
                             "recording; a live stream runs the diagram")
        T = 1.0 / float(motion.rate_hz)
        sc = with_periods(scenario, T)
        atomic_write_bytes(out_dir / "scenario.yaml", yaml_dump_typed(sc).encode())
        setup = KinematicSetup.make(sc)
        t_end = _auto_end(shift_motion(motion, sc.motion.hold_start_s), sc)
        if progress:
            print(f"  kinematic fast path: {motion.num_samples} frames at {motion.rate_hz:g} Hz, "
                  f"{t_end:.2f} s", file=sys.stderr, flush=True)
        w = time.perf_counter()
        res = retarget_kinematic(motion, sc, period_s=T, end_s=t_end, setup=setup)
        loop_s = time.perf_counter() - w
        if _needs_single_support(res, sc):
            restore_handlers(previous_handlers)
            return None
        signals = to_signals(res, setup)
        signals.update(balance_signals(res, sc, setup))
        signals = as_logged(signals, sc.log.float32_signals)  # as load_run reads them back
        writer = RunLogWriter(out_dir / LOG_FILE, scenario_yaml=yaml_dump_typed(sc),
                              metadata=run_metadata(sc.name, __version__))
        writer.add_metadata(SKELETON_METADATA,
                            skeleton_view(sc, motion, setup.targets).to_metadata())
        fields = signal_fields(setup.plant, setup.controller)
        writer.add_signals({name: x.shape[0] for name, x in signals.items()
                            if not name.endswith(".t")}, fields, sc.log.float32_signals)
        write_signals(writer, signals, sc.log.chunk_s)
        ticks = len(res["t"]) - 1
        summary.update({
            "completed": True, "simulated_s": float(res["t"][-1]), "wall_s": loop_s,
            "realtime_factor": float(res["t"][-1]) / loop_s if loop_s > 0 else None,
            "tick_s": T, "ticks": ticks, "frames": int(motion.num_samples),
            "frames_per_s": ticks / loop_s if loop_s > 0 else None})
        summary.update(balance_summary(signals, sc))
        try:
            summary.update(teleop_summary(signals, sc, setup.icub))
        except Exception as e:  # never lose the log over a summary bug
            summary["summary_error"] = f"{type(e).__name__}: {e}"
        atomic_write_npz(out_dir / "signals.npz", signals)
        if sc.log.plots:
            try:
                make_plots(out_dir, signals, summary)
            except Exception as e:
                summary["plot_error"] = f"{type(e).__name__}: {e}"
        if record_html:
            try:
                html = replay_html_from_log(out_dir, sc, signals=signals)
                if html is not None:
                    atomic_write_bytes(out_dir / "replay.html", html.encode())
            except Exception as e:
                summary["replay_error"] = f"{type(e).__name__}: {e}"
    except KeyboardInterrupt:
        summary["reason"] = f"interrupted ({signal_name(signal.SIGINT)})"
        summary["signal"] = signal_name(signal.SIGINT)
    except Stopped as e:
        summary["reason"] = f"interrupted ({signal_name(e.signum)})"
        summary["signal"] = signal_name(e.signum)
    except Exception as e:
        summary["reason"] = f"{type(e).__name__}: {e}"
        summary["traceback"] = traceback.format_exc()
    summary["total_wall_s"] = time.perf_counter() - wall0
    with signals_held():
        if writer is not None:
            try:
                writer.close(summary)
            except Exception as e:
                summary["log_error"] = f"{type(e).__name__}: {e}"
        atomic_write_json(out_dir / "summary.json", summary)
    restore_handlers(previous_handlers)
    return summary
