"""YARP-dump reader on the paper's own recordings (shared/data/yarp) and bad dumps."""

from __future__ import annotations

import warnings

import numpy as np
import pytest

from icub_teleop.errors import MotionDataError
from icub_teleop.motion.model import JOINT_INDEX, SEGMENT_INDEX
from icub_teleop.motion.mvnx import FOOT_SEGMENTS
from icub_teleop.motion.yarp_dump import STREAMS, read_stream, read_yarp_dump

TAKES = ("N-box", "N-knee", "N-oneFoot", "N-shift", "N-squat", "N-squat2", "N-yoga",
         "Nhandling", "Nhandlinwalk", "Ntorso", "Nupperbody", "Tbottle", "Tpipe", "Tsquat")
# The dumpers of these two ran at ~20-28 Hz (median step 35 ms), not at the
# 80-107 Hz the data README says; all others are 80-150 Hz.
SLOW_TAKES = ("Nhandling", "Nhandlinwalk")
# Takes whose three dumpers shared a clock (streams start within 1 ms).
SYNCED_TAKES = ("N-knee", "N-oneFoot", "N-squat2", "N-yoga", "Nhandling",
                "Nhandlinwalk", "Tbottle", "Tpipe", "Tsquat")
FEET = [SEGMENT_INDEX[s] for s in FOOT_SEGMENTS]
KNEES = [JOINT_INDEX["jRightKnee"], JOINT_INDEX["jLeftKnee"]]


@pytest.fixture(scope="module")
def takes(shared_data):
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # the gap warnings, checked below
        return {t: read_yarp_dump(shared_data / "yarp" / t) for t in TAKES}


def test_every_take_is_there(shared_data):
    assert sorted(p.name for p in (shared_data / "yarp").iterdir()) == sorted(TAKES)


@pytest.mark.parametrize("take", TAKES)
def test_take_loads_with_physical_sense(takes, shared_data, take):
    m = takes[take]
    # time base: uniform from 0 at the jointAngles stream's mean rate
    t_j, _ = read_stream(shared_data / "yarp" / take / "jointAngles" / "data.log", 66)
    assert m.rate_hz == pytest.approx((t_j.size - 1) / (t_j[-1] - t_j[0]))
    lo, hi = (15.0, 30.0) if take in SLOW_TAKES else (80.0, 150.0)
    assert lo < m.rate_hz < hi
    assert m.t[0] == 0.0 and np.allclose(np.diff(m.t), 1.0 / m.rate_hz)
    assert m.duration <= m.metadata["common_span_s"] + 1e-9
    # the 180/pi scale of the streamer's quaternions, removed
    assert m.metadata["quaternion_scale"] == pytest.approx(180.0 / np.pi, rel=1e-4)
    assert np.allclose(np.linalg.norm(m.quat_WS, axis=-1), 1.0, atol=1e-12)
    # calibration = first frame, kind from the take's name
    cal = m.calibration
    assert cal.kind == ("npose" if take.startswith("N") else "tpose")
    assert 0.9 < cal.pelvis_height < 1.2
    assert np.array_equal(cal.joint_angles, m.joint_angles[0])
    shoulder_abd = np.degrees(cal.joint_angles[[JOINT_INDEX["jRightShoulder"],
                                                JOINT_INDEX["jLeftShoulder"]], 0])
    if cal.kind == "tpose":
        assert np.all(shoulder_abd > 60.0)
    else:
        assert np.all(shoulder_abd < 30.0)
    # CoM over the feet (5 cm margin) and well above the lowest of them
    feet = m.p_WS[:, FEET]
    c = m.p_WCoM[:, :2]
    assert np.all((c > feet[..., :2].min(axis=1) - 0.05) & (c < feet[..., :2].max(axis=1) + 0.05))
    assert np.all(m.p_WCoM[:, 2] - feet[..., 2].min(axis=1) > 0.5)
    assert m.ground_z == pytest.approx(feet[0, :, 2].min())


@pytest.mark.parametrize("take", ["N-squat", "N-squat2"])
def test_squat_knee_flexion_peaks_above_100_deg(takes, take):
    m = takes[take]
    knee = np.degrees(m.joint_angles[:, KNEES, 2])
    assert knee.max(axis=0).min() > 100.0
    assert np.abs(knee[0]).max() < 20.0  # starts standing
    # the pelvis goes down by a good part of its height
    z = m.p_WS[:, SEGMENT_INDEX["Pelvis"], 2]
    assert z[0] - z.min() > 0.3


@pytest.mark.parametrize("take", SYNCED_TAKES)
def test_resampled_orientations_reproduce_joint_angles(takes, take):
    """pos and jointAngles streams, resampled, still agree (the convention of
    rotations.py holds for the YARP streamer too)."""
    m = takes[take]
    assert m.metadata["orientation_vs_joint_angle_median_deg"] < 0.01


def test_unsynced_takes_keep_a_residual_lag(takes):
    """The other five takes' dumpers started minutes apart; aligning on the
    first samples leaves the streams up to ~0.2 s apart."""
    for take in sorted(set(TAKES) - set(SYNCED_TAKES)):
        starts = [s["start_unix_s"] for s in takes[take].metadata["streams"].values()]
        assert max(starts) - min(starts) > 60.0
        assert takes[take].metadata["orientation_vs_joint_angle_median_deg"] > 0.01


