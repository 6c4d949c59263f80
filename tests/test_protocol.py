"""MVN network streaming codec: encode/decode, reassembly, counted rejections."""

from __future__ import annotations

import struct

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from mvn_stream_helpers import assert_frame_equal, random_motion

from icub_teleop.errors import DatagramError
from icub_teleop.motion import protocol as P
from icub_teleop.motion.model import JOINT_NAMES, JOINT_SEGMENTS, SEGMENT_INDEX

MOTION = random_motion(n=12, rate_hz=60.0, seed=1)
RECEIVER = None  # an MvnReceiver, bound but not started (setup_module)


def feed(decoder, datagrams, arrival_time=None):
    out = []
    for d in datagrams:
        out += decoder.handle_datagram(d, arrival_time)
    return out


def check_invariant(stats: P.StreamStats):
    assert stats.datagrams == stats.accepted + stats.unknown_type + stats.rejected_total
    assert "internal_error" not in stats.rejected
    assert "internal_error" not in stats.bad_samples


# ---------------------------------------------------------------- encoding


def test_header_layout_is_the_mvn_one():
    d = P.encode_sample(MOTION.frame(3), 1234, character_id=5, time_code_ms=65432)
    by_type = {int(x[4:6]): x for x in d}
    pose = by_type[P.POSE_QUATERNION]
    assert pose[:6] == b"MXTP02"
    (counter, dg_counter, n_items, tc, char, n_body, n_props, n_fingers,
     payload) = struct.unpack(">IBBIBBBB2xH", pose[6:24])
    assert (counter, dg_counter, n_items, tc, char) == (1234, 0x80, 23, 65432, 5)
    assert (n_body, n_props, n_fingers, payload) == (23, 0, 0, 23 * 32)
    assert len(pose) == 24 + 23 * 32
    assert len(by_type[P.JOINT_ANGLES]) == 24 + 22 * 20
    assert len(by_type[P.CENTER_OF_MASS]) == 24 + 12
    tcode = by_type[P.TIME_CODE]
    assert struct.unpack(">i", tcode[24:28])[0] == 12 and tcode[28:] == b"00:01:05.432"
    # first pose item: segment 1 (Pelvis), position, quaternion w x y z.
    sid, *vals = struct.unpack(">i7f", pose[24:56])
    assert sid == 1
    np.testing.assert_allclose(vals[:3], MOTION.p_WS[3, 0], atol=1e-6)
    np.testing.assert_allclose(vals[3:], MOTION.quat_WS[3, 0], atol=1e-6)


def test_joint_angle_items_use_point_ids_of_the_joint_segments():
    d = {int(x[4:6]): x for x in P.encode_sample(MOTION.frame(0), 0)}[P.JOINT_ANGLES]
    for j, (parent, child) in enumerate(JOINT_SEGMENTS):
        pid, cid, *deg = struct.unpack_from(">ii3f", d, 24 + 20 * j)
        assert pid // 256 == SEGMENT_INDEX[parent] + 1
        assert cid // 256 == SEGMENT_INDEX[child] + 1
        np.testing.assert_allclose(deg, np.degrees(MOTION.joint_angles[0, j]), rtol=1e-6)


def test_encode_rejects_what_it_cannot_send():
    f = MOTION.frame(0)
    with pytest.raises(ValueError):
        P.encode_sample(f, 0, message_types=(P.POSE_EULER,))
    with pytest.raises(ValueError):
        P.encode_sample(f, -1)
    bad = type(f)(t=0.0, joint_angles=f.joint_angles * np.nan, p_WS=f.p_WS,
                  quat_WS=f.quat_WS, p_WCoM=f.p_WCoM)
    with pytest.raises(ValueError, match="non-finite"):
        P.encode_sample(bad, 0)
    with pytest.raises(ValueError):
        P.encode_sample(f, 0, max_payload=10)


# --------------------------------------------------------------- round trips


def test_round_trip_every_frame_equal_to_float32():
    dec = P.StreamDecoder()
    for i in range(MOTION.num_samples):
        dgs = P.encode_sample(MOTION.frame(i), 100 + i, clock_time_s=3600.0 + i / 60)
        (s,) = feed(dec, dgs, arrival_time=float(i))
        assert_frame_equal(s.frame, MOTION.frame(i), index=100 + i)
        assert s.sample_counter == 100 + i and s.character_id == 0
        assert s.time_code_ms == round(MOTION.t[i] * 1000)
        assert s.clock_time_s == pytest.approx(3600.0 + i / 60, abs=0.5e-3)
        assert s.arrival_time == float(i)
        assert s.frame.foot_contacts is None
    st_ = dec.stats
    assert st_.samples == MOTION.num_samples
    assert st_.rejected_total == st_.lost == st_.duplicates == st_.out_of_order == 0
    check_invariant(st_)


