"""BVH reader: hand-checked FK, a synthetic round trip (cm / Y-up and
m / Z-up), the Xsens export against its MVNX twin, the CMU squats, bad files."""

import math
from pathlib import Path

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from icub_teleop.errors import MotionDataError
from icub_teleop.geometry.rotations import quat_to_matrix
from icub_teleop.motion.bvh import (
    BvhSegmentMap,
    BvhSkeletonMap,
    bvh_forward_kinematics,
    load_skeleton_map,
    parse_bvh,
    read_bvh,
)
from icub_teleop.motion.load import load_motion
from icub_teleop.motion.model import (
    JOINT_INDEX,
    JOINT_NAMES,
    JOINT_SEGMENTS,
    SEGMENT_INDEX,
    SEGMENT_NAMES,
    HumanMotion,
)
from icub_teleop.motion.mvnx import read_mvnx
from icub_teleop.motion.synthetic import Skeleton, make_motion

FEET = [SEGMENT_INDEX[s] for s in ("RightFoot", "RightToe", "LeftFoot", "LeftToe")]


def _Rx(a):
    c, s = math.cos(a), math.sin(a)
    return np.array([[1, 0, 0], [0, c, -s], [0, s, c]])


def _Ry(a):
    c, s = math.cos(a), math.sin(a)
    return np.array([[c, 0, s], [0, 1, 0], [-s, 0, c]])


def _Rz(a):
    c, s = math.cos(a), math.sin(a)
    return np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]])


def _angle_deg(R):
    """Rotation angle [deg] of (..., 3, 3) matrices."""
    c = (np.trace(R, axis1=-2, axis2=-1) - 1.0) / 2.0
    return np.degrees(np.arccos(np.clip(c, -1.0, 1.0)))


CHAIN = """HIERARCHY
ROOT A
{{
  OFFSET 0 0 0
  CHANNELS 6 Xposition Yposition Zposition {root_order}
  JOINT B
  {{
    OFFSET {off_b}
    CHANNELS 3 {b_order}
    JOINT C
    {{
      OFFSET {off_c}
      CHANNELS 3 {c_order}
      End Site
      {{
        OFFSET {off_end}
      }}
    }}
  }}
}}
MOTION
Frames: {n}
Frame Time: 0.01
{lines}
"""


def _chain(tmp_path: Path, name: str, lines: list[str], *, root_order="Zrotation Xrotation Yrotation",
           b_order="Xrotation Yrotation Zrotation", c_order="Zrotation Xrotation Yrotation",
           off_b="0 10 0", off_c="0 0 5", off_end="2 0 0", frames=None) -> Path:
    p = tmp_path / name
    p.write_text(CHAIN.format(root_order=root_order, b_order=b_order, c_order=c_order,
                              off_b=off_b, off_c=off_c, off_end=off_end,
                              n=len(lines) if frames is None else frames,
                              lines="\n".join(lines)))
    return p


# ----------------------------------------------------------- FK by hand

def test_chain_fk_by_hand_cm_y_up(tmp_path):
    """Quarter turns, so the FK can be done on paper: root at (1, 2, 3) turned
    90 deg about Z; B turned 90 about X; C turned 90 about Z (ZXY and XYZ
    channel orders)."""
    line = "1 2 3 90 0 0 90 0 0 90 0 0"
    bvh = parse_bvh(_chain(tmp_path, "chain.bvh", [line, "0 0 0 0 0 0 0 0 0 0 0 0"]))
    assert [j.name for j in bvh.joints] == ["A", "B", "C", "C/End"]
    assert bvh.num_channels == 12 and bvh.num_frames == 2 and bvh.rate_hz() == 100.0
    p, R = bvh_forward_kinematics(bvh)
    # B = (1,2,3) + Rz90 (0,10,0) = (-9, 2, 3); C = B + Rz90 Rx90 (0,0,5) = (-4, 2, 3);
    # end = C + Rz90 Rx90 Rz90 (2,0,0) = (-4, 2, 5)
    assert np.allclose(p[0], [[1, 2, 3], [-9, 2, 3], [-4, 2, 3], [-4, 2, 5]], atol=1e-12)
    assert np.allclose(R[0, 1], [[0, 0, 1], [1, 0, 0], [0, 1, 0]], atol=1e-12)  # Rz90 Rx90
    assert np.allclose(R[0, 2], [[0, 0, 1], [0, -1, 0], [1, 0, 0]], atol=1e-12)  # .. Rz90
    # frame 1: all zero -> rest pose, root at the position channels (0, 0, 0)
    assert np.allclose(p[1], [[0, 0, 0], [0, 10, 0], [0, 10, 5], [2, 10, 5]])
    rest, _ = bvh_forward_kinematics(bvh, rest=True)
    assert np.allclose(rest[0], p[1])


