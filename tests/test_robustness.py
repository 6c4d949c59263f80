"""Robustness without a simulated robot: fault injection (stream
and replay), the per-sample checks with their reasons, the hold / coast /
blend of the references, every sample of a faulty replay checked and counted
by the mapper, property tests of the mapper and the controller fed arbitrary
(non-finite included) human frames, atomic writes. Closed-loop runs are in
test_robustness_runs.py and test_robustness_live_*.py."""

from __future__ import annotations

import dataclasses
import json
import math
import os

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from hypothesis.extra import numpy as hnp
from pydrake.common.value import Value
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import DiagramBuilder
from pydrake.systems.primitives import ConstantVectorSource, LogVectorOutput

from icub_teleop.app.run_folder import (
    atomic_write_bytes,
    atomic_write_json,
    atomic_write_npz,
)
from icub_teleop.control.controller import (
    DifferentialIkController,
    load_controller_config,
)
from icub_teleop.geometry import polygon
from icub_teleop.motion import protocol as P
from icub_teleop.motion.faults import (
    QUAT_FAULT_SCALE,
    FaultSpec,
    StreamFaultInjector,
    apply_replay_faults,
)
from icub_teleop.motion.model import JOINT_INDEX, SEGMENT_INDEX, HumanFrame
from icub_teleop.motion.source import MvnSource, MvnSourceConfig
from icub_teleop.motion.synthetic import make_motion
from icub_teleop.retargeting import (
    BLEND,
    HOLD,
    REJECTION_REASONS,
    TRACK,
    HumanStart,
    ReferenceSmoother,
    Retargeter,
    RetargetingConfig,
    RobotTargets,
    SampleChecks,
    coast,
    sample_problem,
    smootherstep,
    step_problem,
)
from icub_teleop.retargeting.mapper import INPUT_HOLDS, RetargetingMapper
from icub_teleop.robot.start_posture import load_start_posture
from icub_teleop.robot.station import MakeKinematicPlant

TICK = 0.004


@pytest.fixture(scope="module")
def model():
    return MakeKinematicPlant()


@pytest.fixture(scope="module")
def targets(model) -> RobotTargets:
    plant, icub = model
    return RobotTargets.from_plant(plant, icub, load_start_posture(icub.config.robot))


@pytest.fixture(scope="module")
def squat():
    return make_motion("squat")


# ------------------------------------------------------------- fault specs
def test_the_new_faults_parse_and_round_trip():
    s = FaultSpec.parse("inf=0.01,quat=0.02,far=0.03,far_m=3,burst=0.05,burst_len=8,"
                        "jump=0.01,jump_deg=120,nan=0.01,seed=9")
    assert (s.inf, s.quat, s.far, s.far_m, s.burst, s.burst_len) == (0.01, 0.02, 0.03, 3.0,
                                                                    0.05, 8)
    assert FaultSpec.parse(s.describe()) == s
    for bad in ("far_m=0", "burst_len=0", "nan=0.6,inf=0.5", "quat=2"):
        with pytest.raises(ValueError, match="fault spec"):
            FaultSpec.parse(bad)


def test_replay_refuses_datagram_faults(squat):
    for spec in ("reorder=0.1", "duplicate=0.1", "burst=0.1"):
        with pytest.raises(ValueError, match="icub-teleop stream"):
            apply_replay_faults(squat, spec)


def _stream(motion, spec, n=None):
    inj = StreamFaultInjector(FaultSpec.parse(spec))
    dec = P.StreamDecoder()
    samples, sent = [], []
    for i in range(n or motion.num_samples):
        for d in inj(P.encode_sample(motion.frame(i), i), float(motion.t[i])):
            sent.append(d)
            samples += dec.handle_datagram(d)
    for d in inj.flush():
        sent.append(d)
        samples += dec.handle_datagram(d)
    return inj, dec, samples, sent


