"""How often the HQP's default solver hands a tick to its fallback, and what
the fallback costs: the controller's tick (control.differential_ik, the
shipped controller.yaml) under the random references of
tests/test_diff_ik_controller.py's limits test, over many seeds.

Each case: joint references up to `beyond` rad past the ranges and rates up
to `rate_factor` x the speed limits, a CoM reference up to 0.3 m off and a
random base reference, new every 10 ticks, 30 ticks from the start posture
(open loop, as the LeafSystem). Counted per tick: solved by hdaqp (DAQP's
hierarchical mode, one call), or handed to the per-level cascade (DAQP per
level, Clarabel for a level DAQP reports infeasible); levels no solver
solved (kept the level above's optimum); held ticks; and the tick time of
each kind [ms] (the figures move with the machine's load: compare kinds
within one run).

    .venv/bin/python -m benchmarks.bench_hqp_fallback [--cases 300] [--seed 12345]
"""

import argparse
import time

import numpy as np

from icub_teleop.control.controller import load_controller_config, make_differential_ik
from icub_teleop.control.differential_ik import DifferentialIkInputs
from icub_teleop.robot.station import MakeKinematicPlant

from .common import stats


def sweep(cases: int, seed: int) -> dict:
    plant, icub = MakeKinematicPlant()
    ik = make_differential_ik(plant, icub, load_controller_config())
    lo, hi, vmax = icub.q_lower, icub.q_upper, icub.v_limit
    master = np.random.default_rng(seed)
    counts = {"ticks": 0, "hdaqp": 0, "cascade": 0, "degraded_levels": 0, "held": 0}
    ms = {"hdaqp": [], "cascade": []}
    for _ in range(cases):
        rng = np.random.default_rng(int(master.integers(0, 2**32 - 1)))
        beyond, rate_factor = master.uniform(0.0, 2.0), master.uniform(0.0, 20.0)
        state = ik.initial_state(None)
        inputs = DifferentialIkInputs()
        for k in range(30):
            if k % 10 == 0:
                inputs.q_desired = rng.uniform(lo - beyond, hi + beyond)
                inputs.q_desired_rate = rng.uniform(-1, 1, 32) * rate_factor * vmax
                inputs.p_WCoM_ref = rng.uniform(-0.3, 0.3, 2)
                inputs.v_WCoM_ref = rng.uniform(-1, 1, 2)
                inputs.base_ref = np.array([rng.uniform(0.4, 0.7), *rng.uniform(-0.5, 0.5, 2),
                                            np.pi + rng.uniform(-1, 1)])
            t0 = time.perf_counter()
            state, res = ik.tick(state, inputs, k * ik.dt)
            dt_ms = (time.perf_counter() - t0) * 1e3
            counts["ticks"] += 1
            if res is None or not res.success:
                counts["held"] += 1
                continue
            kind = "cascade" if res.fallback.any() else "hdaqp"
            counts[kind] += 1
            counts["degraded_levels"] += int(res.degraded.sum())
            ms[kind].append(dt_ms)
    return {"counts": counts, "tick_ms": {k: stats(v) for k, v in ms.items()}}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--cases", type=int, default=300)
    ap.add_argument("--seed", type=int, default=12345)
    args = ap.parse_args(argv)
    r = sweep(args.cases, args.seed)
    c = r["counts"]
    print(f"{args.cases} cases, {c['ticks']} ticks: solved by hdaqp {c['hdaqp']}, handed to the "
          f"cascade {c['cascade']} ({100.0 * c['cascade'] / max(c['ticks'], 1):.1f} %), levels "
          f"no solver solved {c['degraded_levels']}, held {c['held']}")
    for kind, s in r["tick_ms"].items():
        if s["n"]:
            print(f"  tick [ms], {kind:>7}: median {s['median']:.3f}, p90 {s['p90']:.3f}, "
                  f"max {s['max']:.3f} (n {s['n']})")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
