"""5. Scaling: the controller tick against the number of tasks and of levels
(1 to 4), and recording load time and memory against its length (1 s to
10 min at 240 Hz).

- Tick: the DifferentialIkController LeafSystem on the upper-body reference
  motion of bench_controller.py, with stacks over controller.yaml's tasks;
  baseline the shipped stack in the same run.
- Load: synthetic MVNX files of each length (the synthetic squat tiled,
  written with icub_teleop.motion.mvnx.write_mvnx into a temporary folder),
  each loaded with load_motion in a fresh subprocess: wall time and the peak
  resident memory it adds (VmHWM after - before the load); baseline the
  1 s file. Per frame of recording: time and memory.
"""

import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from .common import log, quiet, ratio, stats

LEVEL_STACKS = {
    1: "(lFoot + rFoot + head + com + base + torso + lArm + rArm)",
    2: "(lFoot + rFoot + head) / (com + base + torso + lArm + rArm)",
    3: "(lFoot + rFoot + head) / com / (base + torso + lArm + rArm)",
    4: "(lFoot + rFoot + head) / com / base / (torso + lArm + rArm)",
}
TASK_STACKS = {
    3: "(lFoot + rFoot) / com",
    4: "(lFoot + rFoot) / (com + base)",
    5: "(lFoot + rFoot) / (com + base + torso)",
    6: "(lFoot + rFoot) / (com + base + torso + lArm)",
    7: "(lFoot + rFoot) / (com + base + torso + lArm + rArm)",
    8: "(lFoot + rFoot + head) / (com + base + torso + lArm + rArm)",
    10: "(lFoot + rFoot + head) / (com + base + torso + lArm + rArm + lLeg + rLeg)",
}
LENGTHS_S = (1.0, 10.0, 60.0, 600.0)

_LOADER = r"""
import json, sys, time
from icub_teleop.motion.load import load_motion
def hwm_kb():  # peak RSS of this process image (ru_maxrss keeps the parent's across exec)
    for line in open("/proc/self/status"):
        if line.startswith("VmHWM:"):
            return int(line.split()[1])
before = hwm_kb()
t = time.perf_counter()
m = load_motion(sys.argv[1])
dt = time.perf_counter() - t
after = hwm_kb()
arrays = sum(a.nbytes for a in (m.t, m.joint_angles, m.p_WS, m.quat_WS, m.p_WCoM))
print(json.dumps({"load_s": dt, "peak_rss_added_mb": (after - before) / 1024.0,
                  "arrays_mb": arrays / 2**20, "frames": m.num_samples}))
"""


def tick_scaling(ticks: int) -> dict:
    from icub_teleop.control.controller import load_controller_config

    from . import bench_controller

    solver = load_controller_config().solver
    out = {"levels": {}, "tasks": {}}
    for n, stack in LEVEL_STACKS.items():
        log(f"scaling: {n} level(s), {ticks} ticks")
        r = bench_controller.run_ours(solver, ticks, stack=stack)
        out["levels"][n] = {"stack": stack, "tick_ms": r["tick_ms"],
                            "levels_ms": r["levels_ms"]}
    for n, stack in TASK_STACKS.items():
        log(f"scaling: {n} tasks, {ticks} ticks")
        r = bench_controller.run_ours(solver, ticks, stack=stack)
        out["tasks"][n] = {"stack": stack, "tick_ms": r["tick_ms"]}
    return out


def tiled_motion(seconds: float, rate_hz: float = 240.0):
    """The synthetic squat repeated to `seconds` [s] at rate_hz [Hz]."""
    import dataclasses

    from icub_teleop.motion.synthetic import make_motion

    m = make_motion("squat", rate_hz=rate_hz)
    n = max(2, int(round(seconds * rate_hz)))
    idx = np.arange(n) % m.num_samples

    def pick(a):
        return None if a is None else a[idx]

    return dataclasses.replace(
        m, t=np.arange(n) / rate_hz, joint_angles=pick(m.joint_angles), p_WS=pick(m.p_WS),
        quat_WS=pick(m.quat_WS), p_WCoM=pick(m.p_WCoM), foot_contacts=pick(m.foot_contacts),
        source=f"synthetic:squat tiled to {seconds:g} s")


def load_scaling(lengths: tuple[float, ...], repeats: int) -> dict:
    from icub_teleop.motion.mvnx import write_mvnx

    out = {}
    env = dict(os.environ)
    here = str(Path(__file__).resolve().parents[1])
    env["PYTHONPATH"] = here + os.pathsep + env.get("PYTHONPATH", "")
    with tempfile.TemporaryDirectory(prefix="bench-mvnx-") as d:
        for L in lengths:
            path = Path(d) / f"squat_{L:g}s.mvnx"
            t = time.perf_counter()
            write_mvnx(tiled_motion(L), path)
            write_s = time.perf_counter() - t
            size_mb = path.stat().st_size / 2**20
            runs = []
            reps = repeats if L < 600 else max(1, repeats - 1)
            for _ in range(reps):
                log(f"scaling: load {L:g} s MVNX ({size_mb:.0f} MB) in a subprocess")
                p = subprocess.run([sys.executable, "-c", _LOADER, str(path)], env=env,
                                   capture_output=True, text=True, timeout=3600)
                if p.returncode != 0:
                    runs.append({"error": p.stderr[-500:]})
                    break
                runs.append(json.loads(p.stdout.strip().splitlines()[-1]))
            path.unlink()
            ok = [r for r in runs if "error" not in r]
            out[L] = {"file_mb": size_mb, "write_s": write_s, "runs": runs,
                      "load_s": stats([r["load_s"] for r in ok]),
                      "peak_rss_added_mb": stats([r["peak_rss_added_mb"] for r in ok]),
                      "arrays_mb": ok[0]["arrays_mb"] if ok else None,
                      "frames": ok[0]["frames"] if ok else None}
    return out


def run(quick: bool = False) -> dict:
    ticks = 200 if quick else 800
    lengths = LENGTHS_S[:3] if quick else LENGTHS_S
    repeats = 1 if quick else 3
    with quiet():
        ticks_d = tick_scaling(ticks)
        load_d = load_scaling(lengths, repeats)
    g = "5 scaling"
    rows = []
    base = ticks_d["levels"][3]["tick_ms"]
    for n, r in ticks_d["levels"].items():
        rows.append(dict(group=g, figure=f"tick, {n} level(s), 8 tasks", unit="ms",
                         **_dist(r["tick_ms"]), baseline="3 levels (shipped)",
                         ratio=ratio(r["tick_ms"], base)))
    for n, r in ticks_d["tasks"].items():
        rows.append(dict(group=g, figure=f"tick, {n} tasks, 2 levels", unit="ms",
                         **_dist(r["tick_ms"]), baseline="3 levels (shipped)",
                         ratio=ratio(r["tick_ms"], base)))
    b = load_d[lengths[0]]["load_s"]
    for L, r in load_d.items():
        rows.append(dict(group=g, figure=f"load {L:g} s MVNX ({r['frames']} frames, "
                         f"{r['file_mb']:.1f} MB)", unit="s", **_dist(r["load_s"]),
                         baseline=f"{lengths[0]:g} s file", ratio=ratio(r["load_s"], b),
                         note=f"+{r['peak_rss_added_mb']['median']:.0f} MB peak RSS, "
                              f"{r['arrays_mb']:.1f} MB arrays" if r["arrays_mb"] else None))
    return {"rows": rows, "details": {"tick": ticks_d, "load": load_d}}


def _dist(s: dict) -> dict:
    return {k: s.get(k) for k in ("median", "p10", "p90", "p99", "n")}
