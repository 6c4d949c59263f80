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
from ..balance.support_planner import LOG as PHASE_LOG
from ..balance.support_planner import Phase
from ..balance.support_summary import support_phase_summary
from ..errors import DegeneratePolygonError
from ..geometry import polygon
from ..robot.icub import (
    JOINT_NAMES,
    IcubModel,
    joint_groups,
    load_robot_config,
    upper_body_indices,
)
from ..robot.station import MakeKinematicPlant
from .diagrams import BuiltDiagram
from .robustness import command_summary, input_summary
from .scenario import Scenario

__all__ = ["LEG_JOINTS", "balance_summary", "cop_model_gap", "corrector_zmp_jumps",
           "foot_role_summary", "foot_roles", "leg_joint_summary",
           "margins_in_logged_polygons", "progress_text", "rebuilt_summary",
           "single_support_figures", "teleop_run_summary", "teleop_summary", "tracking_lag_s"]

# the robot's hip, knee and ankle joints (the joint map retargets them for
# comparison only: the stack moves the legs through the CoM and the base)
LEG_JOINTS = tuple(j for g in ("left_leg", "right_leg") for j in joint_groups()[g])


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


def foot_roles(signals: dict) -> np.ndarray:
    """(N, 2) bool, per balance sample and foot (left, right): True while the
    foot is the robot's swing foot (support phases SWING and LAND, the foot
    that is not the stance one), False while it stands (double support
    included). All False without a support_phase log."""
    tb = signals["balance.t"]
    swing = np.zeros((tb.size, 2), dtype=bool)
    sp = signals.get("support_phase")
    if sp is None or sp.shape[1] == 0:
        return swing
    ts = signals["support_phase.t"]
    k = np.clip(np.searchsorted(ts, tb, side="right") - 1, 0, ts.size - 1)  # sample and hold
    phase = np.rint(sp[PHASE_LOG["phase"]][k]).astype(int)
    stance = np.rint(sp[PHASE_LOG["stance"]][k]).astype(int)  # 1 left, 2 right
    up = np.isin(phase, (Phase.SWING, Phase.LAND))
    swing[:, 0] = up & (stance == 2)
    swing[:, 1] = up & (stance == 1)
    return swing


def foot_role_summary(signals: dict) -> dict:
    """max_foot_tilt_deg / max_foot_slip_m split by role (foot_roles): the
    stance feet's (every foot in double support) and the swing foot's (None
    when no foot swung). Tilt: the sole normal's angle from world z [deg];
    slip: the sole origin's horizontal distance from its start [m] (for the
    swing foot, how far it is from where it stood)."""
    b = signals["balance"].T
    tilt, slip = b[:, BAL["foot_tilt"]], b[:, BAL["foot_slip"]]
    swing = foot_roles(signals)
    stance = ~swing

    def peak(x, sel, scale=1.0):
        return float(scale * x[sel].max()) if sel.any() else None

    return {"max_stance_foot_tilt_deg": peak(tilt, stance, 180.0 / np.pi),
            "max_stance_foot_slip_m": peak(slip, stance),
            "max_swing_foot_tilt_deg": peak(tilt, swing, 180.0 / np.pi),
            "max_swing_foot_slip_m": peak(slip, swing)}


def _corr(a: np.ndarray, b: np.ndarray) -> Optional[float]:
    """Pearson correlation of two series (rows: joints, pooled within each
    row: every row centred on its own mean); None when either is constant."""
    a = a - a.mean(axis=-1, keepdims=True)
    b = b - b.mean(axis=-1, keepdims=True)
    if min(float(np.sqrt(np.mean(a * a))), float(np.sqrt(np.mean(b * b)))) < 1e-6:
        return None  # a series that does not move (to 1e-6 of its unit)
    return float(np.sum(a * b) / np.sqrt(np.sum(a * a) * np.sum(b * b)))


def leg_joint_summary(signals: dict, icub: IcubModel, active: np.ndarray) -> dict:
    """The paper's leg claim: the robot's measured hip, knee and ankle angles
    against the human's mapped ones (the mapper's q_desired legs: the
    operator's angles by the joint map, as deltas from the start added to the
    robot's start posture, clamped to the commanded range), over the samples
    `active` (bool over the q_desired log). RMSE [deg] and Pearson
    correlation per joint and overall (all twelve joints pooled, each centred
    on its own mean, so that joints that barely move weigh little); a
    correlation is None for a constant series."""
    idx = [JOINT_NAMES.index(j) for j in LEG_JOINTS]
    qd = signals["q_desired"][idx]
    qm = signals["plant_state"][np.asarray(icub.q_index)[idx]]
    n = min(qd.shape[1], qm.shape[1], active.size)
    sel = np.flatnonzero(active[:n])
    if sel.size < 2:
        return {"leg_joint_rmse_deg": None, "leg_joint_correlation": None}
    qd, qm = np.degrees(qd[:, sel]), np.degrees(qm[:, sel])
    err = qm - qd
    return {
        "leg_joint_rmse_deg": float(np.sqrt(np.mean(err ** 2))),
        "leg_joint_correlation": _corr(qm, qd),
        "leg_joint_rmse_deg_per_joint": {
            j: float(np.sqrt(np.mean(e ** 2))) for j, e in zip(LEG_JOINTS, err)},
        "leg_joint_correlation_per_joint": {
            j: _corr(m, d) for j, m, d in zip(LEG_JOINTS, qm, qd)},
    }


