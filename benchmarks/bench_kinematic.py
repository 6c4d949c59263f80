"""3. Kinematic retargeting throughput: recording frames per wall second,
no physics (the controller integrates its own model).

Ours: icub_teleop.app.kinematic.retarget_kinematic (what `icub-teleop run ...
--kinematic` runs): one tick per frame at the recording's own rate (240 Hz),
the loop alone (setup timed apart), no lead-in or tail, so ticks = frames.
Baseline in the same process: the Drake-Simulator kinematic diagram
(MakeTeleopDiagram with `kinematic`, its default 4 ms periods, no Meshcat),
frames of the recording consumed per wall second. For reference, GMR
(general motion retargeting) reports 35-70 frames/s on desktop CPUs.

Recordings: the synthetic squat at 240 Hz and the real
../shared/data/mvnx/inria_7x10_kicking-003.mvnx (when the folder exists),
double support (support phases off) on both paths.
"""

from pathlib import Path

from .common import Timer, log, quiet, ratio, stats

TARGET_FPS = 1000.0
KICKING = Path(__file__).resolve().parents[2] / "shared" / "data" / "mvnx" / \
    "inria_7x10_kicking-003.mvnx"


def _recordings() -> dict[str, str]:
    out = {"synthetic squat 240 Hz": "synthetic:squat"}
    if KICKING.is_file():
        out["inria_7x10_kicking-003.mvnx"] = str(KICKING)
    return out


def _scenario(source: str):
    """The replay scenario on `source`, double support only (support phases
    off: the fast path runs the double-support stack; the diagram alike)."""
    from icub_teleop.app.scenario import load_scenario

    sc = load_scenario("replay")
    sc.motion.source = source
    sc.requires_input = False
    if hasattr(sc, "support_phase"):
        sc.support_phase.enabled = False
    return sc


def fast_path(source: str, repeats: int) -> dict:
    from icub_teleop.app.kinematic import (
        KinematicSetup,
        retarget_kinematic,
        with_periods,
    )
    from icub_teleop.motion.load import load_motion

    sc = _scenario(source)
    motion = load_motion(source, height=sc.motion.height_m, rate_hz=sc.motion.rate_hz)
    T = 1.0 / motion.rate_hz
    with Timer() as setup_t:
        setup = KinematicSetup.make(with_periods(sc, T))
    fps, cpu_fps, tick = [], [], []
    end = float(motion.t[-1] - motion.t[0])
    for _ in range(repeats):
        with Timer() as t:
            r = retarget_kinematic(motion, sc, period_s=T, end_s=end, setup=setup, shift=False)
        ticks = len(r["t"]) - 1
        fps.append(ticks / t.wall_s)
        cpu_fps.append(ticks / t.cpu_s)
        tick.extend(r["tick_ms"][2:].tolist())
    return {"frames": motion.num_samples, "ticks": ticks, "rate_hz": motion.rate_hz,
            "setup_s": setup_t.wall_s, "fps": stats(fps), "fps_cpu": stats(cpu_fps),
            "tick_ms": stats(tick),
            "held_ticks": int(r["controller_status"][-1, -2]),
            "zmp_constraint_active_fraction": float(r["zmp_status"][:, 0].mean()),
            "stage_ms": {k: stats(r[k][2:]) for k in ("mapper_ms", "zmp_ms", "controller_ms")},
            "contact_modes": sorted(set(int(c) for c in r["contact_mode"]))}


def diagram(source: str, repeats: int) -> dict:
    from pydrake.systems.analysis import Simulator

    from icub_teleop.app.diagrams import MakeTeleopDiagram
    from icub_teleop.motion.load import load_motion

    sc = _scenario(source)
    sc.motion.hold_start_s = 0.0
    sc.kinematic = True
    motion = load_motion(source, height=sc.motion.height_m, rate_hz=sc.motion.rate_hz)
    end = float(motion.t[-1] - motion.t[0])
    fps, cpu_fps = [], []
    for _ in range(repeats):
        built = MakeTeleopDiagram(sc)
        sim = Simulator(built.diagram)
        sim.Initialize()
        with Timer() as t:
            sim.AdvanceTo(end)
        built.close()
        frames = motion.num_samples
        fps.append(frames / t.wall_s)
        cpu_fps.append(frames / t.cpu_s)
    return {"frames": motion.num_samples, "period_s": sc.controller.period_s,
            "fps": stats(fps), "fps_cpu": stats(cpu_fps)}


def run(quick: bool = False) -> dict:
    repeats = 1 if quick else 3
    rows, details = [], {}
    with quiet():
        for name, src in _recordings().items():
            log(f"kinematic: fast path on {name}, {repeats} runs")
            f = fast_path(src, repeats)
            log(f"kinematic: the kinematic diagram on {name}, {repeats} runs")
            d = diagram(src, repeats)
            details[name] = {"fast_path": f, "diagram": d}
            s = f["fps"]
            rows.append(dict(
                group="3 kinematic", figure=f"frames/s, {name} ({f['frames']} frames)",
                unit="1/s", **_dist(s), baseline=f"diagram {d['fps']['median']:.0f}",
                ratio=ratio(s, d["fps"]), target=f">= {TARGET_FPS:g}",
                met=s["median"] >= TARGET_FPS,
                miss=None if s["median"] >= TARGET_FPS else
                f"-{TARGET_FPS - s['median']:.0f}/s ({s['median'] / TARGET_FPS:.0%})"))
            rows.append(dict(group="3 kinematic", figure="  per CPU second", unit="1/s",
                             **_dist(f["fps_cpu"]),
                             baseline=f"diagram {d['fps_cpu']['median']:.0f}",
                             ratio=ratio(f["fps_cpu"], d["fps_cpu"])))
    return {"rows": rows, "details": details}


def _dist(s: dict) -> dict:
    return {k: s.get(k) for k in ("median", "p10", "p90", "n")}
