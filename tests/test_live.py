"""Live teleoperation end to end on loopback: `icub-teleop stream` sends a
synthetic squat as an Xsens MVN streamer would; `icub-teleop run live`
receives it (real UDP sockets) and the simulated robot follows."""

import json
import os
import socket
import subprocess
import sys
import time

import pytest

from icub_teleop.app.run import LIVE_BEHIND_RTF, live_behind_real_time, run_scenario
from icub_teleop.app.scenario import load_scenario

CLI = [sys.executable, "-m", "icub_teleop.app.cli"]


def _free_udp_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@pytest.mark.slow
def test_streamed_squat_is_followed_live(tmp_path):
    # the same motion replayed from the recording, for reference
    sc = load_scenario("squat")
    sc.log.replay_html = False
    sc.log.plots = False
    replay = run_scenario(sc, tmp_path / "replay", progress=False)
    assert replay["fell"] is False

    # A live operator moves in real time. Where this machine simulates
    # slower than real time, the squat would reach the robot compressed in
    # simulated time (1/RTF faster than it was made: at RTF 0.27 the whole
    # 6 s squat in 1.6 simulated s), which no robot follows; the run warns
    # of it (below). So that this test checks following a live stream and
    # not the machine's speed, the operator squats slower by what the
    # replay just measured here, with a margin (the live run can be slower
    # than the replay: its latch decodes the datagrams; 0.85x in one run),
    # and the run lasts long enough to see the whole squat.
    speed = min(1.0, 0.6 * replay["realtime_factor"])
    duration_s = 3.0 + 1.4 * replay["simulated_s"]
    port = _free_udp_port()
    out = tmp_path / "live"
    env = dict(os.environ, PYTHONUNBUFFERED="1")
    run = subprocess.Popen(
        CLI + ["run", "live", "--input", f"udp://127.0.0.1:{port}", "--duration",
               f"{duration_s:.1f}", "--out", str(out), "--quiet"],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env)
    stream = None
    try:
        # wait until the receiver is bound, then stream
        deadline = time.monotonic() + 120
        line = ""
        while time.monotonic() < deadline:
            line = run.stderr.readline()
            if "listening for the MVN network stream" in line or not line:
                break
        assert f":{port}" in line, f"the live run did not start listening: {line!r}"
        stream = subprocess.Popen(CLI + ["stream", "synthetic:squat", "--port", str(port),
                                         "--speed", f"{speed:.3f}"],
                                  stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        stdout, stderr = run.communicate(timeout=300)
    finally:
        for p in (run, stream):
            if p is not None and p.poll() is None:
                p.kill()
    assert run.returncode == 0, stderr
    live = json.loads((out / "summary.json").read_text())
    assert live["completed"] and live["fell"] is False
    # a run behind real time says so; one that kept up does not
    behind = any("real time" in w for w in live.get("warnings", []))
    assert behind == (live["realtime_factor"] < LIVE_BEHIND_RTF), live.get("warnings")
    # every tick latches the newest sample: how many depends on how fast the
    # simulator keeps up with real time on this machine, not on correctness
    assert live["input"]["samples_used"] > 100
    # the robot followed: its base went down as far as in the replay, within 10 %
    assert live["base_height_drop_m"] == pytest.approx(replay["base_height_drop_m"], rel=0.10)


def test_a_live_run_behind_real_time_is_warned_of_and_a_replay_is_not():
    live, replay = load_scenario("live"), load_scenario("squat")
    message = live_behind_real_time(live, 0.25)
    assert message is not None and "0.25x real time" in message and "4.0x faster" in message
    assert live_behind_real_time(live, 1.0) is None  # paced at real time: kept up
    assert live_behind_real_time(live, None) is None  # no run
    assert live_behind_real_time(replay, 0.25) is None  # simulated time plays the recording


def test_live_source_keeps_the_scenario_settings():
    """A live scenario's mvn_source settings (drain mode, latch lead,
    timeout, character) reach the source at the input's address; the
    diagram once rebuilt the config from a few fields and silently dropped
    the others (receiver_drain always took its default)."""
    from icub_teleop.app.diagrams import MakeTeleopDiagram

    sc = load_scenario("live")
    sc.motion.source = f"udp://127.0.0.1:{_free_udp_port()}"
    sc.log.replay_html = False
    sc.mvn_source.receiver_drain = "thread"
    sc.mvn_source.latch_lead_s = 0.001
    sc.mvn_source.timeout_s = 0.25
    sc.mvn_source.character_id = 3
    built = MakeTeleopDiagram(sc)
    try:
        source = built.diagram.GetSubsystemByName("mvn_source")
        cfg = source.config
        assert (cfg.mode, cfg.receiver_drain, cfg.latch_lead_s, cfg.timeout_s,
                cfg.character_id) == ("live", "thread", 0.001, 0.25, 3)
        assert cfg.port == int(sc.motion.source.rsplit(":", 1)[1])
        assert source.receiver.drain == "thread"
    finally:
        built.close()
