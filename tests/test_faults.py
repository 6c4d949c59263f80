"""Fault injection specs and the stream fault injector (no network)."""

from __future__ import annotations

import struct

import pytest
from mvn_stream_helpers import random_motion

from icub_teleop.motion import protocol as P
from icub_teleop.motion.faults import FaultSpec, StreamFaultInjector

MOTION = random_motion(n=50, rate_hz=50.0, seed=2)


def sample_datagrams(i, counter=None):
    return P.encode_sample(MOTION.frame(i), i if counter is None else counter)


def run(spec: str, seed=None):
    inj = StreamFaultInjector(FaultSpec.parse(spec), seed=seed)
    out = []
    for i in range(MOTION.num_samples):
        out += inj(sample_datagrams(i), float(MOTION.t[i]))
    return inj, out + inj.flush()


def test_parse_the_documented_example():
    s = FaultSpec.parse("loss=0.1,dropout=0.5@3.0,reorder=0.05,duplicate=0.02,restart@4.0")
    assert (s.loss, s.reorder, s.duplicate) == (0.1, 0.05, 0.02)
    assert s.dropouts == ((3.0, 0.5),) and s.restarts == (4.0,)
    assert s.in_dropout(3.2) and not s.in_dropout(3.5) and not s.in_dropout(2.9)
    assert FaultSpec.parse(s.describe()) == s
    assert FaultSpec.parse("") == FaultSpec() and FaultSpec().is_empty()
    assert FaultSpec().describe() == "none"
    two = FaultSpec.parse("dropout=0.2@5, dropout=0.1@1,nan=0.01,jump=0.005,seed=3,dup=0.1")
    assert two.dropouts == ((1.0, 0.1), (5.0, 0.2)) and two.duplicate == 0.1
    assert FaultSpec.parse(two.describe()) == two


@pytest.mark.parametrize("bad", ["loss=2", "loss=x", "bogus=1", "dropout=0.5", "restart=1",
                                 "dropout=-1@2", "reorder_depth=0", "seed=1.5", "loss=nan"])
def test_parse_errors_name_the_entry(bad):
    with pytest.raises(ValueError, match="fault spec"):
        FaultSpec.parse(bad)


def test_injection_is_reproducible_and_accounted():
    spec = "loss=0.1,duplicate=0.1,reorder=0.1,dropout=0.19@0.4,seed=4"
    a, out_a = run(spec)
    b, out_b = run(spec)
    assert out_a == out_b and a.counts == b.counts
    _, out_c = run(spec, seed=5)
    assert out_c != out_a
    c = a.counts
    assert c.datagrams_in == 4 * MOTION.num_samples
    assert c.dropout_samples == 10 and c.dropout == 40
    assert c.lost > 0 and c.duplicated > 0 and c.reordered > 0
    assert len(out_a) == c.datagrams_out == c.datagrams_in - c.lost - c.dropout + c.duplicated


def test_restart_rewrites_counter_and_time_code():
    inj, out = run("restart@0.5")
    counters = [struct.unpack_from(">I", d, 6)[0] for d in out if d[4:6] == b"02"]
    codes = [struct.unpack_from(">I", d, 12)[0] for d in out if d[4:6] == b"02"]
    assert counters == list(range(25)) + list(range(25))
    assert codes[25] == 0 and codes[26] == 20
    assert inj.counts.restarts == 1


def test_nan_and_jump_corrupt_one_value():
    inj, out = run("nan=0.2,jump=0.2,seed=1")
    dec = P.StreamDecoder()
    for d in out:
        dec.handle_datagram(d)
    assert inj.counts.nan_samples > 0 and inj.counts.jump_samples > 0
    assert dec.stats.rejected == {"non_finite": inj.counts.nan_samples}
    assert dec.stats.samples == MOTION.num_samples - inj.counts.nan_samples