def test_decode_datagram_gives_si_units():
    f = MOTION.frame(2)
    d = {int(x[4:6]): P.decode_datagram(x) for x in P.encode_sample(f, 9)}
    pose = d[P.POSE_QUATERNION].payload
    np.testing.assert_array_equal(pose.segment_ids, np.arange(1, 24))
    np.testing.assert_allclose(pose.p_WS, f.p_WS, atol=1e-6)
    ja = d[P.JOINT_ANGLES].payload
    np.testing.assert_array_equal(ja.joint_index, np.arange(22))
    np.testing.assert_allclose(ja.angles, f.joint_angles, atol=1e-6)  # rad
    np.testing.assert_allclose(d[P.CENTER_OF_MASS].payload.p_WCoM, f.p_WCoM, atol=1e-6)
    h = d[P.POSE_QUATERNION].header
    assert (h.sample_counter, h.datagram_index, h.is_last, h.num_items) == (9, 0, True, 23)


def test_pose_euler_decodes_to_metres_and_radians():
    rng = np.random.default_rng(3)
    pos_m = rng.uniform(-2, 2, (23, 3))
    rot = rng.uniform(-3, 3, (23, 3))
    (dg,) = P.encode_message(P.POSE_EULER, P.pose_euler_items(pos_m, rot), 4, time_code_ms=7)
    assert len(dg) == 24 + 23 * 28
    assert struct.unpack_from(">i3f", dg, 24)[1] == pytest.approx(pos_m[0, 0] * 100, rel=1e-6)
    out = P.decode_datagram(dg).payload
    assert isinstance(out, P.PoseEulerItems)
    np.testing.assert_allclose(out.position, pos_m, atol=1e-6)
    np.testing.assert_allclose(out.rotation, rot, atol=1e-6)
    # Type 01 alone never makes a frame, but is accepted, not rejected.
    dec = P.StreamDecoder()
    assert dec.handle_datagram(dg) == [] and dec.stats.accepted == 1


def test_split_messages_reassemble_in_any_order():
    f = MOTION.frame(5)
    dgs = P.encode_sample(f, 77, max_payload=100)
    pose = [d for d in dgs if d[4:6] == b"02"]
    assert len(pose) == 8  # 3 items of 32 B per datagram
    flags = [d[10] for d in pose]
    assert flags == list(range(7)) + [0x80 | 7]
    assert all(len(d) - 24 <= 100 for d in dgs)
    shuffled = [dgs[i] for i in np.random.default_rng(0).permutation(len(dgs))]
    for order in (dgs, dgs[::-1], shuffled):
        dec = P.StreamDecoder()
        (s,) = feed(dec, order)
        assert_frame_equal(s.frame, f, index=77)
        assert dec.stats.rejected_total == 0


def test_joint_items_map_by_segments_not_by_position():
    f = MOTION.frame(1)
    items = P.joint_angle_items(f.joint_angles)[np.random.default_rng(1).permutation(22)]
    dgs = [d for d in P.encode_sample(f, 3) if d[4:6] != b"20"]
    dgs += P.encode_message(P.JOINT_ANGLES, items, 3, time_code_ms=round(f.t * 1000))
    (s,) = feed(P.StreamDecoder(), dgs)
    np.testing.assert_allclose(s.frame.joint_angles, f.joint_angles, atol=1e-6)
    assert JOINT_NAMES[7] == "jRightShoulder"


def test_unknown_type_is_skipped_by_payload_size():
    f = MOTION.frame(0)
    dgs = P.encode_sample(f, 1)
    unknown = P.encode_header(13, 1, 0, True, 2, 0, 0, 40) + bytes(range(40))
    dec = P.StreamDecoder()
    (s,) = feed(dec, [dgs[0], unknown, *dgs[1:]])
    assert_frame_equal(s.frame, f)
    assert dec.stats.unknown_type == 1 and dec.stats.rejected_total == 0
    assert P.decode_datagram(unknown).payload is None
    check_invariant(dec.stats)


