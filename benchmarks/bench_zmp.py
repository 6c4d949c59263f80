"""Micro benchmark of the ZMP corrector's QP (eq. 13), per tick, per solver.

Records the QP of every tick of a few CoM references (balanced sway,
exaggerated hip roll, fall back past the heels) on iCub-sized double support
with the feet rotated 20° (capture constraint on), then replays the same
problems, in this one process, through ZmpQp with DAQP and each Drake solver
(UpdateCoefficients + Solve + exact polish) and through the closed-form
enumeration oracle. Prints the per-tick time distribution (p10, median,
p90, max) [µs], the disagreement with the oracle [m] and the failures, and
the time of a whole ZmpCorrection.tick per solver.

    .venv/bin/python benchmarks/bench_zmp.py [--repeat N]
"""

from __future__ import annotations

import argparse
import logging
import time

import numpy as np

from icub_teleop.balance.zmp import (
    SOLVERS,
    ZmpCorrection,
    ZmpCorrectorConfig,
    ZmpQp,
    solve_qp2_exact,
)
from icub_teleop.geometry.polygon import convex_hull, rect_corners

T = 0.004
H_COM = 0.48


def _polygon():
    yaw = np.deg2rad(20.0)
    return convex_hull(np.vstack([rect_corners([0.0, 0.07], (0.12, 0.05), yaw),
                                  rect_corners([0.0, -0.07], (0.12, 0.05), -yaw)]))


def _references() -> dict[str, np.ndarray]:
    t = np.arange(0.0, 4.0, T)
    ramp = np.clip((t - 0.5) / 1.2, 0.0, 1.0)
    return {
        "balanced": np.c_[0.01 * (1 - np.cos(np.pi * t)), 0.02 * (1 - np.cos(2 * np.pi * 0.4 * t))],
        "hip_roll_x1.6": np.c_[0 * t, 1.6 * 0.064 * np.sin(2 * np.pi * t / 2.6) * np.minimum(t, 1.0)],
        "fall_back": np.c_[-0.14 * (3 * ramp**2 - 2 * ramp**3), 0 * t],
    }


class _Recorder(ZmpQp):
    """ZmpQp that also keeps the arguments of every solve."""

    def __init__(self, *a, **k):
        super().__init__(*a, **k)
        self.problems: list[tuple] = []

    def solve(self, Q, q, A, b, A_cap=None, b_cap=None):
        self.problems.append((Q.copy(), q.copy(), A.copy(), b.copy(),
                              None if A_cap is None else A_cap.copy(),
                              None if b_cap is None else b_cap.copy()))
        return super().solve(Q, q, A, b, A_cap, b_cap)


def _record(cfg: ZmpCorrectorConfig) -> list[tuple]:
    poly = _polygon()
    probs: list[tuple] = []
    for D in _references().values():
        corr = ZmpCorrection(cfg)
        corr.qp = _Recorder(cfg.solver, cfg.max_polygon_edges, cfg.solver_options)
        s = corr.initial_state(D[0])
        m = np.r_[0.0, 0.0, H_COM, 0.0, 0.0, 0.0]
        for d in D:
            s = corr.tick(s, d, m, poly)
        probs += corr.qp.problems
    return probs


def _stats(x_s: np.ndarray) -> str:
    us = 1e6 * np.asarray(x_s)
    p10, p50, p90 = np.percentile(us, [10, 50, 90])
    return f"p10 {p10:7.1f}  median {p50:7.1f}  p90 {p90:7.1f}  max {us.max():8.1f}"


