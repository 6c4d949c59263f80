"""The figures of merit of a run (summary.json), from its logged signals.

Every run reports `balance_summary` (from the balance monitor's log: fell,
tilt, slip, ...); a teleoperation run adds `teleop_run_summary`:
`teleop_summary` (ZMP and CoP margins, tracking, the controller's and the
corrector's solves, the input) with the input's and the command's safety
figures (app/robustness.py). The kinematic fast
path calls the same functions on the same signal names.
"""

from typing import Optional

import numpy as np

from ..balance.monitor import SLICES as BAL
from ..balance.support_summary import support_phase_summary
from ..robot.icub import JOINT_NAMES, IcubModel, load_robot_config, upper_body_indices
from ..robot.station import MakeKinematicPlant
from .diagrams import BuiltDiagram
from .robustness import command_summary, input_summary
from .scenario import Scenario

__all__ = ["balance_summary", "progress_text", "rebuilt_summary", "teleop_run_summary",
           "teleop_summary"]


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


def _stats_ms(x: np.ndarray) -> dict:
    x = x[np.isfinite(x)]
    if x.size == 0:
        return {"median": None, "p99": None}
    return {"median": float(np.median(x)), "p90": float(np.percentile(x, 90)),
            "p99": float(np.percentile(x, 99)), "max": float(x.max())}


def teleop_summary(signals: dict, scenario: Scenario, icub: IcubModel) -> dict:
    """The figures of merit of a teleoperation run from its signals."""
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


def teleop_run_summary(built: BuiltDiagram, signals: dict, scenario: Scenario) -> dict:
    """A teleoperation run's figures beyond balance_summary's: tracking,
    solves, input and command safety ({} for a run without teleoperation)."""
    if built.teleop is None:
        return {}
    icub = built.station.icub
    out = teleop_summary(signals, scenario, icub)
    t = signals["q_cmd.t"]
    reached = (float(t[-1]) if t.size else 0.0) - max(scenario.motion.hold_start_s, 0.0)
    out["input"].update(input_summary(signals, built.teleop.source, until_s=reached))
    out["command"] = command_summary(signals, icub.q_lower, icub.q_upper, icub.v_limit,
                                     scenario.safety, list(JOINT_NAMES))
    return out


def rebuilt_summary(signals: dict, scenario: Scenario, run_dir: str) -> dict:
    """The summary of a run that ended without its wrap-up (SIGKILL, a
    crash), from the signals of its log: `completed: false`, the figures of
    balance_summary and, for teleoperation, teleop_summary with the input's
    and the command's figures (without the live receiver's counters and the
    replay's injected faults, which only the running process knew)."""
    ends = [float(signals[k][-1]) for k in signals if k.endswith(".t") and signals[k].size]
    out: dict = {"scenario": scenario.name, "completed": False,
                 "reason": "the run ended without its wrap-up (killed or crashed); "
                           "summary rebuilt from its log",
                 "run_dir": str(run_dir), "simulated_s": max(ends) if ends else 0.0,
                 "rebuilt_from_log": True}
    out.update(balance_summary(signals, scenario))
    if scenario.mode == "teleop" and "q_cmd" in signals:
        _, icub = MakeKinematicPlant(load_robot_config(robot=scenario.robot))
        out.update(teleop_summary(signals, scenario, icub))
        out["input"].update(input_summary(signals))
        out["command"] = command_summary(signals, icub.q_lower, icub.q_upper, icub.v_limit,
                                         scenario.safety, list(JOINT_NAMES))
    return out


def progress_text(built: BuiltDiagram, root_context) -> Optional[str]:
    """The progress line's live figure of a teleoperation run: the ZMP's
    margin in the support polygon now (None for other runs)."""
    if built.teleop is None:
        return None
    monitor = built.monitor
    b = monitor.GetOutputPort("balance").Eval(monitor.GetMyContextFromRoot(root_context))
    m = b[BAL["polygon_margin_zmp"]][0]
    return f"ZMP margin {m * 1000:6.1f} mm" if np.isfinite(m) else "ZMP margin   n/a"