def test_props_and_fingers_are_ignored_in_the_frame():
    f = MOTION.frame(0)
    ids = np.arange(1, 26)  # 23 body segments + 2 props
    p = np.vstack([f.p_WS, [[9, 9, 9], [8, 8, 8]]])
    q = np.vstack([f.quat_WS, [[1, 0, 0, 0], [1, 0, 0, 0]]])
    items = P.pose_quaternion_items(p, q, ids)
    raw = P.encode_message(P.POSE_QUATERNION, items, 2, time_code_ms=0)[0]
    raw = raw[:18] + b"\x02" + raw[19:]  # number of props
    dgs = [raw] + [d for d in P.encode_sample(f, 2) if d[4:6] != b"02"]
    (s,) = feed(P.StreamDecoder(), dgs)
    np.testing.assert_allclose(s.frame.p_WS, f.p_WS, atol=1e-6)


# --------------------------------------------------------------- rejections


def _with(dg: bytes, offset: int, fmt: str, value) -> bytes:
    b = bytearray(dg)
    struct.pack_into(fmt, b, offset, value)
    return bytes(b)


def _rejection(data: bytes) -> str:
    with pytest.raises(DatagramError) as e:
        P.decode_datagram(data)
    return e.value.reason


def test_each_malformation_has_its_reason():
    by = {int(x[4:6]): x for x in P.encode_sample(MOTION.frame(0), 0)}
    pose, ja, com, tc = (by[k] for k in (2, 20, 24, 25))
    assert _rejection(pose[:23]) == "short_header"
    assert _rejection(b"") == "short_header"
    assert _rejection(b"MXTQ" + pose[4:]) == "bad_magic"
    assert _rejection(pose[:4] + b"0x" + pose[6:]) == "bad_message_type"
    assert _rejection(pose[:-1]) == "payload_size_mismatch"
    assert _rejection(pose + b"\0") == "payload_size_mismatch"
    assert _rejection(_with(pose, 17, ">B", 22)) == "segment_count"
    assert _rejection(_with(pose, 11, ">B", 22)) == "bad_item_size"
    assert _rejection(_with(pose, 24 + 4, ">f", float("nan"))) == "non_finite"
    assert _rejection(_with(ja, 24 + 8, ">f", float("inf"))) == "non_finite"
    assert _rejection(_with(com, 24, ">f", float("-inf"))) == "non_finite"
    assert _rejection(_with(pose, 24, ">i", 0)) == "bad_segment_id"
    assert _rejection(_with(pose, 24, ">i", 24)) == "bad_segment_id"
    assert _rejection(_with(pose, 24 + 16, ">f", 3.0)) == "bad_quaternion"
    assert _rejection(_with(ja, 24, ">i", -5)) == "bad_point_id"
    assert _rejection(_with(ja, 28, ">i", 256 * 99)) == "bad_point_id"
    assert _rejection(_with(com, 11, ">B", 2)) == "bad_item_size"
    assert _rejection(_with(tc, 24, ">i", 13)) == "bad_item_size"
    assert _rejection(tc[:-12] + b"25:00:00.000") == "bad_time_code"
    assert _rejection(tc[:-12] + b"12:00:00,000") == "bad_time_code"
    # A bad datagram is counted by reason, and never raises.
    dec = P.StreamDecoder()
    for d in (pose[:10], b"MXTQ" + pose[4:], _with(com, 24, ">f", float("nan"))):
        assert dec.handle_datagram(d) == []
    assert dec.stats.rejected == {"short_header": 1, "bad_magic": 1, "non_finite": 1}
    check_invariant(dec.stats)


def test_unknown_joint_pairs_are_ignored_but_missing_joints_reject_the_sample():
    f = MOTION.frame(0)
    items = P.joint_angle_items(f.joint_angles)
    extra = items[:1].copy()
    extra["parent"], extra["child"] = 256 * 7, 256 * 11  # Head -> RightHand: no joint
    others = [d for d in P.encode_sample(f, 0) if d[4:6] != b"20"]
    dec = P.StreamDecoder()
    ok = P.encode_message(20, np.concatenate([items, extra]), 0, time_code_ms=0)
    assert len(feed(dec, others + ok)) == 1
    missing = P.encode_message(20, items[1:], 1, time_code_ms=0)
    others1 = [d for d in P.encode_sample(f, 1) if d[4:6] != b"20"]
    assert feed(dec, others1 + missing) == []
    assert dec.stats.bad_samples == {"missing_joints": 1}
    dup = P.encode_message(20, np.concatenate([items, items[:1]]), 2, time_code_ms=0)
    others2 = [d for d in P.encode_sample(f, 2) if d[4:6] != b"20"]
    assert feed(dec, others2 + dup) == []
    assert dec.stats.bad_samples == {"missing_joints": 1, "duplicate_joints": 1}