def test_gaps_are_reported(shared_data):
    with pytest.warns(UserWarning, match="no sample for 1.9"):
        m = read_yarp_dump(shared_data / "yarp" / "N-box")
    gaps = m.metadata["streams"]["jointAngles"]["gaps"]
    assert any(abs(length - 1.975) < 0.01 for _, length in gaps)


def test_rate_parameter(shared_data):
    m = read_yarp_dump(shared_data / "yarp" / "N-knee", rate_hz=50.0)
    assert m.rate_hz == 50.0 and np.allclose(np.diff(m.t), 0.02)
    assert m.duration == pytest.approx(5.1, abs=0.03)


# ------------------------------------------------------------ small dumps

def write_dump(folder, n=20, rate=100.0, flip_every=0, t0=(1000.0, 2000.0, 3000.0)):
    """A synthetic take: a slow pelvis yaw turn and 66 ramping angles."""
    rng = np.random.default_rng(0)
    t = np.arange(n) / rate
    yaw = np.linspace(0.0, 1.0, n)
    q = np.zeros((n, 23, 4))
    q[..., 0] = np.cos(yaw / 2)[:, None]
    q[..., 3] = np.sin(yaw / 2)[:, None]
    if flip_every:
        q[::flip_every] *= -1.0  # same rotations, other hemisphere
    p = rng.normal(size=(n, 23, 3)) * 0.01 + np.linspace(0, 1.5, 23)[None, :, None]
    pos = np.concatenate([p, q * 180.0 / np.pi], axis=-1).reshape(n, -1)
    ja = np.linspace(0, 10, n)[:, None] + np.zeros((n, 66))
    com = np.tile([0.1, 0.2, 1.0], (n, 1))
    for (name, (port, _, _)), values, start in zip(STREAMS.items(), (ja, pos, com), t0):
        d = folder / name
        d.mkdir(parents=True)
        rows = [" ".join(["-1", f"{start + ti:.6f}"] + [f"{v:.9g}" for v in row])
                for ti, row in zip(t, values)]
        (d / "data.log").write_text("\n".join(rows) + "\n")
        (d / "info.log").write_text(f"Type: Bottle;\n[{start - 1:.6f}] {port} [connected]\n")
    return folder


def test_streams_align_on_their_own_first_sample(tmp_path):
    m = read_yarp_dump(write_dump(tmp_path / "Xtake", n=21), calibration_kind="npose")
    assert m.num_samples == 21 and m.calibration.kind == "npose"
    assert np.allclose(np.degrees(m.joint_angles[:, 0, 0]), np.linspace(0, 10, 21), atol=1e-6)


def test_quaternion_hemisphere_fix(tmp_path):
    """Sign-flipped samples must not make the interpolated rotation swing."""
    m = read_yarp_dump(write_dump(tmp_path / "Nflip", n=40, flip_every=3), rate_hz=173.0)
    yaw = 2 * np.arctan2(m.quat_WS[:, 0, 3], m.quat_WS[:, 0, 0])
    assert np.all(np.diff(yaw) > 0)  # monotone, as the source
    assert yaw[-1] == pytest.approx(1.0 * m.t[-1] / (39 / 100.0), abs=1e-3)


def copy_take(shared_data, tmp_path, take="N-knee"):
    """The real take's files rewritten by the test into tmp_path."""
    dst = tmp_path / take
    for name in STREAMS:
        (dst / name).mkdir(parents=True)
        for f in ("data.log", "info.log"):
            src = shared_data / "yarp" / take / name / f
            (dst / name / f).write_text(src.read_text())
    return dst


def test_short_line_is_named(shared_data, tmp_path):
    take = copy_take(shared_data, tmp_path)
    data = take / "pos" / "data.log"
    lines = data.read_text().splitlines()
    lines[99] = " ".join(lines[99].split()[:-5])
    data.write_text("\n".join(lines) + "\n")
    with pytest.raises(MotionDataError) as e:
        read_yarp_dump(take)
    msg = str(e.value)
    assert str(data) in msg and "line 100" in msg and "158 values, expected 163" in msg


def test_non_numeric_and_backwards_time_are_named(tmp_path):
    take = write_dump(tmp_path / "Nbad")
    data = take / "COM" / "data.log"
    lines = data.read_text().splitlines()
    lines[5] = lines[5].replace("0.2", "x0.2", 1)
    data.write_text("\n".join(lines) + "\n")
    with pytest.raises(MotionDataError, match=r"COM/data.log: line 6 has a non-numeric value 'x0.2'"):
        read_yarp_dump(take)
    lines[5] = lines[3]
    data.write_text("\n".join(lines) + "\n")
    with pytest.raises(MotionDataError, match=r"COM/data.log: time goes backwards at line 6"):
        read_yarp_dump(take)


def test_missing_stream_and_wrong_port(tmp_path):
    take = write_dump(tmp_path / "Nport")
    info = take / "COM" / "info.log"
    info.write_text("Type: Bottle;\n[1.0] /xsens/JointAngles [connected]\n")
    with pytest.raises(MotionDataError, match=r"COM/info.log: .*expected /xsens/COM"):
        read_yarp_dump(take)
    (take / "COM" / "data.log").unlink()
    with pytest.raises(MotionDataError, match=r"COM/data.log: missing"):
        read_yarp_dump(take)
    with pytest.raises(MotionDataError, match="not a YARP dump folder"):
        read_yarp_dump(tmp_path / "absent")
