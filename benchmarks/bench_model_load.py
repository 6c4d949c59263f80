"""Model loading: the first load into an empty mesh cache (COLLADA -> OBJ
conversion) against later loads from the cache, in one process.

    python -m benchmarks.bench_model_load [--repeats N]
"""

import argparse
import os
import tempfile
import time

import numpy as np


def _load_once():
    from pydrake.geometry import SceneGraph
    from pydrake.multibody.plant import MultibodyPlant

    from icub_teleop.robot.icub import AddIcub, load_robot_config

    plant = MultibodyPlant(0.001)
    sg = SceneGraph()
    plant.RegisterAsSourceForSceneGraph(sg)
    t0 = time.perf_counter()
    AddIcub(plant, sg, load_robot_config())
    plant.Finalize()
    return time.perf_counter() - t0


def run(repeats: int = 5) -> dict:
    cold, warm = [], []
    for _ in range(repeats):
        with tempfile.TemporaryDirectory() as d:
            os.environ["ICUB_TELEOP_CACHE"] = d
            cold.append(_load_once())
            warm.extend(_load_once() for _ in range(3))
    os.environ.pop("ICUB_TELEOP_CACHE", None)

    def stats(x):
        x = np.asarray(x) * 1e3
        return {"median_ms": float(np.median(x)), "p10_ms": float(np.percentile(x, 10)),
                "p90_ms": float(np.percentile(x, 90)), "n": len(x)}

    c, w = stats(cold), stats(warm)
    return {"first_load": c, "cached_load": w,
            "ratio_cached_over_first": w["median_ms"] / c["median_ms"]}


if __name__ == "__main__":
    ap = argparse.ArgumentParser()
    ap.add_argument("--repeats", type=int, default=3)
    r = run(ap.parse_args().repeats)
    for k in ("first_load", "cached_load"):
        s = r[k]
        print(f"{k:12s} median {s['median_ms']:8.1f} ms  p10 {s['p10_ms']:8.1f}  p90 {s['p90_ms']:8.1f}  (n={s['n']})")
    print(f"cached / first = {r['ratio_cached_over_first']:.3f}")
