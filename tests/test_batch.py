"""`icub-teleop batch` (app/batch.py): real takes on a real Dask LocalCluster
of worker processes on loopback, compared with serial runs of the same takes.

The kinematic story runs as one test (one cluster, one set of runs): four
inputs, three real takes of ../shared/data windowed to their first 0.5 s and
one corrupt file (a real BVH cut short), on 2 workers -> index.csv has four
rows, one an error; the takes' outputs equal serial runs (the `icub-teleop
run replay --kinematic` command for one, app.run.run_scenario on the
command line's scenario for the others); a second batch skips all four and
says so; --force runs them again, to the same results.
"""

import argparse
import csv
import json
import os
import pickle
import signal
import threading
import time
from pathlib import Path

import dask
import numpy as np
import pytest
from distributed import Client, LocalCluster

from icub_teleop.app import batch as B
from icub_teleop.app.cli import main
from icub_teleop.app.exports import export_run
from icub_teleop.app.run import apply_cli_overrides, check_input, run_scenario
from icub_teleop.app.scenario import load_scenario
from icub_teleop.errors import UsageError

# summary keys that are wall-clock measurements or name the run folder
VOLATILE = {"run_dir", "wall_s", "realtime_factor", "frames_per_s", "total_wall_s",
            "controller_tick_ms", "zmp_solve_ms"}
# signals with a wall-clock row: (name, row)
TIMER_ROWS = {"zmp_status": 3}
REQUIRED_COLUMNS = ("take", "status", "error", "duration_s", "frames", "fell",
                    "zmp_inside_fraction", "cop_min_margin_m", "upper_body_rmse_deg", "wall_s")
END_S = 0.5


def _takes(shared_data: Path) -> list[Path]:
    return [shared_data / "yarp" / "N-squat", shared_data / "yarp" / "N-knee",
            shared_data / "mvnx" / "andresfr_test_mocap.mvnx"]


def _corrupt(tmp: Path, shared_data: Path) -> Path:
    """A real BVH cut off in its hierarchy."""
    path = tmp / "inputs" / "cut_short.bvh"
    path.parent.mkdir(parents=True)
    path.write_bytes((shared_data / "bvh" / "cmu_13_29_squats.bvh").read_bytes()[:1500])
    return path


def _index(out: Path) -> list[dict]:
    with open(out / "index.csv", newline="") as f:
        return list(csv.DictReader(f))


def _comparable(summary: dict) -> dict:
    return {k: v for k, v in summary.items() if k not in VOLATILE}


