"""Live input faults on loopback UDP, `icub-teleop stream` into a
live run of the simulated iCub: a 0.5 s dropout (the references hold, the
commanded velocities ramp down, the motion blends back in: no velocity step
above safety.max_velocity_step_rad_s, and there is one without the ramp and
the blend), a second suit on the same port (the run follows the one of
mvn_source.character_id) and data faults in the stream (NaN, inf and
non-unit quaternions rejected by the decoder, jumps and far segments by the
mapper, each counted with its reason, exactly as injected).

Streamed at 0.3x speed: the velocity steps must measure the references,
not a simulation that runs at a third of real time on a loaded machine with
the operator's samples piling up behind it."""

from __future__ import annotations

import numpy as np
import pytest
from robustness_helpers import (
    check_live_run,
    expected_stream,
    live_run,
    operator_file,
    sender_counts,
)

from icub_teleop.app.robustness import SafetyConfig
from icub_teleop.motion.model import NUM_JOINTS

pytestmark = pytest.mark.slow
LIMIT = SafetyConfig().max_velocity_step_rad_s
# 0.5 s of the operator's motion while the arms rise fast (0.55 rad/s at its
# start): without the rate ramp the step there is about 0.3 (the stream's
# speed) x 0.55 = 0.17 rad/s at real time, more when the simulation lags
# (its clock ratio grows), so above the 0.1 limit whatever the machine's
# pace (at 0.75 s, 0.29 rad/s, the step sat at the limit: 0.088 to 0.109)
DROPOUT = "dropout=0.5@1.0"


@pytest.mark.parametrize("smooth", [True, False])
def test_a_dropout_holds_then_blends_back_in_without_a_velocity_step(tmp_path, smooth):
    path, motion = operator_file(tmp_path, length_s=2.0)  # up to 1.4 rad/s at its end
    extra = {} if smooth else {"rate_decay_s": 0.0, "blend_s": 0.0}
    r = live_run(tmp_path, [[str(path), "--speed", "0.3", "--fault", DROPOUT]],
                 duration_s=8.0, retargeting=extra)
    sent = check_live_run(r, motion, DROPOUT)
    assert sent["samples in dropouts"] == 120 and r.receiver_stats.lost == 120
    events = r.summary["command"]["input_events"]
    assert [e["kind"] for e in events] == ["interruption", "resume", "interruption"]
    dropout, resume = events[0], events[1]  # (then the end of the stream)
    # the dropout: 0.5 s of stream (120 samples lost, asserted above in the
    # stream's own clock), 1.67 s of wall time at 0.3x. In simulated time it
    # lasts well over the 0.1 s stale timeout; no upper bound: a simulation
    # paced at real time that lags the stream catches up during the gap, so
    # the gap's simulated length depends on the machine's load (seen: 1.83 s)
    assert 0.2 < resume["start_s"] - dropout["start_s"]
    steps = (dropout["max_velocity_step_rad_s"], resume["max_velocity_step_rad_s"])
    if smooth:
        assert max(steps) <= LIMIT, steps
    else:  # the feed-forward drops at once, the reference jumps
        assert steps[0] > LIMIT and steps[1] > 3 * LIMIT, steps


def test_a_second_suit_on_the_same_port_is_told_apart_by_character_id(tmp_path):
    """Suit 1 streams raised arms, suit 2 stands in N-pose; the run is set
    to suit 2 (mvn_source.character_id): every datagram of suit 1 is counted
    and ignored, the mapper only ever sees suit 2."""
    arms, arms_motion = operator_file(tmp_path, "arms", start_s=2.5)
    still, still_motion = operator_file(tmp_path, "n_pose", start_s=0.0)
    r = live_run(tmp_path, [[str(arms), "--speed", "0.5", "--character-id", "1"],
                            [str(still), "--speed", "0.5", "--character-id", "2"]],
                 character_id=2)
    s = r.summary
    assert s["completed"] and s["fell"] is False
    one, two = (sender_counts(out) for out in r.sender_out)
    rx = r.receiver_stats
    assert s["input"]["stream"]["character_id"] == 2
    assert rx.other_character == one["datagrams"]
    assert rx.samples == two["samples"] and rx.datagrams == one["datagrams"] + two["datagrams"]
    human_q = r.signals["human_q"].T.reshape(-1, NUM_JOINTS, 3)
    mapped = human_q[np.any(human_q != 0.0, axis=(1, 2))]  # after the first sample
    assert len(mapped) > 100

    def nearest(motion, q):
        return np.abs(motion.joint_angles - q).reshape(motion.num_samples, -1).max(axis=1).min()

    assert max(nearest(still_motion, q) for q in mapped[::10]) < 1e-5  # float32 on the wire
    assert min(nearest(arms_motion, q) for q in mapped[::10]) > 1e-3


def test_data_faults_in_the_stream_are_rejected_and_counted_by_reason(tmp_path):
    spec = "nan=0.02,inf=0.02,quat=0.02,jump=0.02,far=0.02,seed=12"
    path, motion = operator_file(tmp_path)
    r = live_run(tmp_path, [[str(path), "--speed", "0.5", "--fault", spec]])
    sent = check_live_run(r, motion, spec)
    inj, _, _ = expected_stream(motion, spec)
    c = inj.counts
    assert min(c.nan_samples, c.inf_samples, c.quat_samples, c.jump_samples, c.far_samples) > 0
    assert (sent["NaN"], sent["inf"], sent["quaternions"], sent["jumps"], sent["far"]) == (
        c.nan_samples, c.inf_samples, c.quat_samples, c.jump_samples, c.far_samples)
    # the decoder drops NaN, inf and non-unit quaternions (the datagram) ...
    assert r.receiver_stats.rejected == {"non_finite": c.nan_samples + c.inf_samples,
                                         "bad_quaternion": c.quat_samples}
    # ... the mapper the physically impossible samples the decoder lets through
    assert r.summary["input"]["rejected_by_reason"] == {"joint_jump": c.jump_samples,
                                                        "segment_far": c.far_samples}