def tracking_lag_s(q_ref: np.ndarray, q: np.ndarray, dt: float, max_lag_s: float = 0.5
                   ) -> Optional[float]:
    """The delay [s] (a multiple of dt, in [0, max_lag_s]) by which the
    measured joints q (J, N) best follow the reference q_ref (J, N): the
    shift d minimising the RMS of q(t) - q_ref(t - d). None for fewer than
    two samples or a reference that does not move."""
    n = min(q_ref.shape[1], q.shape[1])
    if n < 2 or not np.ptp(q_ref[:, :n], axis=1).max() > 1e-9:
        return None
    best, best_k = np.inf, 0
    for k in range(0, min(int(round(max_lag_s / dt)), n - 2) + 1):
        e = q[:, k:n] - q_ref[:, :n - k]
        r = float(np.mean(e * e))
        if r < best:
            best, best_k = r, k
    return best_k * dt


def corrector_zmp_jumps(signals: dict, active: np.ndarray) -> dict:
    """How much the corrector's ZMP moves from one logged sample to the next
    [m] (max, p99) against the desired CoM's steps [m] (max) and the
    fraction of samples at which the desired CoM did not move (a source
    slower than the controller holds it between samples)."""
    z = signals["zmp_corrector"]
    cd = signals.get("com_planned", signals["com_desired"])
    n = min(z.shape[1], cd.shape[1], active.size)
    sel = np.flatnonzero(active[1:n]) + 1
    if sel.size == 0:
        return {}
    dz = np.linalg.norm(z[:, sel] - z[:, sel - 1], axis=0)
    dc = np.linalg.norm(cd[:, sel] - cd[:, sel - 1], axis=0)
    dz = dz[np.isfinite(dz)]
    return {"corrector_zmp_max_jump_m": float(dz.max()) if dz.size else None,
            "corrector_zmp_p99_jump_m": float(np.percentile(dz, 99)) if dz.size else None,
            "com_desired_max_step_m": float(dc.max()),
            "com_desired_held_fraction": float(np.mean(dc == 0.0))}


def cop_model_gap(signals: dict, active: np.ndarray) -> dict:
    """How far the CoP of the contact forces lies from the LIPM ZMP of the
    measured CoM motion, and from it plus the angular momentum's ZMP shift
    (−L̇_y, L̇_x)/(m g) (BalanceMonitor; on flat ground the CoP is the
    multibody ZMP): rms and p99 of the distance [m] over the samples after the
    lead-in with at least three sole corners in contact. Empty for a log
    without the shift, or without such samples."""
    b = signals["balance"]
    if b.shape[0] < BAL["zmp_angular_offset"].stop:
        return {}
    n = min(b.shape[1], active.size)
    sel = active[:n] & (b[BAL["num_contacts"]][0, :n] >= 3)
    if not sel.any():
        return {}
    cop = b[BAL["p_WCoP"]][:, :n][:, sel]
    lipm = b[BAL["p_WZmp_lipm"]][:, :n][:, sel]
    full = lipm + b[BAL["zmp_angular_offset"]][:, :n][:, sel]
    out = {}
    for name, z in (("lipm", lipm), ("lipm_angular", full)):
        d = np.linalg.norm(cop - z, axis=0)
        out[f"{name}_rms_m"] = float(np.sqrt(np.mean(d ** 2)))
        out[f"{name}_p99_m"] = float(np.percentile(d, 99))
    return {"cop_model_gap": out}


def margins_in_logged_polygons(V: np.ndarray, p: np.ndarray) -> np.ndarray:
    """Signed distances [m] of points p (N, 2) to the logged NaN-padded
    polygons V (N, 16) (-inf where a polygon has fewer than three vertices);
    a polygon repeated from the previous sample is not rebuilt."""
    out = np.full(len(p), -np.inf)
    last_key, poly = None, None
    for i, (row, q) in enumerate(zip(V, p)):
        key = row.tobytes()
        if key != last_key:
            last_key, pts = key, row.reshape(-1, 2)
            pts = pts[np.all(np.isfinite(pts), axis=1)]
            try:
                poly = polygon.convex_hull(pts) if len(pts) >= 3 else None
            except DegeneratePolygonError:
                poly = None
        if poly is not None:
            out[i] = float(polygon.signed_distance(poly, q))
    return out


