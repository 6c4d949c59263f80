"""The balance layer's figures on the paper's real takes, in variants of the
scenario: closed-loop physics runs (plant 1 ms SAP, controller, mapper and
corrector 4 ms) of windows of the YARP recordings, the calibration kept
(the window's operator starts from the same N-pose as the whole take's).

    python -m benchmarks.eval_balance --out DIR [--jobs 2]
        [--takes N-squat:0:6,N-yoga:7.5:0] [--variants reference,measured]
        [--set zmp.margin_m=0.03 ...]

A take is NAME:START:END [s] of the recording (END 0: to its end); the run
lasts the window plus the scenario's 0.5 s lead-in and --tail. A variant is
a name of VARIANTS (scenario overrides, dotted paths) or NAME=path=value;
--set applies to every variant. Per run: fell, the measured ZMP inside the
contact polygon (fraction, least margin), the CoP's least margin, the
stance and swing feet's largest tilt and slip (by role: a foot is the
swing foot in the support phases SWING and LAND), the corrected CoM's RMS
against the measured one, the corrector's activity and its ZMP's tick
jumps, and over the single support (SWING) the measured ZMP inside the
stance polygon, the CoP margin, the stance foot's tilt and slip, and the
landing against the operator's. Writes DIR/results.json and
DIR/results.md (the command on its first line); the run folders stay in
DIR/TAKE-VARIANT.
"""

import argparse
import concurrent.futures as cf
import dataclasses
import json
import math
import platform
import sys
import time
from pathlib import Path
from typing import Optional

import numpy as np

from icub_teleop.app.run import run_scenario
from icub_teleop.app.scenario import Scenario, load_scenario, load_scenario_motion
from icub_teleop.app.summary import margins_in_logged_polygons
from icub_teleop.balance.monitor import SLICES as BAL
from icub_teleop.balance.support_planner import LOG, Phase
from icub_teleop.paths import shared_data_dir

from .common import quiet

# the evaluation's variants: scenario overrides (dotted path -> value)
VARIANTS: dict[str, dict[str, object]] = {
    "reference": {"zmp.reference_source": "reference"},
    "measured_velocity": {"zmp.reference_source": "measured_velocity"},
    "measured": {"zmp.reference_source": "measured"},
    "shipped": {},
}
DEFAULT_TAKES = ("N-squat:0:0", "N-shift:0:6", "N-box:0:6", "Ntorso:0:0", "N-yoga:7.5:0",
                 "N-oneFoot:3.5:0")


def _set(obj, path: str, value) -> None:
    parts = path.split(".")
    for p in parts[:-1]:
        obj = obj[p] if isinstance(obj, dict) else getattr(obj, p)
    if isinstance(obj, dict):
        obj[parts[-1]] = value
    else:
        setattr(obj, parts[-1], value)


def _parse_value(text: str):
    try:
        return json.loads(text)
    except json.JSONDecodeError:
        return text


def scenario_for(take: str, overrides: dict, tail_s: float) -> tuple[Scenario, object]:
    """The replay scenario of take NAME:START:END with the overrides, and its
    windowed recording (calibration kept)."""
    name, start, end = (take.split(":") + ["0", "0"])[:3]
    sc = load_scenario("replay")
    sc.motion.source = str(shared_data_dir() / "yarp" / name)
    sc.requires_input = False
    sc.log.replay_html = False
    sc.retargeting.human_start = "calibration"  # a window starts from the take's N-pose
    for k, v in overrides.items():
        _set(sc, k, v)
    sc.validate()
    motion = load_scenario_motion(sc)
    t0, t1 = float(start), float(end)
    if t0 > 0 or t1 > 0:
        rel = motion.t - motion.t[0]
        idx = np.flatnonzero((rel >= t0) & (rel <= (t1 if t1 > 0 else rel[-1])))
        cut = motion.slice(int(idx[0]), int(idx[-1]) + 1)
        motion = dataclasses.replace(cut, t=cut.t - cut.t[0], calibration=motion.calibration)
    sc.duration_s = float(motion.t[-1] - motion.t[0]) + sc.motion.hold_start_s + tail_s
    return sc, motion


