"""Micro benchmark of the ZMP corrector (eq. 13): its QP per solver, why the
solver's point is polished, and the whole tick, optionally A/B against a
git revision in this one process.

    .venv/bin/python -m benchmarks.bench_zmp [--repeat N] [--rev REV] [--ab-rounds N]

1. Records the QP of every tick of a few CoM references (balanced sway,
   exaggerated hip roll, fall back past the heels) on iCub-sized double
   support with the feet rotated 20° (capture constraint on), then replays
   the same problems through ZmpQp with each solver of zmp_qp.SOLVERS
   (DAQP; Clarabel through MathematicalProgram), the solver run on every
   tick: the per-tick time distribution (p10, median, p90, max) [µs] and
   the failures.
2. The solvers' own points before the polish, on the recorded ticks with a
   binding row and on random badly conditioned QPs (random polygons,
   Q = L Lᵀ + 1e-3 I with L up to 10, as tests/test_zmp.py draws them): how
   far outside the polygon they are (max of G x − h) and how far from the
   rows the polished answer binds (|g·x − h|) [m]. The polished point is
   feasible to 1e-12 m and on its binding rows to rounding.
3. Robustness: random minimum-jerk CoM references with a swinging CoM
   height, on double and single support with a 2 cm margin all round (the
   shipped sideways margin leaves no area of one sole); held ticks per
   solver.
4. The whole ZmpCorrection.tick (QP + LIPM bookkeeping) per solver [µs].
5. With --rev: the working tree's ZmpCorrection.tick against REV's (git
   archive into a temporary package, benchmarks/revision.py), in
   alternating turns of ticks over the references of 1 (default config)
   and 3 (its config): each one's median tick, the ratio, and the largest
   difference between their states (0: the same outputs, bit for bit).
"""

import argparse
import importlib
import logging
import tempfile
import time
from pathlib import Path

import daqp
import numpy as np
from pydrake.solvers import ClarabelSolver, MathematicalProgram

from icub_teleop.balance.correction import ZmpCorrection
from icub_teleop.balance.corrector import ZmpCorrectorConfig
from icub_teleop.balance.zmp_qp import SOLVERS, ZmpQp
from icub_teleop.errors import DegeneratePolygonError
from icub_teleop.geometry.polygon import convex_hull, rect_corners, shrink

from . import revision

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


# the robustness cases' config: a 2 cm margin all round (tests/zmp_test_helpers.py)
ROBUSTNESS_MARGINS = {"margin_m": 0.02, "margin_y_m": -1.0}


def _random_cases(n: int = 30, seed: int = 5) -> list[tuple]:
    """(polygon, desired CoM (N, 2), CoM height (N,)) of n random
    minimum-jerk references (±0.4 m, moves of 0.05-1 s) on three polygons,
    the CoM height swinging 0.42-0.50 m."""
    rng = np.random.default_rng(seed)
    polys = [_polygon(), convex_hull(rect_corners([0.0, 0.07], (0.12, 0.05), 0.17)),
             convex_hull(np.vstack([rect_corners([0.0, 0.07], (0.12, 0.05)),
                                    rect_corners([0.0, -0.07], (0.12, 0.05))]))]
    cases = []
    for i in range(n):
        poly = polys[i % 3]
        k = int(rng.integers(2, 7))
        W = rng.uniform(-0.4, 0.4, size=(k, 2))
        W[0] = poly.vertices.mean(axis=0)
        segs = [np.repeat(W[:1], 25, axis=0)]
        for a, b, dur in zip(W[:-1], W[1:], rng.uniform(0.05, 1.0, size=k - 1)):
            s_ = np.linspace(0, 1, max(2, int(dur / T)) + 1)[1:, None]
            segs.append(a + (10 * s_**3 - 15 * s_**4 + 6 * s_**5) * (b - a))
        segs.append(np.repeat(W[-1:], 125, axis=0))
        D = np.vstack(segs)
        h = 0.46 + 0.04 * np.sin(2 * np.pi * rng.uniform(0.1, 1.0) * T * np.arange(len(D)))
        cases.append((poly, D, h))
    return cases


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


def _rows(A, b, Ac, bc) -> tuple[np.ndarray, np.ndarray]:
    G = A if Ac is None else np.vstack([A, Ac])
    return np.array(G, float), np.array(b if bc is None else np.r_[b, bc], float)


def _stats(x_s: np.ndarray) -> str:
    us = 1e6 * np.asarray(x_s)
    p10, p50, p90 = np.percentile(us, [10, 50, 90])
    return f"p10 {p10:7.1f}  median {p50:7.1f}  p90 {p90:7.1f}  max {us.max():8.1f}"