def test_stream_data_faults_reach_the_decoder_or_the_mapper_as_injected(squat):
    inj, dec, samples, _ = _stream(squat, "nan=0.02,inf=0.02,quat=0.02,jump=0.02,far=0.02,"
                                          "seed=4", n=600)
    c = inj.counts
    assert min(c.nan_samples, c.inf_samples, c.quat_samples, c.jump_samples,
               c.far_samples) > 0
    # NaN, inf and non-unit quaternions never leave the decoder ...
    assert dec.stats.rejected == {"non_finite": c.nan_samples + c.inf_samples,
                                  "bad_quaternion": c.quat_samples}
    assert dec.stats.samples == 600 - c.nan_samples - c.inf_samples - c.quat_samples
    # ... jumps and far segments do, changed exactly as said
    jumped = far = 0
    for s in samples:
        want = squat.frame(s.sample_counter)
        dj = np.degrees(np.abs(s.frame.joint_angles - want.joint_angles))
        dp = np.linalg.norm(s.frame.p_WS - want.p_WS, axis=1)
        if dj.max() > 1e-3:
            jumped += 1
            assert np.sum(dj > 1e-3) == 1
            # 90 deg wrapped into (-180, 180]: 90 or 270 away
            assert min(abs(dj.max() - 90.0), abs(dj.max() - 270.0)) < 1e-3
        if dp.max() > 1e-4:
            far += 1
            assert np.sum(dp > 1e-4) == 1 and dp.max() == pytest.approx(5.0, abs=1e-4)
    assert (jumped, far) == (c.jump_samples, c.far_samples)


def test_a_burst_holds_samples_back_and_delivers_all_of_them_at_once(squat):
    inj, dec, samples, sent = _stream(squat, "burst=0.05,burst_len=10,seed=3", n=400)
    c = inj.counts
    # 9 samples held per burst (the 10th releases them), the last one maybe cut short
    assert c.bursts > 0 and 9 * (c.bursts - 1) < c.burst_samples <= 9 * c.bursts
    assert len(sent) == 4 * 400 == c.datagrams_out  # nothing lost
    assert [s.sample_counter for s in samples] == list(range(400))  # all, in order
    assert dec.stats.lost == dec.stats.out_of_order == 0


# ------------------------------------------------------------ replay faults
def test_replay_faults_are_seeded_and_spare_the_lead_in(squat):
    spec = "loss=0.05,nan=0.01,inf=0.01,jump=0.01,quat=0.01,far=0.01,dropout=0.5@2.0,seed=5"
    a = apply_replay_faults(squat, spec, t_start=1.0)
    b = apply_replay_faults(squat, spec, t_start=1.0)
    assert np.array_equal(a.plan.delivered, b.plan.delivered)
    assert np.array_equal(a.plan.fault, b.plan.fault)
    lead = squat.t - squat.t[0] < 1.0
    assert a.plan.delivered[lead].all() and (a.plan.fault[lead] == "").all()
    dropped = (squat.t - squat.t[0] >= 3.0) & (squat.t - squat.t[0] < 3.5)
    assert not a.plan.delivered[dropped].any()
    n = a.plan.counts()
    assert n.dropout_samples == dropped.sum() and n.lost > 0
    assert n.nan_samples and n.inf_samples and n.jump_samples and n.quat_samples \
        and n.far_samples
    # the source skips what was not delivered
    k = int(np.flatnonzero(dropped)[-1])
    assert a.index_at(float(squat.t[k])) == int(np.flatnonzero(dropped)[0]) - 1
    # each faulty frame differs from the clean one as said
    for i in np.flatnonzero(a.plan.fault != ""):
        f, g = a.frame(int(i)), squat.frame(int(i))
        kind = a.plan.fault[i]
        reason, _ = sample_problem(f, checks=SampleChecks())
        if kind in ("nan", "inf"):
            assert reason == "non_finite"
        elif kind == "quat":
            norms = np.linalg.norm(f.quat_WS, axis=1)
            assert np.sum(np.abs(norms - 1) > 1e-9) == 1 and norms.max() == pytest.approx(
                QUAT_FAULT_SCALE)
            assert reason == "quaternion_norm"
        elif kind == "far":
            assert np.linalg.norm(f.p_WS - g.p_WS, axis=1).max() == pytest.approx(5.0)
            assert reason == "segment_far"
        else:
            assert kind == "jump" and reason == ""  # a valid sample on its own
            assert step_problem(f.joint_angles, f.p_WS, g.joint_angles, g.p_WS, 1 / 240,
                                SampleChecks())[0] == "joint_jump"


