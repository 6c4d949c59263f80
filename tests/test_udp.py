"""MVN stream over real loopback UDP: MvnSender / `icub-teleop stream` ->
MvnReceiver. Waits for packets use generous timeouts; no timing is asserted."""

from __future__ import annotations

import dataclasses
import os
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from mvn_stream_helpers import assert_frame_equal, random_motion

from icub_teleop.motion import protocol as P
from icub_teleop.motion.faults import FaultSpec, StreamFaultInjector
from icub_teleop.motion.udp import KernelStampClock, MvnReceiver, MvnSender

REPO = Path(__file__).resolve().parent.parent
WAIT_S = 20.0  # generous: only bounds a wait for packets that should arrive


def stream_and_receive(motion, *, speed=4.0, hook=None, max_payload=P.DEFAULT_MAX_PAYLOAD,
                       character_id=0, expect=None):
    """Stream `motion` once to a fresh receiver; returns (receiver stats,
    samples, sender)."""
    with MvnReceiver(port=0, history=10 * motion.num_samples) as rx:
        with MvnSender("127.0.0.1", rx.port, character_id, hook=hook,
                       max_payload=max_payload) as tx:
            tx.stream(motion, speed=speed)
        n = tx.stats.datagrams
        # Wait until every datagram sent has been handled.
        assert rx.wait_until(lambda r: r.stats.datagrams >= n, WAIT_S)
        if expect is not None:
            rx.wait_for_samples(expect, WAIT_S)
        return rx.stats, rx.samples(), tx


def check_every_sample(motion, samples, counters=None):
    counters = list(range(motion.num_samples)) if counters is None else counters
    assert [s.sample_counter for s in samples] == counters
    for s in samples:
        assert_frame_equal(s.frame, motion.frame(s.sample_counter % motion.num_samples),
                           index=s.sample_counter)
    arrivals = [s.arrival_time for s in samples]
    assert arrivals == sorted(arrivals)


@pytest.mark.parametrize("max_payload", [P.DEFAULT_MAX_PAYLOAD, 200])
def test_whole_motion_arrives_once_in_order_equal_to_the_source(max_payload):
    motion = random_motion(n=90, rate_hz=60.0, seed=4)
    stats, samples, tx = stream_and_receive(motion, speed=3.0, max_payload=max_payload)
    check_every_sample(motion, samples)
    assert stats.samples == motion.num_samples
    assert stats.rejected_total == 0 and stats.unknown_type == 0
    assert stats.lost == stats.out_of_order == stats.duplicates == stats.restarts == 0
    assert stats.incomplete == 0 and not stats.bad_samples
    per_sample = 4 if max_payload == P.DEFAULT_MAX_PAYLOAD else 4 + 3 + 2  # 6, 10 items
    assert tx.stats.datagrams == stats.datagrams == per_sample * motion.num_samples
    # The header time code is the motion time; the type-25 clock the sender's.
    assert [s.time_code_ms for s in samples] == [round(t * 1000) for t in motion.t]
    assert all(s.clock_time_s is not None for s in samples)


def test_reader_drain_decodes_on_the_readers_call_with_kernel_arrival_times():
    """drain="reader": nothing is decoded until a reader asks (the watchdog
    set far off here); then every datagram, in order, each sample with the
    kernel's arrival time (Linux), which precedes the late read; with the
    watchdog at its default the samples arrive with no reader at all."""
    motion = random_motion(n=30, rate_hz=60.0, seed=8)
    with MvnReceiver(port=0, history=100, drain="reader", idle_drain_s=60.0) as rx:
        with MvnSender("127.0.0.1", rx.port) as tx:
            tx.stream(motion, speed=4.0)
        sent_at = time.monotonic()
        time.sleep(0.2)
        assert rx.stats.datagrams == 0  # queued on the socket, not decoded
        t_read = time.monotonic()
        newest = rx.latest()
        assert rx.stats.datagrams == tx.stats.datagrams
        assert newest is not None and newest.sample_counter == motion.num_samples - 1
        samples, newest_number = rx.samples_after(0)
        check_every_sample(motion, samples)
        later, _ = rx.samples_after(10)  # numbered from 1: counters 10..
        assert [s.sample_counter for s in later] == list(range(10, motion.num_samples))
        assert rx.samples_after(newest_number) == ([], newest_number)
        if sys.platform.startswith("linux"):  # SO_TIMESTAMPNS
            assert all(s.arrival_time <= sent_at + 1e-3 for s in samples)
            assert all(s.arrival_time < t_read - 0.1 for s in samples)
    with MvnReceiver(port=0, drain="reader") as rx, MvnSender("127.0.0.1", rx.port) as tx:
        tx.stream(motion, speed=4.0)
        assert rx.wait_for_samples(motion.num_samples, WAIT_S)  # the watchdog drained
    with pytest.raises(ValueError, match="drain"):
        MvnReceiver(port=0, drain="sometimes")