def _raw_solvers(rows: int):
    """The solvers' own points, no polish: {name: solve(Q, q, G, h) -> x or None}."""
    prog = MathematicalProgram()
    p = prog.NewContinuousVariables(2)
    cost = prog.AddQuadraticCost(np.eye(2), np.zeros(2), 0.0, p, is_convex=True)
    con = prog.AddLinearConstraint(np.zeros((rows, 2)), np.full(rows, -np.inf), np.ones(rows), p)
    clarabel = ClarabelSolver()

    def solve_daqp(Q, q, G, h):
        x, _, flag, _ = daqp.solve(np.array(Q, float), np.array(q, float), G, h,
                                   np.full(len(h), -1e30), np.zeros(len(h), np.int32))
        return np.asarray(x) if flag == 1 else None

    def solve_clarabel(Q, q, G, h):
        GG, hh = np.zeros((rows, 2)), np.ones(rows)
        GG[:len(h)], hh[:len(h)] = G, h
        cost.evaluator().UpdateCoefficients(Q, q, 0.0, True)
        con.evaluator().UpdateCoefficients(GG, np.full(rows, -np.inf), hh)
        r = clarabel.Solve(prog, None, None)
        return r.GetSolution(p) if r.is_success() else None

    return {"daqp": solve_daqp, "clarabel": solve_clarabel}


def _ill_conditioned(n: int, seed: int = 0) -> list[tuple]:
    """n random QPs as tests/test_zmp.py draws them: a random polygon (3-12
    points in ±0.3 m, at least a 1 mm disc inside), Q = L Lᵀ + 1e-3 I, a
    target in ±2 m."""
    rng = np.random.default_rng(seed)
    out = []
    while len(out) < n:
        pts = rng.uniform(-0.3, 0.3, size=(int(rng.integers(3, 13)), 2))
        try:
            P = convex_hull(pts)
            shrink(P, 1e-3)
        except DegeneratePolygonError:
            continue
        if P.num_edges > 16:
            continue
        L = np.array([[rng.uniform(0.1, 10), 0.0], [rng.uniform(-5, 5), rng.uniform(0.1, 10)]])
        Q = L @ L.T + 1e-3 * np.eye(2)
        out.append((Q, -Q @ rng.uniform(-2, 2, 2), P.A, P.b, None, None))
    return out


def polish_report(sets: dict[str, list[tuple]], max_edges: int) -> None:
    """Section 2 of the module docstring."""
    raw = _raw_solvers(2 * max_edges)
    exact = ZmpQp("daqp", max_edges)
    print("the solvers' points before the polish, on the QPs with a binding row [m]: "
          "max (G x - h) outside, max |g.x - h| on the polished answer's binding rows")
    for label, probs in sets.items():
        cells, n = [], 0
        results = {name: [0.0, 0.0, 0] for name in raw}
        polished = [0.0, 0.0]
        for Q, q, A, b, Ac, bc in probs:
            sol = exact.solve(Q, q, A, b, Ac, bc)
            if not sol.constraint_active:
                continue
            n += 1
            G, h = _rows(A, b, Ac, bc)
            r = G @ sol.p_WZmp - h
            on = np.abs(r) < 1e-9  # the rows the exact answer binds
            polished = [max(polished[0], float(r.max())), max(polished[1], float(np.abs(r[on]).max()))]
            for name, solve in raw.items():
                x = solve(Q, q, G, h)
                if x is None:
                    results[name][2] += 1
                    continue
                rx = G @ x - h
                results[name][0] = max(results[name][0], float(rx.max()))
                results[name][1] = max(results[name][1], float(np.abs(rx[on]).max()))
        for name, (out, bind, fails) in results.items():
            cells.append(f"{name} {out:8.1e} {bind:8.1e} (failed {fails})")
        print(f"  {label} ({n} QPs): " + "; ".join(cells)
              + f"; polished {polished[0]:8.1e} {polished[1]:8.1e}")


def _load_revision(rev: str, tmp: Path):
    """(ZmpCorrection, ZmpCorrectorConfig) of git revision `rev`, in the
    flat (zmp.py), the first subpackage (balance/zmp.py) or this layout."""
    package = revision.load(rev, "icub_teleop_rev", tmp)
    found = {}
    for module in ("balance.correction", "balance.corrector", "balance.zmp", "zmp"):
        try:
            m = importlib.import_module(f"{package}.{module}")
        except ImportError:
            continue
        for name in ("ZmpCorrection", "ZmpCorrectorConfig"):
            if name not in found and hasattr(m, name):
                found[name] = getattr(m, name)
    return found["ZmpCorrection"], found["ZmpCorrectorConfig"]


