"""2. Closed-loop simulation: the real-time factor of the `squat` scenario
(plant 1 ms SAP with contact, controller 4 ms), against the controller
period (1, 2, 4, 10 ms: controller, mapper, ZMP corrector and MvnSource
together), the contact approximation (sap, lagged) and the plant's step
(2 ms against DESIGN's 1 ms); baseline: the plant alone (the `stand`
scenario: PD holding the start posture, the balance monitor and its
loggers) in the same process. And where the time goes:
each teleop system's thread CPU time per tick inside the squat run, and a
cProfile of it.

Real-time factor = simulated s / wall s of Simulator.AdvanceTo (diagram built
and initialised beforehand, no Meshcat); also per CPU s (process time),
which other jobs on the machine disturb less.
"""

import cProfile
import functools
import importlib
import io
import pstats
import time

from .common import Timer, log, quiet, ratio, stats

PERIODS_S = (0.001, 0.002, 0.004, 0.010)
PLANT_STEPS_S = (0.002,)  # besides DESIGN's 1 ms: what a larger SAP step would buy
TARGET_RTF = 1.0


# the per-tick update of each teleop system (class, method), timed in place
SYSTEM_UPDATES = (
    ("icub_teleop.control.controller", "DifferentialIkController", "_tick"),
    ("icub_teleop.balance.monitor", "BalanceMonitor", "_update"),
    ("icub_teleop.retargeting.mapper", "RetargetingMapper", "_update"),
    ("icub_teleop.balance.support_phase", "SupportPhaseManager", "_update"),
    ("icub_teleop.balance.corrector", "ZmpCorrector", "_tick"),
    ("icub_teleop.motion.source", "MvnSource", "_latch"),
)


def _scenario(name: str, period_s: float | None = None, contact: str | None = None,
              time_step: float | None = None):
    from icub_teleop.app.kinematic import with_periods
    from icub_teleop.app.scenario import load_scenario

    sc = load_scenario(name)
    sc.log.replay_html = False
    sc.log.plots = False
    if period_s is not None:
        sc = with_periods(sc, period_s, monitor=False)
    if contact is not None:
        sc.plant_config.discrete_contact_approximation = contact  # a fresh scenario's
    if time_step is not None:  # the plant's (DESIGN: 1 ms)
        sc.plant_config.time_step = time_step
    return sc


def _build(sc):
    from pydrake.systems.analysis import ApplySimulatorConfig, Simulator

    if sc.mode == "stand":
        from icub_teleop.app.diagrams import MakeStandDiagram as make
    else:
        from icub_teleop.app.diagrams import MakeTeleopDiagram as make
    built = make(sc)
    sim = Simulator(built.diagram)
    ApplySimulatorConfig(sc.simulator_config, sim)
    sim.Initialize()
    return built, sim


def rtf_run(sc, sim_s: float) -> dict:
    """One run: build, initialise, AdvanceTo(sim_s) timed."""
    built, sim = _build(sc)
    with Timer() as t:
        sim.AdvanceTo(sim_s)
    fell = None
    try:
        from icub_teleop.balance.monitor import SLICES

        mon = built.monitor if built.teleop is not None else None
        if mon is not None:
            b = mon.GetOutputPort("balance").Eval(mon.GetMyContextFromRoot(sim.get_context()))
            fell = bool(b[SLICES["fell"]][0] > 0.5)
    except Exception:
        pass
    built.close()
    return {"rtf": sim_s / t.wall_s, "rtf_cpu": sim_s / t.cpu_s, "wall_s": t.wall_s,
            "cpu_s": t.cpu_s, "fell": fell}


def _series(sc, sim_s: float, repeats: int) -> dict:
    runs = [rtf_run(sc, sim_s) for _ in range(repeats)]
    return {"rtf": stats([r["rtf"] for r in runs]), "rtf_cpu": stats([r["rtf_cpu"] for r in runs]),
            "fell": [r["fell"] for r in runs], "runs": runs}


def system_cpu(sim_s: float) -> dict:
    """Thread CPU time [ms per controller tick] of each teleop system's
    update over the squat (its update methods wrapped for the run), and the
    rest of Simulator.AdvanceTo (the plant, Drake's events and ports)."""
    acc: dict[str, float] = {}
    originals = []
    for module, cls_name, method in SYSTEM_UPDATES:
        cls = getattr(importlib.import_module(module), cls_name)
        f = getattr(cls, method)
        originals.append((cls, method, f))

        def timed(*a, _f=f, _name=cls_name, **k):
            t0 = time.thread_time()
            try:
                return _f(*a, **k)
            finally:
                acc[_name] = acc.get(_name, 0.0) + time.thread_time() - t0
        setattr(cls, method, functools.wraps(f)(timed))
    try:
        sc = _scenario("squat")
        built, sim = _build(sc)  # the systems bind the wrapped methods
        t0 = time.thread_time()
        sim.AdvanceTo(sim_s)
        total = time.thread_time() - t0
        built.close()
    finally:
        for cls, method, f in originals:
            setattr(cls, method, f)
    ticks = sim_s / sc.controller.period_s
    out = {k: v / ticks * 1e3 for k, v in acc.items()}
    out["rest of AdvanceTo"] = (total - sum(acc.values())) / ticks * 1e3
    out["total"] = total / ticks * 1e3
    return out