def test_a_replay_restart_rebases_time_stamps_and_indices(squat):
    m = apply_replay_faults(squat, "restart@1.0")
    k = int(np.searchsorted(squat.t - squat.t[0], 1.0))
    assert m.frame(k - 1).t == pytest.approx(squat.t[k - 1]) and m.frame(k - 1).index == k - 1
    assert m.frame(k).t == 0.0 and m.frame(k).index == 0
    assert m.frame(k + 3).index == 3 and m.plan.counts().restarts == 1


# ------------------------------------------------------------ sample checks
def test_each_bad_sample_gets_its_reason(squat):
    good = squat.frame(100)
    checks = SampleChecks()
    assert sample_problem(good, checks=checks) == ("", "")

    def with_(**kw):
        return dataclasses.replace(good, **kw)

    ja = good.joint_angles.copy()
    ja[3, 1] = np.inf
    q = good.quat_WS.copy()
    q[SEGMENT_INDEX["LeftHand"]] *= 1.2
    p = good.p_WS.copy()
    p[SEGMENT_INDEX["Head"], 2] += 2.5
    ja_range = good.joint_angles.copy()
    ja_range[0, 0] = 4.0
    cases = {"not_a_frame": "frame", "bad_shape": with_(p_WS=np.zeros((5, 3))),
             "non_finite": with_(joint_angles=ja), "angle_range": with_(joint_angles=ja_range),
             "quaternion_norm": with_(quat_WS=q), "segment_far": with_(p_WS=p),
             "position_range": with_(p_WCoM=np.array([0, 0, 5000.0]))}
    for reason, frame in cases.items():
        got, message = sample_problem(frame, checks=checks)
        assert got == reason and message, (reason, message)
    assert "LeftHand" in sample_problem(with_(quat_WS=q), checks=checks)[1]
    assert "Head" in sample_problem(with_(p_WS=p), checks=checks)[1]


def test_the_jump_bound_scales_with_the_sample_interval(squat):
    checks = SampleChecks()  # 30 deg per 1/240 s
    a = squat.frame(0)
    ja = a.joint_angles.copy()
    i = JOINT_INDEX["jRightElbow"]
    for step_deg, dt, reason in ((29.0, 1 / 240, ""), (31.0, 1 / 240, "joint_jump"),
                                 (59.0, 2 / 240, ""), (61.0, 2 / 240, "joint_jump"),
                                 (31.0, 0.0005, "joint_jump")):  # never below one sample
        b = ja.copy()
        b[i, 2] += math.radians(step_deg)
        assert step_problem(b, a.p_WS, ja, a.p_WS, max(dt, 1 / 240), checks)[0] == reason
    p = a.p_WS.copy()
    p[SEGMENT_INDEX["RightHand"]] += [0.11, 0, 0]
    assert step_problem(ja, p, ja, a.p_WS, 1 / 240, checks)[0] == "position_jump"
    assert step_problem(ja, p, ja, a.p_WS, 2 / 240, checks)[0] == ""
    # the difference is wrapped: -179 -> 179 deg is 2 deg
    b, c = ja.copy(), ja.copy()
    b[i, 1], c[i, 1] = math.radians(-179.0), math.radians(179.0)
    assert step_problem(c, a.p_WS, b, a.p_WS, 1 / 240, checks)[0] == ""


def test_real_recordings_are_never_rejected(shared_data, targets):
    """The checks do not fire on the operators' own data: Xsens MVN
    recordings (MVNX, the YARP dumps, the Xsens BVH) have no rejection at
    all. The CMU skeleton converted to MVN angles has a few Euler flips
    (a shoulder's y angle turning ~127 deg in one sample): only those are
    rejected, as joint jumps."""
    import warnings

    from icub_teleop.motion.load import load_motion

    paths = (sorted((shared_data / "yarp").iterdir()) + sorted((shared_data / "mvnx").glob("*"))
             + sorted((shared_data / "bvh").glob("*.bvh")))
    assert len(paths) >= 18
    for path in paths:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            m = load_motion(str(path))
        r = Retargeter(targets, RetargetingConfig(), None, HumanStart.from_motion(m))
        s = r.initial_state()
        for i in range(m.num_samples):
            s = r.step(s, m.frame(i), now=float(m.t[i]))
        if path.name.startswith("cmu_"):
            assert set(s.rejections_by_reason()) <= {"joint_jump"}
            assert s.frames_rejected <= 0.001 * m.num_samples
        else:
            assert s.frames_rejected == 0, (path.name, s.last_problem)


