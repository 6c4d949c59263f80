"""1. Controller tick: mapper + ZMP QP + HQP per 4 ms tick, per stage; the IK
part against pink solving the same tasks as one weighted QP.

- The whole tick, per stage, on the synthetic squat (240 Hz) at the
  controller's 4 ms: the kinematic fast path's own stage timers (the same
  calls the diagram's systems make in their updates): mapper
  (Retargeter.step), ZMP (robot CoM and feet polygon + ZmpCorrection.tick),
  controller (references + HQP + integration), of which the task Jacobians
  and each HQP level. Stacks: the shipped one (models/controller.yaml, the
  CoM on its own level) and the paper's exact two levels.
- Ours vs pink (benchmarks/bench_controller.py): the DifferentialIkController
  LeafSystem tick against pink's posture target + configuration.update +
  solve_ik + integrate on the same URDF, tasks, gains, limits and upper-body
  reference motion, in the same process, pink with every qpsolvers backend
  installed. The target's row has both in alternating turns of 10 ticks
  (bench_controller.ours_vs_pink); the runs on their own follow it.
"""

from dataclasses import replace

import numpy as np

from .common import log, quiet, ratio, stats

TARGET_MEDIAN_MS = 2.0
TARGET_P99_MS = 5.0


def _stacks() -> dict[str, str]:
    from icub_teleop.control.controller import PAPER_STACK, load_controller_config

    return {"shipped": load_controller_config().stack, "paper": PAPER_STACK}


def chain_ticks(stack: str, repeats: int, end_s: float) -> dict:
    """Per-tick stage times [ms] of the fast path at the controller's own
    period (4 ms), pooled over `repeats` runs of the squat."""
    from icub_teleop.app.kinematic import (
        KinematicSetup,
        retarget_kinematic,
        with_periods,
    )
    from icub_teleop.app.scenario import load_scenario
    from icub_teleop.motion.synthetic import make_motion

    sc = load_scenario("squat")
    sc.controller = replace(sc.controller, stack=stack)
    T = sc.controller.period_s
    motion = make_motion("squat", height=sc.motion.height_m, rate_hz=sc.motion.rate_hz)
    setup = KinematicSetup.make(with_periods(sc, T))
    pooled: dict[str, list] = {}
    per_run = []
    for _ in range(repeats):
        r = retarget_kinematic(motion, sc, period_s=T, end_s=end_s, setup=setup)
        parts = {k: r[k][2:] for k in ("tick_ms", "tick_cpu_ms", "mapper_ms", "zmp_ms",
                                        "controller_ms", "jacobian_ms")}
        for i in range(r["level_ms"].shape[1]):
            parts[f"level{i + 1}_ms"] = r["level_ms"][2:, i]
        for k, v in parts.items():
            pooled.setdefault(k, []).extend(v.tolist())
        per_run.append(float(np.median(parts["tick_ms"])))
        held = int(r["controller_status"][-1, -2])
    out = {k: stats(v) for k, v in pooled.items()}
    out["tick_median_per_run_ms"] = stats(per_run)
    out["held_ticks_last_run"] = held
    out["levels"] = sum(1 for k in out if k.startswith("level"))
    return out


