"""MVNX reader/writer on the real exports in shared/data/mvnx and on bad files."""

from __future__ import annotations

import re

import numpy as np
import pytest

from icub_teleop.errors import MotionDataError
from icub_teleop.motion.joint_angles import joint_angles_from_orientations
from icub_teleop.motion.model import (
    JOINT_INDEX,
    JOINT_NAMES,
    NUM_JOINTS,
    NUM_SEGMENTS,
    SEGMENT_INDEX,
    SEGMENT_NAMES,
    CalibrationFrame,
    HumanMotion,
    normalize_quaternions,
)
from icub_teleop.motion.mvnx import FOOT_SEGMENTS, read_mvnx, write_mvnx

# name: (mvnx version, rate [Hz], normal frames, has footContacts, calibration kind)
REAL = {
    "inria_7x10_kicking-003.mvnx": ("3", 240.0, 540, False, "npose"),
    "andresfr_test_mocap.mvnx": ("4", 60.0, 112, True, "tpose"),
    "robotology_Meri-020.mvnx": ("3", 240.0, 4, False, "npose"),
}
FEET = [SEGMENT_INDEX[s] for s in FOOT_SEGMENTS]


@pytest.fixture(scope="module")
def real(shared_data):
    return {name: read_mvnx(shared_data / "mvnx" / name) for name in REAL}


@pytest.mark.parametrize("name", sorted(REAL))
def test_real_file_loads_with_documented_header(real, name):
    version, rate, frames, has_fc, kind = REAL[name]
    m = real[name]
    assert m.metadata["mvnx_version"] == version
    assert m.rate_hz == rate
    assert m.num_samples == frames
    assert m.t[0] == 0.0
    # `time` is whole ms: within 1 ms of the nominal grid, no frame dropped
    assert np.all(np.abs(m.t - np.arange(frames) / rate) <= 1e-3 + 1e-12)
    assert (m.foot_contacts is not None) == has_fc
    if has_fc:
        assert m.foot_contacts.dtype == bool and m.foot_contacts.shape == (frames, 4)
    assert m.calibration is not None and m.calibration.kind == kind


@pytest.mark.parametrize("name", sorted(REAL))
def test_real_file_physical_sense(real, name):
    m = real[name]
    cal = m.calibration
    # the subjects' pelvis origin stands 0.86-0.92 m above the lowest toe
    # origin in MVN's calibration frames (not the 0.9 m the issue guessed)
    assert 0.8 < cal.pelvis_height < 1.2
    assert np.allclose(np.linalg.norm(m.quat_WS, axis=-1), 1.0, atol=1e-9)
    assert np.allclose(np.linalg.norm(cal.quat_WS, axis=-1), 1.0, atol=1e-9)
    feet = m.p_WS[:, FEET]
    # the CoM stands at least 0.5 m above the lowest foot/toe origin
    assert np.all(m.p_WCoM[:, 2] - feet[..., 2].min(axis=1) > 0.5)
    if m.metadata.get("configuration") != "UpperBody":  # legs not tracked there
        lo, hi = feet[..., :2].min(axis=1), feet[..., :2].max(axis=1)
        c = m.p_WCoM[:, :2]
        assert np.all((c > lo - 0.05) & (c < hi + 0.05))
    # segment orientations and joint angles agree (v4: after the ISB alignment)
    assert m.metadata["orientation_vs_joint_angle_max_deg"] < 5e-3


def test_kicking_file_is_a_right_leg_kick(real):
    m = real["inria_7x10_kicking-003.mvnx"]
    knee = np.degrees(m.joint_angles[:, [JOINT_INDEX["jRightKnee"], JOINT_INDEX["jLeftKnee"]], 2])
    assert knee[:, 0].max() > 100.0 > knee[:, 1].max()
    # the right foot rises well above the left one; the left stays on the ground
    rf, lf = m.p_WS[:, SEGMENT_INDEX["RightFoot"], 2], m.p_WS[:, SEGMENT_INDEX["LeftFoot"], 2]
    assert rf.max() - lf.max() > 0.3
    assert lf.max() - lf.min() < 0.05
    assert abs(m.ground_z - m.p_WS[0, FEET, 2].min()) < 1e-12


