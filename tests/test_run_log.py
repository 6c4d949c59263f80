"""The run log (log.mcap): streamed as the run goes, read back bit for bit,
readable after a kill; the run's endings and its folder."""

import hashlib
import json
import os
import shutil
import signal
import subprocess
import time
from pathlib import Path

import numpy as np
import pytest
from mcap.reader import make_reader
from pydrake.systems.analysis import ApplySimulatorConfig, Simulator
from robustness_helpers import REPO, WAIT_S, cli, env

from icub_teleop.app import cli as cli_module
from icub_teleop.app.diagrams import MakeDiagram
from icub_teleop.app.run import collect_signals, run_exit_code, run_scenario
from icub_teleop.app.run_folder import make_folder
from icub_teleop.app.run_log import (
    LOG_FILE,
    RunLogWriter,
    as_logged,
    drain_loggers,
    load_run,
    read_run_log,
    write_signals,
)
from icub_teleop.app.scenario import load_scenario
from icub_teleop.app.signal_fields import signal_fields

# rows that hold wall-clock timings (solve and tick times [ms]): they differ
# between two runs of the same scenario, never between a run and its log
TIMING_ROWS = {"zmp_status": [3], "controller_status": ["tick_ms"]}


def _short(name: str, duration_s: float):
    sc = load_scenario(name)
    sc.duration_s = duration_s
    sc.log.replay_html = False
    sc.log.plots = False
    return sc


def _same(a: np.ndarray, b: np.ndarray) -> bool:
    return a.shape == b.shape and a.dtype == b.dtype and a.tobytes() == b.tobytes()


@pytest.mark.parametrize("float32", ["default", "none"])
def test_load_run_round_trips_every_signal_of_a_short_run(tmp_path, float32):
    """The squat's diagram simulated chunk by chunk, its loggers drained
    into a RunLogWriter (as run_scenario does) while keeping what was
    drained: load_run gives back every signal, bit for bit (those of the
    float32 channels rounded to float32, as as_logged rounds them; with
    log.float32_signals [] every one as it was), with its sample times,
    names and units."""
    sc = _short("squat", 0.6)
    if float32 == "none":
        sc.log.float32_signals = []
    f32 = set(sc.log.float32_signals)
    built = MakeDiagram(sc)
    sim = Simulator(built.diagram)
    ApplySimulatorConfig(sc.simulator_config, sim)
    writer = RunLogWriter(tmp_path / LOG_FILE, scenario_yaml="name: squat\n")
    fields = signal_fields(built.station.plant, built.teleop.controller)
    writer.add_signals({name: logger.get_input_port().size()
                        for name, logger in built.loggers.items()}, fields, f32)
    kept: dict = {}
    sim.Initialize()
    ctx = sim.get_context()
    while ctx.get_time() < 0.6 - 1e-9:
        sim.AdvanceTo(min(0.6, ctx.get_time() + sc.log.chunk_s))
        drain_loggers(built.loggers, ctx, writer, keep=kept)
        writer.flush()
        for logger in built.loggers.values():  # drained: the sinks hold nothing
            assert logger.FindLog(ctx).num_samples() == 0
    writer.close({"completed": True})
    built.close()

    log = read_run_log(tmp_path / LOG_FILE)
    assert log.complete and log.summary() == {"completed": True}
    assert log.attachments["scenario.yaml"] == b"name: squat\n"
    assert sorted(k for k in log.signals if not k.endswith(".t")) == sorted(built.loggers)
    rounded = 0
    for name, parts in kept.items():
        t = np.concatenate([p[0] for p in parts])
        data = np.concatenate([p[1] for p in parts], axis=1)
        logged = as_logged({name: data}, f32)[name]
        assert _same(log.signals[name], logged), name
        rounded += int(np.sum((logged != data) & ~np.isnan(data)))
        assert log.signals[name].dtype == np.float64
        assert _same(log.signals[f"{name}.t"], t), name
        # every signal at the log period, the operator's segments at the
        # skeleton's (1/32 s: the last sample before 0.6 s at 0.59375 s)
        assert t[0] == 0.0 and t[-1] == pytest.approx(
            19 * sc.visualizer.period_s if name == "human_segments" else 0.6)
    assert log.fields["plant_state"].units[7:9] == ["rad", "rad"]
    assert log.fields["balance"].names[:2] == ["p_WCoP_x", "p_WCoP_y"]
    phase = log.fields["support_phase"]
    assert phase.names[:2] == ["phase", "stance"] and phase.units[-1] == "m"  # sag_m
    assert log.fields["contact_mask"].names[4] == "r_sole_corner_0"
    assert load_run(tmp_path).keys() == log.signals.keys()
    assert (rounded > 0) == bool(f32)  # the float32 channels do round

    # a plain MCAP reader reads it: CDR messages, float64 t then the rows
    with open(tmp_path / LOG_FILE, "rb") as f:
        reader = make_reader(f)
        summary = reader.get_summary()
        assert summary.statistics.message_count == sum(
            np.concatenate([p[0] for p in kept[n]]).size for n in kept)
        topics = {c.topic: c for c in summary.channels.values()}
        assert "/balance" in topics and topics["/balance"].message_encoding == "cdr"
        schema = summary.schemas[topics["/balance"].schema_id]
        vt = "float32" if "balance" in f32 else "float64"
        assert topics["/balance"].metadata["dtype"] == vt
        assert schema.encoding == "ros2msg" and b"float64 t  # s" in schema.data
        assert f"{vt} p_wcom_x  # m".encode() in schema.data
        first = next(reader.iter_messages(topics=["/balance"]))[2]
        assert np.frombuffer(first.data[4:12], "<f8")[0] == 0.0  # t
        values = np.frombuffer(first.data[12:], "<f4" if vt == "float32" else "<f8")
        assert _same(values.astype(float), log.signals["balance"][:, 0].copy())


