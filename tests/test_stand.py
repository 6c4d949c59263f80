"""The robot standing on the ground with real contact (SAP, 1 ms)."""

import json

import numpy as np

from icub_teleop.app.disturbance import Push
from icub_teleop.app.run import run_scenario
from icub_teleop.app.scenario import load_scenario


def _stand(tmp_path, duration=2.0, **changes):
    sc = load_scenario("stand")
    sc.duration_s = duration
    sc.log.replay_html = False
    for k, v in changes.items():
        setattr(sc, k, v)
    return run_scenario(sc, tmp_path, progress=False)


def test_standing_holds_still(tmp_path):
    s = _stand(tmp_path, 3.0)
    assert s["completed"] and s["fell"] is False
    assert s["com_drift_m"] < 2e-3
    assert s["max_foot_tilt_deg"] < 0.5
    assert s["max_foot_slip_m"] < 1e-3
    # the files of a run folder
    assert json.loads((tmp_path / "summary.json").read_text())["fell"] is False
    sig = np.load(tmp_path / "signals.npz")
    assert sig["balance"].shape[1] == sig["balance.t"].shape[0] > 700
    assert (tmp_path / "scenario.yaml").read_text().startswith("name: stand")
    # both feet flat on the ground: all 8 sole corners in contact at the end
    assert sig["contact_mask"][:, -1].sum() == 8


def test_a_hard_push_on_the_base_makes_it_fall(tmp_path):
    s = _stand(tmp_path, 2.0, pushes=[Push(start_s=0.5, duration_s=0.2, force_W=[-150, 0, 0])])
    assert s["completed"] and s["fell"] is True and s["fell_at_s"] > 0.5


def test_a_gentle_push_does_not(tmp_path):
    s = _stand(tmp_path, 2.0, pushes=[Push(start_s=0.5, duration_s=0.2, force_W=[-15, 0, 0])])
    assert s["fell"] is False


def test_dropped_from_5_cm_it_lands_on_its_feet(tmp_path):
    s = _stand(tmp_path, 2.0, initial_base_height_offset_m=0.05)
    assert s["completed"] and s["fell"] is False
    assert s["max_foot_tilt_deg"] < 1.0
    sig = np.load(tmp_path / "signals.npz")
    assert sig["contact_mask"][:, 0].sum() == 0  # in the air at the start
    assert sig["contact_mask"][:, -1].sum() == 8  # on both flat feet at the end
