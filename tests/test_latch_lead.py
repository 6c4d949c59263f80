"""MvnSource's live latch lead (latency): a live source latches
`latch_lead_s` before each multiple of its period, so that the mapper ticking
on the multiples maps the sample in the same tick; replay is unaffected."""

import numpy as np
import pytest
from mvn_stream_helpers import random_motion
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import DiagramBuilder

from icub_teleop.errors import ConfigError
from icub_teleop.motion.source import STATUS_SAMPLE_INDEX, MvnSource, MvnSourceConfig
from icub_teleop.motion.udp import MvnReceiver, MvnSender

WAIT_S = 20.0
PERIOD = 0.004


def _index_after(source: MvnSource, t: float) -> float:
    builder = DiagramBuilder()
    builder.AddSystem(source)
    sim = Simulator(builder.Build())
    sim.Initialize()
    sim.AdvanceTo(0.001)  # past the latches at 0 (initialization, first tick): no sample yet
    rx = source.receiver
    with MvnSender(port=rx.port, character_id=3) as tx:
        tx.send_frame(random_motion(n=2, rate_hz=60.0, seed=5).frame(1), 77)
    assert rx.wait_for_samples(1, WAIT_S)
    sim.AdvanceTo(t)
    ctx = source.GetMyContextFromRoot(sim.get_context())
    return float(source.GetOutputPort("status").Eval(ctx)[STATUS_SAMPLE_INDEX])


@pytest.mark.parametrize("lead, latched", [(0.001, True), (0.0, False)])
def test_live_latch_comes_lead_before_the_tick(lead, latched):
    """Advanced to just past PERIOD - lead (and before the tick at PERIOD):
    the sample is latched with the lead, not yet without it."""
    with MvnReceiver(port=0, character_id=3) as rx:
        source = MvnSource(MvnSourceConfig(mode="live", period_s=PERIOD, latch_lead_s=lead),
                           receiver=rx)
        got = _index_after(source, PERIOD - 0.0005)
    assert (got == 77) == latched


def test_replay_latches_on_the_multiples_whatever_the_lead():
    motion = random_motion(n=20, rate_hz=1000.0, seed=6)
    source = MvnSource(MvnSourceConfig(mode="replay", period_s=PERIOD, latch_lead_s=0.002), motion)
    builder = DiagramBuilder()
    builder.AddSystem(source)
    sim = Simulator(builder.Build())
    sim.Initialize()
    sim.AdvanceTo(PERIOD - 1e-4)  # the latch at 0 only (a lead would have latched at 0.002)
    ctx = source.GetMyContextFromRoot(sim.get_context())
    assert source.GetOutputPort("status").Eval(ctx)[STATUS_SAMPLE_INDEX] == 0.0
    sim.AdvanceTo(PERIOD + 1e-4)
    np.testing.assert_equal(source.GetOutputPort("status").Eval(ctx)[STATUS_SAMPLE_INDEX],
                            motion.index_at(motion.t[0] + PERIOD))


@pytest.mark.parametrize("lead", [-0.001, PERIOD, 0.01])
def test_a_lead_outside_the_period_is_refused(lead):
    with pytest.raises(ConfigError, match="latch_lead_s"):
        MvnSourceConfig(mode="live", period_s=PERIOD, latch_lead_s=lead).validate()