def figures(signals: dict, hold_start_s: float) -> dict:
    """The figures of the module docstring from a run's signals."""
    b, tb = signals["balance"].T, signals["balance.t"]
    on = tb >= hold_start_s
    zm = b[:, BAL["polygon_margin_zmp"]][:, 0]
    cm = b[:, BAL["polygon_margin_cop"]][:, 0]
    tilt, slip = b[:, BAL["foot_tilt"]], b[:, BAL["foot_slip"]]
    sp, ts = signals["support_phase"], signals["support_phase.t"]
    k = np.clip(np.searchsorted(ts, tb, side="right") - 1, 0, ts.size - 1)
    phase = np.rint(sp[LOG["phase"]][k]).astype(int)
    stance = np.rint(sp[LOG["stance"]][k]).astype(int)
    up = np.isin(phase, (Phase.SWING, Phase.LAND))
    swing = np.zeros((tb.size, 2), bool)
    swing[:, 0] = up & (stance == 2)
    swing[:, 1] = up & (stance == 1)
    st = ~swing & on[:, None]
    cc = signals["com_corrected"]
    n = min(cc.shape[1], b.shape[0])
    com_err = np.linalg.norm(cc[:, :n].T - b[:n, BAL["p_WCoM"]][:, :2], axis=1)
    z = signals["zmp_corrector"]
    dz = np.linalg.norm(np.diff(z[:, on[:z.shape[1]]], axis=1), axis=0)
    zs = signals["zmp_status"]
    out = {
        "fell": bool(b[-1, BAL["fell"]][0] > 0.5),
        "zmp_inside_fraction": float(np.mean(zm[on] >= 0)),
        "zmp_min_margin_mm": 1e3 * float(zm[on].min()),
        "cop_min_margin_mm": 1e3 * float(cm[on].min()),
        "stance_tilt_deg": float(np.degrees(tilt[st].max())),
        "stance_slip_mm": 1e3 * float(slip[st].max()),
        "swing_tilt_deg": float(np.degrees(tilt[swing].max())) if swing.any() else None,
        "com_rmse_mm": 1e3 * float(np.sqrt(np.mean(com_err[on[:n]] ** 2))),
        "zmp_active_fraction": float(np.mean(zs[0, on[:zs.shape[1]]] > 0.5)),
        "corrector_zmp_p99_jump_mm": 1e3 * float(np.percentile(dz, 99)) if dz.size else None,
    }
    single = phase == Phase.SWING
    if single.any():
        sf = np.clip(stance[single] - 1, 0, 1)
        rows = np.flatnonzero(single)
        kz = np.clip(np.searchsorted(signals["zmp_polygon.t"], tb[single], side="right") - 1,
                     0, signals["zmp_polygon.t"].size - 1)
        m = margins_in_logged_polygons(signals["zmp_polygon"].T[kz], b[single, BAL["p_WZmp_lipm"]])
        mode = np.rint(signals["contact_mode"][0])
        tm = signals["contact_mode.t"]
        ph = np.rint(sp[LOG["phase"]]).astype(int)
        lifts = np.flatnonzero(np.diff((ph == Phase.SWING).astype(int)) == 1) + 1
        delays = []
        for i0 in lifts:
            after = np.flatnonzero(~np.isin(ph[i0:], (Phase.SWING, Phase.LAND)))
            back = np.flatnonzero((tm > ts[i0]) & (mode == 0))
            delays.append(float(ts[i0 + after[0]] - tm[back[0]])
                          if after.size and back.size else None)
        out.update({
            "single_support_s": float(single.sum() * (tb[1] - tb[0])),
            "ss_zmp_inside_fraction": float(np.mean(m >= 0.0)),
            "ss_zmp_min_margin_mm": 1e3 * float(m.min()),
            "ss_cop_min_margin_mm": 1e3 * float(cm[single].min()),
            "ss_stance_tilt_deg": float(np.degrees(tilt[rows, sf].max())),
            "ss_stance_slip_mm": 1e3 * float(slip[rows, sf].max()),
            "landing_delays_s": delays,
            "landed": bool(delays) and all(d is not None for d in delays),
        })
    return out


