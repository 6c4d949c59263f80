"""In-process A/B of the kinematic fast path's frames per second: a git
revision of the package against the working tree (or against itself,
A/A), in alternating runs over one recording.

    .venv/bin/python -m benchmarks.ab_kinematic [--rev HEAD] [--aa | --against REV2]
                                 [--source PATH] [--repeats 10]

A is the revision --rev (a git revision, or `tree`), exported with its
models/ and diagrams/ as the package `icub_teleop_a` (revision.py: either
layout, flat or subpackages); B is the working tree's icub_teleop (or with
--against REV2 that revision, exported as `icub_teleop_b`), or with --aa a
second copy of A, so that the ratio shows the tool's own noise. Each
retargets the recording with its own fast path (retarget_kinematic, what
`icub-teleop run replay --kinematic` runs) as bench_kinematic measures it:
the replay scenario, double support (support phases off), one tick per frame
at the recording's rate, no lead-in, the setup made once and timed apart.
The runs alternate A, B, B, A, ... so that both see the same machine. Prints
each one's frames per wall second and per CPU second of the thread (median
over the runs; the CPU figure moves less with the other jobs on the
machine), the ratio B / A of each (the median of the ratios of neighbouring
runs; above 1: B is faster), and the largest difference of their commands
(0: they compute the same).
"""

import argparse
import statistics
import tempfile
import time
from pathlib import Path

import numpy as np

from . import revision
from .common import quiet

KICKING = Path("/work/shared/data/mvnx/inria_7x10_kicking-003.mvnx")


class FastPath:
    """`package`'s fast path on `source`, set up once."""

    def __init__(self, package: str, source: str) -> None:
        sc = revision.symbol(package, "load_scenario")("replay")
        sc.motion.source = source
        sc.requires_input = False
        sc.support_phase.enabled = False
        self.scenario = sc
        self.motion = revision.symbol(package, "load_motion")(
            source, height=sc.motion.height_m, rate_hz=sc.motion.rate_hz)
        self.period_s = 1.0 / self.motion.rate_hz
        self.end_s = float(self.motion.t[-1] - self.motion.t[0])
        self.setup = revision.symbol(package, "KinematicSetup").make(
            revision.symbol(package, "with_periods")(sc, self.period_s))
        self.retarget = revision.symbol(package, "retarget_kinematic")

    def run(self) -> tuple[float, float, np.ndarray]:
        """(frames per wall second, per CPU second of the thread, the
        commands q_cmd of every tick)."""
        t0, c0 = time.perf_counter(), time.thread_time()
        r = self.retarget(self.motion, self.scenario, period_s=self.period_s, end_s=self.end_s,
                          setup=self.setup, shift=False)
        wall, cpu = time.perf_counter() - t0, time.thread_time() - c0
        frames = len(r["t"]) - 1
        return frames / wall, frames / cpu, np.asarray(r["q_cmd"])


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    revision.add_ab_arguments(ap)
    ap.add_argument("--source", default=str(KICKING) if KICKING.is_file() else "synthetic:squat",
                    help="the recording (default: the real 240 Hz kicking take)")
    ap.add_argument("--repeats", type=int, default=10, help="runs of each")
    args = ap.parse_args(argv)
    with tempfile.TemporaryDirectory() as tmp, quiet():
        pa, pb, la, lb = revision.load_ab(args, Path(tmp))
        paths = {la: FastPath(pa, args.source), lb: FastPath(pb, args.source)}
        fps = {k: [] for k in paths}
        cpu_fps = {k: [] for k in paths}
        first = {}
        labels = list(paths)
        for i in range(args.repeats):
            for k in (labels if i % 2 == 0 else labels[::-1]):
                f, fc, q = paths[k].run()
                fps[k].append(f)
                cpu_fps[k].append(fc)
                first.setdefault(k, q)
    qa, qb = first[la], first[lb]
    d = float(np.abs(qa - qb).max()) if qa.shape == qb.shape else float("inf")
    print(revision.describe_ab(args))
    print(f"{args.source}: {paths[la].motion.num_samples} frames at "
          f"{paths[la].motion.rate_hz:g} Hz, {args.repeats} runs each:")
    for k in labels:
        v, c = fps[k], cpu_fps[k]
        print(f"  {k:>16}: {statistics.median(v):.1f} frames/s (min {min(v):.1f}, "
              f"max {max(v):.1f}); per CPU second {statistics.median(c):.1f}")
    for what, f in (("frames/s", fps), ("frames per CPU second", cpu_fps)):
        pair = [b / a for a, b in zip(f[la], f[lb])]
        print(f"  B / A {what}: {statistics.median(pair):.3f} (run by run: "
              f"{', '.join(f'{x:.3f}' for x in pair)})")
    print(f"  largest command difference {d:.2e}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