def test_receiver_latest_and_arrival_time():
    motion = random_motion(n=20, rate_hz=50.0, seed=5)
    with MvnReceiver(port=0) as rx:
        assert rx.port > 0 and rx.latest() is None and rx.running
        before = time.monotonic()
        with MvnSender(port=rx.port) as tx:
            tx.stream(motion, speed=2.0)
        assert rx.wait_until(lambda r: r.latest() is not None
                             and r.latest().sample_counter == 19, WAIT_S)
        s = rx.latest()
        assert before <= s.first_arrival_time <= s.arrival_time <= time.monotonic()
        assert_frame_equal(s.frame, motion.frame(19), index=19)
    assert not rx.running


def test_garbage_datagrams_are_counted_and_do_not_stop_the_receiver():
    rng = np.random.default_rng(6)
    motion = random_motion(n=10, rate_hz=100.0, seed=6)
    valid = P.encode_sample(motion.frame(0), 0)
    garbage = [rng.bytes(int(rng.integers(0, 300))) for _ in range(40)]
    garbage = [g for g in garbage if not g.startswith(b"MXTP")]
    garbage += [valid[1][:30], valid[1][:-1], b"MXTP02" + bytes(18), b"\xff" * 24]
    with MvnReceiver(port=0, history=100) as rx, MvnSender(port=rx.port) as tx:
        tx.send_datagrams(garbage)
        assert rx.wait_until(lambda r: r.stats.datagrams >= len(garbage), WAIT_S)
        st = rx.stats
        assert st.rejected_total == len(garbage) and st.samples == 0
        assert "internal_error" not in st.rejected
        assert rx.running
        tx.stream(motion, speed=4.0)
        assert rx.wait_for_samples(motion.num_samples, WAIT_S)
        check_every_sample(motion, rx.samples())
        assert rx.stats.rejected_total == len(garbage)


def test_two_suits_on_one_port_are_separated_by_character_id():
    a = random_motion(n=15, rate_hz=60.0, seed=7)
    b = random_motion(n=15, rate_hz=60.0, seed=8)
    with MvnReceiver(port=0, character_id=3, history=100) as rx:
        with MvnSender(port=rx.port, character_id=2) as ta, \
                MvnSender(port=rx.port, character_id=3) as tb:
            for i in range(15):
                ta.send_frame(a.frame(i), i)
                tb.send_frame(b.frame(i), i)
        assert rx.wait_for_samples(15, WAIT_S)
        assert rx.wait_until(lambda r: r.stats.datagrams >= 120, WAIT_S)
        check_every_sample(b, rx.samples())
        assert rx.stats.other_character == 60


# ----------------------------------------------------------------- faults


def test_injected_duplicates_and_nan_are_counted_exactly():
    motion = random_motion(n=60, rate_hz=60.0, seed=9)
    inj = StreamFaultInjector(FaultSpec.parse("duplicate=0.2,nan=0.1,seed=3"))
    stats, samples, _ = stream_and_receive(motion, hook=inj)
    c = inj.counts
    assert c.duplicated > 0 and c.nan_samples > 0
    assert stats.duplicates == c.duplicated
    assert stats.rejected == {"non_finite": c.nan_samples}
    # A sample whose pose was corrupted never reaches the receiver's output.
    assert stats.samples == motion.num_samples - c.nan_samples
    counters = [s.sample_counter for s in samples]
    assert counters == sorted(set(counters))
    for s in samples:
        assert_frame_equal(s.frame, motion.frame(s.sample_counter))