def test_chain_fk_general_angles_m_z_up(tmp_path):
    """Generic angles, XYZ and ZXY orders, a Z-up chain in metres, against
    products of elementary rotations written out here."""
    rng = np.random.default_rng(3)
    ang = rng.uniform(-170, 170, size=(5, 9))
    pos = rng.uniform(-1, 1, size=(5, 3))
    lines = [" ".join(f"{v:.9f}" for v in np.r_[pos[k], ang[k]]) for k in range(5)]
    path = _chain(tmp_path, "chain_m.bvh", lines, root_order="Xrotation Yrotation Zrotation",
                  b_order="Zrotation Xrotation Yrotation", c_order="Yrotation Zrotation Xrotation",
                  off_b="0 0 0.45", off_c="0.1 0 0.4", off_end="0 0.05 0.2")
    p, R = bvh_forward_kinematics(parse_bvh(path))
    d = np.radians(ang)
    for k in range(5):
        RA = _Rx(d[k, 0]) @ _Ry(d[k, 1]) @ _Rz(d[k, 2])
        RB = RA @ _Rz(d[k, 3]) @ _Rx(d[k, 4]) @ _Ry(d[k, 5])
        RC = RB @ _Ry(d[k, 6]) @ _Rz(d[k, 7]) @ _Rx(d[k, 8])
        pB = pos[k] + RA @ [0, 0, 0.45]
        pC = pB + RB @ [0.1, 0, 0.4]
        pE = pC + RC @ [0, 0.05, 0.2]
        assert np.allclose(p[k], [pos[k], pB, pC, pE], atol=1e-9)
        assert np.allclose(R[k, :3], [RA, RB, RC], atol=1e-9)


def test_position_channels_replace_the_offset(tmp_path):
    """A non-root joint with position channels: they replace its OFFSET."""
    path = _chain(tmp_path, "pos.bvh", ["0 0 0 0 0 0 7 0 0 0 0 0 0"],
                  b_order="Xposition Xrotation Yrotation Zrotation")
    text = path.read_text().replace("CHANNELS 3 Xposition", "CHANNELS 4 Xposition")
    path.write_text(text)
    p, _ = bvh_forward_kinematics(parse_bvh(path))
    assert np.allclose(p[0, 1], [7, 10, 0])  # x from the channel, y, z from OFFSET


# ------------------------------------------- synthetic operator round trip

def _mvn_map() -> BvhSkeletonMap:
    """A map for a BVH whose joints carry the MVN segment names, rest N-pose."""
    return BvhSkeletonMap(name="mvn-names", rest_pose="npose", leading_tpose_frame=False,
                          segments={s: BvhSegmentMap(joint=s) for s in SEGMENT_NAMES})


_END_POINTS = {"Head": "pTopOfHead", "RightHand": "pRightTopOfHand",
               "LeftHand": "pLeftTopOfHand", "RightToe": "pRightToe", "LeftToe": "pLeftToe"}
_ORDERS = ("ZXY", "XYZ", "YZX", "ZYX")