def test_a_run_writes_the_same_signals_as_the_loggers_held(tmp_path):
    """run_scenario's signals.npz and load_run equal the loggers of the same
    diagram simulated without draining (collect_signals, as before the log),
    every signal bit for bit (the float32 channels' as_logged) but the
    wall-clock timing rows."""
    sc = _short("squat", 0.6)
    summary = run_scenario(sc, tmp_path / "run", progress=False)
    assert summary["completed"], summary.get("reason")
    built = MakeDiagram(sc)
    sim = Simulator(built.diagram)
    ApplySimulatorConfig(sc.simulator_config, sim)
    sim.Initialize()
    sim.AdvanceTo(0.6)
    before = collect_signals(built, sim.get_context())
    built.close()
    got = load_run(tmp_path / "run")
    with np.load(tmp_path / "run" / "signals.npz") as z:
        npz = {k: z[k] for k in z.files}
    assert sorted(before) == sorted(got) == sorted(npz)
    names = built.teleop.controller.status_names()
    before = as_logged(before, sc.log.float32_signals)
    for key in before:
        a, b, c = before[key], got[key], npz[key]
        rows = [names.index(r) if isinstance(r, str) else r for r in TIMING_ROWS.get(key, [])]
        if rows:
            keep = np.setdiff1d(np.arange(a.shape[0]), rows)
            a, b, c = a[keep], b[keep], c[keep]
        assert _same(a, b) and _same(a, c), key