def test_a_live_start_waits_for_the_next_sample_to_agree(targets, squat):
    r = Retargeter(targets, RetargetingConfig(), None, None)
    bad = squat.frame(1)
    ja = bad.joint_angles.copy()
    ja[JOINT_INDEX["jLeftElbow"], 2] += math.radians(90)
    bad = dataclasses.replace(bad, joint_angles=ja)
    s = r.step(r.initial_state(), bad, now=0.0)  # a glitch as the very first sample
    assert s.start is None and s.candidate is bad and s.frames_rejected == 0
    s = r.step(s, squat.frame(2), now=TICK)  # disagrees: the glitch is dropped
    assert s.start is None and s.rejections_by_reason() == {"start_unconfirmed": 1}
    s = r.step(s, squat.frame(3), now=2 * TICK)  # agrees: start from frame 2
    assert s.start is not None and s.frames_mapped == 1
    np.testing.assert_array_equal(s.start.joint_angles, squat.frame(2).joint_angles)


def test_a_restarted_time_base_keeps_the_rate_and_is_no_jump(targets, squat):
    r = Retargeter(targets, RetargetingConfig(), None, HumanStart.from_motion(squat))
    s = r.initial_state()
    i0 = 300
    for k in range(i0, i0 + 20):
        s = r.step(s, squat.frame(k), now=(k - i0) * TICK)
    rate = s.output.q_desired_rate.copy()
    assert np.abs(rate).max() > 0.1
    restarted = dataclasses.replace(squat.frame(i0 + 20), t=0.0, index=0)
    s = r.step(s, restarted, now=20 * TICK)
    assert s.frames_rejected == 0 and s.frames_mapped == 21
    np.testing.assert_array_equal(s.output.q_desired_rate, rate)


# ------------------------------------------------------- hold, coast, blend
_INITIAL: dict = {}


def _output(targets, q, v):
    """A retargeter output with these q_desired and q_desired_rate."""
    if id(targets) not in _INITIAL:
        _INITIAL[id(targets)] = Retargeter(targets, RetargetingConfig(), None,
                                           None).initial_output()
    return dataclasses.replace(_INITIAL[id(targets)], q_desired=q, q_desired_rate=v)


def test_coast_integrates_the_ramped_speed():
    for decay in (0.1, 0.2):
        taus = np.linspace(0.0, 1.5 * decay, 301)
        d = np.array([coast(t, decay)[0] for t in taus])
        g = np.array([coast(t, decay)[1] for t in taus])
        assert g[0] == 1.0 and g[-1] == 0.0 and np.all(np.diff(g) <= 1e-15)
        np.testing.assert_allclose(np.gradient(d, taus), g, atol=2e-3)
        assert d[-1] == pytest.approx(decay / 2)
    assert coast(0.3, 0.0) == (0.0, 0.0) and coast(0.3, math.inf) == (0.3, 1.0)
    assert smootherstep(0.5) == 0.5 and smootherstep(-1) == 0.0 and smootherstep(2) == 1.0


def _smoother_run(targets, decay_s, blend_s, gap=(0.3, 0.8), v=1.0, T=1.8):
    """A joint moving at v rad/s; no good sample in [gap); returns t, q, qd, mode."""
    sm = ReferenceSmoother(targets.q_lower, targets.q_upper, decay_s, blend_s,
                           v_limit=targets.v_limit)
    j = 15  # a wide-range joint
    q0 = targets.q_start.copy()
    out0 = _output(targets, q0, np.zeros(32))
    st = sm.initial_state(out0)
    ts, qs, vs, modes = [], [], [], []
    t_good, target = -math.inf, out0
    for k in range(int(T / TICK)):
        now = k * TICK
        if not gap[0] <= now < gap[1]:
            q = q0.copy()
            q[j] = q0[j] + 0.2 * v * now if v else q0[j]
            rate = np.zeros(32)
            rate[j] = 0.2 * v
            target, t_good = _output(targets, q, rate), now
        st = sm.tick(st, now, target, t_good, 0.03, False)
        ts.append(now)
        qs.append(st.refs.q_desired[j])
        vs.append(st.refs.q_desired_rate[j])
        modes.append(st.mode)
    return np.array(ts), np.array(qs), np.array(vs), np.array(modes), st


