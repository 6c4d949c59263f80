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

from icub_teleop.run import run_scenario
from icub_teleop.scenario import load_scenario

CLI = [sys.executable, "-m", "icub_teleop.cli"]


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

    port = _free_udp_port()
    out = tmp_path / "live"
    env = dict(os.environ, PYTHONUNBUFFERED="1")
    run = subprocess.Popen(
        CLI + ["run", "live", "--input", f"udp://127.0.0.1:{port}", "--duration", "8",
               "--out", str(out), "--quiet"],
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
        stream = subprocess.Popen(CLI + ["stream", "synthetic:squat", "--port", str(port)],
                                  stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        stdout, stderr = run.communicate(timeout=300)
    finally:
        for p in (run, stream):
            if p is not None and p.poll() is None:
                p.kill()
    assert run.returncode == 0, stderr
    live = json.loads((out / "summary.json").read_text())
    assert live["completed"] and live["fell"] is False
    # every tick latches the newest sample: how many depends on how fast the
    # simulator keeps up with real time on this machine, not on correctness
    assert live["input"]["samples_used"] > 100
    # the robot followed: its base went down as far as in the replay, within 10 %
    assert live["base_height_drop_m"] == pytest.approx(replay["base_height_drop_m"], rel=0.10)