def test_v4_file_t4_shoulder_names_and_isb_alignment(real):
    m = real["andresfr_test_mocap.mvnx"]
    assert "post-multiplied" in m.metadata["segment_frame_alignment"]
    assert m.metadata["calibration_frames"] == ["identity", "tpose", "tpose-isb"]
    # jRightT4Shoulder landed on jRightC7Shoulder: T8 -> RightShoulder rotation
    ja = joint_angles_from_orientations(m.quat_WS)
    i = JOINT_INDEX["jRightC7Shoulder"]
    assert np.allclose(ja[:, i], m.joint_angles[:, i], atol=1e-5)
    # T-pose calibration angles computed: arms abducted ~90 deg
    assert np.degrees(m.calibration.joint_angles[JOINT_INDEX["jRightShoulder"], 0]) == pytest.approx(90, abs=1)
    # upper-body configuration: pelvis fixed at the origin, legs static
    assert np.abs(m.p_WS[:, 0]).max() < 0.02
    assert np.ptp(m.joint_angles[:, JOINT_INDEX["jLeftKnee"]]) < 1e-9


def test_npose_calibration_angles_are_zero_and_ground_is_lowest_toe(real):
    cal = real["inria_7x10_kicking-003.mvnx"].calibration
    assert np.array_equal(cal.joint_angles, np.zeros((NUM_JOINTS, 3)))
    ground = cal.p_WS[FEET, 2].min()
    assert cal.pelvis_height == pytest.approx(cal.p_WS[0, 2] - ground)


# ------------------------------------------------------------ round trips

def random_motion(rng: np.random.Generator, n: int = 37, rate: float = 240.0,
                  contacts: bool = True, calibration: bool = True) -> HumanMotion:
    """A random but valid motion (t from 0, unit quaternions)."""
    q = normalize_quaternions(rng.normal(size=(n, NUM_SEGMENTS, 4)))
    cal = None
    if calibration:
        cal = CalibrationFrame(
            kind="npose", p_WS=rng.normal(size=(NUM_SEGMENTS, 3)),
            quat_WS=normalize_quaternions(rng.normal(size=(NUM_SEGMENTS, 4))),
            pelvis_height=float(rng.uniform(0.9, 1.1)),
            joint_angles=rng.uniform(-1, 1, size=(NUM_JOINTS, 3)))
    return HumanMotion(
        t=np.arange(n) / rate, joint_angles=rng.uniform(-3, 3, size=(n, NUM_JOINTS, 3)),
        p_WS=rng.normal(size=(n, NUM_SEGMENTS, 3)) * 2, quat_WS=q,
        p_WCoM=rng.normal(size=(n, 3)), source="test:random", rate_hz=rate,
        foot_contacts=rng.random((n, 4)) > 0.5 if contacts else None,
        calibration=cal, ground_z=float(rng.normal()))


def assert_motions_equal(a: HumanMotion, b: HumanMotion, atol: float = 1e-9) -> None:
    assert a.num_samples == b.num_samples
    assert a.rate_hz == pytest.approx(b.rate_hz, rel=1e-12)
    assert np.allclose(a.t - a.t[0], b.t, atol=1e-8)
    for name in ("joint_angles", "p_WS", "quat_WS", "p_WCoM"):
        assert np.allclose(getattr(a, name), getattr(b, name), atol=atol), name
    assert a.ground_z == pytest.approx(b.ground_z, abs=atol)
    if a.foot_contacts is None:
        assert b.foot_contacts is None
    else:
        assert np.array_equal(a.foot_contacts, b.foot_contacts)
    if a.calibration is None:
        assert b.calibration is None
    else:
        ca, cb = a.calibration, b.calibration
        assert ca.kind == cb.kind
        assert ca.pelvis_height == pytest.approx(cb.pelvis_height, abs=atol)
        for name in ("p_WS", "quat_WS", "joint_angles"):
            assert np.allclose(getattr(ca, name), getattr(cb, name), atol=atol), name