def test_a_hold_ramps_the_rate_down_and_the_blend_brings_it_back_smoothly(targets):
    t, q, v, mode, st = _smoother_run(targets, 0.2, 0.5)
    assert st.holds == 1 and st.blends == 1 and mode[-1] == TRACK
    hold = mode == HOLD
    assert hold.any() and (mode == BLEND).any()
    # no jump: the position moves as its rate says (trapezoid, O(a dt^2)),
    # the rate changes by < 10 % of the 0.2 rad/s per tick (without ramp and
    # blend: 100 %, the next test), through hold and blend
    np.testing.assert_allclose(np.diff(q), 0.5 * (v[1:] + v[:-1]) * TICK, atol=1e-4)
    assert np.abs(np.diff(v)).max() <= 0.2 * 0.1
    assert np.abs(v[hold][-10:]).max() < 1e-9  # at rest while holding
    # the hold coasted only decay_s / 2 at the last rate
    t_hold = t[np.argmax(hold)]
    assert q[hold].max() - q[t == t_hold - TICK][0] == pytest.approx(0.2 * 0.1, abs=0.2 * 0.01)
    # back on the target at the end
    assert q[-1] == pytest.approx(targets.q_start[15] + 0.2 * t[-1], abs=1e-12)


def test_without_the_ramp_and_blend_the_rate_and_position_step(targets):
    _, q, v, _, _ = _smoother_run(targets, 0.0, 0.0)
    assert np.abs(np.diff(v)).max() == pytest.approx(0.2)  # the rate drops at once
    assert np.abs(np.diff(q)).max() > 0.05  # and the reference jumps at the resume


def test_one_rejected_sample_costs_no_lag(targets):
    """Extrapolating through the glitch: the blend after it is tiny and the
    references stay on the moving target."""
    sm = ReferenceSmoother(targets.q_lower, targets.q_upper, 0.2, 0.5, v_limit=targets.v_limit)
    q0 = targets.q_start.copy()
    st = sm.initial_state(_output(targets, q0, np.zeros(32)))
    err = []
    for k in range(200):
        now = k * TICK
        q = q0.copy()
        q[15] += 0.5 * now
        rate = np.zeros(32)
        rate[15] = 0.5
        x = _output(targets, q, rate)
        glitch = k == 100
        if not glitch:
            target, t_good = x, now
        st = sm.tick(st, now, target, t_good, 0.03, resumed=(k == 101))
        err.append(abs(st.refs.q_desired[15] - q[15]))
    assert st.blends == 1 and max(err) < 1e-9


# ------------------------------------------- a faulty replay through the mapper
def _source_and_mapper(targets, motion, spec, hold_s=0.5, T=None):
    from icub_teleop.motion.edit import shift_motion

    m = shift_motion(motion, hold_s)
    replay = apply_replay_faults(m, spec, t_start=hold_s)
    b = DiagramBuilder()
    src = b.AddSystem(MvnSource(MvnSourceConfig(), replay))
    mapper = b.AddSystem(RetargetingMapper.for_motion(targets, m, RetargetingConfig()))
    b.Connect(src.GetOutputPort("human_frames"), mapper.GetInputPort("human_frames"))
    log = LogVectorOutput(mapper.GetOutputPort("input_status"), b, TICK)
    sim = Simulator(b.Build())
    sim.AdvanceTo(T if T is not None else float(m.t[-1]) + 0.1)
    ctx = mapper.GetMyContextFromRoot(sim.get_context())
    return replay, mapper.state(ctx), log.FindLog(sim.get_context()).data()


