"""Closed loop with physics: the standing iCub of AddIcubStation (SAP, 1 ms,
PD actuators) driven by the DifferentialIkController follows smooth
upper-body joint references with both feet flat.

The references: torso, neck and arm joints on 0.5 Hz sinusoids (15 deg, the
wrists 4 deg) inside the commanded ranges, ramped in over 1 s, with their
rates as feed-forward. The wrists stay small because the simulated wrists
cannot move faster than ~26 deg/s: the URDF gives every joint a viscous
damping of 1 N m s/rad and the wrists 0.45-0.65 N m of effort. (The
synthetic operator's `arms` motion moves the arms at up to 390 deg/s, far
beyond iCub's 100-120 deg/s speed limits, so no controller could track it
within 2 deg; it is not used here.)
"""

import dataclasses

import numpy as np
import pytest
from pydrake.multibody.plant import MultibodyPlantConfig
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import DiagramBuilder, LeafSystem
from pydrake.systems.primitives import LogVectorOutput

from icub_teleop.control.controller import (
    DifferentialIkController,
    load_controller_config,
)
from icub_teleop.robot.icub import joint_groups
from icub_teleop.robot.station import AddIcubStation

pytestmark = pytest.mark.slow

UPPER = ("torso", "head", "left_arm", "right_arm")
DURATION_S = 3.0


class UpperBodyReference(LeafSystem):
    """q_desired / q_desired_rate: q0 + s(t) (c + A sin(w t + phi) - q0) on
    the upper-body joints, s a smoothstep over 1 s."""

    def __init__(self, q0, idx, amplitude, q_lower, q_upper, freq_hz=0.5):
        super().__init__()
        self.q0, self.idx = np.asarray(q0, float), np.asarray(idx)
        self.w = 2 * np.pi * freq_hz
        self.phi = np.linspace(0, 2 * np.pi, len(idx), endpoint=False)
        lo, hi = q_lower[idx] + np.radians(3), q_upper[idx] - np.radians(3)
        self.A = np.minimum(amplitude, 0.5 * (hi - lo))
        self.c = np.clip(self.q0[idx], lo + self.A, hi - self.A)
        self.DeclareVectorOutputPort("q", 32,
                                     lambda c, o: o.SetFromVector(self.at(c.get_time())[0]))
        self.DeclareVectorOutputPort("qd", 32,
                                     lambda c, o: o.SetFromVector(self.at(c.get_time())[1]))

    def at(self, t):
        u = min(max(t, 0.0), 1.0)
        s, ds = u * u * (3 - 2 * u), (6 * u * (1 - u) if t < 1.0 else 0.0)
        tr = self.c + self.A * np.sin(self.w * t + self.phi)
        a = self.q0[self.idx]
        q, qd = self.q0.copy(), np.zeros(32)
        q[self.idx] = a + s * (tr - a)
        qd[self.idx] = ds * (tr - a) + s * self.A * self.w * np.cos(self.w * t + self.phi)
        return q, qd


def simulate(velocity_feedforward: bool = True, integration: str = "open_loop") -> dict:
    builder = DiagramBuilder()
    station = AddIcubStation(builder, MultibodyPlantConfig(
        time_step=0.001, discrete_contact_approximation="sap", contact_model="point",
        penetration_allowance=0.001))
    plant, icub = station.plant, station.icub
    cfg = dataclasses.replace(load_controller_config(), integration=integration,
                              velocity_feedforward=velocity_feedforward)
    ctrl = builder.AddSystem(DifferentialIkController(plant, icub, cfg))
    builder.Connect(plant.get_state_output_port(), ctrl.GetInputPort("plant_state"))
    builder.Connect(ctrl.GetOutputPort("desired_state"),
                    plant.get_desired_state_input_port(icub.model_instance))
    names = joint_groups()
    idx = np.array([icub.joint_names.index(n) for g in UPPER for n in names[g]])
    amp = np.array([np.radians(4.0 if "wrist" in icub.joint_names[j] else 15.0) for j in idx])
    ref = builder.AddSystem(UpperBodyReference(station.posture.joint_vector(), idx, amp,
                                               icub.q_lower, icub.q_upper))
    builder.Connect(ref.GetOutputPort("q"), ctrl.GetInputPort("q_desired"))
    builder.Connect(ref.GetOutputPort("qd"), ctrl.GetInputPort("q_desired_rate"))
    logs = {"x": LogVectorOutput(plant.get_state_output_port(), builder, 0.004),
            "q_ref": LogVectorOutput(ref.GetOutputPort("q"), builder, 0.004),
            "cmd": LogVectorOutput(ctrl.GetOutputPort("desired_state"), builder, 0.004),
            "status": LogVectorOutput(ctrl.GetOutputPort("status"), builder, 0.004)}
    diagram = builder.Build()
    sim = Simulator(diagram)
    sim.Initialize()
    sim.AdvanceTo(DURATION_S)
    ctx = sim.get_context()
    data = {k: v.FindLog(ctx).data() for k, v in logs.items()}
    X, q_ref, cmd = data["x"], data["q_ref"], data["cmd"]
    q_meas = X[icub.q_index][idx]
    # feet tilt: angle between each sole's z axis and world z
    pctx = plant.CreateDefaultContext()
    tilt = 0.0
    for k in range(0, X.shape[1], 5):
        plant.SetPositions(pctx, X[:plant.num_positions(), k])
        for side in ("l_sole", "r_sole"):
            R = plant.GetFrameByName(side).CalcPoseInWorld(pctx).rotation().matrix()
            tilt = max(tilt, float(np.degrees(np.arccos(np.clip(R[2, 2], -1.0, 1.0)))))
    st = dict(zip(ctrl.status_names(), data["status"][:, -1]))
    return {
        "rmse_deg": float(np.degrees(np.sqrt(np.mean((q_meas - q_ref[idx]) ** 2)))),
        "max_err_deg": float(np.degrees(np.abs(q_meas - q_ref[idx]).max())),
        "cmd_in_range": bool(np.all(cmd[:32] >= icub.q_lower[:, None])
                             and np.all(cmd[:32] <= icub.q_upper[:, None])),
        "speed_ok": bool(np.all(np.abs(cmd[32:]) <= icub.v_limit[:, None])),
        "tilt_deg": tilt, "status": st,
        "motion_deg": float(np.degrees(np.ptp(q_ref[idx], axis=1).max())),
    }


@pytest.fixture(scope="module")
def with_feedforward():
    return simulate(velocity_feedforward=True)


def test_standing_robot_follows_the_upper_body_with_feet_flat(with_feedforward):
    r = with_feedforward
    assert r["motion_deg"] > 25.0  # the references really move
    assert r["tilt_deg"] < 0.5
    assert r["rmse_deg"] < 2.0
    assert r["cmd_in_range"] and r["speed_ok"]
    assert r["status"]["fallback_count"] == 0
    assert r["status"]["level1_ok"] == r["status"]["level2_ok"] == 1.0


def test_velocity_feedforward_reduces_the_pd_tracking_lag(with_feedforward):
    """v_cmd (the solved joint speeds) feeds the PD's damping term: without
    it the lag of the PD actuators adds to the error."""
    without = simulate(velocity_feedforward=False)
    assert without["tilt_deg"] < 0.5
    assert with_feedforward["rmse_deg"] < without["rmse_deg"]
