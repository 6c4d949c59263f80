"""Closed-loop single-support runs (issue 10) and what every one must show."""

import dataclasses
import json
from pathlib import Path

import numpy as np

from icub_teleop.app.run import run_scenario
from icub_teleop.app.scenario import load_scenario
from icub_teleop.balance.monitor import SLICES as BAL
from icub_teleop.balance.support_planner import LOG, Phase
from icub_teleop.geometry import polygon
from icub_teleop.motion.load import load_motion

SWING_CORNERS = {"left": slice(4, 8), "right": slice(0, 4)}  # contact_mask of the swing sole


def run(out: Path, duration_s: float = 11.0, **motion) -> tuple[dict, dict]:
    """one_foot.yaml (optionally another motion source/variant) in closed loop,
    plots on, no replay; (summary as written, signals)."""
    sc = load_scenario("one_foot")
    sc.duration_s = duration_s
    sc.log.replay_html = False
    for k, v in motion.items():
        setattr(sc.motion, k, v)
    run_scenario(sc, out, progress=False)
    summary = json.loads((out / "summary.json").read_text())
    return summary, dict(np.load(out / "signals.npz"))


def check_single_support(out: Path, summary: dict, signals: dict, stance: str = "left",
                         min_height_m: float = 0.02, min_time_s: float = 1.0) -> dict:
    """The robot stood on `stance` and lifted the other foot at least
    min_height_m for min_time_s, did not fall, kept the measured ZMP in the
    stance sole while the other swung (that sole carried nothing), landed it
    flat (tilt < 1 deg at the end), and left the plots. Returns the lift."""
    assert summary["completed"] and summary["fell"] is False, summary.get("reason")
    sp = summary["support_phase"]
    assert sp["lifts"] >= 1 and sp["landings"] == sp["lifts"]
    lift = max(sp["lift_details"], key=lambda d: d["above_threshold_s"])
    assert lift["stance"] == stance and lift["landed"]
    assert lift["max_height_m"] >= min_height_m and lift["above_threshold_s"] >= min_time_s
    # ZMP in the stance sole's polygon during single support
    assert sp["zmp_inside_fraction_single"] == 1.0 and sp["zmp_min_margin_single_m"] > 0.0
    phase = np.rint(signals["support_phase"][LOG["phase"]]).astype(int)
    h = signals["support_phase"][LOG["swing_height_m"]]
    tb = signals["balance.t"]
    in_air = np.interp(tb, signals["support_phase.t"], ((phase == Phase.SWING) & (h > 0.005))
                       .astype(float)) > 0.5
    assert in_air.any()
    assert not signals["contact_mask"][SWING_CORNERS[stance]][:, in_air].any()
    b = signals["balance"].T
    zm = b[:, BAL["polygon_margin_zmp"]][:, 0]
    assert np.all(zm[in_air] > 0.0)
    # back down, flat
    assert max(sp["final_foot_tilt_deg"]) < 1.0
    for name in ("contact_mode.png", "support_polygons.png"):
        assert (out / name).stat().st_size > 10_000, name
    return lift


def window(take_dir: Path, start_s: float, end_s: float = 0.0):
    """The recording of take_dir from start_s to end_s [s] (0: its end), time
    re-zeroed, with the take's calibration kept (the operator's start is the
    take's N-pose, as in the whole take; scenario.motion.start_s makes the
    window's first sample the start instead)."""
    m = load_motion(str(take_dir))
    rel = m.t - m.t[0]
    idx = np.flatnonzero((rel >= start_s) & (rel <= (end_s if end_s > 0 else rel[-1])))
    cut = m.slice(int(idx[0]), int(idx[-1]) + 1)
    return dataclasses.replace(cut, t=cut.t - cut.t[0], calibration=m.calibration)


def run_window(out: Path, take_dir: Path, start_s: float, tail_s: float = 1.5,
               **scenario) -> tuple[dict, dict]:
    """The replay scenario on window(take_dir, start_s) in closed loop, run
    tail_s past the recording's end; (summary, signals)."""
    sc = load_scenario("replay")
    sc.motion.source = str(take_dir)
    sc.requires_input = False
    sc.log.replay_html = False
    for path, value in scenario.items():
        obj = sc
        parts = path.split("__")
        for p in parts[:-1]:
            obj = getattr(obj, p)
        setattr(obj, parts[-1], value)
    motion = window(take_dir, start_s)
    sc.duration_s = float(motion.t[-1]) + sc.motion.hold_start_s + tail_s
    summary = run_scenario(sc, out, progress=False, motion=motion)
    return summary, dict(np.load(out / "signals.npz"))


def hold_figures(signals: dict) -> dict:
    """Over the single support (the support phases' SWING): the measured
    ZMP against the stance polygon the corrector planned in (logged
    zmp_polygon: fraction inside, least margin [m]), the CoP's least margin
    in the contact polygon [m], the stance sole's largest tilt [deg] and
    slip [m]; per lift when the swing sole came down (the phases left LAND)
    against when the operator's did (the mapper's contact mode back to
    double support) [s]."""
    sp, ts = signals["support_phase"], signals["support_phase.t"]
    b, tb = signals["balance"].T, signals["balance.t"]
    k = np.clip(np.searchsorted(ts, tb, side="right") - 1, 0, ts.size - 1)
    phase = np.rint(sp[LOG["phase"]][k]).astype(int)
    on = phase == Phase.SWING
    stance = np.rint(sp[LOG["stance"]][k]).astype(int)[on] - 1
    rows = np.flatnonzero(on)
    kz = np.clip(np.searchsorted(signals["zmp_polygon.t"], tb[on], side="right") - 1, 0,
                 signals["zmp_polygon.t"].size - 1)
    margins = []
    for V, p in zip(signals["zmp_polygon"].T[kz], b[on, BAL["p_WZmp_lipm"]]):
        pts = V.reshape(-1, 2)
        pts = pts[np.all(np.isfinite(pts), axis=1)]
        margins.append(polygon.signed_distance(polygon.convex_hull(pts), p))
    margins = np.array(margins)
    ph = np.rint(sp[LOG["phase"]]).astype(int)
    mode, tm = np.rint(signals["contact_mode"][0]), signals["contact_mode.t"]
    landings = []
    for i0 in np.flatnonzero(np.diff((ph == Phase.SWING).astype(int)) == 1) + 1:
        after = np.flatnonzero(~np.isin(ph[i0:], (Phase.SWING, Phase.LAND)))
        back = np.flatnonzero((tm > ts[i0]) & (mode == 0))
        landings.append((float(ts[i0 + after[0]]) if after.size else None,
                         float(tm[back[0]]) if back.size else None))
    return {
        "single_support_s": float(on.sum() * (tb[1] - tb[0])),
        "zmp_inside_stance_polygon_fraction": float(np.mean(margins >= 0.0)),
        "zmp_min_margin_stance_polygon_m": float(margins.min()),
        "cop_min_margin_m": float(b[on, BAL["polygon_margin_cop"]].min()),
        "max_stance_foot_tilt_deg": float(np.degrees(
            b[rows, BAL["foot_tilt"].start + stance].max())),
        "max_stance_foot_slip_m": float(b[rows, BAL["foot_slip"].start + stance].max()),
        "landings": landings,
    }
