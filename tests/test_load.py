"""load_motion(spec) dispatch."""

from __future__ import annotations

import warnings

import numpy as np
import pytest

from icub_teleop.errors import MotionDataError
from icub_teleop.motion.load import load_motion
from icub_teleop.motion.model import HumanMotion


def test_mvnx_and_yarp_dump_dispatch(shared_data):
    m = load_motion(str(shared_data / "mvnx" / "robotology_Meri-020.mvnx"))
    assert m.metadata["format"] == "mvnx" and m.num_samples == 4
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        y = load_motion(str(shared_data / "yarp" / "N-knee"))
    assert y.metadata["format"] == "yarp-dump" and y.calibration.kind == "npose"


def test_bvh_dispatch(shared_data):
    path = str(shared_data / "bvh" / "andresfr_test_mocap.bvh")
    assert isinstance(load_motion(path), HumanMotion)


def test_synthetic_dispatch():
    m = load_motion("synthetic:squat", height=1.6, rate_hz=100.0)
    assert isinstance(m, HumanMotion) and m.rate_hz == 100.0
    assert np.allclose(np.diff(m.t), 0.01)


@pytest.mark.parametrize("spec", ["motion.csv", "synthetic:", "/no/such/file.mvnx", "udp://x:1"])
def test_unknown_or_missing_spec_is_rejected(tmp_path, spec):
    if spec == "motion.csv":
        (tmp_path / spec).write_text("1,2,3\n")
        spec = str(tmp_path / spec)
    with pytest.raises(MotionDataError) as e:
        load_motion(spec)
    msg = str(e.value)
    assert "accepted inputs" in msg and ".mvnx" in msg and "synthetic:NAME" in msg
