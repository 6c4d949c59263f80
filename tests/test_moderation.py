"""The support phases' reference moderation (balance.support_planner): on one
foot the controller's posture and base references follow the operator's
with bounded speed and acceleration, the base no higher than at the start
and tilted at most a few degrees; in double support they pass through
unchanged, and the hand-back after a lift is continuous."""

import numpy as np
import pytest
from pydrake.systems.framework import DiagramBuilder
from pydrake.systems.primitives import ConstantVectorSource
from test_support_phase import DT, H, Robot

from icub_teleop.balance.support_phase import SupportPhaseConfig, SupportPhaseManager
from icub_teleop.balance.support_planner import (
    BASE_HEIGHT,
    BASE_PITCH,
    BASE_ROLL,
    NUM_REFERENCES,
    Phase,
    PlannerInputs,
    moderate_step,
)
from icub_teleop.robot.station import MakeKinematicPlant

BASE0 = np.array([0.616, 0.0, 0.0, np.pi])


def test_moderate_step_follows_a_ramp_and_starts_a_step_at_its_acceleration_limit():
    w, v_max, a_max = 2 * np.pi * 1.5, np.array([1.0]), np.array([4.0])
    y, yd = np.zeros(1), np.array([0.3])
    for k in range(1, 500):  # r = 0.3 t, fed forward: no lag; one tick ahead (the
        # controller reads the moderated reference one tick after it was made)
        y, yd = moderate_step(y, yd, np.array([0.3 * k * DT]), np.array([0.3]), w, v_max,
                              a_max, DT)
    assert y[0] == pytest.approx(0.3 * 500 * DT, abs=1e-8)
    y, yd, acc, vel = np.zeros(1), np.zeros(1), [], []
    for _ in range(2000):  # a 1 rad step
        y1, yd1 = moderate_step(y, yd, np.ones(1), np.zeros(1), w, v_max, a_max, DT)
        acc.append((yd1 - yd)[0] / DT)
        vel.append(yd1[0])
        y, yd = y1, yd1
    assert acc[0] == pytest.approx(4.0)
    assert max(np.abs(acc)) <= 4.0 + 1e-9 and max(np.abs(vel)) <= 1.0 + 1e-12
    assert y[0] == pytest.approx(1.0, abs=1e-6)


class ModRobot(Robot):
    """Robot of test_support_phase with references to moderate: the torso
    pitch swinging fast (2 rad/s peak) and the base rising by 3 cm and
    rolling by 20 degrees, the operator's tree pose."""

    def __init__(self, **kw):
        super().__init__(**kw)
        self.refs, self.out = [], []

    def references(self) -> tuple[np.ndarray, np.ndarray]:
        r = np.zeros(NUM_REFERENCES)
        rd = np.zeros(NUM_REFERENCES)
        r[0] = 0.4 * np.sin(5.0 * self.t)  # torso_pitch
        rd[0] = 2.0 * np.cos(5.0 * self.t)
        r[32:] = BASE0 + np.array([0.03, np.radians(20), np.radians(-12), 0.0]) * min(self.t, 1.0)
        return r, rd

    def tick(self, mode: int, desired=(0.0, 0.0), swing_z: float = 0.06):
        ref = self.s.p_out.copy() if self.s.initialized else np.asarray(desired, float)
        new = self.com + (ref - self.com) * min(DT / self.lag, 1.0)
        self.v, self.com = (new - self.com) / DT, new
        r, rd = self.references()
        u = PlannerInputs(
            t=self.t, mode=mode, p_WCoM_desired=np.asarray(desired, float),
            com_measured=np.array([*self.com, H, *self.v, 0.0]), p_ref=ref,
            v_ref=np.zeros(2), X_soles=self.soles(), contact_mask=self.mask,
            swing_target=np.array([0.0, 0.0, swing_z, 0.0, 0.0, 0.0]),
            references=r, reference_rates=rd)
        if not self.s.initialized:  # the start's base reference
            u.references = r.copy()
            u.references[32:] = BASE0
        self.s = self.planner.step(self.s, u)
        self.refs.append((r, rd))
        self.out.append((self.s.moderating, self.s.ref.copy(), self.s.ref_rate.copy(),
                         self.s.phase))
        self.t += DT
        return self.s


def test_in_double_support_the_references_pass_through():
    r = ModRobot()
    r.run(0, 1.5)
    assert not any(m for m, *_ in r.out)


def test_with_moderate_double_they_are_moderated_in_double_support_too():
    r = ModRobot(cfg=SupportPhaseConfig(moderate_double=True))
    r.run(0, 1.5)
    assert all(m for m, *_ in r.out) and all(o[3] == Phase.DOUBLE for o in r.out)
    yds = np.array([o[2] for o in r.out])[1:]  # from the live references at the start
    # the torso's 2 rad/s swing followed at the limb speed limit
    assert np.abs(yds[:, 0]).max() == pytest.approx(r.planner.ref_v_max[0])