@pytest.mark.parametrize("spec, reasons", [
    ("nan=0.01,seed=1", {"nan": "non_finite"}),
    ("inf=0.01,seed=2", {"inf": "non_finite"}),
    ("jump=0.01,seed=3", {"jump": "joint_jump"}),
    ("quat=0.01,seed=4", {"quat": "quaternion_norm"}),
    ("far=0.01,seed=5", {"far": "segment_far"}),
    ("nan=0.005,inf=0.005,jump=0.005,quat=0.005,far=0.005,loss=0.05,dropout=0.5@2,"
     "restart@4,seed=6", {"nan": "non_finite", "inf": "non_finite", "jump": "joint_jump",
                         "quat": "quaternion_norm", "far": "segment_far"}),
])
def test_every_replayed_sample_is_checked_and_each_fault_counted_by_reason(
        targets, squat, spec, reasons):
    replay, s, status = _source_and_mapper(targets, squat, spec)
    n = replay.plan.counts()
    want: dict[str, int] = {}
    for kind, reason in reasons.items():
        want[reason] = want.get(reason, 0) + getattr(n, f"{kind}_samples")
    assert min(getattr(n, f"{k}_samples") for k in reasons) > 0
    assert s.rejections_by_reason() == want
    delivered = int(replay.plan.delivered.sum())
    assert s.frames_mapped + s.frames_rejected == delivered  # none skipped
    if n.dropout_samples:
        assert status[INPUT_HOLDS, -1] >= 1


# ------------------------------------------------------------ property tests
ANY = st.floats(allow_nan=True, allow_infinity=True, width=64)
NPOSE = make_motion("n_pose").frame(0)


def _arr(shape, elements):
    return hnp.arrays(np.float64, shape, elements=elements)


@st.composite
def human_frames(draw, t0: float = 0.0):
    """A sequence of HumanFrames (the source's human_frames tuple): near the
    N-pose, wild (any float, NaN and inf included), or not frames at all."""
    frames = []
    for k in range(draw(st.integers(0, 3))):
        kind = draw(st.sampled_from(["near", "near", "near", "off", "wild", "junk"]))
        t = draw(st.one_of(st.floats(t0, t0 + 0.05), ANY))
        index = draw(st.integers(-3, 10**6))
        if kind == "junk":
            frames.append(draw(st.sampled_from([None, 0, "frame", np.zeros(3)])))
        elif kind == "wild":
            frames.append(HumanFrame(
                t=t, joint_angles=draw(_arr((22, 3), ANY)), p_WS=draw(_arr((23, 3), ANY)),
                quat_WS=draw(_arr((23, 4), ANY)), p_WCoM=draw(_arr(3, ANY)), index=index))
        else:  # near: passes the checks (mapped); off: jumps and far segments
            a, p, c = (0.1, 0.02, 0.3) if kind == "near" else (1.5, 1.5, 1.5)
            frames.append(HumanFrame(
                t=t, joint_angles=NPOSE.joint_angles + draw(_arr((22, 3), st.floats(-a, a))),
                p_WS=NPOSE.p_WS + draw(_arr((23, 3), st.floats(-p, p))),
                quat_WS=NPOSE.quat_WS, p_WCoM=NPOSE.p_WCoM + draw(_arr(3, st.floats(-c, c))),
                index=index))
    return tuple(frames)