def _write_synthetic_bvh(path: Path, motion: HumanMotion, skel: Skeleton, *,
                         unit_m: float, up: str) -> None:
    """The synthetic operator as a BVH with MVN names, rest = N-pose, in
    `unit_m` metres per unit, Y up (x left, z forward) or Z up (= world)."""
    P = np.array([[0, 1, 0], [0, 0, 1], [1, 0, 0]]) if up == "y" else np.eye(3)  # v_B = P v_W
    children = {s: [c for (par, c) in JOINT_SEGMENTS if par == s] for s in SEGMENT_NAMES}
    offset = {c: skel.joint_offsets[j] for j, (_, c) in enumerate(JOINT_SEGMENTS)}
    order = {s: _ORDERS[i % len(_ORDERS)] for i, s in enumerate(SEGMENT_NAMES)}
    out = ["HIERARCHY"]
    chans: list[tuple[str, bool]] = []

    def fmt(v):
        return " ".join(f"{x:.8f}" for x in v)

    def node(seg: str, depth: int) -> None:
        ind = "  " * depth
        out.append(f"{ind}{'ROOT' if seg == 'Pelvis' else 'JOINT'} {seg}")
        out.append(ind + "{")
        off = np.zeros(3) if seg == "Pelvis" else P @ offset[seg] / unit_m
        out.append(f"{ind}  OFFSET {fmt(off)}")
        rot = " ".join(f"{a}rotation" for a in order[seg])
        pos = "Xposition Yposition Zposition " if seg == "Pelvis" else ""
        out.append(f"{ind}  CHANNELS {6 if pos else 3} {pos}{rot}")
        chans.append((seg, bool(pos)))
        for c in children[seg]:
            node(c, depth + 1)
        if seg in _END_POINTS:
            out.append(f"{ind}  End Site")
            out.append(ind + "  {")
            out.append(f"{ind}    OFFSET {fmt(P @ skel.points[_END_POINTS[seg]][1] / unit_m)}")
            out.append(ind + "  }")
        out.append(ind + "}")

    node("Pelvis", 0)
    R_W = quat_to_matrix(motion.quat_WS)
    R_B = P @ R_W @ P.T  # global joint rotations in file axes (rest = identity)
    parent = {c: par for par, c in JOINT_SEGMENTS}
    cols = []
    for seg, has_pos in chans:
        i = SEGMENT_INDEX[seg]
        if has_pos:
            cols.append(motion.p_WS[:, i] @ P.T / unit_m)
        R_loc = R_B[:, i] if seg == "Pelvis" else (
            np.swapaxes(R_B[:, SEGMENT_INDEX[parent[seg]]], -1, -2) @ R_B[:, i])
        cols.append(Rotation.from_matrix(R_loc).as_euler(order[seg], degrees=True))
    values = np.concatenate(cols, axis=1)
    out += ["MOTION", f"Frames: {motion.num_samples}", f"Frame Time: {1 / motion.rate_hz:.8f}"]
    out += [fmt(row) for row in values]
    path.write_text("\n".join(out) + "\n")