@pytest.mark.parametrize("contacts,calibration", [(True, True), (False, False)])
def test_round_trip_random_motion(tmp_path, contacts, calibration):
    m = random_motion(np.random.default_rng(3), contacts=contacts, calibration=calibration)
    back = read_mvnx(write_mvnx(m, tmp_path / "m.mvnx"))
    assert_motions_equal(m, back)
    assert back.metadata["mvnx_version"] == "4"


@pytest.mark.parametrize("name", ["andresfr_test_mocap.mvnx", "robotology_Meri-020.mvnx"])
def test_round_trip_real_file(real, tmp_path, name):
    m = real[name]
    back = read_mvnx(write_mvnx(m, tmp_path / name))
    assert_motions_equal(m, back)


def test_written_file_is_v4_with_t4_shoulder_names(tmp_path):
    path = write_mvnx(random_motion(np.random.default_rng(0), n=3), tmp_path / "m.mvnx")
    text = path.read_text()
    assert 'version="4"' in text and "jRightT4Shoulder" in text and "jRightC7Shoulder" not in text
    assert text.count('type="normal"') == 3 and 'frameRate="240.0"' in text


def test_reader_maps_file_orders_by_label(tmp_path):
    """Segments and joints listed in another order (v3 names) land by label."""
    rng = np.random.default_rng(1)
    m = random_motion(rng, n=4, contacts=False, calibration=False)
    seg_perm = rng.permutation(NUM_SEGMENTS)
    joint_perm = rng.permutation(NUM_JOINTS)
    fmt = lambda a: " ".join(f"{v:.12g}" for v in np.ravel(a))  # noqa: E731
    lines = ['<mvnx version="3"><subject frameRate="240" segmentCount="23"><segments>']
    lines += [f'<segment label="{SEGMENT_NAMES[i]}" id="{k + 1}"/>' for k, i in enumerate(seg_perm)]
    lines += ["</segments><joints>"]
    lines += [f'<joint label="{JOINT_NAMES[i]}"/>' for i in joint_perm]
    lines += ["</joints><frames>"]
    for i in range(m.num_samples):
        lines += [f'<frame time="{1000 * m.t[i]:.6f}" index="{i}" type="normal">',
                  f"<orientation>{fmt(m.quat_WS[i][seg_perm])}</orientation>",
                  f"<position>{fmt(m.p_WS[i][seg_perm])}</position>",
                  f"<jointAngle>{fmt(np.degrees(m.joint_angles[i][joint_perm]))}</jointAngle>",
                  f"<centerOfMass>{fmt(m.p_WCoM[i])}</centerOfMass></frame>"]
    lines += ["</frames></subject></mvnx>"]
    path = tmp_path / "shuffled.mvnx"
    path.write_text("\n".join(lines))
    back = read_mvnx(path)
    assert np.allclose(back.quat_WS, m.quat_WS, atol=1e-10)
    assert np.allclose(back.p_WS, m.p_WS, atol=1e-10)
    assert np.allclose(back.joint_angles, m.joint_angles, atol=1e-10)


# -------------------------------------------------------------- bad files

@pytest.fixture()
def meri_text(shared_data):
    return (shared_data / "mvnx" / "robotology_Meri-020.mvnx").read_text()


def write(tmp_path, name, text):
    p = tmp_path / name
    p.write_text(text)
    return p


def raises_naming(path, *words):
    with pytest.raises(MotionDataError) as e:
        read_mvnx(path)
    msg = str(e.value)
    assert str(path) in msg
    for w in words:
        assert w in msg, msg
    return msg