# --------------------------------------------------------------- assembler


def _samples(counters, character_id=0, **kw):
    """Datagram lists of MOTION frames (cycled) with the given counters."""
    return [P.encode_sample(MOTION.frame(c % MOTION.num_samples), c,
                            character_id=character_id, **kw) for c in counters]


def test_gap_counts_lost_and_late_samples_are_out_of_order():
    dec = P.StreamDecoder()
    s = _samples(range(6))
    got = feed(dec, s[0] + s[1] + s[3] + s[4])
    assert [x.sample_counter for x in got] == [0, 1, 3, 4]
    assert dec.stats.lost == 1
    assert feed(dec, s[2]) == []  # arrives after 3 and 4 were emitted
    assert dec.stats.out_of_order == len(s[2])
    assert [x.sample_counter for x in feed(dec, s[5])] == [5]
    assert dec.stats.restarts == 0 and dec.stats.samples == 5


def test_interleaved_samples_complete_in_their_order():
    dec = P.StreamDecoder()
    a, b = _samples([10, 11])
    # b's datagrams overtake a's last one: both still complete, no loss.
    got = feed(dec, a[:-1] + b[:2] + a[-1:] + b[2:])
    assert [x.sample_counter for x in got] == [10, 11]
    assert dec.stats.lost == dec.stats.out_of_order == 0


def test_duplicates_are_dropped_and_counted():
    dec = P.StreamDecoder()
    s = _samples(range(3))
    got = feed(dec, s[0] + s[0][:2] + s[1] + s[1] + s[2][:1] + s[2][:1] + s[2][1:])
    assert [x.sample_counter for x in got] == [0, 1, 2]
    assert dec.stats.duplicates == 2 + len(s[1]) + 1
    assert dec.stats.lost == dec.stats.out_of_order == 0


def test_sender_restart_resets_and_is_counted():
    dec = P.StreamDecoder()
    old = _samples(range(500, 510))
    new = _samples(range(0, 5))
    got = feed(dec, sum(old, []))
    assert len(got) == 10
    got = feed(dec, sum(new, []))
    assert [x.sample_counter for x in got] == [0, 1, 2, 3, 4]
    assert dec.stats.restarts == 1
    assert dec.stats.out_of_order == 0 and dec.stats.lost == 0
    # And it goes on normally afterwards.
    assert [x.sample_counter for x in feed(dec, _samples([5])[0])] == [5]


def test_one_stray_old_datagram_is_not_a_restart():
    dec = P.StreamDecoder()
    s = _samples(range(100, 110))
    feed(dec, sum(s[:5], []))
    stray = _samples([3])[0]
    feed(dec, stray + stray[:1])  # a whole old sample, even twice
    got = feed(dec, sum(s[5:], []))
    assert [x.sample_counter for x in got] == list(range(105, 110))
    assert dec.stats.restarts == 0 and dec.stats.out_of_order == len(stray)
    assert dec.stats.duplicates == 1


def test_character_filter():
    a = _samples(range(3), character_id=1)
    b = _samples(range(3), character_id=2)
    dec = P.StreamDecoder(character_id=2)
    got = feed(dec, [d for pair in zip(sum(a, []), sum(b, [])) for d in pair])
    assert [(x.character_id, x.sample_counter) for x in got] == [(2, 0), (2, 1), (2, 2)]
    assert dec.stats.other_character == len(sum(a, []))
    # None: the first character to complete a sample is kept.
    dec = P.StreamDecoder()
    stray = _samples([0], character_id=9)[0][:1]  # one datagram of another suit
    got = feed(dec, stray + sum(a, []) + sum(b, []))
    assert {x.character_id for x in got} == {1} and len(got) == 3
    assert dec.assembler.character_id == 1
    assert dec.stats.other_character == len(sum(b, []))


def test_required_types_are_configurable():
    dec = P.StreamDecoder(required_types={P.POSE_QUATERNION})
    (s,) = feed(dec, [d for d in _samples([0])[0] if d[4:6] in (b"25", b"02")])
    np.testing.assert_allclose(s.frame.p_WS, MOTION.frame(0).p_WS, atol=1e-6)
    assert np.all(np.isnan(s.frame.joint_angles)) and not s.frame.is_finite()
    assert s.clock_time_s is not None
    with pytest.raises(ValueError):
        P.SampleAssembler(required_types={P.POSE_EULER})