@pytest.mark.parametrize("unit_m, up", [(0.01, "y"), (1.0, "z")], ids=["cm-Y-up", "m-Z-up"])
def test_synthetic_operator_round_trip(tmp_path, unit_m, up):
    """The synthetic squat written as BVH (rest N-pose, mixed channel orders)
    reads back as the same motion: units and up axis detected, joint angles,
    segment poses and the world placement (faces +x, soles' lowest origin at 0)."""
    skel = Skeleton(height=1.75)
    src = make_motion("squat", height=1.75, rate_hz=50.0)
    path = tmp_path / f"synthetic_{up}.bvh"
    _write_synthetic_bvh(path, src, skel, unit_m=unit_m, up=up)
    m = read_bvh(path, skeleton_map=_mvn_map())
    assert m.num_samples == src.num_samples and m.rate_hz == 50.0
    assert m.metadata["length_unit_m"] == unit_m
    assert m.metadata["axes_W_from_file"] == (
        [[0, 0, 1], [1, 0, 0], [0, 1, 0]] if up == "y" else np.eye(3).tolist())
    err = np.abs(m.joint_angles - src.joint_angles)
    assert np.degrees(err.max()) < 1e-5
    assert _angle_deg(np.swapaxes(quat_to_matrix(m.quat_WS), -1, -2)
                      @ quat_to_matrix(src.quat_WS)).max() < 1e-5
    # the synthetic operator starts in N-pose at the origin facing +x: the
    # world transform is a pure lift by the lowest foot/toe origin height
    z0 = src.p_WS[0, FEET, 2].min()
    assert np.allclose(m.p_WS, src.p_WS - [0, 0, z0], atol=1e-6)
    assert abs(m.metadata["heading_yaw_removed_deg"]) < 1e-6
    assert m.calibration.kind == "first-frame"
    assert m.calibration.pelvis_height == pytest.approx(skel.pelvis_height - z0, abs=1e-6)
    # CoM: the synthetic operator's own (same segment lengths, same masses)
    assert np.allclose(m.p_WCoM, src.p_WCoM - [0, 0, z0], atol=1e-6)


# ------------------------------------------------- Xsens BVH vs its MVNX twin

@pytest.fixture(scope="module")
def andresfr(shared_data):
    bvh = read_bvh(shared_data / "bvh" / "andresfr_test_mocap.bvh")
    mvnx = read_mvnx(shared_data / "mvnx" / "andresfr_test_mocap.mvnx")
    return bvh, mvnx


def test_xsens_bvh_layout(andresfr):
    b, x = andresfr
    md = b.metadata
    assert md["skeleton_map"] == "xsens" and md["length_unit_m"] == 0.01
    assert md["axes_W_from_file"] == [[0, 0, 1], [1, 0, 0], [0, 1, 0]]  # Y-up -> Z-up
    # MVN's BVH frame 0 is the T-pose: the 112 file frames are the T-pose
    # and MVNX normal frames 1..111 (MVNX frame 0 is not in the BVH)
    assert md["frames_in_file"] == 112 and md["first_motion_frame"] == 1
    assert b.num_samples == x.num_samples - 1 == 111
    assert b.rate_hz == x.rate_hz == 60.0
    assert b.calibration.kind == "tpose" and b.calibration.joint_angles is None
    assert b.calibration.pelvis_height == pytest.approx(x.calibration.pelvis_height, abs=1e-5)


def _bvh_vs_mvnx(b: HumanMotion, x: HumanMotion):
    """Per-segment orientation error [deg] (N, 23) and joint-angle error
    [deg] (N, 22, 3), BVH sample i against MVNX sample i + 1, the BVH's
    removed heading put back."""
    yaw = math.radians(b.metadata["heading_yaw_removed_deg"])
    R_b = _Rz(yaw) @ quat_to_matrix(b.quat_WS)
    R_x = quat_to_matrix(x.quat_WS[1:])
    seg = _angle_deg(np.swapaxes(R_b, -1, -2) @ R_x)
    ja = np.degrees(b.joint_angles - x.joint_angles[1:])
    return seg, (ja + 180.0) % 360.0 - 180.0