def run(quick: bool = False) -> dict:
    from icub_teleop.control.controller import load_controller_config

    from . import bench_controller

    ticks = 300 if quick else 1500
    repeats = 1 if quick else 3
    end_s = 2.5 if quick else 7.0
    rows, details = [], {"chain": {}, "ik": {}}
    with quiet():
        for name, stack in _stacks().items():
            log(f"tick: fast-path stages, {name} stack {stack}")
            details["chain"][name] = c = chain_ticks(stack, repeats, end_s)
            c["stack"] = stack
        try:
            import pink  # noqa: F401
            import qpsolvers

            backends = [b for b in ("daqp", "quadprog", "osqp", "proxqp", "clarabel")
                        if b in qpsolvers.available_solvers]
        except ImportError:
            backends = []
            log("tick: pink not installed (pip install -e '.[bench]'): no baseline")
        pink = {}
        for b in backends:
            log(f"tick: pink[{b}], {ticks} ticks")
            pink[b] = bench_controller.run_pink(ticks, b)
        details["ik_vs_pink"] = {}
        for name, stack in _stacks().items():
            log(f"tick: DifferentialIkController, {name} stack, {ticks} ticks")
            details["ik"][name] = bench_controller.run_ours(load_controller_config().solver,
                                                            ticks, stack=stack)
            if backends:
                log(f"tick: DifferentialIkController, {name} stack, and pink[{','.join(backends)}]"
                    f" in alternating turns of 10 ticks, {ticks} ticks each")
                details["ik_vs_pink"][name] = bench_controller.ours_vs_pink(ticks, backends, stack)
        details["pink"] = pink
    best = min(pink, key=lambda b: pink[b]["tick_ms"]["median"]) if pink else None
    details["pink_best_backend"] = best
    for name in _stacks():
        c = details["chain"][name]
        t = c["tick_ms"]
        L = c["levels"]
        rows.append(dict(group="1 controller tick", figure=f"tick, {name} stack ({L} levels): "
                         "mapper + ZMP + HQP", unit="ms", **_dist(t),
                         target=f"median <= {TARGET_MEDIAN_MS:g}, p99 <= {TARGET_P99_MS:g}",
                         met=t["median"] <= TARGET_MEDIAN_MS and t["p99"] <= TARGET_P99_MS,
                         miss=_miss(t)))
        rows.append(dict(group="1 controller tick", figure=f"  {name}: tick, thread CPU time",
                         unit="ms", **_dist(c["tick_cpu_ms"]),
                         note="wall p99 - CPU p99 = preemption by other jobs"))
        # hdaqp solves every level in one call, timed as level 1
        one_call = L > 1 and all(c[f"level{i + 1}_ms"]["p90"] == 0.0 for i in range(1, L))
        levels = ["level1_ms"] if one_call else [f"level{i + 1}_ms" for i in range(L)]
        for stage in ("mapper_ms", "zmp_ms", "controller_ms", "jacobian_ms", *levels):
            label = {"mapper_ms": "mapper", "zmp_ms": "ZMP (CoM, polygon, QP)",
                     "controller_ms": "controller (refs + HQP + integrate)",
                     "jacobian_ms": "  task Jacobians/errors"}.get(
                         stage, f"  HQP, all {L} levels (one DAQP call)" if one_call
                         else f"  HQP level {stage[5]}")
            rows.append(dict(group="1 controller tick", figure=f"  {name}: {label}", unit="ms",
                             **_dist(c[stage])))
        # the target's row: ours and pink alternating in the same process
        # (their sequential runs, above, can fall in phases of different speed)
        alt = details.get("ik_vs_pink", {}).get(name)
        ours = alt["ours"] if alt else details["ik"][name]["tick_ms"]
        row = dict(group="1 controller tick", figure=f"IK tick, {name} stack (LeafSystem)",
                   unit="ms", **_dist(ours))
        if alt:
            pk = alt["pink"]
            b_alt = min(pk, key=lambda b: pk[b]["median"])
            pb = pk[b_alt]
            r = ratio(ours, pb)
            row.update(baseline=f"pink[{b_alt}] {pb['median']:.3f} ms (alternating)", ratio=r,
                       target="ratio <= 1.0", met=r is not None and r <= 1.0,
                       miss=None if r is None or r <= 1.0 else f"{r:.2f}x pink[{b_alt}]")
            row["ratios_all_backends"] = {b: ratio(ours, p) for b, p in pk.items()}
        rows.append(row)
        if alt:
            ours_seq, pink_seq = details["ik"][name]["tick_ms"], pink[best]["tick_ms"]
            rows.append(dict(group="1 controller tick",
                             figure=f"  IK tick, {name} stack, run on its own", unit="ms",
                             **_dist(ours_seq),
                             baseline=f"pink[{best}] {pink_seq['median']:.3f} ms (own run)",
                             ratio=ratio(ours_seq, pink_seq)))
    for b, p in pink.items():
        rows.append(dict(group="1 controller tick", figure=f"  baseline pink[{b}], one weighted QP",
                         unit="ms", **_dist(p["tick_ms"])))
    return {"rows": rows, "details": details}


def _dist(s: dict) -> dict:
    return {k: s.get(k) for k in ("median", "p10", "p90", "p99", "n")}


def _miss(t: dict) -> str | None:
    out = []
    if t["median"] > TARGET_MEDIAN_MS:
        out.append(f"median +{t['median'] - TARGET_MEDIAN_MS:.2f} ms")
    if t["p99"] > TARGET_P99_MS:
        out.append(f"p99 +{t['p99'] - TARGET_P99_MS:.2f} ms")
    return ", ".join(out) or None
