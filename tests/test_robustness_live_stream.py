"""Stream faults on loopback UDP: `icub-teleop stream --fault`
into a live run of the simulated iCub (`live` scenario on a free port). For
each fault the run completes, the robot stands, every command stays in the
envelope, the receiver's counters are exactly those the injected datagrams
imply (the same seeded injector run offline) and every received sample is
checked by the mapper. The dropout and its velocity steps:
test_robustness_live_input.py.

The operator raises its arms (up to 0.8 rad/s), streamed at half speed (the
simulation on a loaded 2-core machine runs at a third to a half of real
time)."""

from __future__ import annotations

import pytest
from robustness_helpers import check_live_run, live_run, operator_file

pytestmark = pytest.mark.slow
SPEED = "0.5"  # stream speed factor


def run_with(tmp_path, spec: str):
    path, motion = operator_file(tmp_path)
    r = live_run(tmp_path, [[str(path), "--speed", SPEED, "--fault", spec]], duration_s=4.0)
    return r, check_live_run(r, motion, spec)


def test_random_loss_of_10_percent(tmp_path):
    r, sent = run_with(tmp_path, "loss=0.1,seed=1")
    assert sent["lost"] > 0.05 * sent["datagrams"]
    rx = r.receiver_stats
    missing = sent["samples"] - rx.samples  # a required datagram was lost
    assert 0 < rx.lost <= missing <= sent["samples lost"]  # (a lost time code is not fatal)
    assert r.summary["input"]["rejected"] == 0


def test_reordering(tmp_path):
    r, sent = run_with(tmp_path, "reorder=0.1,reorder_depth=8,seed=2")
    assert sent["reordered"] > 0
    assert r.receiver_stats.out_of_order > 0  # the late ones were dropped, not used


def test_duplicates(tmp_path):
    r, sent = run_with(tmp_path, "duplicate=0.1,seed=3")
    assert sent["duplicated"] > 0 and r.receiver_stats.duplicates == sent["duplicated"]
    assert r.receiver_stats.samples == sent["samples"]  # none lost, none twice


def test_bursts(tmp_path):
    """The sender stalls for 12 samples (100 ms at half speed) and then
    sends them at once: none is lost; a stall longer than the hold time
    (in simulated time: that depends on the machine's speed) holds the
    references and blends them back in."""
    r, sent = run_with(tmp_path, "burst=0.02,burst_len=12,seed=2")
    assert sent["bursts"] >= 3
    assert r.receiver_stats.samples == sent["samples"] and r.receiver_stats.lost == 0


def test_a_restarted_sender_with_a_new_sample_counter(tmp_path):
    r, sent = run_with(tmp_path, "restart@0.6")
    assert sent["restarts"] == 1 and r.receiver_stats.restarts == 1
    assert r.receiver_stats.samples == sent["samples"]
    assert r.summary["input"]["rejected"] == 0  # no jump: the motion goes on
    assert r.summary["input"]["interruptions"] == 1  # the end of the stream only
