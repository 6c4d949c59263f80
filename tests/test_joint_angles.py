"""The MVN joint-angle convention of motion/joint_angles.py, checked on the real files."""

from __future__ import annotations

import xml.etree.ElementTree as ET

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays

from icub_teleop.geometry.rotations import matrix_to_quat, quat_to_matrix
from icub_teleop.motion.joint_angles import (
    angles_from_joint_rotation,
    joint_angles_from_orientations,
    joint_rotation_from_angles,
)
from icub_teleop.motion.model import JOINT_NAME_ALIASES, JOINT_NAMES, SEGMENT_NAMES

V3_FILES = ("inria_7x10_kicking-003.mvnx", "robotology_Meri-020.mvnx")
V4_FILE = "andresfr_test_mocap.mvnx"
ARM_JOINTS = ("jRightShoulder", "jRightElbow", "jRightWrist",
              "jLeftShoulder", "jLeftElbow", "jLeftWrist")


def raw_frames(path):
    """The file's raw normal-frame orientations (N, 23, 4), jointAngle (N, 22, 3)
    [deg] in model order, and its calibration orientations by type, parsed
    here with ElementTree independently of read_mvnx."""
    root = ET.parse(path).getroot()
    loc = lambda el: el.tag.rsplit("}", 1)[-1]  # noqa: E731
    segs = [el.get("label") for el in root.iter() if loc(el) == "segment"]
    joints = [JOINT_NAME_ALIASES.get(el.get("label"), el.get("label"))
              for el in root.iter() if loc(el) == "joint"]
    so = [segs.index(s) for s in SEGMENT_NAMES]
    jo = [joints.index(j) for j in JOINT_NAMES]
    quat, ja, cal = [], [], {}
    for fr in (el for el in root.iter() if loc(el) == "frame"):
        fields = {loc(c): np.array(c.text.split(), float) for c in fr}
        q = fields["orientation"].reshape(-1, 4)[so]
        if fr.get("type") == "normal":
            quat.append(q)
            ja.append(fields["jointAngle"].reshape(-1, 3)[jo])
        else:
            cal[fr.get("type")] = q
    return np.array(quat), np.array(ja), cal


def wrapped_deg(a, b):
    return np.abs((a - b + 180.0) % 360.0 - 180.0)


@pytest.mark.parametrize("name", V3_FILES)
def test_v3_joint_angles_from_orientations_match_file(shared_data, name):
    quat, ja_file, _ = raw_frames(shared_data / "mvnx" / name)
    ja = np.degrees(joint_angles_from_orientations(quat))
    err = wrapped_deg(ja, ja_file)
    assert err.max() < 1e-3, f"worst joint {JOINT_NAMES[np.unravel_index(err.argmax(), err.shape)[1]]}"
    # the motion is not trivial: the check would catch a wrong sign
    assert np.abs(ja_file).max() > 30.0


def test_v4_arm_joints_need_the_tpose_isb_alignment(shared_data):
    """v4: off the arms the convention is the same as v3; the arm segment
    orientations are T-pose aligned and need C_S = R_tpose^T R_tpose-isb."""
    quat, ja_file, cal = raw_frames(shared_data / "mvnx" / V4_FILE)
    raw = wrapped_deg(np.degrees(joint_angles_from_orientations(quat)), ja_file)
    arm = [JOINT_NAMES.index(j) for j in ARM_JOINTS]
    other = [i for i in range(len(JOINT_NAMES)) if i not in arm]
    assert raw[:, other].max() < 1e-3
    assert raw[:, arm].max() > 10.0  # raw v4 arm orientations do not match
    C = np.swapaxes(quat_to_matrix(cal["tpose"]), -1, -2) @ quat_to_matrix(cal["tpose-isb"])
    aligned = matrix_to_quat(quat_to_matrix(quat) @ C)
    err = wrapped_deg(np.degrees(joint_angles_from_orientations(aligned)), ja_file)
    # 6-digit quaternions near the gimbal lock of the left elbow (|x| ~ 86 deg)
    assert err.max() < 5e-3
    assert np.median(err) < 1e-4


angles = arrays(np.float64, (22, 3), elements=st.floats(-3.1, 3.1))


@settings(max_examples=60, deadline=None)
@given(angles)
def test_angles_rotation_angles_round_trip(ja):
    ja = ja.copy()
    ja[:, 0] = np.clip(ja[:, 0], -1.5, 1.5)  # away from the |x| = 90 deg gimbal lock
    R = joint_rotation_from_angles(ja)
    assert np.allclose(R @ np.swapaxes(R, -1, -2), np.eye(3), atol=1e-12)
    assert np.allclose(np.linalg.det(R), 1.0)
    assert np.allclose(angles_from_joint_rotation(R), ja, atol=1e-9)


@settings(max_examples=60, deadline=None)
@given(arrays(np.float64, (5, 4), elements=st.floats(-1, 1)))
def test_quaternion_matrix_round_trip(q):
    n = np.linalg.norm(q, axis=-1, keepdims=True)
    q = np.where(n > 1e-3, q / np.maximum(n, 1e-300), [1.0, 0, 0, 0])
    q = q * np.where(q[:, :1] < 0, -1.0, 1.0)
    q2 = matrix_to_quat(quat_to_matrix(q))
    # equal up to the sign of the whole quaternion (w = 0 is ambiguous)
    assert np.allclose(np.abs(np.sum(q * q2, axis=-1)), 1.0, atol=1e-9)