def test_xsens_bvh_matches_mvnx(andresfr):
    """Same take, two exports: orientations and joint angles agree to the
    BVH's 6-decimal rounding (measured: < 1e-4 deg everywhere), positions to
    the few mm of MVN's BVH rigging (it re-rigs the segments on its model
    instead of writing MVN's slightly lax segment positions)."""
    b, x = andresfr
    seg, ja = _bvh_vs_mvnx(b, x)
    rms_j = np.sqrt((ja ** 2).mean(axis=0))  # (22, 3)
    for j, name in enumerate(JOINT_NAMES):
        assert rms_j[j].max() < 1e-3, (name, rms_j[j])
    assert seg.max() < 1e-3
    # upper-body joints move (arms up to 125 deg): the agreement is not trivial
    arm = [JOINT_INDEX[n] for n in ("jRightShoulder", "jLeftElbow")]
    assert np.ptp(np.degrees(x.joint_angles[:, arm]), axis=0).max() > 10.0
    yaw = math.radians(b.metadata["heading_yaw_removed_deg"])
    p_b = (b.p_WS - b.p_WS[:, :1]) @ _Rz(yaw).T
    p_x = x.p_WS[1:] - x.p_WS[1:, :1]
    assert np.abs(p_b - p_x).max() < 0.005
    # the CoM from de Leva's masses vs MVN's own: within 2 cm of each other
    c_b = (b.p_WCoM - b.p_WS[:, 0]) @ _Rz(yaw).T
    c_x = x.p_WCoM[1:] - x.p_WS[1:, 0]
    assert np.abs(c_b - c_x).max() < 0.02


def test_xsens_bvh_world_is_sane(andresfr):
    b, _ = andresfr
    cal = b.calibration
    assert np.allclose(cal.p_WS[0, :2], 0.0, atol=1e-9)  # T-pose at the origin
    assert cal.p_WS[FEET, 2].min() == pytest.approx(0.0, abs=1e-9)
    R0 = quat_to_matrix(b.quat_WS[0, 0])
    assert R0[1, 0] == pytest.approx(0.0, abs=1e-9) and R0[0, 0] > 0.9  # faces +x
    assert b.p_WS[0, FEET, 2].min() == pytest.approx(0.0, abs=1e-9)


# ------------------------------------------------------------ CMU squats

@pytest.fixture(scope="module")
def cmu(shared_data):
    return read_bvh(shared_data / "bvh" / "cmu_13_29_squats.bvh")


