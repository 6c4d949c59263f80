"""MvnSource LeafSystem: replay (zero-order hold on simulation time) and live
(latest sample of a loopback UDP stream), status and staleness."""

from __future__ import annotations

import math
import threading

import numpy as np
import pytest
from mvn_stream_helpers import assert_frame_equal, random_motion
from pydrake.common.yaml import yaml_load_typed
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import DiagramBuilder

from icub_teleop.errors import ConfigError
from icub_teleop.motion.faults import apply_replay_faults
from icub_teleop.motion.source import (
    STATUS_FRESH,
    STATUS_SAMPLE_AGE,
    STATUS_SAMPLE_INDEX,
    MvnSource,
    MvnSourceConfig,
    ReplayLatch,
)
from icub_teleop.motion.udp import MvnReceiver, MvnSender

WAIT_S = 20.0


def build(source: MvnSource):
    builder = DiagramBuilder()
    builder.AddSystem(source)
    diagram = builder.Build()
    sim = Simulator(diagram)
    sim.Initialize()
    return sim, source.GetMyContextFromRoot(sim.get_context())


def outputs(source, context):
    frame = source.GetOutputPort("human_frame").Eval(context)
    status = source.GetOutputPort("status").Eval(context)
    return frame, status


def test_config_loads_typed_from_yaml():
    cfg = yaml_load_typed(schema=MvnSourceConfig, data="""
mode: live
timeout_s: 0.25
period_s: 0.01
host: 0.0.0.0
port: 9999
character_id: 2
""")
    assert cfg == MvnSourceConfig("live", 0.25, 0.01, "0.0.0.0", 9999, 2)
    default = yaml_load_typed(schema=MvnSourceConfig, data="{}")
    assert default == MvnSourceConfig()
    assert (default.mode, default.timeout_s, default.period_s) == ("replay", 0.1, 0.004)
    assert default.character_id is None and default.port == 9763


@pytest.mark.parametrize("bad", [dict(mode="file"), dict(timeout_s=0.0),
                                 dict(period_s=-1.0), dict(period_s=math.nan)])
def test_bad_config_is_refused(bad):
    with pytest.raises(ConfigError, match="MvnSourceConfig"):
        MvnSource(MvnSourceConfig(**bad), motion=random_motion(n=3))


def test_replay_needs_a_motion():
    with pytest.raises(ValueError, match="motion"):
        MvnSource(MvnSourceConfig(mode="replay"))


def test_replay_outputs_the_sample_of_the_latch_tick():
    motion = random_motion(n=60, rate_hz=30.0, seed=20)  # 2 s
    period = 0.004
    source = MvnSource(MvnSourceConfig(period_s=period), motion=motion)
    sim, ctx = build(source)
    frame, status = outputs(source, ctx)
    assert frame.index == 0 and status[STATUS_FRESH] == 1.0
    for t in (0.123, 0.457, 0.99, 1.31, 1.95):
        sim.AdvanceTo(t)
        # The last latch is at the last tick k * period strictly before t
        # (Drake performs the update due exactly at t on the next step).
        tick = math.ceil(t / period - 1e-9) * period - period
        i = motion.index_at(tick)
        assert motion.index_at(t - period) == i == motion.index_at(t)  # unambiguous times
        frame, status = outputs(source, ctx)
        assert frame.index == i
        assert_frame_equal(frame, motion.frame(i), t_atol=0.0)
        assert status[STATUS_SAMPLE_INDEX] == i and status[STATUS_FRESH] == 1.0
        assert status[STATUS_SAMPLE_AGE] == pytest.approx(tick - motion.t[i], abs=1e-9)


def test_replay_output_is_latched_not_recomputed_per_eval():
    motion = random_motion(n=60, rate_hz=30.0, seed=21)
    source = MvnSource(MvnSourceConfig(), motion=motion)
    sim, ctx = build(source)
    sim.AdvanceTo(0.5)
    frame, status = outputs(source, ctx)
    sim.get_context().SetTime(1.7)  # no update event in between: the outputs must not move
    frame2, status2 = outputs(source, ctx)
    assert frame2 is frame and np.array_equal(status2, status)
    sim.get_context().SetTime(0.5)
    sim.AdvanceTo(1.8)
    assert outputs(source, ctx)[0].index == motion.index_at(1.796)


@pytest.mark.parametrize("fault", ["", "loss=0.3,seed=4"])
def test_replay_latch_delivers_every_sample_once_and_lost_ones_never(fault):
    motion = random_motion(n=120, rate_hz=240.0, seed=23)
    m = apply_replay_faults(motion, fault) if fault else motion
    mask = getattr(m, "delivered", np.ones(motion.num_samples, dtype=bool))
    assert fault == "" or not mask.all()
    latch = ReplayLatch(m, timeout_s=0.1)
    s = latch.initial()
    assert s.frame.index == 0 and s.frames == () and not s.fresh and s.index == -1
    delivered = []
    for k in range(40):  # a latch every 10 ms: two or three samples new at each
        t = k * 0.01
        s = latch.latch(t, s)
        delivered += [f.index for f in s.frames]
        assert s.index == m.index_at(motion.t[0] + t) and s.frame.index == s.index
        assert s.age_s == pytest.approx(motion.t[0] + t - motion.t[s.index], abs=1e-12)
        assert s.fresh == (s.age_s <= 0.1)
        again = latch.latch(t, s)  # the same index again: nothing new, the frame kept
        assert again.frames == () and again.frame is s.frame and again.cursor == s.cursor
    assert delivered == [i for i in range(s.index + 1) if mask[i]]