def test_abandoned_samples_are_counted_incomplete():
    dec = P.StreamDecoder(max_pending=4)
    s = _samples(range(10))
    feed(dec, [x[0] for x in s[:8]])  # only first parts of 8 samples
    assert dec.stats.incomplete == 4 and dec.stats.samples == 0
    got = feed(dec, s[9])
    assert [x.sample_counter for x in got] == [9]
    assert dec.stats.incomplete == 8


def test_time_codes():
    assert P.format_time_code(3723.4567) == "01:02:03.457"
    assert P.format_time_code(86400.5) == "00:00:00.500"
    (dg,) = P.encode_message(P.TIME_CODE, P.time_code_payload(45296.789), 0, time_code_ms=0)
    item = P.decode_datagram(dg).payload
    assert item.text == "12:34:56.789" and item.seconds == pytest.approx(45296.789)
    s = P.StreamSample(frame=MOTION.frame(0), sample_counter=0, character_id=0,
                       time_code_ms=0, clock_time_s=86399.9, first_arrival_time=None,
                       arrival_time=None)
    assert P.clock_latency_s(s, 86400.0 * 3 + 0.1) == pytest.approx(0.2)


# ------------------------------------------------------------ property tests

VALID = [d for c in range(3) for d in P.encode_sample(MOTION.frame(c), c, max_payload=300)]
HYP = settings(max_examples=300, deadline=None,
               suppress_health_check=[HealthCheck.too_slow])


@HYP
@given(st.binary(max_size=2000))
def test_random_bytes_never_raise(data):
    dec = P.StreamDecoder()
    assert dec.handle_datagram(data) == []
    assert dec.stats.datagrams == 1
    check_invariant(dec.stats)


@HYP
@given(st.binary(max_size=1200), st.sampled_from([b"02", b"20", b"24", b"25", b"01", b"77"]))
def test_random_payload_behind_a_valid_magic_never_raises(payload, digits):
    dec = P.StreamDecoder()
    data = b"MXTP" + digits + payload
    dec.handle_datagram(data)
    # with a consistent size field, so the item decoders see random items too
    if len(data) >= 24:
        fixed = data[:22] + struct.pack(">H", len(data) - 24) + data[24:]
        dec.handle_datagram(fixed)
    check_invariant(dec.stats)


@HYP
@given(st.sampled_from(range(len(VALID))), st.data())
def test_truncated_datagrams_are_rejected(k, data):
    dg = VALID[k]
    cut = data.draw(st.integers(0, len(dg) - 1))
    dec = P.StreamDecoder()
    assert dec.handle_datagram(dg[:cut]) == []
    assert dec.stats.rejected_total == 1
    assert set(dec.stats.rejected) <= {"short_header", "payload_size_mismatch"}
    check_invariant(dec.stats)


@HYP
@given(st.sampled_from(range(len(VALID))), st.data())
def test_bit_flips_never_raise_and_are_counted(k, data):
    dg = bytearray(VALID[k])
    flips = data.draw(st.lists(st.integers(0, 8 * len(dg) - 1), min_size=1, max_size=4))
    for bit in flips:
        dg[bit // 8] ^= 1 << (bit % 8)
    dec = P.StreamDecoder()
    # A whole clean sample stream around the corrupted datagram.
    feed(dec, VALID[:k])
    dec.handle_datagram(bytes(dg))
    feed(dec, VALID[k + 1:])
    check_invariant(dec.stats)
    assert dec.stats.datagrams == len(VALID)
    # Flips confined to the magic or the payload size are always rejected.
    if all(b // 8 < 4 or 22 <= b // 8 < 24 for b in flips) and bytes(dg) != VALID[k]:
        assert dec.stats.rejected_total >= 1


@HYP
@given(st.lists(st.one_of(st.binary(max_size=200), st.sampled_from(VALID)), max_size=30))
def test_any_datagram_sequence_never_raises_out_of_the_receiver_path(seq):
    r = RECEIVER  # the receiver's own entry point, called directly
    before = r.stats
    for d in seq:
        r.handle_datagram(d)
    after = r.stats
    assert after.datagrams - before.datagrams == len(seq)
    check_invariant(after)


def setup_module(module):
    from icub_teleop.motion.udp import MvnReceiver
    module.RECEIVER = MvnReceiver(port=0)  # bound, thread not started


def teardown_module(module):
    module.RECEIVER.stop()