def _signals(run_dir: Path) -> dict[str, np.ndarray]:
    with np.load(run_dir / "signals.npz") as z:
        out = {k: z[k] for k in z.files}
    for name, row in TIMER_ROWS.items():
        out[name] = np.delete(out[name], row, axis=0)
    st = out["controller_status"]  # (2 L + 3, N): the tick's wall time is row 2 L
    out["controller_status"] = np.delete(st, 2 * ((st.shape[0] - 3) // 2), axis=0)
    return out


def assert_same_run(batch_dir: Path, serial_dir: Path) -> None:
    a = json.loads((batch_dir / "summary.json").read_text())
    b = json.loads((serial_dir / "summary.json").read_text())
    assert a["completed"] and b["completed"]
    assert _comparable(a) == _comparable(b)
    sa, sb = _signals(batch_dir), _signals(serial_dir)
    assert sa.keys() == sb.keys()
    for k in sa:
        np.testing.assert_array_equal(sa[k], sb[k], err_msg=k)


def _serial_run(take: Path, out: Path, *, kinematic: bool, end_s: float) -> Path:
    """What `icub-teleop run replay --input TAKE [--kinematic] --end END`
    runs (app.run.cli_run: load_scenario, apply_cli_overrides, check_input,
    run_scenario), without the plots and the Meshcat replay."""
    sc = load_scenario("replay")
    apply_cli_overrides(sc, argparse.Namespace(input=str(take), kinematic=kinematic,
                                               start=None, end=end_s))
    sc.log.plots = False
    run_scenario(sc, out, record_html=False, progress=False, motion=check_input(sc))
    return out


def _mtimes(out: Path) -> dict[str, int]:
    return {p.relative_to(out).as_posix(): p.stat().st_mtime_ns
            for p in (out / "takes").rglob("summary.json")}


def test_kinematic_batch_on_a_local_cluster(shared_data, tmp_path, capsys):
    takes = _takes(shared_data)
    bad = _corrupt(tmp_path, shared_data)
    out = tmp_path / "dataset"
    argv = ["batch", *map(str, takes), str(bad), "--out", str(out), "--kinematic",
            "--workers", "2", "--end", str(END_S), "--quiet"]

    # ---- the first batch: four rows, one error
    assert main(argv) == 0
    printed = capsys.readouterr().out
    rows = _index(out)
    assert [r["take"] for r in rows] == ["N-squat", "N-knee", "andresfr_test_mocap.mvnx",
                                         "cut_short.bvh"]
    assert set(REQUIRED_COLUMNS) <= set(rows[0])
    assert [r["status"] for r in rows] == ["ok", "ok", "ok", "error"]
    assert "MotionDataError" in rows[3]["error"] and "cut_short.bvh" in rows[3]["error"]
    assert f"error: cut_short.bvh: {rows[3]['error']}" in printed
    assert "0 skipped" in printed and str(out / "index.csv") in printed
    for r in rows[:3]:
        assert r["error"] == "" and r["mode"] == "kinematic" and r["fell"] == "False"
        assert int(r["frames"]) > 20
        assert float(r["duration_s"]) == pytest.approx(END_S, abs=1.5 / float(r["rate_hz"]))
        assert 0.0 <= float(r["zmp_inside_fraction"]) <= 1.0
        assert float(r["cop_min_margin_m"]) > 0.0 and float(r["upper_body_rmse_deg"]) >= 0.0
        assert float(r["wall_s"]) > 0.0
        folder = out / r["output"]
        for f in ("summary.json", "signals.npz", "scenario.yaml", "trajectory.npz",
                  "motion.npz", "gmr.pkl", "take.json"):
            assert (folder / f).is_file(), (r["take"], f)
        assert not (folder / "replay.html").exists()

    # the cluster: worker processes, scheduler and workers on loopback only
    info = json.loads((out / "batch.json").read_text())
    assert info["workers"] == 2 and len(info["worker_addresses"]) == 2
    assert info["scheduler"].startswith("tcp://127.0.0.1:")
    assert all(a.startswith("tcp://127.0.0.1:") for a in info["worker_addresses"])
    assert info["ran"] == 4 and info["ok"] == 3 and info["errors"] == 1

    # ---- the outputs equal serial runs of the same takes
    serial = tmp_path / "serial"
    assert main(["run", "replay", "--input", str(takes[0]), "--kinematic", "--end", str(END_S),
                 "--out", str(serial / "N-squat"), "--quiet"]) == 0
    for take in takes[1:]:
        _serial_run(take, serial / take.name, kinematic=True, end_s=END_S)
    for take, r in zip(takes, rows):
        assert_same_run(out / r["output"], serial / take.name)
    export_run(serial / "N-squat")
    for f in ("trajectory.npz", "motion.npz"):
        with np.load(out / rows[0]["output"] / f) as a, np.load(serial / "N-squat" / f) as b:
            assert a.files == b.files
            for k in a.files:
                np.testing.assert_array_equal(a[k], b[k], err_msg=f"{f}: {k}")
    first = _mtimes(out)

    # ---- a second batch skips everything and says so
    capsys.readouterr()
    assert main(argv) == 0
    printed = capsys.readouterr().out
    assert "4 skipped" in printed and "3 ok, 1 error" in printed
    again = _index(out)
    assert [r["skipped"] for r in again] == ["True"] * 4
    assert [{k: v for k, v in r.items() if k != "skipped"} for r in again] == \
        [{k: v for k, v in r.items() if k != "skipped"} for r in rows]
    assert _mtimes(out) == first
    assert json.loads((out / "batch.json").read_text())["ran"] == 0

    # ---- --force runs them all again, to the same results
    assert main(argv + ["--force"]) == 0
    printed = capsys.readouterr().out
    assert "0 skipped" in printed
    forced = _index(out)
    assert [r["skipped"] for r in forced] == ["False"] * 4
    assert all(_mtimes(out)[k] > first[k] for k in first)
    for take, r in zip(takes, forced):
        assert_same_run(out / r["output"], serial / take.name)


@pytest.mark.slow
def test_physics_batch_of_one_short_take(shared_data, tmp_path):
    take = shared_data / "yarp" / "N-squat"
    out = tmp_path / "dataset"
    result = B.run_batch([str(take)], out, kinematic=False, workers=1, end_s=END_S, quiet=True)
    assert result.ran == 1 and result.ok == 1 and not result.errors
    (row,) = _index(out)
    assert row["status"] == "ok" and row["mode"] == "physics" and row["fell"] == "False"
    assert float(row["zmp_inside_fraction"]) > 0.9 and float(row["cop_min_margin_m"]) > 0.0
    folder = out / row["output"]
    summary = json.loads((folder / "summary.json").read_text())
    assert not summary["kinematic"] and "kinematic_fast_path" not in summary
    # the robot simulated with contact: the logged state at the controller's 4 ms
    with np.load(folder / "trajectory.npz") as tr:
        assert float(tr["rate_hz"]) == pytest.approx(250.0)
        with np.load(folder / "signals.npz") as s:
            x = s["plant_state"]
            np.testing.assert_array_equal(tr["t_s"], s["plant_state.t"])
            np.testing.assert_array_equal(tr["q_joints_rad"], x[summary["q_index"]].T)
    with open(folder / "gmr.pkl", "rb") as f:
        gmr = pickle.load(f)
    assert gmr["fps"] == pytest.approx(250.0) and gmr["dof_pos"].shape[1] == 32
    # the same as a serial physics run on this machine
    _serial_run(take, tmp_path / "serial", kinematic=False, end_s=END_S)
    assert_same_run(folder, tmp_path / "serial")


def _worker_running_a_take(client: Client):
    """The address of the worker processing a batch take, or None."""
    for worker, keys in client.processing().items():
        if any(str(k).startswith("icub-take-") for k in keys):
            return worker
    return None


@pytest.mark.slow
def test_a_worker_that_dies_is_retried_once_then_recorded(shared_data, tmp_path):
    """The worker running the take is killed (SIGKILL, as the OOM killer
    would), its replacement gets the take again, is killed too: the row says
    so, the batch ends normally, and the take is not recorded as done."""
    take = shared_data / "yarp" / "N-squat"
    out = tmp_path / "dataset"
    with dask.config.set({"distributed.scheduler.allowed-failures": 1}):
        cluster = LocalCluster(n_workers=1, threads_per_worker=1, processes=True,
                               host="127.0.0.1", dashboard_address="127.0.0.1:0")
    result: dict = {}
    try:
        with Client(cluster) as client:
            def batch():
                result["r"] = B.run_batch([str(take)], out, kinematic=False,
                                          scheduler=cluster.scheduler_address, end_s=END_S,
                                          quiet=True)

            runner = threading.Thread(target=batch)
            runner.start()
            killed = []
            deadline = time.monotonic() + 300
            while len(killed) < 2 and time.monotonic() < deadline and runner.is_alive():
                worker = _worker_running_a_take(client)
                if worker is not None and worker not in killed:
                    time.sleep(1.0)  # into the take
                    pid = client.run(os.getpid, workers=[worker])[worker]
                    os.kill(pid, signal.SIGKILL)  # our cluster's worker process
                    killed.append(worker)
                time.sleep(0.2)
            runner.join(timeout=300)
    finally:
        cluster.close()
    assert len(killed) == 2, killed
    r = result["r"]
    (row,) = r.rows
    assert row["status"] == "error" and "KilledWorker" in row["error"], row
    assert r.ran == 1 and not row["skipped"]
    assert not (out / row["output"] / B.TAKE_FILE).exists()  # runs again next time
    assert _index(out)[0]["status"] == "error"


# ---------------------------------------------------------------- inputs, identity
def test_takes_are_named_by_their_path_under_the_folder_given(shared_data):
    takes = B.discover_takes([str(shared_data)])
    names = [t.name for t in takes]
    assert "yarp/N-squat" in names and "bvh/cmu_13_29_squats.bvh" in names
    assert "mvnx/inria_7x10_kicking-003.mvnx" in names
    assert len([n for n in names if n.startswith("yarp/")]) == 14  # dumps, not their streams
    assert not any(n.endswith(".md") or "/jointAngles" in n for n in names)
    yarp = B.discover_takes([str(shared_data / "yarp" / "N-squat"),
                             str(shared_data / "mvnx" / "*.mvnx")])
    assert [t.name for t in yarp] == ["N-squat", "andresfr_test_mocap.mvnx",
                                      "inria_7x10_kicking-003.mvnx", "robotology_Meri-020.mvnx"]


def test_bad_inputs_stop_the_batch_before_it_runs(shared_data, tmp_path, capsys):
    with pytest.raises(UsageError, match="no such file"):
        B.discover_takes([str(tmp_path / "missing.bvh")])
    with pytest.raises(UsageError, match="matches nothing"):
        B.discover_takes([str(tmp_path / "*.mvnx")])
    (tmp_path / "empty").mkdir()
    with pytest.raises(UsageError, match="no takes"):
        B.discover_takes([str(tmp_path / "empty")])
    other = tmp_path / "other" / "N-squat" / "jointAngles"
    other.mkdir(parents=True)
    with pytest.raises(UsageError, match="more than one input"):
        B.discover_takes([str(shared_data / "yarp" / "N-squat"), str(other.parent)])
    assert main(["batch", str(tmp_path / "empty"), "--out", str(tmp_path / "o")]) == 2
    assert "no takes" in capsys.readouterr().err
    assert main(["batch", str(shared_data / "yarp" / "N-squat"), "--out", str(tmp_path / "o"),
                 "--scenario", "stand"]) == 2
    assert "teleop scenario" in capsys.readouterr().err
    assert not (tmp_path / "o" / "index.csv").exists()


def test_the_configuration_hash_follows_the_input_and_the_settings(tmp_path):
    f = tmp_path / "take.bvh"
    f.write_bytes(b"HIERARCHY\n")
    first = B.input_identity(f)
    assert B.input_identity(f, first) == first
    f.write_bytes(b"HIERARCHY!\n")
    changed = B.input_identity(f, first)
    assert changed["sha256"] != first["sha256"]
    stale = {**first, "sha256": "0" * 64}  # an unchanged listing reuses the stored hash
    assert B.input_identity(f, {**changed, "sha256": "0" * 64})["sha256"] == "0" * 64
    assert B.input_identity(f, stale)["sha256"] == changed["sha256"]
    base = "name: replay\n"
    o = {"input": str(f), "kinematic": True, "start_s": None, "end_s": None, "plots": False}
    h = B.config_hash(base, o, changed, None)
    assert h == B.config_hash(base, dict(o), dict(changed), None)
    assert h != B.config_hash(base, {**o, "kinematic": False}, changed, None)
    assert h != B.config_hash(base, {**o, "end_s": 1.0}, changed, None)
    assert h != B.config_hash(base, o, first, None)
    assert h != B.config_hash(base, o, changed, 30.0)
    assert h != B.config_hash(base + "duration_s: 2\n", o, changed, None)


_ROWS = [{"take": "a.bvh", "status": "ok", "error": "", "duration_s": 1.25, "frames": 151,
          "fell": False, "wall_s": 3.5, "skipped": True},
         {"take": "b.bvh", "status": "error", "error": "MotionDataError: b.bvh: cut short",
          "frames": None, "fell": None}]


def test_the_index_csv(tmp_path):
    B.write_index(tmp_path, _ROWS)
    back = _index(tmp_path)
    assert list(back[0]) == [name for name, _ in B.INDEX_COLUMNS]
    assert back[0]["duration_s"] == "1.25" and back[0]["frames"] == "151"
    assert back[0]["fell"] == "False" and back[1]["fell"] == "" and back[1]["frames"] == ""
    assert back[1]["error"] == _ROWS[1]["error"]


def test_the_index_parquet_with_pyarrow(tmp_path):
    pq = pytest.importorskip("pyarrow.parquet")
    files = B.write_index(tmp_path, _ROWS)
    assert tmp_path / "index.parquet" in files
    table = pq.read_table(tmp_path / "index.parquet").to_pylist()
    assert list(table[0]) == [name for name, _ in B.INDEX_COLUMNS]
    assert table[0]["frames"] == 151 and table[0]["fell"] is False and table[0]["skipped"]
    assert table[1]["status"] == "error" and table[1]["frames"] is None
    assert table[0]["zmp_inside_fraction"] is None