def test_injected_loss_and_dropout_lose_samples_never_corrupt_them():
    motion = random_motion(n=120, rate_hz=60.0, seed=10)
    inj = StreamFaultInjector(FaultSpec.parse("loss=0.1,dropout=0.3@0.5"))
    stats, samples, _ = stream_and_receive(motion, hook=inj)
    assert inj.counts.lost > 0 and inj.counts.dropout_samples >= 17
    counters = [s.sample_counter for s in samples]
    assert counters == sorted(set(counters)) and len(counters) < motion.num_samples
    assert not any(30 <= k < 48 for k in counters)  # the dropout window
    assert stats.lost == counters[-1] - counters[0] + 1 - len(counters)
    assert stats.rejected_total == 0
    for s in samples:
        assert_frame_equal(s.frame, motion.frame(s.sample_counter))


def test_injected_restart_is_detected():
    motion = random_motion(n=60, rate_hz=60.0, seed=11)
    inj = StreamFaultInjector(FaultSpec.parse("restart@0.5"))
    stats, samples, _ = stream_and_receive(motion, hook=inj, expect=60)
    k = 30  # first sample at t >= 0.5 s
    assert inj.counts.restarts == 1
    assert stats.restarts == 1 and stats.samples == 60
    assert stats.out_of_order == stats.lost == 0
    assert [s.sample_counter for s in samples] == list(range(k)) + list(range(60 - k))
    for j, s in enumerate(samples):
        want = motion.frame(j)
        if j >= k:  # the restarted sender's time code starts again from 0
            want = dataclasses.replace(want, t=want.t - motion.t[k])
        assert_frame_equal(s.frame, want)


def test_reordering_never_delivers_an_older_sample_after_a_newer_one():
    motion = random_motion(n=120, rate_hz=120.0, seed=12)
    inj = StreamFaultInjector(FaultSpec.parse("reorder=0.2,reorder_depth=8,seed=5"))
    stats, samples, _ = stream_and_receive(motion, hook=inj)
    assert inj.counts.reordered > 0
    counters = [s.sample_counter for s in samples]
    assert counters == sorted(set(counters))
    assert stats.datagrams == 4 * motion.num_samples  # nothing lost, flushed at the end
    assert stats.samples + stats.lost == counters[-1] + 1 - counters[0]
    for s in samples:
        assert_frame_equal(s.frame, motion.frame(s.sample_counter))


# ---------------------------------------------------------------- the CLI


def _cli_source(tmp_path: Path):
    """A motion file or spec for the CLI, and the motion it loads to."""
    from icub_teleop.motion.load import load_motion
    try:
        import icub_teleop.motion.synthetic  # noqa: F401
        spec = "synthetic:squat"
    except ImportError:
        try:
            from icub_teleop.motion.mvnx import write_mvnx
        except ImportError:
            pytest.skip("neither synthetic motions nor the MVNX writer are available")
        spec = str(write_mvnx(random_motion(n=120, rate_hz=60.0, seed=13),
                              tmp_path / "random.mvnx"))
    return spec, load_motion(spec)


def _cli(*args) -> list[str]:
    exe = REPO / ".venv" / "bin" / "icub-teleop"
    if exe.exists():
        return [str(exe), *args]
    return [sys.executable, "-m", "icub_teleop.app.cli", *args]


def _env():
    env = dict(os.environ)
    env["PYTHONPATH"] = str(REPO) + os.pathsep + env.get("PYTHONPATH", "")
    return env


def test_icub_teleop_stream_cli_delivers_the_whole_recording(tmp_path):
    spec, motion = _cli_source(tmp_path)
    speed = max(1.0, motion.duration / 1.5)  # a few seconds at most
    with MvnReceiver(port=0, history=2 * motion.num_samples) as rx:
        proc = subprocess.run(
            _cli("stream", spec, "--port", str(rx.port), "--speed", f"{speed:g}",
                 "--character-id", "4"),
            cwd=REPO, env=_env(), capture_output=True, text=True, timeout=300)
        assert proc.returncode == 0, proc.stderr
        lines = proc.stdout.strip().splitlines()
        assert len(lines) == 2 and f"{motion.num_samples} samples" in lines[0]
        assert f"sent {motion.num_samples} samples" in lines[1]
        assert rx.wait_for_samples(motion.num_samples, WAIT_S)
        samples = rx.samples()
        check_every_sample(motion, samples)
        assert {s.character_id for s in samples} == {4}
        st = rx.stats
        assert st.rejected_total == st.lost == st.duplicates == st.out_of_order == 0