def single_support_figures(signals: dict) -> Optional[dict]:
    """What single support did (None when the robot never stood on one
    foot): over the ticks in the SWING phase, its duration [s], the measured
    LIPM ZMP against the corrector's stance polygon (the stance sole shrunk
    by the single-support margins: fraction inside, least margin [m]), the
    CoP's least margin in the contact polygon [m], the stance foot's largest
    tilt [deg] and slip [m]; per lift whether and when the swing foot came
    down (the support phases left LAND) against when the operator's did (the
    mapper's contact mode back to double support) [s]."""
    sp = signals.get("support_phase")
    if sp is None or sp.shape[1] == 0:
        return None
    ts = signals["support_phase.t"]
    phase = np.rint(sp[PHASE_LOG["phase"]]).astype(int)
    if not np.any(phase == Phase.SWING):
        return None
    b, tb = signals["balance"].T, signals["balance.t"]
    k = np.clip(np.searchsorted(ts, tb, side="right") - 1, 0, ts.size - 1)
    on = phase[k] == Phase.SWING
    stance_foot = np.rint(sp[PHASE_LOG["stance"]][k]).astype(int) - 1  # 0 left, 1 right
    out: dict = {"single_support_s": float(np.sum(phase == Phase.SWING)
                                           * (np.median(np.diff(ts)) if ts.size > 1 else 0.0))}
    zmp = b[:, BAL["p_WZmp_lipm"]]
    if "zmp_polygon" in signals:
        tz = signals["zmp_polygon.t"]
        kz = np.clip(np.searchsorted(tz, tb[on], side="right") - 1, 0, tz.size - 1)
        m = margins_in_logged_polygons(signals["zmp_polygon"].T[kz], zmp[on])
        out["zmp_inside_stance_polygon_fraction"] = float(np.mean(m >= 0.0))
        out["zmp_min_margin_stance_polygon_m"] = float(m.min())
    out["cop_min_margin_m"] = float(b[on, BAL["polygon_margin_cop"]].min())
    rows = np.flatnonzero(on)
    out["max_stance_foot_tilt_deg"] = float(np.degrees(
        b[rows, BAL["foot_tilt"].start + stance_foot[on]].max()))
    out["max_stance_foot_slip_m"] = float(b[rows, BAL["foot_slip"].start + stance_foot[on]].max())
    mode = signals["contact_mode"][0]
    tm = signals["contact_mode.t"]
    landings = []
    starts = np.flatnonzero(np.diff((phase == Phase.SWING).astype(int)) == 1) + 1
    for i0 in starts:
        after = np.flatnonzero(~np.isin(phase[i0:], (Phase.SWING, Phase.LAND)))
        t_robot = float(ts[i0 + after[0]]) if after.size else None
        back = np.flatnonzero((tm > ts[i0]) & (np.rint(mode) == 0))
        t_operator = float(tm[back[0]]) if back.size else None
        landings.append({
            "t_lift_s": float(ts[i0]), "landed": t_robot is not None,
            "t_robot_down_s": t_robot, "t_operator_down_s": t_operator,
            "landing_delay_s": (t_robot - t_operator
                                if t_robot is not None and t_operator is not None else None)})
    out["landings"] = landings
    out["landed"] = all(x["landed"] for x in landings)
    return out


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
    # how fast the references ask the upper body to move (fraction of the
    # joint-speed limits), and how far behind them it follows
    t_q = signals["q_desired.t"]
    act = t_q >= min(scenario.motion.hold_start_s, t_q[-1])
    if act.sum() >= 2:
        tq = t_q[act]
        rate = np.abs(np.diff(qd[:, act[:qd.shape[1]]], axis=1)) / np.diff(tq)[None]
        frac = np.max(rate / np.asarray(icub.v_limit)[upper][:, None], axis=0)
        out["reference_speed_fraction_of_limit"] = {
            "p95": float(np.percentile(frac, 95)), "max": float(frac.max())}
        dt = float(np.median(np.diff(tq)))
        a = act[:n]
        out["upper_body_lag_s"] = tracking_lag_s(qd[:, :n][:, a], qm[:, :n][:, a], dt)
    out.update(leg_joint_summary(signals, icub, act))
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
    out.update(corrector_zmp_jumps(signals, act))
    if not scenario.kinematic:
        out.update(cop_model_gap(signals, active))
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
    out.update(foot_role_summary(signals))
    out["single_support"] = single_support_figures(signals)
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
                                     scenario.safety, list(JOINT_NAMES),
                                     "q_cmd" in scenario.log.float32_signals)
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
                                         scenario.safety, list(JOINT_NAMES),
                                         "q_cmd" in scenario.log.float32_signals)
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
