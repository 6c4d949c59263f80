"""The run log's size per hour of simulated time, by value type and zstd
level (not a test): a run folder's signals written again into a new
log.mcap for each variant, in chunks of its scenario's `log.chunk_s`, as a
run writes them.

    .venv/bin/python -m benchmarks.log_size RUN_DIR [--levels 2,6,9]

Variants: every channel float64 (bit for bit; only from a log that holds
every channel in float64, i.e. one written with `log.float32_signals: []`
or before that setting existed: float32-rounded values written as float64
compress better than the simulation's own), and the scenario's
`log.float32_signals` in float32 (the shipped default), each at every
level; the run's own log.mcap for reference. A run whose folder holds a
soak's live session (`python -m benchmarks.soak`) gives the figure that
docs/robustness.md reports against the target of 1 GB per hour.
"""

import argparse
import tempfile
from pathlib import Path

from icub_teleop.app.run_log import (
    LOG_FILE,
    ZSTD_LEVEL,
    RunLogWriter,
    read_run_log,
    write_signals,
)
from icub_teleop.app.scenario import load_scenario


def log_size_bytes(signals: dict, fields: dict, float32: set, chunk_s: float, level: int,
                   folder: Path) -> int:
    """The size [bytes] of signals written as a run writes them."""
    path = folder / f"{level}-{len(float32)}-{LOG_FILE}"
    writer = RunLogWriter(path, zstd_level=level)
    writer.add_signals({name: x.shape[0] for name, x in signals.items()
                        if not name.endswith(".t")}, fields, float32)
    write_signals(writer, signals, chunk_s)
    writer.close()
    size = path.stat().st_size
    path.unlink()
    return size


def main(argv=None) -> int:
    p = argparse.ArgumentParser(prog="python -m benchmarks.log_size", description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("run_dir")
    p.add_argument("--levels", default=f"2,{ZSTD_LEVEL},9", help="zstd levels")
    args = p.parse_args(argv)
    run = Path(args.run_dir)
    log = read_run_log(run / LOG_FILE)
    sc = load_scenario(str(run / "scenario.yaml"))
    t_end = log.t_end_s or 0.0
    if t_end <= 0:
        raise SystemExit(f"{run}: no samples in its log")
    per_hour = 3600.0 / t_end / 1e9
    print(f"| `python -m benchmarks.log_size {args.run_dir}` ({t_end:.1f} s simulated) "
          f"| zstd level | GB per simulated hour |")
    print("| --- | --- | --- |")
    print(f"| the run's own log.mcap | | {(run / LOG_FILE).stat().st_size * per_hour:.3f} |")
    variants = [("log.float32_signals in float32: " + ", ".join(sc.log.float32_signals),
                 set(sc.log.float32_signals))]
    stored32 = sorted(n for n, vt in log.value_types.items() if vt == "float32")
    if stored32:
        print(f"(no float64 variant: the log holds {', '.join(stored32)} in float32)")
    else:
        variants.insert(0, ("every channel float64", set()))
    with tempfile.TemporaryDirectory() as tmp:
        for label, f32 in variants:
            for level in (int(x) for x in args.levels.split(",")):
                size = log_size_bytes(log.signals, log.fields, f32, sc.log.chunk_s, level,
                                      Path(tmp))
                print(f"| {label} | {level} | {size * per_hour:.3f} |")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
