"""In-process A/B of the controller tick: a git revision of the package
against the working tree, in alternating turns of ticks.

    .venv/bin/python -m benchmarks.ab_controller [--rev HEAD] [--stack shipped|paper]
                                                 [--ticks 1500] [--overshoot 0.25]

The revision's icub_teleop/ and models/ are exported (git archive) into a
temporary folder as the package `icub_teleop_rev`, so both versions run in
one process: each its own DifferentialIkController (its own
controller.yaml) in a Simulator on the same reference motion
(bench_controller.controller_sim), advanced in turns of 10 ticks. Prints each
one's median tick and the ratio, and the largest difference between their
commands (0: the change computes the same). This is how the README's
"in-process A/B" figures of controller changes are measured: on this
machine, runs one after the other can fall in phases of different speed.
"""

import argparse
import shutil
import subprocess
import sys
import tempfile
from dataclasses import replace
from pathlib import Path

from .bench_controller import run_alternating

REPO = Path(__file__).resolve().parent.parent


def export_revision(rev: str, into: Path, folders: tuple = ("icub_teleop", "models")) -> str:
    """git archive `rev`'s `folders` (the package and its data) into `into`,
    the package renamed icub_teleop_rev; its module name. Revisions before
    the package imported itself only relatively (a8bc1ca) are made to by
    rewriting its absolute imports of itself."""
    archive = subprocess.run(["git", "-C", str(REPO), "archive", rev, *folders],
                             check=True, capture_output=True).stdout
    subprocess.run(["tar", "-x", "-C", str(into)], input=archive, check=True)
    shutil.move(str(into / "icub_teleop"), str(into / "icub_teleop_rev"))
    for f in (into / "icub_teleop_rev").rglob("*.py"):
        text = f.read_text()
        new = (text.replace("from icub_teleop.", "from icub_teleop_rev.")
               .replace('f"icub_teleop.motion.', 'f"icub_teleop_rev.motion.'))
        if new != text:
            f.write_text(new)
    return "icub_teleop_rev"


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--rev", default="HEAD", help="the revision to compare against (git)")
    ap.add_argument("--stack", choices=["shipped", "paper"], default="shipped")
    ap.add_argument("--ticks", type=int, default=1500)
    ap.add_argument("--overshoot", type=float, default=0.0,
                    help="reference motion past the joint ranges, as a fraction of each range")
    args = ap.parse_args(argv)
    with tempfile.TemporaryDirectory() as tmp:
        package = export_revision(args.rev, Path(tmp))
        sys.path.insert(0, tmp)
        variants = {}
        for label, pkg in ((args.rev, package), ("working tree", "icub_teleop")):
            dk = __import__(f"{pkg}.diff_ik_controller", fromlist=["load_controller_config"])
            cfg = dk.load_controller_config()
            if args.stack == "paper":
                cfg = replace(cfg, stack=dk.PAPER_STACK)
            variants[label] = {"cfg": cfg, "package": pkg}
        res = run_alternating(variants, args.ticks, overshoot=args.overshoot)
    a, b = (res[k] for k in variants)
    print(f"{args.stack} stack, {args.ticks} ticks each, overshoot {args.overshoot}:")
    for k, r in res.items():
        t = r["tick_ms"]
        print(f"  {k:>14}: tick median {t['median']:.3f} ms (p10 {t['p10']:.3f}, p90 {t['p90']:.3f})")
    print(f"  working tree / {args.rev}: {b['tick_ms']['median'] / a['tick_ms']['median']:.3f}; "
          f"largest command difference {b['max_command_difference']:.2e}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