def profile_squat(sim_s: float, top: int = 25) -> dict:
    """cProfile of the squat run: top functions by own time, and own time
    per file (where the time goes)."""
    built, sim = _build(_scenario("squat"))
    pr = cProfile.Profile()
    with Timer() as t:
        pr.enable()
        sim.AdvanceTo(sim_s)
        pr.disable()
    built.close()
    st = pstats.Stats(pr)
    total = sum(v[2] for v in st.stats.values())  # tottime
    rows = []
    per_file: dict[str, float] = {}
    for (file, line, func), (cc, nc, tt, ct, callers) in st.stats.items():
        short = file.split("/site-packages/")[-1].split("/work/main/")[-1]
        per_file[short] = per_file.get(short, 0.0) + tt
        rows.append({"function": f"{short}:{line}({func})", "calls": nc, "tottime_s": tt,
                     "cumtime_s": ct})
    rows.sort(key=lambda r: -r["tottime_s"])
    by_cum = sorted(rows, key=lambda r: -r["cumtime_s"])
    files = sorted(({"file": f, "tottime_s": v, "share": v / total} for f, v in per_file.items()),
                   key=lambda r: -r["tottime_s"])
    s = io.StringIO()
    pstats.Stats(pr, stream=s).sort_stats("tottime").print_stats(top)
    return {"sim_s": sim_s, "wall_s": t.wall_s, "total_tottime_s": total,
            "top_tottime": rows[:top], "top_cumtime": by_cum[:top], "by_file": files[:15],
            "text": s.getvalue()}


def run(quick: bool = False) -> dict:
    repeats = 1 if quick else 3
    sim_s = 2.0 if quick else 7.0  # the whole squat (its lead-in, motion and 0.5 s)
    sweep_s = 1.5 if quick else 3.5
    rows, details = [], {}
    with quiet():
        log(f"closed loop: stand (plant alone), {repeats} x {sim_s} s")
        base = details["stand"] = _series(_scenario("stand"), sim_s, repeats)
        log(f"closed loop: squat defaults, {repeats} x {sim_s} s")
        sq = details["squat"] = _series(_scenario("squat"), sim_s, repeats)
        # the sweep, each with its own stand baseline right before it
        details["period"] = {}
        for p in PERIODS_S:
            log(f"closed loop: squat, all periods {p * 1e3:g} ms, {repeats} x {sweep_s} s")
            details["period"][p] = _series(_scenario("squat", period_s=p), sweep_s, repeats)
        details["contact"] = {}
        for c in ("sap", "lagged"):
            log(f"closed loop: squat, contact {c}, {repeats} x {sweep_s} s")
            details["contact"][c] = _series(_scenario("squat", contact=c), sweep_s, repeats)
            details["contact"][f"stand_{c}"] = _series(_scenario("stand", contact=c), sweep_s,
                                                       repeats)
        details["plant_step"] = {}
        for ts in PLANT_STEPS_S:
            log(f"closed loop: squat, plant step {ts * 1e3:g} ms, {repeats} x {sweep_s} s")
            details["plant_step"][ts] = _series(_scenario("squat", time_step=ts), sweep_s,
                                                repeats)
        log(f"closed loop: per-system CPU of squat, {sim_s} s")
        details["system_cpu_ms_per_tick"] = system_cpu(sim_s)
        log(f"closed loop: cProfile of squat, {sim_s} s")
        details["profile"] = profile_squat(sim_s)
    g = "2 closed loop"
    rs = sq["rtf"]
    rows.append(dict(group=g, figure="RTF squat (SAP 1 ms, controller 4 ms)", unit="x",
                     **_dist(rs), baseline=f"stand {base['rtf']['median']:.2f}",
                     ratio=ratio(rs, base["rtf"]), target=f">= {TARGET_RTF:g}",
                     met=rs["median"] >= TARGET_RTF,
                     miss=None if rs["median"] >= TARGET_RTF else
                     f"-{TARGET_RTF - rs['median']:.2f} ({rs['median'] / TARGET_RTF:.0%} of it)"))
    rows.append(dict(group=g, figure="  per CPU second", unit="x", **_dist(sq["rtf_cpu"]),
                     baseline=f"stand {base['rtf_cpu']['median']:.2f}",
                     ratio=ratio(sq["rtf_cpu"], base["rtf_cpu"])))
    rows.append(dict(group=g, figure="  baseline: stand (plant alone)", unit="x",
                     **_dist(base["rtf"])))
    for p, r in details["period"].items():
        rows.append(dict(group=g, figure=f"  squat, periods {p * 1e3:g} ms", unit="x",
                         **_dist(r["rtf"]), baseline="4 ms", ratio=ratio(
                             r["rtf"], details["period"][0.004]["rtf"]),
                         note="fell" if any(r["fell"]) else None))
    for c in ("sap", "lagged"):
        r, b = details["contact"][c], details["contact"][f"stand_{c}"]
        rows.append(dict(group=g, figure=f"  squat, contact {c}", unit="x", **_dist(r["rtf"]),
                         baseline=f"stand[{c}] {b['rtf']['median']:.2f}",
                         ratio=ratio(r["rtf"], b["rtf"]),
                         note="fell" if any(r["fell"]) else None))
    for ts, r in details["plant_step"].items():
        rows.append(dict(group=g, figure=f"  squat, plant step {ts * 1e3:g} ms", unit="x",
                         **_dist(r["rtf"]), baseline="1 ms (periods 4 ms row)",
                         ratio=ratio(r["rtf"], details["period"][0.004]["rtf"]),
                         note="fell" if any(r["fell"]) else None))
    for name, ms in details["system_cpu_ms_per_tick"].items():
        rows.append(dict(group=g, figure=f"  squat CPU per tick: {name}", unit="ms",
                         median=ms, n=1))
    return {"rows": rows, "details": details}


def _dist(s: dict) -> dict:
    return {k: s.get(k) for k in ("median", "p10", "p90", "n")}