def test_cmu_whole_take_loads(cmu):
    m = cmu
    assert m.metadata["skeleton_map"] == "cmu" and m.metadata["bvh_joints"] == 31
    assert m.metadata["first_motion_frame"] == 1  # frame 0 is the converter's T-pose
    assert m.rate_hz == 120.0 and m.num_samples == 4592
    assert m.duration == pytest.approx(38.25, abs=0.01)
    assert all(m.frame(i).is_finite() for i in (0, m.num_samples // 2, m.num_samples - 1))


def test_cmu_squats_are_squats(cmu):
    """The squats at 31-37 s: the pelvis drops by more than 0.4 m and both
    knees flex past 120 deg (deep squats), from a stance near 0.9 m."""
    m = cmu
    w = (m.t >= 31.0) & (m.t <= 37.0)
    z = m.p_WS[w, SEGMENT_INDEX["Pelvis"], 2]
    stand = m.p_WS[m.index_at(31.0), SEGMENT_INDEX["Pelvis"], 2]
    assert 0.85 < stand < 1.0
    assert stand - z.min() > 0.4
    knees = np.degrees(m.joint_angles[w][:, [JOINT_INDEX["jRightKnee"], JOINT_INDEX["jLeftKnee"]], 2])
    assert knees.max(axis=0).min() > 120.0
    # two squats: the pelvis is below 0.5 m twice, with a rise in between
    low = z < 0.5
    assert np.count_nonzero(np.diff(low.astype(int)) == 1) == 2
    # feet stay on the ground through the squats
    feet_z = m.p_WS[w][:, FEET, 2].min(axis=1)
    assert np.all(np.abs(feet_z) < 0.03)


def test_cmu_world_is_sane_for_retargeting(cmu):
    """Ground at z = 0, faces +x at the start, CoM over the feet, a human
    pelvis height in the calibration (T-pose) frame."""
    m = cmu
    R0 = quat_to_matrix(m.quat_WS[0, SEGMENT_INDEX["Pelvis"]])
    assert math.degrees(math.atan2(R0[1, 0], R0[0, 0])) == pytest.approx(0.0, abs=1e-6)
    assert np.allclose(m.p_WS[0, 0, :2], 0.0, atol=1e-9)
    assert m.p_WS[0, FEET, 2].min() == pytest.approx(0.0, abs=1e-9)
    # over the take the lowest foot/toe origin stays near the ground (it
    # jumps in the jumping jacks and lifts a foot in the knee raises)
    lowest = m.p_WS[:, FEET, 2].min(axis=1)
    assert np.percentile(lowest, 5) > -0.03 and np.median(lowest) < 0.03
    for name, p_WS, com in (("first", m.p_WS[0], m.p_WCoM[0]),
                            ("calibration", m.calibration.p_WS,
                             np.array(m.metadata["p_WCoM_calibration"]))):
        feet = p_WS[FEET, :2]
        lo, hi = feet.min(axis=0), feet.max(axis=0)
        # between the feet laterally; fore-aft from 6 cm behind the ankles
        # (the heels, which CMU has no point for) to the toes
        assert lo[1] < com[1] < hi[1], name
        assert lo[0] - 0.06 < com[0] < hi[0], name
    assert m.calibration.kind == "tpose" and m.calibration.joint_angles is None
    assert 0.85 < m.calibration.pelvis_height < 1.0
    assert m.start_frame().index == 0  # start posture: the first motion sample


def test_load_motion_reads_cmu_bvh(shared_data):
    m = load_motion(str(shared_data / "bvh" / "cmu_13_29_squats.bvh"))
    assert isinstance(m, HumanMotion) and m.metadata["skeleton_map"] == "cmu"
    assert m.num_samples == 4592


# ---------------------------------------------------------------- maps

def test_builtin_maps_are_typed_and_complete():
    for name in ("xsens", "cmu"):
        m = load_skeleton_map(name)
        assert isinstance(m, BvhSkeletonMap) and m.name == name
        assert set(m.segments) == set(SEGMENT_NAMES)
        assert all(isinstance(s, BvhSegmentMap) for s in m.segments.values())
    cmu = load_skeleton_map("cmu")
    assert cmu.segments["T12"].interpolate == ["L3", "T8"]
    assert cmu.segments["Pelvis"].origin == ["LeftUpLeg", "RightUpLeg"]


def test_bad_map_is_rejected(tmp_path):
    p = tmp_path / "bad_map.yaml"
    p.write_text("name: bad\nsegments:\n  Pelvis: {joint: Hips}\n")
    with pytest.raises(MotionDataError, match=r"bad_map.yaml.*23 MVN segments.*missing"):
        load_skeleton_map(p)
    p.write_text("name: bad\nsegmets: {}\n")
    with pytest.raises(MotionDataError, match=r"bad_map.yaml: bad skeleton map"):
        load_skeleton_map(p)


# ------------------------------------------------------------- bad files

GOOD = ["1 2 3 0 0 0 0 0 0 0 0 0", "1 2 3 10 0 0 0 20 0 0 0 30"]


def _raises(path: Path, pattern: str, reader=parse_bvh):
    with pytest.raises(MotionDataError) as e:
        reader(path)
    msg = str(e.value)
    assert str(path) in msg, msg
    assert __import__("re").search(pattern, msg), msg
    return msg


def test_truncated_motion_block(tmp_path):
    _raises(_chain(tmp_path, "short.bvh", GOOD, frames=5),
            r"truncated motion block: Frames: 5 declared but only 2 frame lines")
    _raises(_chain(tmp_path, "short_line.bvh", [GOOD[0], "1 2 3 10 0 0 0 20"]),
            r"line \d+: truncated frame line: frame 1 has 8 values, the hierarchy"
            r" declares 12 channels")


def test_channel_count_mismatch(tmp_path):
    p = _chain(tmp_path, "channels.bvh", GOOD)
    p.write_text(p.read_text().replace("CHANNELS 3 Xrotation Yrotation Zrotation",
                                       "CHANNELS 3 Xrotation Yrotation"))
    _raises(p, r"CHANNELS of B declares 3 channels but lists 2")
    p.write_text(p.read_text().replace("CHANNELS 3 Xrotation Yrotation",
                                       "CHANNELS 2 Xrotation Yrotation Zrotation"))
    _raises(p, r"CHANNELS of B declares 2 channels but lists more")
    # a hierarchy that is fine but frame lines of another skeleton
    _raises(_chain(tmp_path, "long_line.bvh", [GOOD[0] + " 0 0 0"]),
            r"frame 0 has 15 values, the hierarchy declares 12 channels")


def test_non_numeric_values_and_missing_sections(tmp_path):
    _raises(_chain(tmp_path, "nan.bvh", [GOOD[0], "1 2 3 10 0 x 0 20 0 0 0 30"]),
            r"line \d+: frame 1: 'x' is not a number")
    p = _chain(tmp_path, "offset.bvh", GOOD, off_c="0 zero 5")
    _raises(p, r"OFFSET of C: 'zero' is not a number")
    p = _chain(tmp_path, "no_hierarchy.bvh", GOOD)
    p.write_text(p.read_text().replace("HIERARCHY\n", ""))
    _raises(p, r"no HIERARCHY section")
    p = _chain(tmp_path, "no_motion.bvh", GOOD)
    p.write_text(p.read_text().split("MOTION")[0])
    _raises(p, r"no MOTION section")
    p = _chain(tmp_path, "frames.bvh", GOOD)
    p.write_text(p.read_text().replace("Frames: 2", "Frames: two"))
    _raises(p, r"Frames: 'two' is not a frame count")
    _raises(_chain(tmp_path, "extra.bvh", GOOD, frames=1), r"more frame lines than the 1")


def test_unknown_joints_without_a_map(tmp_path):
    msg = _raises(_chain(tmp_path, "unknown.bvh", GOOD), r"unknown BVH skeleton", read_bvh)
    assert "not xsens (missing Hips, Chest" in msg and "not cmu (missing Hips, LeftUpLeg" in msg
    # with a map the file does not fit: the joints it lacks, named
    msg = _raises(_chain(tmp_path, "unknown2.bvh", GOOD), r"needs BVH joints the file lacks",
                  lambda p: read_bvh(p, skeleton_map="cmu"))
    assert "LeftUpLeg" in msg


def test_bad_calibration_frame(tmp_path, shared_data):
    path = shared_data / "bvh" / "andresfr_test_mocap.bvh"
    with pytest.raises(MotionDataError, match=r"calibration_frame 112 is not a frame index"):
        read_bvh(path, calibration_frame=112)


def test_given_calibration_frame(shared_data):
    """calibration_frame=k (a motion frame): the world is set there and the
    calibration carries that frame's joint angles."""
    m = read_bvh(shared_data / "bvh" / "cmu_13_29_squats.bvh", calibration_frame=1201)
    assert m.calibration.kind == "frame" and m.metadata["world_frame"] == 1201
    i = 1200  # file frame 1201 is motion sample 1200
    assert np.allclose(m.calibration.joint_angles, m.joint_angles[i])
    assert np.allclose(m.p_WS[i, 0, :2], 0.0, atol=1e-9)
    assert m.p_WS[i, FEET, 2].min() == pytest.approx(0.0, abs=1e-9)
    assert m.start_frame().index == -1  # the calibration's joint angles


def test_mirrored_skeleton_is_rejected(tmp_path):
    """Left and Right joint names swapped: the toes would point backward."""
    src = make_motion("n_pose", height=1.7, rate_hz=10.0).slice(0, 3)
    path = tmp_path / "mirrored.bvh"
    _write_synthetic_bvh(path, src, Skeleton(height=1.7), unit_m=0.01, up="y")
    text = path.read_text().replace("Left", "@").replace("Right", "Left").replace("@", "Right")
    path.write_text(text)
    _raises(path, r"toes point backward.*mirrored skeleton",
            lambda p: read_bvh(p, skeleton_map=_mvn_map()))