def test_icub_teleop_stream_ctrl_c_ends_cleanly(tmp_path):
    spec, motion = _cli_source(tmp_path)
    with MvnReceiver(port=0) as rx:
        proc = subprocess.Popen(
            _cli("stream", spec, "--port", str(rx.port), "--loop"),
            cwd=REPO, env=_env(), stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        try:
            assert rx.wait_for_samples(5, 120.0), "no samples from the CLI"
            proc.send_signal(signal.SIGINT)
            out, err = proc.communicate(timeout=60)
        finally:
            if proc.poll() is None:
                proc.kill()
                proc.communicate()
    assert proc.returncode == 0, err
    assert "Traceback" not in err
    summary = out.strip().splitlines()[-1]
    assert "interrupted" in summary and "sent" in summary


def test_icub_teleop_stream_bad_input_is_one_line_error(tmp_path):
    proc = subprocess.run(_cli("stream", str(tmp_path / "absent.mvnx"), "--port", "9"),
                          cwd=REPO, env=_env(), capture_output=True, text=True, timeout=120)
    assert proc.returncode == 2
    assert proc.stderr.startswith("icub-teleop: error:") and "Traceback" not in proc.stderr
    proc = subprocess.run(_cli("stream", str(tmp_path / "x.mvnx"), "--fault", "bogus=1"),
                          cwd=REPO, env=_env(), capture_output=True, text=True, timeout=120)
    assert proc.returncode == 2 and "bogus" in proc.stderr


def test_sender_refuses_bad_arguments():
    with pytest.raises(ValueError):
        MvnSender(port=0)
    with pytest.raises(ValueError):
        MvnSender(port=9763, character_id=300)
    with MvnSender(port=9) as tx, pytest.raises(ValueError):
        tx.stream(random_motion(n=2), speed=0.0)


def test_receiver_stop_is_idempotent_and_the_port_is_reusable():
    rx = MvnReceiver(port=0).start()
    port = rx.port
    rx.stop()
    rx.stop()
    assert not rx.running
    with MvnReceiver(port=port) as again:
        assert again.port == port
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.close()


class _Clocks:
    """A monotonic clock that advances 1 us per read, and a wall clock
    `offset` ahead of it; `preempt_next_realtime_s` makes the next wall-clock
    read happen that much later (the reading thread descheduled between
    the two reads)."""

    def __init__(self, offset: float) -> None:
        self.t, self.offset, self.preempt_next_realtime_s = 100.0, offset, 0.0

    def monotonic(self) -> float:
        self.t += 1e-6
        return self.t

    def realtime(self) -> float:
        self.t += self.preempt_next_realtime_s
        self.preempt_next_realtime_s = 0.0
        return self.t + self.offset


def test_kernel_stamps_stay_in_order_when_the_reader_is_preempted_between_clock_reads():
    """The receiver's realtime -> monotonic conversion of kernel stamps: a
    preemption of 0.5 ms between the clock reads that measure the offset
    (seen under load: a later sample's arrival 0.36 ms before the one
    before it) moves no arrival by more than a few us, and arrivals come out
    in order, never later than now; a wall-clock step is followed at the
    next refresh."""
    clocks = _Clocks(offset=1.7e9)
    clock = KernelStampClock(refresh_s=1.0, monotonic=clocks.monotonic,
                             realtime=clocks.realtime)
    arrivals, truth = [], []
    for i in range(3000):  # 3 s of datagrams, 1 ms apart, read 50 us after arrival
        t_arrival = clocks.t + 1e-3
        clocks.t = t_arrival + 50e-6
        if i % 400 == 0:
            clocks.preempt_next_realtime_s = 5e-4  # inside the next measurement
        arrivals.append(clock.arrival(t_arrival + clocks.offset, now=clocks.t))
        truth.append(t_arrival)
    err = np.abs(np.array(arrivals) - np.array(truth))
    assert err.max() < 5e-6
    assert arrivals == sorted(arrivals)
    # a stamp ahead of now (the wall clock stepped back) is now at the latest;
    # one behind the last arrival returned is not earlier than it
    now = clocks.monotonic()
    assert clock.arrival(now + clocks.offset + 1.0, now) == now
    assert clock.arrival(now + clocks.offset - 1.0, clocks.monotonic()) == now
    # the wall clock steps 2 s ahead: followed within refresh_s
    clocks.offset += 2.0
    clocks.t += 1.0
    t_arrival = clocks.t
    clocks.t += 50e-6
    assert abs(clock.arrival(t_arrival + clocks.offset, clocks.t) - t_arrival) < 5e-6