def run_one(take: str, variant: str, overrides: dict, out: Path, tail_s: float) -> dict:
    with quiet():
        sc, motion = scenario_for(take, overrides, tail_s)
        folder = out / f"{take.split(':')[0]}-{variant}"
        t0 = time.time()
        summary = run_scenario(sc, folder, progress=False, motion=motion)
        wall = time.time() - t0
        signals = dict(np.load(folder / "signals.npz"))
    row = {"take": take, "variant": variant, "completed": bool(summary.get("completed")),
           "wall_s": round(wall, 1)}
    row.update(figures(signals, sc.motion.hold_start_s))
    return row


COLUMNS = (("fell", "fell"), ("zmp_inside_fraction", "ZMP in"), ("zmp_min_margin_mm", "ZMP min mm"),
           ("cop_min_margin_mm", "CoP min mm"), ("stance_tilt_deg", "stance tilt °"),
           ("stance_slip_mm", "stance slip mm"), ("com_rmse_mm", "CoM RMSE mm"),
           ("zmp_active_fraction", "QP active"), ("ss_zmp_inside_fraction", "1-foot ZMP in"),
           ("ss_zmp_min_margin_mm", "1-foot ZMP min mm"), ("ss_cop_min_margin_mm", "1-foot CoP min mm"),
           ("ss_stance_tilt_deg", "1-foot tilt °"), ("ss_stance_slip_mm", "1-foot slip mm"),
           ("landing_delays_s", "landing delay s"))


def _fmt(v) -> str:
    if v is None:
        return "–"
    if isinstance(v, bool):
        return str(v)
    if isinstance(v, float):
        return f"{v:.3f}" if abs(v) < 10 else f"{v:.1f}"
    if isinstance(v, list):
        return ", ".join(_fmt(x) for x in v) or "–"
    return str(v)


def table(rows: list[dict]) -> str:
    head = "| take | variant | " + " | ".join(h for _, h in COLUMNS) + " |"
    sep = "|" + "---|" * (len(COLUMNS) + 2)
    lines = [head, sep]
    for r in rows:
        lines.append(f"| {r['take']} | {r['variant']} | "
                     + " | ".join(_fmt(r.get(k)) for k, _ in COLUMNS) + " |")
    return "\n".join(lines)


def main(argv: Optional[list[str]] = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--out", required=True)
    p.add_argument("--takes", default=",".join(DEFAULT_TAKES))
    p.add_argument("--variants", default="reference,measured_velocity,measured")
    p.add_argument("--set", action="append", default=[], metavar="PATH=VALUE")
    p.add_argument("--tail", type=float, default=0.5, help="run on after the window [s]")
    p.add_argument("--jobs", type=int, default=1)
    a = p.parse_args(argv)
    out = Path(a.out)
    out.mkdir(parents=True, exist_ok=True)
    common = {k: _parse_value(v) for k, v in (s.split("=", 1) for s in a.set)}
    jobs = []
    for take in a.takes.split(","):
        for var in a.variants.split(","):
            if "=" in var:
                name, path, value = var.split("=", 2)
                overrides = {**common, path: _parse_value(value)}
            else:
                name, overrides = var, {**common, **VARIANTS[var]}
            jobs.append((take, name, overrides))
    rows = []
    with cf.ProcessPoolExecutor(max_workers=max(1, a.jobs)) as ex:
        futures = {ex.submit(run_one, t, v, o, out, a.tail): (t, v) for t, v, o in jobs}
        for f in cf.as_completed(futures):
            t, v = futures[f]
            try:
                row = f.result()
            except Exception as e:  # a run that raised is a row, not a lost table
                row = {"take": t, "variant": v, "error": f"{type(e).__name__}: {e}"}
            rows.append(row)
            print(json.dumps(row), flush=True)
    order = {(t, v): i for i, (t, v, _) in enumerate(jobs)}
    rows.sort(key=lambda r: order.get((r["take"], r["variant"]), math.inf))
    cmd = "python -m benchmarks.eval_balance " + " ".join(sys.argv[1:] if argv is None else argv)
    (out / "results.json").write_text(json.dumps(rows, indent=1))
    md = (f"`{cmd}` ({platform.node()}, {time.strftime('%Y-%m-%d')})\n\n" + table(rows) + "\n")
    (out / "results.md").write_text(md)
    print(md)
    return 0


if __name__ == "__main__":
    sys.exit(main())