def test_on_one_foot_the_references_are_bounded_and_handed_back_continuously():
    cfg = SupportPhaseConfig()
    r = ModRobot(cfg=cfg)
    r.run(0, 0.2)
    r.run(2, 6.0)  # right support: shift, stance, swing
    assert Phase.SWING in [o[3] for o in r.out]
    r.run(0, 8.0)  # land, return, double, released
    mod = np.array([m for m, *_ in r.out])
    assert mod.any() and not mod[-1]
    first = int(np.argmax(mod))
    assert r.out[first][3] == Phase.SHIFT  # from the shift on
    v_max, a_max = r.planner.ref_v_max, r.planner.ref_a_max
    ys = np.array([o[1] for o in r.out])
    yds = np.array([o[2] for o in r.out])
    on = np.flatnonzero(mod)
    off_double = [i for i in on if r.out[i][3] != Phase.DOUBLE]
    acc = (yds[off_double[1:]] - yds[off_double[:-1]]) / DT
    assert np.all(np.abs(acc[1:]) <= a_max + 1e-9)
    assert np.all(np.abs(yds[off_double]) <= v_max + 1e-12)
    # the torso followed its 2 rad/s swing at its speed limit, not at 2 rad/s
    assert np.abs(yds[off_double, 0]).max() == pytest.approx(v_max[0])
    # outside double support the base stays at or below the start, tilted <= 5 deg
    single = [i for i in on if r.out[i][3] in (Phase.STANCE, Phase.SWING)]
    assert np.all(ys[single, BASE_HEIGHT] <= BASE0[0] + 1e-6)  # met from above by then
    tilt = np.radians(cfg.base_tilt_max_deg)
    assert np.all(np.abs(ys[single, BASE_ROLL]) <= tilt + 1e-6)
    assert np.all(np.abs(ys[single, BASE_PITCH]) <= tilt + 1e-6)
    # the hand-back: blended into the live references (predicted a tick on)
    # over moderation_release_s, without a step in position or rate
    back = [i for i in on if r.out[i][3] == Phase.DOUBLE]
    assert len(back) * DT == pytest.approx(cfg.moderation_release_s, abs=2 * DT)
    after = on[-1] + 1
    live, live_rate = r.refs[after]
    sent = np.vstack([ys[on], live + live_rate * DT])
    rates = np.vstack([yds[on], live_rate])
    step = np.abs(np.diff(sent, axis=0))
    assert np.max(step[-len(back):]) <= (np.max(np.abs(rates)) + 1.0) * DT
    assert np.max(np.abs(np.diff(rates[-len(back) - 1:], axis=0))) <= 0.2
    # the start: the live references predicted one tick on (no step back)
    live0, rate0 = r.refs[first]
    assert ys[first] == pytest.approx(live0 + rate0 * DT, abs=1e-12)


def test_the_manager_passes_the_references_through_unchanged_in_double_support():
    plant, icub = MakeKinematicPlant()
    q0 = plant.GetPositions(plant.CreateDefaultContext())
    x0 = np.concatenate([q0, np.zeros(plant.num_velocities())])
    m = SupportPhaseManager(plant, icub, np.zeros(32))
    b = DiagramBuilder()
    b.AddSystem(m)
    rng = np.random.default_rng(1)
    values = {"q_desired": rng.normal(size=32), "q_desired_rate": rng.normal(size=32),
              "base_ref": np.array([0.6, 0.01, -0.02, 3.1])}
    for name, v in values.items():
        src = b.AddSystem(ConstantVectorSource(v))
        b.Connect(src.get_output_port(), m.GetInputPort(name))
    fixed = {"contact_mode": np.zeros(1), "p_WCoM_desired": np.zeros(2),
             "plant_state": x0, "com_state": np.array([0, 0, 0.48, 0, 0, 0.0]),
             "contact_mask": np.ones(8), "p_WCoM_corrected": np.zeros(2),
             "v_WCoM_corrected": np.zeros(2)}
    for name, v in fixed.items():
        src = b.AddSystem(ConstantVectorSource(v))
        b.Connect(src.get_output_port(), m.GetInputPort(name))
    d = b.Build()
    ctx = d.CreateDefaultContext()
    d.ExecuteInitializationEvents(ctx)
    mc = m.GetMyContextFromRoot(ctx)
    for name, v in values.items():
        assert np.array_equal(m.GetOutputPort(name).Eval(mc), v), name
    assert not m.state(mc).moderating
