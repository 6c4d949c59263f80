"""Helpers of the robustness tests: live runs against the real
`icub-teleop stream` CLI on loopback UDP, and the exact counters a stream
with injected faults must produce (the same injector run offline on the same
datagrams, decoded by the same decoder)."""

from __future__ import annotations

import json
import os
import re
import socket
import subprocess
import sys
from dataclasses import dataclass
from pathlib import Path
from typing import Optional, Sequence

import numpy as np

from icub_teleop.motion import protocol as P
from icub_teleop.motion.faults import FaultSpec, StreamFaultInjector
from icub_teleop.motion.model import HumanMotion

REPO = Path(__file__).resolve().parent.parent
WAIT_S = 60.0  # bounds waits for packets / processes that should come; never asserted


def cli(*args: str) -> list[str]:
    exe = REPO / ".venv" / "bin" / "icub-teleop"
    if exe.exists():
        return [str(exe), *args]
    return [sys.executable, "-m", "icub_teleop.app.cli", *args]


def env() -> dict:
    e = dict(os.environ)
    e["PYTHONPATH"] = str(REPO) + os.pathsep + e.get("PYTHONPATH", "")
    return e


def free_udp_port() -> int:
    """An ephemeral UDP port of 127.0.0.1 that was free a moment ago."""
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def operator_file(tmp_path: Path, name: str = "arms", start_s: float = 1.25,
                  length_s: float = 1.25, slow_down: float = 1.0) -> tuple[Path, HumanMotion]:
    """A window [start_s, start_s + length_s] of a synthetic operator's
    motion, slowed down `slow_down` times (time stamps stretched, so a 240 Hz
    motion streams at 120 Hz), written as MVNX (the stream CLI's input); and
    the motion read back from it. The synthetic arms reach 1.4 rad/s: at
    half speed the robot follows within its 1.75 rad/s limits even when the
    simulation runs at half real time on a loaded machine. The default
    window: at rest, then the arms rise, up to 0.8 rad/s at its end."""
    import dataclasses

    from icub_teleop.motion.load import load_motion
    from icub_teleop.motion.mvnx import write_mvnx

    m = load_motion(f"synthetic:{name}")
    k0 = int(round(start_s * m.rate_hz))
    k1 = k0 + int(round(length_s * m.rate_hz))
    cut = m.slice(k0, k1)
    cut = dataclasses.replace(cut, t=(cut.t - cut.t[0]) * slow_down, calibration=None,
                              rate_hz=m.rate_hz / slow_down)
    path = write_mvnx(cut, tmp_path / f"{name}.mvnx")
    return path, load_motion(str(path))


@dataclass
class LiveRun:
    summary: dict
    signals: dict
    sender_out: list[str]  # stdout of each `icub-teleop stream`
    receiver_stats: P.StreamStats


def live_run(tmp_path: Path, senders: Sequence[Sequence[str]], *, duration_s: float = 3.0,
             character_id: Optional[int] = None, retargeting: Optional[dict] = None) -> LiveRun:
    """`icub-teleop run live` in this process on a fresh port, with each of
    `senders` (arguments of `icub-teleop stream` after SRC... without --port)
    started as a CLI process once the diagram is built; the clock starts
    when the first sample has arrived. The senders must end before the run
    does (finite recordings shorter than duration_s)."""
    from icub_teleop.app.diagrams import MakeTeleopDiagram
    from icub_teleop.app.run import run_scenario
    from icub_teleop.app.scenario import load_scenario

    port = free_udp_port()
    sc = load_scenario("live")
    sc.motion.source = f"udp://127.0.0.1:{port}"
    sc.duration_s = duration_s
    sc.log.replay_html = False
    sc.log.plots = False
    sc.mvn_source.character_id = character_id
    for k, v in (retargeting or {}).items():
        setattr(sc.retargeting, k, v)
    procs: list[subprocess.Popen] = []
    receiver = {}

    def build(scenario, meshcat):
        built = MakeTeleopDiagram(scenario, meshcat)
        rx = built.teleop.source.receiver
        receiver["rx"] = rx
        for args in senders:
            procs.append(subprocess.Popen(cli("stream", *args, "--port", str(port)), cwd=REPO,
                                          env=env(), stdout=subprocess.PIPE,
                                          stderr=subprocess.PIPE, text=True))
        assert rx.wait_for_samples(1, WAIT_S), "no sample from the stream CLI"
        return built

    try:
        summary = run_scenario(sc, tmp_path / "run", progress=False, build=build)
        outs = []
        for p in procs:
            out, err = p.communicate(timeout=WAIT_S)
            assert p.returncode == 0, err
            outs.append(out)
    finally:
        for p in procs:
            if p.poll() is None:
                p.kill()
                p.communicate()
    signals = dict(np.load(tmp_path / "run" / "signals.npz"))
    assert json.loads((tmp_path / "run" / "summary.json").read_text()) == json.loads(
        json.dumps(summary, default=str))
    return LiveRun(summary, signals, outs, receiver["rx"].stats)