def main() -> None:
    logging.getLogger("icub_teleop.balance.zmp").setLevel(logging.ERROR)  # held ticks are counted
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeat", type=int, default=2, help="passes over the recorded ticks")
    args = ap.parse_args()

    cfg = ZmpCorrectorConfig()
    probs = _record(cfg)
    exact = []
    for Q, q, A, b, Ac, bc in probs:
        G = A if Ac is None else np.vstack([A, Ac])
        h = b if bc is None else np.r_[b, bc]
        exact.append(solve_qp2_exact(Q, q, G, h)[0])
    exact = np.array(exact)
    n_active = sum(1 for (Q, q, A, b, Ac, bc), x in zip(probs, exact)
                   if np.linalg.norm(x - np.linalg.solve(Q, -q)) > 1e-12)
    print(f"{len(probs)} recorded ticks ({n_active} with an active constraint), "
          f"{cfg.max_polygon_edges * 2} constraint rows, polygon {_polygon().num_edges} edges; "
          f"times per tick [us]")

    names = [n for n in SOLVERS if SOLVERS[n] is None  # daqp: not a Drake solver
             or (SOLVERS[n]().available() and SOLVERS[n]().enabled())]
    for name in names:
        qp = ZmpQp(name, cfg.max_polygon_edges, skip_unconstrained=False)  # the solver, every tick
        times, err, fails, unpolished = [], 0.0, 0, 0
        for _ in range(args.repeat):
            for (Q, q, A, b, Ac, bc), x_ref in zip(probs, exact):
                t0 = time.perf_counter()
                sol = qp.solve(Q, q, A, b, Ac, bc)
                times.append(time.perf_counter() - t0)
                if not sol.ok:
                    fails += 1
                    continue
                unpolished += not sol.polished
                err = max(err, float(np.max(np.abs(sol.p_WZmp - x_ref))))
        print(f"  {name:10s} {_stats(np.array(times))}  |p - exact| max {err:.1e} m  "
              f"failed {fails}  unpolished {unpolished}")

    times = []
    for _ in range(args.repeat):
        for Q, q, A, b, Ac, bc in probs:
            G = A if Ac is None else np.vstack([A, Ac])
            h = b if bc is None else np.r_[b, bc]
            t0 = time.perf_counter()
            solve_qp2_exact(Q, q, G, h)
            times.append(time.perf_counter() - t0)
    print(f"  {'closed-form enumeration (oracle, no MathematicalProgram)':10s}\n"
          f"  {'':10s} {_stats(np.array(times))}")

    print("robustness: 30 random min-jerk CoM references (±0.4 m, moves of 0.05-1 s) on the "
          "three polygons, CoM height swinging 0.42-0.50 m; fallbacks (held ticks) per solver")
    rng = np.random.default_rng(5)
    cases = []
    polys = [_polygon(), convex_hull(rect_corners([0.0, 0.07], (0.12, 0.05), 0.17)),
             convex_hull(np.vstack([rect_corners([0.0, 0.07], (0.12, 0.05)),
                                    rect_corners([0.0, -0.07], (0.12, 0.05))]))]
    for i in range(30):
        poly = polys[i % 3]
        n = int(rng.integers(2, 7))
        W = rng.uniform(-0.4, 0.4, size=(n, 2))
        W[0] = poly.vertices.mean(axis=0)
        segs = [np.repeat(W[:1], 25, axis=0)]
        for a, b, dur in zip(W[:-1], W[1:], rng.uniform(0.05, 1.0, size=n - 1)):
            s_ = np.linspace(0, 1, max(2, int(dur / T)) + 1)[1:, None]
            segs.append(a + (10 * s_**3 - 15 * s_**4 + 6 * s_**5) * (b - a))
        segs.append(np.repeat(W[-1:], 125, axis=0))
        D = np.vstack(segs)
        h = 0.46 + 0.04 * np.sin(2 * np.pi * rng.uniform(0.1, 1.0) * T * np.arange(len(D)))
        cases.append((poly, D, h))
    for name in names:
        corr = ZmpCorrection(ZmpCorrectorConfig(solver=name))
        held = ticks = 0
        for poly, D, h in cases:
            s = corr.initial_state(D[0])
            for d, hn in zip(D, h):
                s = corr.tick(s, d, np.r_[0.0, 0.0, hn, 0.0, 0.0, 0.0], poly)
            held += s.fallback_count
            ticks += len(D)
        print(f"  {name:10s} held {held} of {ticks} ticks")

    print("whole ZmpCorrection.tick (QP + LIPM bookkeeping) [us]")
    poly = _polygon()
    for name in names:
        c = ZmpCorrectorConfig(solver=name)
        corr = ZmpCorrection(c)
        times = []
        for D in _references().values():
            s = corr.initial_state(D[0])
            m = np.r_[0.0, 0.0, H_COM, 0.0, 0.0, 0.0]
            for d in D:
                t0 = time.perf_counter()
                s = corr.tick(s, d, m, poly)
                times.append(time.perf_counter() - t0)
        print(f"  {name:10s} {_stats(np.array(times))}  fallbacks {s.fallback_count}")


if __name__ == "__main__":
    main()