def test_truncated_file(shared_data, tmp_path):
    text = (shared_data / "mvnx" / "inria_7x10_kicking-003.mvnx").read_text()
    p = write(tmp_path, "truncated.mvnx", text[: len(text) // 2])
    msg = raises_naming(p, "truncated or malformed XML", "line")
    assert int(re.search(r"line (\d+)", msg).group(1)) > 1000


def test_missing_joint_angle_in_one_frame(meri_text, tmp_path):
    head, sep, tail = meri_text.partition('index="2"')
    tail = re.sub(r"<jointAngle>[^<]*</jointAngle>", "", tail, count=1)
    p = write(tmp_path, "no_ja.mvnx", head + sep + tail)
    raises_naming(p, "index=2", "<jointAngle>")


def test_missing_center_of_mass(meri_text, tmp_path):
    p = write(tmp_path, "no_com.mvnx",
              re.sub(r"<centerOfMass>[^<]*</centerOfMass>", "", meri_text, count=1))
    raises_naming(p, "index=0", "<centerOfMass>")


def test_wrong_segment_count(meri_text, tmp_path):
    text = re.sub(r'<segment label="LeftToe".*?</segment>', "", meri_text, flags=re.S)
    raises_naming(write(tmp_path, "22seg.mvnx", text), "segments", "LeftToe")


def test_wrong_number_of_values(meri_text, tmp_path):
    text = re.sub(r"<position>([^<]*) [^ <]+</position>", r"<position>\1</position>",
                  meri_text, count=1)
    raises_naming(write(tmp_path, "short.mvnx", text), "<position>", "68 values, expected 69")


def test_non_numeric_value(meri_text, tmp_path):
    text = re.sub(r"<centerOfMass>[^ ]+", "<centerOfMass>abc", meri_text, count=1)
    raises_naming(write(tmp_path, "nan.mvnx", text), "non-numeric", "'abc'")


def test_no_normal_frames(meri_text, tmp_path):
    text = re.sub(r'<frame [^>]*type="normal">.*?</frame>', "", meri_text, flags=re.S)
    raises_naming(write(tmp_path, "empty.mvnx", text), "no normal")


def test_time_going_backwards(meri_text, tmp_path):
    text = meri_text.replace('time="8" index="2"', 'time="2" index="2"')
    raises_naming(write(tmp_path, "back.mvnx", text), "goes backwards", "index=2")


def test_repeated_time(meri_text, tmp_path):
    text = meri_text.replace('time="8" index="2"', 'time="4" index="2"')
    raises_naming(write(tmp_path, "repeat.mvnx", text), "repeats")


def test_missing_file(tmp_path):
    raises_naming(tmp_path / "absent.mvnx", "no such")


def test_the_consistency_check_in_chunks_equals_the_whole_take_and_keeps_nan():
    """The reader checks orientations against joint angles chunk by chunk
    (bounded memory on long takes): the same largest difference as over all
    frames at once, for any chunk size, and a NaN in a later chunk is not
    lost."""
    from icub_teleop.motion.mvnx import _consistency_deg

    rng = np.random.default_rng(5)
    quat = rng.normal(size=(101, NUM_SEGMENTS, 4))
    quat /= np.linalg.norm(quat, axis=-1, keepdims=True)
    ja = joint_angles_from_orientations(quat) + rng.normal(scale=0.01, size=(101, NUM_JOINTS, 3))
    d = joint_angles_from_orientations(quat) - ja
    whole = float(np.degrees(np.max(np.abs((d + np.pi) % (2 * np.pi) - np.pi))))
    for chunk in (1, 7, 100, 101, 2048):
        assert _consistency_deg(quat, ja, chunk=chunk) == whole
    ja[97, 3, 1] = np.nan
    assert np.isnan(_consistency_deg(quat, ja, chunk=10))


def test_frame_rows_grow_past_their_capacity_and_trim_to_the_frames_read():
    from icub_teleop.motion.mvnx import _Rows

    rows = _Rows(capacity=4)
    for i in range(11):
        rows.append(np.array([i, 2.0 * i]))
    a = rows.array()
    assert a.shape == (11, 2) and np.array_equal(a[:, 0], np.arange(11))
    absent = _Rows(capacity=2)  # a field first absent, then present
    absent.append(None)
    absent.append(np.array([1.0]))
    absent.append(None)
    assert absent.present == [False, True, False] and absent.any()
    b = absent.array()
    assert b.shape == (3, 1) and b[1, 0] == 1.0 and np.isnan(b[[0, 2], 0]).all()