class MapperAndController:
    """The mapper feeding the controller (open loop, on iCub's kinematic
    model), the human_frames input fixed per tick."""

    def __init__(self, model, targets, live: bool):
        plant, icub = model
        self.icub = icub
        b = DiagramBuilder()
        start = None if live else HumanStart.from_frame(NPOSE, ground_z=0.0)
        self.mapper = b.AddSystem(RetargetingMapper(targets, RetargetingConfig(), start))
        self.ctrl = b.AddSystem(DifferentialIkController(plant, icub, load_controller_config()))
        x0 = np.concatenate([plant.GetPositions(plant.CreateDefaultContext()),
                             np.zeros(plant.num_velocities())])
        state = b.AddSystem(ConstantVectorSource(x0))
        b.Connect(state.get_output_port(), self.ctrl.GetInputPort("plant_state"))
        for name, dst in (("q_desired", "q_desired"), ("q_desired_rate", "q_desired_rate"),
                          ("base_ref", "base_ref"), ("p_WCoM_desired", "p_WCoM_ref")):
            b.Connect(self.mapper.GetOutputPort(name), self.ctrl.GetInputPort(dst))
        b.ExportInput(self.mapper.GetInputPort("human_frames"), "human_frames")
        self.diagram = b.Build()
        self.sim = Simulator(self.diagram)
        self.context = self.sim.get_context()
        self.diagram.get_input_port(0).FixValue(self.context, Value[object](()))
        self.sim.Initialize()
        self.t = 0.0

    def tick(self, frames) -> None:
        self.diagram.get_input_port(0).FixValue(self.context, Value[object](frames))
        self.t += TICK
        self.sim.AdvanceTo(self.t)

    def out(self, system, name):
        return system.GetOutputPort(name).Eval(system.GetMyContextFromRoot(self.context))


@pytest.fixture(scope="module")
def chains(model, targets):
    return {live: MapperAndController(model, targets, live) for live in (False, True)}


@settings(max_examples=60, deadline=None,
          suppress_health_check=[HealthCheck.too_slow, HealthCheck.function_scoped_fixture])
@given(live=st.booleans(), ticks=st.lists(human_frames(), min_size=1, max_size=6))
def test_arbitrary_human_frames_never_escape_and_every_command_is_safe(
        chains, targets, live, ticks):
    """Whatever comes in, per tick: no exception, finite references inside
    the commanded range, the safe CoM polygon and the base range; finite
    commands inside the range and within the speed limits."""
    chain = chains[live]
    icub = chain.icub
    r = chain.mapper.retargeter
    lo_h, hi_h = r.config.base.height_range_m
    for frames in ticks:
        chain.tick(frames)
        q = chain.out(chain.mapper, "q_desired")
        qd = chain.out(chain.mapper, "q_desired_rate")
        com = chain.out(chain.mapper, "p_WCoM_desired")
        base = chain.out(chain.mapper, "base_ref")
        assert np.isfinite(q).all() and np.isfinite(qd).all()
        assert np.isfinite(com).all() and np.isfinite(base).all()
        assert np.all(q >= targets.q_lower) and np.all(q <= targets.q_upper)
        assert polygon.signed_distance(r.safe_polygon, com) >= -1e-9
        assert targets.p_WB_start[2] + lo_h - 1e-9 <= base[0] <= targets.p_WB_start[2] + hi_h + 1e-9
        cmd = chain.out(chain.ctrl, "desired_state")
        assert np.isfinite(cmd).all()
        assert np.all(cmd[:32] >= icub.q_lower) and np.all(cmd[:32] <= icub.q_upper)
        assert np.all(np.abs(cmd[32:]) <= icub.v_limit)
        counts = chain.out(chain.mapper, "rejections")
        assert np.all(counts >= 0) and len(counts) == len(REJECTION_REASONS)


def test_near_frames_of_the_property_test_are_mapped(model, targets):
    """The "near" frames of the strategy pass the checks (the property test
    exercises the mapping, not only the rejection). On a chain of its own:
    the shared one carries whatever the property test's random frames left
    (a last good frame, counters), which made this order-dependent."""
    rng = np.random.default_rng(0)
    chain = MapperAndController(model, targets, live=True)
    before = chain.out(chain.mapper, "status")[0]
    t0 = 1000.0
    for k in range(20):
        f = HumanFrame(t=t0 + k / 240,
                       joint_angles=NPOSE.joint_angles + rng.uniform(-0.1, 0.1, (22, 3)),
                       p_WS=NPOSE.p_WS + rng.uniform(-0.02, 0.02, (23, 3)),
                       quat_WS=NPOSE.quat_WS, p_WCoM=NPOSE.p_WCoM + rng.uniform(-0.3, 0.3, 3),
                       index=10**7 + k)
        chain.tick((f,))
    assert chain.out(chain.mapper, "status")[0] - before >= 18


