"""In-process A/B of the controller tick: a git revision of the package
against the working tree (or against itself, A/A), in alternating turns of
ticks.

    .venv/bin/python -m benchmarks.ab_controller [--rev HEAD] [--aa | --against REV2]
                                  [--stack shipped|paper] [--ticks 1500] [--overshoot 0]
                                  [--repeats 1]

A is the revision --rev (a git revision, or `tree`), exported with its
models/ as the package `icub_teleop_a` (revision.py: either layout, flat or
subpackages); B is the working tree's icub_teleop (or with --against REV2
that revision, exported as `icub_teleop_b`), or with --aa a second copy of
A, so that the ratio shows the tool's own noise. Both run in one process:
each its own DifferentialIkController (its own controller.yaml) in a
Simulator on the same reference motion (bench_controller.controller_sim),
advanced in turns of 10 ticks, the order reversed every turn. Prints each
one's median tick, the ratio B / A, and the largest difference between their
commands (0: they compute the same). Runs one after the other on this
machine fall in phases of different speed; only a ratio measured this way
says whether a change is faster.
"""

import argparse
import statistics
import tempfile
from dataclasses import replace
from pathlib import Path

from . import revision
from .bench_controller import run_alternating


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    revision.add_ab_arguments(ap)
    ap.add_argument("--stack", choices=["shipped", "paper"], default="shipped")
    ap.add_argument("--ticks", type=int, default=1500)
    ap.add_argument("--overshoot", type=float, default=0.0,
                    help="reference motion past the joint ranges, as a fraction of each range")
    ap.add_argument("--repeats", type=int, default=1, help="A/B runs, each with new simulators")
    args = ap.parse_args(argv)
    with tempfile.TemporaryDirectory() as tmp:
        pa, pb, la, lb = revision.load_ab(args, Path(tmp))
        variants = {}
        for label, pkg in ((la, pa), (lb, pb)):
            cfg = revision.symbol(pkg, "load_controller_config")()
            if args.stack == "paper":
                cfg = replace(cfg, stack=revision.symbol(pkg, "PAPER_STACK"))
            variants[label] = {"cfg": cfg, "package": pkg}
        print(revision.describe_ab(args))
        print(f"{args.stack} stack, {args.ticks} ticks each, overshoot {args.overshoot}:")
        ratios = []
        for i in range(args.repeats):
            res = run_alternating(variants, args.ticks, overshoot=args.overshoot)
            a, b = res[la], res[lb]
            ratios.append(b["tick_ms"]["median"] / a["tick_ms"]["median"])
            for k, r in res.items():
                t = r["tick_ms"]
                print(f"  {k:>16}: tick median {t['median']:.3f} ms "
                      f"(p10 {t['p10']:.3f}, p90 {t['p90']:.3f})")
            print(f"  run {i + 1}: B / A tick {ratios[-1]:.3f}; largest command difference "
                  f"{b['max_command_difference']:.2e}", flush=True)
        if args.repeats > 1:
            print(f"  B / A tick over {args.repeats} runs: median "
                  f"{statistics.median(ratios):.3f} (min {min(ratios):.3f}, "
                  f"max {max(ratios):.3f})")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
