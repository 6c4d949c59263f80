"""Closed-loop single-support runs and what every one must show."""

import dataclasses
import json
from pathlib import Path

import numpy as np

from icub_teleop.app.run import run_scenario
from icub_teleop.app.scenario import load_scenario
from icub_teleop.balance.monitor import SLICES as BAL
from icub_teleop.balance.support_planner import LOG, Phase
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
    sc.retargeting.human_start = "calibration"  # the window starts from the take's N-pose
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