def test_replay_goes_stale_after_the_recording_ends():
    motion = random_motion(n=30, rate_hz=30.0, seed=22)  # last sample at t = 29/30
    timeout = 0.1
    source = MvnSource(MvnSourceConfig(timeout_s=timeout), motion=motion)
    sim, ctx = build(source)
    sim.AdvanceTo(motion.t[-1] + timeout / 2)
    frame, status = outputs(source, ctx)
    assert frame.index == 29 and status[STATUS_FRESH] == 1.0
    sim.AdvanceTo(motion.t[-1] + 3 * timeout)
    frame, status = outputs(source, ctx)
    assert frame.index == 29  # holds the last sample
    assert status[STATUS_FRESH] == 0.0 and status[STATUS_SAMPLE_AGE] > timeout


def _advance_until(sim, source, ctx, predicate, wall_timeout_s):
    """Advance the (real-time paced) simulator in 20 ms steps until
    predicate(frame, status) holds or wall_timeout_s of simulated time passes."""
    t_end = ctx.get_time() + wall_timeout_s
    while ctx.get_time() < t_end:
        sim.AdvanceTo(ctx.get_time() + 0.02)
        frame, status = outputs(source, ctx)
        if predicate(frame, status):
            return frame, status.copy()
    return None


def test_live_mode_follows_a_loopback_stream_then_goes_stale():
    motion = random_motion(n=60, rate_hz=60.0, seed=23)
    timeout = 0.2
    source = MvnSource(MvnSourceConfig(mode="live", port=0, timeout_s=timeout))
    try:
        port = source.receiver.port
        sim, ctx = build(source)
        sim.set_target_realtime_rate(1.0)  # live mode: sample age is wall-clock
        frame, status = outputs(source, ctx)
        assert frame is None
        assert status[STATUS_FRESH] == 0.0 and status[STATUS_SAMPLE_INDEX] == -1
        assert math.isinf(status[STATUS_SAMPLE_AGE])

        stop = threading.Event()
        sender = MvnSender(port=port, character_id=1)
        thread = threading.Thread(target=sender.stream, args=(motion,),
                                  kwargs=dict(loop=True, stop=stop), daemon=True)
        thread.start()
        try:
            got = _advance_until(sim, source, ctx,
                                 lambda f, s: s[STATUS_FRESH] == 1.0 and s[STATUS_SAMPLE_INDEX] > 5,
                                 WAIT_S)
            assert got is not None, "the live source never became fresh"
            frame, status = got
            k = int(status[STATUS_SAMPLE_INDEX])
            assert frame.index == k
            want = motion.frame(k % motion.num_samples)
            loop_s = (k // motion.num_samples) * (motion.duration + 1 / motion.rate_hz)
            np.testing.assert_allclose(frame.joint_angles, want.joint_angles, atol=2e-6)
            assert frame.t == pytest.approx(want.t + loop_s, abs=0.5e-3)
            assert 0.0 <= status[STATUS_SAMPLE_AGE] <= timeout
        finally:
            stop.set()
            thread.join(WAIT_S)
            sender.close()
        got = _advance_until(sim, source, ctx, lambda f, s: s[STATUS_FRESH] == 0.0, WAIT_S)
        assert got is not None, "the live source never went stale"
        frame, status = got
        assert frame is not None and frame.index >= k  # holds the last sample
        assert status[STATUS_SAMPLE_AGE] > timeout
        assert source.receiver.stats.rejected_total == 0
    finally:
        source.close()
    assert not source.receiver.running


def test_live_mode_with_a_given_receiver_and_initial_frame():
    motion = random_motion(n=5, rate_hz=60.0, seed=24)
    with MvnReceiver(port=0, character_id=7) as rx:
        source = MvnSource(MvnSourceConfig(mode="live"), receiver=rx,
                           initial_frame=motion.frame(0))
        sim, ctx = build(source)
        frame, status = outputs(source, ctx)
        assert frame.index == 0 and status[STATUS_FRESH] == 0.0
        with MvnSender(port=rx.port, character_id=7) as tx:
            tx.send_frame(motion.frame(3), 42)
        assert rx.wait_for_samples(1, WAIT_S)
        sim.AdvanceTo(0.01)
        frame, status = outputs(source, ctx)
        assert frame.index == 42 and status[STATUS_SAMPLE_INDEX] == 42
        assert_frame_equal(frame, motion.frame(3))
        source.close()  # not its receiver: stays up
        assert rx.running