def expected_stream(motion: HumanMotion, spec: str, character_id: int = 0
                    ) -> tuple[StreamFaultInjector, P.StreamStats, list[P.StreamSample]]:
    """What `icub-teleop stream` with `--fault spec` sends for `motion` (the
    same injector on the same datagrams; only the type-25 clock bytes
    differ) and what a decoder makes of it, datagrams in send order."""
    inj = StreamFaultInjector(FaultSpec.parse(spec))
    dec = P.StreamDecoder()
    samples: list[P.StreamSample] = []
    t = motion.t - motion.t[0]
    for i in range(motion.num_samples):
        dgs = P.encode_sample(motion.frame(i), i, character_id=character_id,
                              time_code_ms=int(round(float(t[i]) * 1000.0)),
                              clock_time_s=3600.0 + 0.004 * i)  # unique, as a real clock
        for d in inj(dgs, float(t[i])):
            samples += dec.handle_datagram(d)
    for d in inj.flush():
        samples += dec.handle_datagram(d)
    return inj, dec.stats, samples


def sender_counts(stdout: str) -> dict[str, int]:
    """The counters of `icub-teleop stream`'s last line: samples, datagrams,
    and what it injected ("lost", "duplicated", ..., datagrams; "samples
    lost", "samples in dropouts", "samples held in bursts")."""
    line = stdout.strip().splitlines()[-1]
    out = {"samples": int(re.search(r"sent (\d+) samples", line).group(1)),
           "datagrams": int(re.search(r"\((\d+) datagrams", line).group(1))}
    m = re.search(r"injected: (.*) \(datagrams; samples: (.*)\)", line)
    if m:
        for prefix, group in (("", m.group(1)), ("samples ", m.group(2))):
            for part in group.split(", "):
                n, name = part.split(" ", 1)
                out[prefix + name] = int(n)
    return out


def check_live_run(r: "LiveRun", motion: HumanMotion, spec: str) -> dict:
    """What every live fault run must show: completed, not fallen, every
    command inside the envelope; the stream CLI injected what the same
    injector does offline and the receiver counted exactly what that
    datagram sequence implies; every received sample was checked by the
    mapper. Returns the sender's counters."""
    s = r.summary
    assert s["completed"], s["reason"]
    assert s["fell"] is False
    c = s["command"]
    assert c["finite"] and c["positions_inside_range"] and c["velocities_inside_limits"]
    sent = sender_counts(r.sender_out[-1])
    inj, expected, _ = expected_stream(motion, spec)
    assert sent["samples"] == motion.num_samples
    assert sent["datagrams"] == inj.counts.datagrams_out
    names = {"lost": "lost", "duplicated": "duplicated", "reordered": "reordered",
             "in dropouts": "dropout", "bursts": "bursts", "NaN": "nan_samples",
             "inf": "inf_samples", "jumps": "jump_samples", "quaternions": "quat_samples",
             "far": "far_samples", "restarts": "restarts", "samples lost": "lost_samples"}
    for printed, field in names.items():
        if printed in sent:
            assert sent[printed] == getattr(inj.counts, field), printed
    rx = r.receiver_stats
    assert rx.datagrams == inj.counts.datagrams_out  # all of them, before the run ended
    for k in ("samples", "lost", "duplicates", "out_of_order", "restarts", "incomplete",
              "rejected", "bad_samples", "late_parts", "other_character"):
        assert getattr(rx, k) == getattr(expected, k), k
    assert s["input"]["stream"]["samples"] == rx.samples
    m = mapper_counts(r.signals)
    assert m["mapped"] + m["rejected"] + 1 == rx.samples  # + the start it confirmed
    assert s["input"]["rejected_by_reason"] == m["by_reason"]
    return sent


def mapper_counts(signals: dict) -> dict:
    """frames mapped, rejected (total) and by reason at the end of a run."""
    from icub_teleop.retargeting import REJECTION_REASONS

    st = signals["mapper_status"][:, -1]
    rej = signals["mapper_rejections"][:, -1]
    return {"mapped": int(st[0]), "rejected": int(st[1]),
            "by_reason": {r: int(n) for r, n in zip(REJECTION_REASONS, rej) if n}}