# ------------------------------------------------------------ atomic writes
def test_atomic_writes_leave_the_old_file_or_the_new_one_never_a_torn_one(tmp_path):
    path = tmp_path / "summary.json"
    atomic_write_json(path, {"completed": True, "x": np.float64(1.5)})
    assert json.loads(path.read_text()) == {"completed": True, "x": 1.5}
    with pytest.raises(TypeError):
        atomic_write_bytes(path, "not bytes")  # fails while writing the temp file
    with pytest.raises(TypeError):
        atomic_write_json(path, {"bad": object()})  # fails before writing
    assert json.loads(path.read_text()) == {"completed": True, "x": 1.5}
    npz = tmp_path / "signals.npz"
    atomic_write_npz(npz, {"a": np.arange(3.0), "a.t": np.zeros(3)})
    assert np.load(npz)["a"].tolist() == [0.0, 1.0, 2.0]
    assert sorted(os.listdir(tmp_path)) == ["signals.npz", "summary.json"]  # no temp files


ANY_REF = st.one_of(st.floats(-10.0, 10.0), st.sampled_from([np.nan, np.inf, -np.inf, 1e300,
                                                              -1e300, 0.0]))


@pytest.fixture(scope="module")
def lone_controller(model):
    plant, icub = model
    ctrl = DifferentialIkController(plant, icub, load_controller_config())
    context = ctrl.CreateDefaultContext()
    x0 = np.concatenate([plant.GetPositions(plant.CreateDefaultContext()),
                         np.zeros(plant.num_velocities())])
    ctrl.GetInputPort("plant_state").FixValue(context, x0)
    sim = Simulator(ctrl, context)
    sim.Initialize()
    return ctrl, sim


@settings(max_examples=60, deadline=None,
          suppress_health_check=[HealthCheck.too_slow, HealthCheck.function_scoped_fixture])
@given(refs=st.lists(st.tuples(hnp.arrays(np.float64, 32, elements=ANY_REF),
                               hnp.arrays(np.float64, 32, elements=ANY_REF),
                               hnp.arrays(np.float64, 2, elements=ANY_REF),
                               hnp.arrays(np.float64, 2, elements=ANY_REF),
                               hnp.arrays(np.float64, 4, elements=ANY_REF)),
                     min_size=1, max_size=4))
def test_the_controller_never_sends_a_non_finite_or_unsafe_command(lone_controller, refs):
    """Arbitrary references (NaN, inf, 1e300 included) straight into the
    controller: no exception escapes, every command is finite, inside the
    commanded range and the speed limits; a tick that cannot be solved
    holds the last command at rest and is counted, and so does every tick
    with a non-finite reference the stack uses (the legs' rows are only
    logged: test_diff_ik_controller checks a NaN there is ignored)."""
    ctrl, sim = lone_controller
    icub, ctx = ctrl.icub, sim.get_context()
    i_held = ctrl.status_names().index("fallback_count")
    for q, qd, p, v, b in refs:
        for name, value in (("q_desired", q), ("q_desired_rate", qd), ("p_WCoM_ref", p),
                            ("v_WCoM_ref", v), ("base_ref", b)):
            ctrl.GetInputPort(name).FixValue(ctx, value)
        before = ctrl.GetOutputPort("desired_state").Eval(ctx).copy()
        held = ctrl.GetOutputPort("status").Eval(ctx)[i_held]
        sim.AdvanceTo(ctx.get_time() + ctrl.dt)
        cmd = ctrl.GetOutputPort("desired_state").Eval(ctx)
        assert np.isfinite(cmd).all()
        assert np.all(cmd[:32] >= icub.q_lower) and np.all(cmd[:32] <= icub.q_upper)
        assert np.all(np.abs(cmd[32:]) <= icub.v_limit)
        if ctrl.GetOutputPort("status").Eval(ctx)[i_held] > held:  # held: nothing new sent
            np.testing.assert_array_equal(cmd[:32], before[:32])
            assert not cmd[32:].any()
        rows = ctrl.used_joint_rows()  # torso, head, arms
        assert rows.size == 20 and not set(rows) & set(icub.group_indices("left_leg"))
        if not all(np.isfinite(a).all() for a in (q[rows], qd[rows], p, v, b)):
            assert ctrl.GetOutputPort("status").Eval(ctx)[i_held] > held