def test_a_truncated_log_reads_up_to_its_last_chunk(tmp_path):
    signals = {"x": np.arange(30.0).reshape(3, 10), "x.t": np.arange(10) * 0.25}
    writer = RunLogWriter(tmp_path / LOG_FILE)
    write_signals(writer, signals, chunk_s=0.5)  # 2 samples a chunk
    writer.close()
    data = (tmp_path / LOG_FILE).read_bytes()
    seen = []
    for cut in range(len(data) // 3, len(data), 97):
        (tmp_path / "cut.mcap").write_bytes(data[:cut])
        log = read_run_log(tmp_path / "cut.mcap")
        n = log.signals["x.t"].size
        assert n % 2 == 0 and not log.complete  # whole chunks only
        assert _same(log.signals["x"], signals["x"][:, :n])
        seen.append(n)
    assert seen == sorted(seen) and seen[-1] == 10 and seen[0] < 10


def test_a_float32_name_the_run_does_not_log_is_warned_of(tmp_path, caplog):
    writer = RunLogWriter(tmp_path / LOG_FILE)
    with caplog.at_level("WARNING"):
        writer.add_signals({"plant_state": 3, "q_cmd": 2}, None, ["plant_stat", "q_cmd"])
    writer.close()
    assert "float32_signals names plant_stat, which this run does not log" in caplog.text
    caplog.clear()
    writer = RunLogWriter(tmp_path / "other.mcap")
    with caplog.at_level("WARNING"):
        writer.add_signals({"plant_state": 3}, None, ["plant_state"])
    writer.close()
    assert caplog.text == ""


def test_exit_codes_of_a_run():
    assert run_exit_code({"completed": True, "fell": False}) == 0
    assert run_exit_code({"completed": True, "fell": True}) == 0
    assert run_exit_code({"completed": True, "fell": True}, fail_on_fall=True) == 3
    assert run_exit_code({"completed": False, "signal": "SIGINT"}) == 130
    assert run_exit_code({"completed": False, "signal": "SIGTERM"}) == 143
    assert run_exit_code({"completed": False, "signal": "SIGHUP"}) == 129
    assert run_exit_code({"completed": False, "reason": "RuntimeError: x"}) == 1


def _tree(folder: Path) -> dict:
    return {p.relative_to(folder).as_posix(): (p.stat().st_mtime_ns,
                                               hashlib.sha256(p.read_bytes()).hexdigest())
            for p in sorted(folder.rglob("*")) if p.is_file()}


def test_a_used_out_folder_is_refused_and_left_unchanged(tmp_path, capsys):
    # --out a symlink to a folder not made yet: its target is made
    sc_out = tmp_path / "run"
    sc_out.symlink_to(tmp_path / "disk" / "run")
    rc = cli_module.main(["run", "stand", "--duration", "0.1", "--out", str(sc_out), "--quiet"])
    assert rc == 0 and (tmp_path / "disk" / "run" / "summary.json").is_file()
    assert make_folder(tmp_path / "a" / "b").is_dir()
    before = _tree(sc_out)
    assert "summary.json" in before and LOG_FILE in before
    capsys.readouterr()
    rc = cli_module.main(["run", "stand", "--duration", "0.1", "--out", str(sc_out), "--quiet"])
    err = capsys.readouterr().err
    assert rc == 2 and "not empty" in err and "--overwrite" in err
    assert _tree(sc_out) == before
    # a folder that is not a run's is never replaced
    other = tmp_path / "thesis"
    other.mkdir()
    (other / "chapter1.tex").write_text("keep me")
    rc = cli_module.main(["run", "stand", "--out", str(other), "--overwrite", "--quiet"])
    assert rc == 2 and "not a run folder" in capsys.readouterr().err
    assert (other / "chapter1.tex").read_text() == "keep me"
    # --overwrite replaces a run
    (sc_out / "old.png").write_bytes(b"old plot")
    rc = cli_module.main(["run", "stand", "--duration", "0.1", "--out", str(sc_out), "--quiet",
                          "--overwrite"])
    assert rc == 0 and not (sc_out / "old.png").exists()
    assert json.loads((sc_out / "summary.json").read_text())["completed"] is True
    assert sc_out.is_symlink()  # the link stays, its target's run replaced


# ---------------------------------------------------------------- endings
def _start(out: Path, *args: str, scenario: str = "squat"):
    proc = subprocess.Popen(cli("run", scenario, "--duration", "60", "--out", str(out), *args),
                            cwd=REPO, env=env(), stdout=subprocess.PIPE, stderr=subprocess.PIPE)
    os.set_blocking(proc.stderr.fileno(), False)
    return proc


def _wait_for_progress(proc, at_least_s: float) -> tuple[float, bytes]:
    """Reads the progress lines until the simulation passed at_least_s;
    returns the last simulated time printed and what was read."""
    err, t = b"", -1.0
    deadline = time.monotonic() + 300.0
    while t < at_least_s:
        assert proc.poll() is None and time.monotonic() < deadline, err.decode()
        time.sleep(0.05)
        err += proc.stderr.read() or b""
        lines = err.decode(errors="replace").split("\r")
        for line in reversed(lines):
            if line.strip().startswith("t = ") and "realtime" in line:
                t = float(line.split("=")[1].split("/")[0])
                break
    return t, err


@pytest.mark.slow
def test_sigterm_mid_run_ends_it_cleanly_with_a_readable_log(tmp_path):
    out = tmp_path / "run"
    proc = _start(out)
    try:
        t_seen, _ = _wait_for_progress(proc, 1.0)
        proc.send_signal(signal.SIGTERM)
        _, err = proc.communicate(timeout=WAIT_S)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.communicate()
    assert proc.returncode == 143, err.decode()
    summary = json.loads((out / "summary.json").read_text())
    assert summary["completed"] is False and summary["reason"] == "interrupted (SIGTERM)"
    assert summary["signal"] == "SIGTERM" and summary["fell"] is False
    assert t_seen <= summary["simulated_s"] < 60.0
    log = read_run_log(out / LOG_FILE)
    assert log.complete and log.summary()["reason"] == "interrupted (SIGTERM)"
    assert log.t_end_s == pytest.approx(summary["simulated_s"], abs=0.01)
    with np.load(out / "signals.npz") as z:
        assert _same(z["q_cmd"], log.signals["q_cmd"])
    assert (out / "fig5_zmp.png").is_file() and (out / "replay.html").is_file()
    assert not [f for f in os.listdir(out) if f.endswith(".tmp")]


@pytest.mark.slow
def test_a_second_ctrl_c_during_the_wrap_up_corrupts_nothing(tmp_path):
    out = tmp_path / "run"
    proc = _start(out)
    second = False
    try:
        _wait_for_progress(proc, 0.5)
        proc.send_signal(signal.SIGINT)
        time.sleep(0.5)  # the wrap-up (log read back, summary, replay, plots) takes seconds
        if proc.poll() is None:
            proc.send_signal(signal.SIGINT)
            second = True
        _, err = proc.communicate(timeout=WAIT_S)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.communicate()
    assert proc.returncode == 130, err.decode()
    summary = json.loads((out / "summary.json").read_text())
    assert summary["reason"] == "interrupted (SIGINT)"
    if second:
        assert summary["signals_during_wrap_up"] == ["SIGINT"]
    log = read_run_log(out / LOG_FILE)
    assert log.complete
    with np.load(out / "signals.npz") as z:
        assert _same(z["balance"], log.signals["balance"])
    assert (out / "replay.html").is_file() and (out / "fig6_com.png").is_file()
    assert not [f for f in os.listdir(out) if f.endswith(".tmp")]


@pytest.mark.slow
def test_after_sigkill_plot_rebuilds_the_run_from_its_log(tmp_path):
    out = tmp_path / "run"
    proc = _start(out)
    try:
        # the file is at most one chunk behind the loop, which is at most one
        # chunk past the progress line: 90 % of the time reached from 5 s on
        t_seen, _ = _wait_for_progress(proc, 8.0)
        proc.kill()
        proc.communicate(timeout=WAIT_S)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.communicate()
    assert proc.returncode == -signal.SIGKILL
    assert sorted(os.listdir(out)) == [LOG_FILE, "scenario.yaml"]
    log = read_run_log(out / LOG_FILE)
    assert not log.complete
    # the kill came within a moment of the progress line: at most one chunk later
    reached_at_most = t_seen + load_scenario("squat").log.chunk_s
    assert log.t_end_s >= 0.9 * reached_at_most, (log.t_end_s, t_seen)
    r = subprocess.run(cli("plot", str(out)), cwd=REPO, env=env(), capture_output=True,
                       text=True, timeout=600)
    assert r.returncode == 0, r.stderr
    summary = json.loads((out / "summary.json").read_text())
    assert summary["completed"] is False and summary["rebuilt_from_log"] is True
    assert summary["simulated_s"] == log.t_end_s and summary["fell"] is False
    assert summary["zmp_inside_fraction"] > 0.9 and "controller_tick_ms" in summary
    assert (out / "fig5_zmp.png").is_file() and (out / "signals.npz").is_file()
    with np.load(out / "signals.npz") as z:
        assert _same(z["balance"], log.signals["balance"])


@pytest.mark.slow
def test_sigint_reaches_a_background_job_of_a_non_interactive_shell(tmp_path):
    """bash -c starts `cmd &` with SIGINT ignored; icub-teleop restores it,
    so `kill -INT` ends the run cleanly (exit 130, completed: false)."""
    out = tmp_path / "run"
    exe = " ".join(f"'{c}'" for c in cli("run", "stand", "--duration", "60", "--out", str(out)))
    script = f"""
{exe} 2> '{tmp_path}/err' > /dev/null &
pid=$!
for i in $(seq 1 3000); do
  grep -q 'realtime' '{tmp_path}/err' 2>/dev/null && break
  sleep 0.1
done
kill -INT $pid
wait $pid
echo "exit=$?"
"""
    r = subprocess.run(["bash", "-c", script], cwd=REPO, env=env(), capture_output=True,
                       text=True, timeout=600)
    assert "exit=130" in r.stdout, (r.stdout, (tmp_path / "err").read_text())
    summary = json.loads((out / "summary.json").read_text())
    assert summary["completed"] is False and summary["reason"] == "interrupted (SIGINT)"
    assert read_run_log(out / LOG_FILE).complete


def test_the_kinematic_fast_path_writes_the_same_log_format(tmp_path):
    sc = load_scenario("squat")
    sc.kinematic = True
    sc.duration_s = 1.0
    sc.log.replay_html = False
    sc.log.plots = False
    summary = run_scenario(sc, tmp_path / "run", progress=False)
    assert summary["completed"] and summary["kinematic_fast_path"]
    log = read_run_log(tmp_path / "run" / LOG_FILE)
    assert log.complete and log.summary()["completed"] is True
    with np.load(tmp_path / "run" / "signals.npz") as z:
        assert sorted(z.files) == sorted(log.signals)
        for k in z.files:
            assert _same(z[k], log.signals[k]), k
    assert log.fields["q_desired"].names[0] == "torso_pitch"


@pytest.mark.slow
def test_replay_html_from_any_window_of_a_log(tmp_path):
    sc = load_scenario("stand")
    sc.duration_s = 0.6
    sc.log.plots = False
    sc.log.replay_max_s = 0.2
    run_scenario(sc, tmp_path / "run", progress=False)
    html = tmp_path / "run" / "replay.html"
    assert html.stat().st_size > 100_000  # the meshes are embedded
    r = subprocess.run(cli("replay-html", str(tmp_path / "run"), "--start", "0.1", "--end",
                           "0.5", "--fps", "10", "--out", str(tmp_path / "w.html")),
                       cwd=REPO, env=env(), capture_output=True, text=True, timeout=600)
    assert r.returncode == 0, r.stderr
    assert (tmp_path / "w.html").stat().st_size > 100_000
    r = subprocess.run(cli("replay-html", str(tmp_path / "run"), "--start", "5"),
                       cwd=REPO, env=env(), capture_output=True, text=True, timeout=600)
    assert r.returncode == 2 and "holds no part of the log" in r.stderr
    shutil.rmtree(tmp_path / "run")


@pytest.mark.slow
def test_a_live_run_logs_the_stage_stamps_of_each_sample(tmp_path):
    """`run live` against `icub-teleop stream` on loopback: the log holds,
    per controller tick, the sample's arrival, latch, mapping and command on
    one wall clock, in that order."""
    from robustness_helpers import free_udp_port

    port = free_udp_port()
    sc = load_scenario("live")
    sc.motion.source = f"udp://127.0.0.1:{port}"
    sc.mvn_source.mode = "live"
    sc.duration_s = 2.0
    sc.log.replay_html = False
    sc.log.plots = False
    # slowed down: a machine that simulates far below real time would get
    # many samples per tick (each one mapped), which slows it down further
    stream = subprocess.Popen(cli("stream", "synthetic:squat", "--loop", "--port", str(port),
                                  "--speed", "0.1"),
                              cwd=REPO, env=env(), stdout=subprocess.DEVNULL,
                              stderr=subprocess.DEVNULL)
    try:
        summary = run_scenario(sc, tmp_path / "run", progress=False)
    finally:
        stream.send_signal(signal.SIGINT)
        stream.communicate(timeout=WAIT_S)
    assert summary["completed"], summary.get("reason")
    log = read_run_log(tmp_path / "run" / LOG_FILE)
    assert log.fields["stage_stamps"].names[2] == "received_s"
    st = log.signals["stage_stamps"]
    index, age, received, latched, mapped, commanded, latency = st
    got = np.isfinite(received)
    assert got.sum() > 100  # samples arrived and were stamped
    assert np.all(age[got] >= 0)
    assert np.all(received[got] <= latched[got])
    assert np.all(latched[got] <= mapped[got]) and np.all(mapped[got] <= commanded[got])
    assert np.allclose(latency[got], (commanded[got] - received[got]) * 1e3)
    assert np.all(np.diff(index[got]) >= 0)
    # the stamped sample is the one the source latched: a row at t holds the
    # stamps of the tick at t - T (Drake publishes before the updates at t),
    # the source's status of its latch before that tick
    src = log.signals["source_status"]
    g = got[1:]
    assert _same(index[1:][g], src[2][:-1][g]) and _same(age[1:][g], src[0][:-1][g])


def _recorded_animation(html: str) -> dict:
    """Meshcat path -> {property: {frame: value}} of a StaticHtml's recorded
    animation (its commands are base64 msgpack, one per fetch)."""
    import base64
    import re

    import msgpack

    tracks: dict = {}
    for blob in re.findall(r'data:application/octet-binary;base64,([A-Za-z0-9+/=]+)"', html):
        cmd = msgpack.unpackb(base64.b64decode(blob))
        if cmd.get("type") != "set_animation":
            continue
        for anim in cmd["animations"]:
            for track in anim["clip"]["tracks"]:
                tracks.setdefault(anim["path"], {})[track["name"]] = {
                    int(k["time"]): np.asarray(k["value"], dtype=float) for k in track["keys"]}
    return tracks


def test_replay_html_draws_the_operator_beside_the_robot_from_the_log(tmp_path):
    """A short kinematic squat: the log holds the operator's segments at the
    skeleton's period and the placement (`skeleton` metadata); replay.html,
    made from the log, animates a sphere per segment and a bone per joint,
    each segment where SkeletonView puts the logged position of its frame,
    the start pelvis at the visualizer's offset, the pelvis going down as
    the operator squats."""
    from icub_teleop.app.human_segments import split_segment_rows
    from icub_teleop.app.meshcat_viz import SkeletonView
    from icub_teleop.app.replay import SKELETON_METADATA
    from icub_teleop.app.run_log import read_run_metadata
    from icub_teleop.motion.model import JOINT_SEGMENTS, SEGMENT_INDEX

    sc = _short("squat", 2.2)
    sc.kinematic = True
    s = run_scenario(sc, tmp_path / "run", progress=False, record_html=True)
    assert s["completed"] and "replay_error" not in s
    log = read_run_log(tmp_path / "run" / LOG_FILE)
    t = log.signals["human_segments.t"]
    np.testing.assert_allclose(np.diff(t), sc.visualizer.period_s, rtol=0, atol=1e-12)
    assert log.fields["human_segments"].names[:3] == ["Pelvis_x", "Pelvis_y", "Pelvis_z"]
    view = SkeletonView.from_metadata(read_run_metadata(tmp_path / "run" / LOG_FILE)
                                      [SKELETON_METADATA])
    assert view.p_WPelvis_start is not None and view.scale > 0.3
    p_WS, quat = split_segment_rows(log.signals["human_segments"])
    assert np.all(np.isfinite(p_WS))

    tracks = _recorded_animation((tmp_path / "run" / "replay.html").read_text())
    for name in SEGMENT_INDEX:
        assert f"/teleop/human/joint/{name}" in tracks, name
    for parent, child in JOINT_SEGMENTS:
        assert f"/teleop/human/bone/{parent}-{child}" in tracks
    fps = 1.0 / sc.visualization.publish_period
    X = view.placement(None, None)
    pelvis = tracks["/teleop/human/joint/Pelvis"][".position"]
    assert len(pelvis) == t.size  # a frame per logged sample (32 Hz both)
    for name, i in SEGMENT_INDEX.items():
        pos = tracks[f"/teleop/human/joint/{name}"][".position"]
        for k, value in pos.items():
            j = int(np.searchsorted(t, k / fps + 1e-9, side="right")) - 1
            np.testing.assert_allclose(value, view.points(X, p_WS[j])[i], rtol=0, atol=1e-9)
    # the start pelvis stands at the offset (on the ground), and goes down
    np.testing.assert_allclose(pelvis[0][:2], sc.visualizer.offset_W[:2], atol=1e-9)
    z = np.array([pelvis[k][2] for k in sorted(pelvis)])
    assert z[0] - z.min() > 0.05


def test_a_live_runs_skeleton_starts_at_its_first_logged_frame():
    """Without a start (live), the replay places the skeleton by the first
    finite logged sample, the frame TeleopVisualizer drew first; samples
    before it (no frame yet: NaN) are not drawn."""
    from icub_teleop.app.human_segments import SEGMENT_ROWS, segment_row
    from icub_teleop.app.meshcat_viz import SkeletonView, TeleopVisualizerConfig
    from icub_teleop.app.replay import SKELETON_METADATA, _skeleton
    from icub_teleop.motion.synthetic import make_motion

    m = make_motion("squat")
    rows = np.stack([segment_row(None), segment_row(m.frame(3)), segment_row(m.frame(40))], 1)
    assert rows.shape == (SEGMENT_ROWS, 3) and np.isnan(rows[:, 0]).all()
    signals = {"human_segments": rows, "human_segments.t": np.array([0.0, 0.5, 1.0])}
    view = SkeletonView.make(TeleopVisualizerConfig())
    assert view.p_WPelvis_start is None
    meta = {SKELETON_METADATA: view.to_metadata()}
    sk = _skeleton(signals, meta, 0.6, 1.0)
    np.testing.assert_array_equal(sk.t, [1.0])
    np.testing.assert_array_equal(sk.view.p_WPelvis_start, m.p_WS[3, 0])
    np.testing.assert_array_equal(sk.view.quat_WPelvis_start, m.quat_WS[3, 0])
    assert SkeletonView.from_metadata(sk.view.to_metadata()) == sk.view
    assert _skeleton(signals, {}, 0.0, 1.0) is None  # a log without the placement
