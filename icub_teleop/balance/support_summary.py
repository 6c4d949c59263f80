"""The single-support figures of a run, from its logged signals: what the
support phases (:mod:`.support_planner`'s `support_phase` log, LOG_NAMES)
and the BalanceMonitor (`balance`, monitor.SLICES) recorded. Read by the
run summary (summary.json's `support_phase`)."""

import numpy as np

from .monitor import SLICES as BAL
from .support_planner import LOG, PHASE_NAMES, Phase

__all__ = ["support_phase_summary"]


def _longest_run(mask: np.ndarray, dt: float) -> float:
    """Longest run of True in mask, in seconds (samples dt apart)."""
    best = run = 0
    for m in mask:
        run = run + 1 if m else 0
        best = max(best, run)
    return best * dt


def support_phase_summary(signals: dict, lift_threshold_m: float = 0.02) -> dict:
    """Single-support figures of a run from its logs (support_phase,
    balance): counts, lift delays [s] (the mapper's request to the lift),
    time per phase [s]; per lift its stance side, the swing sole's measured
    height above its contact pose (max [m], longest time above
    lift_threshold_m [s]) and the measured ZMP's least margin in the contact
    polygon while it swung [m]; the feet's tilt at the end [deg]."""
    sp, t = signals["support_phase"], signals["support_phase.t"]
    phase = np.rint(sp[LOG["phase"]]).astype(int)
    dt = float(np.median(np.diff(t))) if t.size > 1 else 0.0
    lifts = np.rint(sp[LOG["lifts"]]).astype(int)
    starts = np.flatnonzero(np.diff(lifts) > 0) + 1
    b, tb = signals["balance"].T, signals["balance.t"]
    zm = b[:, BAL["polygon_margin_zmp"]][:, 0]
    swing = phase == Phase.SWING
    out: dict = {
        "lifts": int(lifts[-1]) if t.size else 0,
        "landings": int(sp[LOG["landings"], -1]) if t.size else 0,
        "aborted": int(sp[LOG["aborted"], -1]) if t.size else 0,
        "filtered_requests": int(sp[LOG["filtered"], -1]) if t.size else 0,
        "lift_delays_s": [float(sp[LOG["last_lift_delay_s"], i]) for i in starts],
        "max_wait_s": float(np.max(sp[LOG["waiting_s"]])) if t.size else 0.0,
        "single_support_s": float(sp[LOG["single_support_s"], -1]) if t.size else 0.0,
        "phase_s": {name: float(np.sum(phase == k) * dt) for k, name in enumerate(PHASE_NAMES)},
        "final_phase": PHASE_NAMES[phase[-1]] if t.size else None,
    }
    details = []
    for n, i0 in enumerate(starts):
        ends = np.flatnonzero(phase[i0:] != Phase.SWING)
        i_land = i0 + (int(ends[0]) if ends.size else len(phase) - i0)
        later = np.flatnonzero(np.isin(phase[i_land:], (Phase.RETURN, Phase.DOUBLE, Phase.SHIFT)))
        i_down = i_land + (int(later[0]) if later.size else len(phase) - i_land)
        h = sp[LOG["swing_height_m"], i0:i_down]
        sel = (tb >= t[i0]) & (tb < t[min(i_land, len(t) - 1)])
        details.append({
            "stance": ("left", "right")[int(sp[LOG["stance"], i0]) - 1],
            "t_lift_s": float(t[i0]), "delay_s": float(sp[LOG["last_lift_delay_s"], i0]),
            "swing_s": float((i_land - i0) * dt),
            "landed": bool(later.size), "t_down_s": float(t[i_down]) if later.size else None,
            "max_height_m": float(np.max(h)) if h.size else 0.0,
            "above_threshold_s": _longest_run(h >= lift_threshold_m, dt),
            "zmp_min_margin_m": float(np.min(zm[sel])) if sel.any() else None,
        })
    out["lift_details"] = details
    single = np.interp(tb, t, swing.astype(float)) > 0.5 if t.size else np.zeros(0, bool)
    out["zmp_min_margin_single_m"] = float(np.min(zm[single])) if single.any() else None
    out["zmp_inside_fraction_single"] = (float(np.mean(zm[single] >= 0.0))
                                         if single.any() else None)
    out["final_foot_tilt_deg"] = [float(v) for v in np.degrees(b[-1, BAL["foot_tilt"]])]
    return out