def ab_tick(rev: str, rounds: int, chunk: int = 50) -> None:
    """Section 5 of the module docstring."""
    cases = ([(_polygon(), D, H_COM, {}) for D in _references().values()]
             + [(*c, ROBUSTNESS_MARGINS) for c in _random_cases()])
    with tempfile.TemporaryDirectory() as tmp:
        Rev, RevConfig = _load_revision(rev, Path(tmp))
        sides = {rev: (Rev, RevConfig), "working tree": (ZmpCorrection, ZmpCorrectorConfig)}
        times = {k: [] for k in sides}
        worst = 0.0
        ticks = 0
        for r in range(rounds):
            for poly, D, h, kw in cases:
                hh = np.broadcast_to(h, (len(D),))
                corr = {k: C(Cfg(**kw)) for k, (C, Cfg) in sides.items()}
                state = {k: corr[k].initial_state(D[0]) for k in sides}
                order = list(sides) if r % 2 == 0 else list(sides)[::-1]
                for i0 in range(0, len(D), chunk):
                    for k in order:
                        c, s, tk = corr[k], state[k], times[k]
                        for n in range(i0, min(i0 + chunk, len(D))):
                            m = np.r_[0.0, 0.0, hh[n], 0.0, 0.0, 0.0]
                            t0 = time.perf_counter()
                            s = c.tick(s, D[n], m, poly)
                            tk.append(time.perf_counter() - t0)
                        state[k] = s
                    # the states after the same ticks (solve_time_ms, entry 12, aside)
                    a, b = (state[k].to_vector() for k in sides)
                    keep = np.arange(a.size) != 12
                    worst = max(worst, float(np.max(np.abs(a[keep] - b[keep]))))
                ticks += len(D)
    med = {k: float(np.median(v)) * 1e6 for k, v in times.items()}
    print(f"A/B ZmpCorrection.tick, {ticks} ticks each in turns of {chunk}:")
    for k in sides:
        print(f"  {k:>14}: {_stats(np.array(times[k]))}")
    print(f"  working tree / {rev}: {med['working tree'] / med[rev]:.3f}; "
          f"largest state difference {worst:.1e}")


def main(argv=None) -> int:
    for name in ("icub_teleop", "icub_teleop_rev"):  # held ticks are counted
        logging.getLogger(name).setLevel(logging.ERROR)
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeat", type=int, default=2, help="passes over the recorded ticks")
    ap.add_argument("--rev", default="", help="also A/B the tick against this git revision")
    ap.add_argument("--ab-rounds", type=int, default=4, help="passes of the A/B")
    args = ap.parse_args(argv)

    cfg = ZmpCorrectorConfig()
    probs = _record(cfg)
    exact = ZmpQp("daqp", cfg.max_polygon_edges)
    n_active = sum(exact.solve(*p).constraint_active for p in probs)
    print(f"{len(probs)} recorded ticks ({n_active} with an active constraint), "
          f"{cfg.max_polygon_edges * 2} constraint rows, polygon {_polygon().num_edges} edges; "
          f"times per tick [us], the solver run on every tick")
    for name in SOLVERS:
        qp = ZmpQp(name, cfg.max_polygon_edges, skip_unconstrained=False)
        times, fails = [], 0
        for _ in range(args.repeat):
            for p in probs:
                t0 = time.perf_counter()
                sol = qp.solve(*p)
                times.append(time.perf_counter() - t0)
                fails += not sol.ok
        print(f"  {name:10s} {_stats(np.array(times))}  failed {fails}")

    polish_report({"recorded ticks": probs, "badly conditioned": _ill_conditioned(20000)},
                  cfg.max_polygon_edges)

    cases = _random_cases()
    print(f"robustness: {len(cases)} random min-jerk CoM references (±0.4 m, moves of "
          "0.05-1 s) on three polygons, CoM height swinging 0.42-0.50 m, 2 cm margins; "
          "held ticks per solver")
    for name in SOLVERS:
        corr = ZmpCorrection(ZmpCorrectorConfig(solver=name, **ROBUSTNESS_MARGINS))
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
    for name in SOLVERS:
        corr = ZmpCorrection(ZmpCorrectorConfig(solver=name))
        times = []
        for D in _references().values():
            s = corr.initial_state(D[0])
            m = np.r_[0.0, 0.0, H_COM, 0.0, 0.0, 0.0]
            for d in D:
                t0 = time.perf_counter()
                s = corr.tick(s, d, m, poly)
                times.append(time.perf_counter() - t0)
        print(f"  {name:10s} {_stats(np.array(times))}  fallbacks {s.fallback_count}")

    if args.rev:
        ab_tick(args.rev, args.ab_rounds)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
