"""Controller tick benchmark: the paper's stack on iCub, ours against pink.

Ours: DifferentialIkController (models/controller.yaml), its stack (the
paper's with the CoM on its own level,
`(lFoot + rFoot + head) / com / (base + torso + lArm + rArm)`; run_ours(...,
stack=PAPER_STACK) runs the paper's two levels) with joint position and
velocity limits on every level, ticking in a Drake Simulator
with smooth upper-body joint references (torso, neck, arms; feet, CoM and
base held), integrating its own configuration (open loop, as in the
closed-loop diagram). Per tick: the whole LeafSystem update (its own timer,
reported in `status`) and, from the cascade run in the same loop outside
the system, the stages: task Jacobians/errors and the solve (DAQP's
hierarchical mode: every level in one call).

pink (Pinocchio-based IK, optional `bench` extra: pin-pink, qpsolvers[osqp]):
the same tasks on the same URDF (mesh_cache.prepared_urdf) as ONE weighted
QP: soles 6D, CoM xy, base height + orientation, posture of head, torso and
arms; the level-1 tasks weighted 1000x; same gains (pink gain = K dt), same
damping, the same commanded joint ranges and speed limits, configuration
limit gain 0.5 (pink's default, also ours); solve_ik with each available
qpsolvers backend. Its tick: the posture target set from the new reference
(as ours sets its references from its inputs) + configuration.update
(forward kinematics + Jacobians) + solve_ik + integrate.

    .venv/bin/python -m benchmarks.bench_controller [--ticks 2000] [--json out.json]
"""

import argparse
import json
import logging
import time
from dataclasses import replace
from typing import Optional, Sequence

import numpy as np
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import DiagramBuilder, LeafSystem

from icub_teleop.control.controller import load_controller_config
from icub_teleop.robot.icub import joint_groups
from icub_teleop.robot.station import MakeKinematicPlant

from .revision import symbol

UPPER_GROUPS = ("torso", "head", "left_arm", "right_arm")
# the reference motions: within the joint ranges (teleoperation as usual), and
# 25 % of each range beyond both its limits (the joint-limit bounds active)
MOTIONS = {"inside_ranges": 0.0, "beyond_limits": 0.25}


class UpperBodyReference(LeafSystem):
    """q_ref(t) = q0 + s(t) (c + A sin(w t + phi) - q0) on the upper-body
    joints (s: smoothstep over 1 s), inside the commanded ranges; outputs
    q_desired (32) [rad] and q_desired_rate (32) [rad/s]. The outputs read a
    table made at construction for the ticks k * period_s (as the mapper's
    outputs read its state), so the controller's tick does not time them."""

    def __init__(self, q0, idx, q_lower, q_upper, amplitude, freq_hz=0.5, margin=np.radians(3),
                 overshoot: float = 0.0, period_s: float = 0.004, duration_s: float = 60.0):
        super().__init__()
        self.q0, self.idx = np.asarray(q0, float), np.asarray(idx)
        self.w = 2 * np.pi * freq_hz
        self.phi = np.linspace(0, 2 * np.pi, len(idx), endpoint=False)
        lo, hi = q_lower[idx] + margin, q_upper[idx] - margin
        if overshoot > 0.0:  # around mid-range, beyond both limits by `overshoot` x range
            self.A = (0.5 + overshoot) * (hi - lo)
            self.c = 0.5 * (lo + hi)
        else:
            self.A = np.minimum(amplitude, 0.5 * (hi - lo))
            self.c = np.clip(self.q0[idx], lo + self.A, hi - self.A)
        self.period_s = period_s
        table = [self.at(k * period_s) for k in range(int(duration_s / period_s) + 1)]
        self._q = np.array([t[0] for t in table])
        self._qd = np.array([t[1] for t in table])
        self.DeclareVectorOutputPort("q_desired", 32,
                                     lambda c, o: o.SetFromVector(self._q[self._k(c)]))
        self.DeclareVectorOutputPort("q_desired_rate", 32,
                                     lambda c, o: o.SetFromVector(self._qd[self._k(c)]))

    def _k(self, context) -> int:
        return min(int(round(context.get_time() / self.period_s)), len(self._q) - 1)

    def at(self, t: float) -> tuple[np.ndarray, np.ndarray]:
        u = min(max(t, 0.0), 1.0)
        s, ds = u * u * (3 - 2 * u), (6 * u * (1 - u) if t < 1.0 else 0.0)
        tr = self.c + self.A * np.sin(self.w * t + self.phi)
        dtr = self.A * self.w * np.cos(self.w * t + self.phi)
        q, qd = self.q0.copy(), np.zeros(32)
        a = self.q0[self.idx]
        q[self.idx] = a + s * (tr - a)
        qd[self.idx] = ds * (tr - a) + s * dtr
        return q, qd


def stats(x) -> dict:
    x = np.asarray(x, float)
    return {"median": float(np.median(x)), "p10": float(np.percentile(x, 10)),
            "p90": float(np.percentile(x, 90)), "p99": float(np.percentile(x, 99)),
            "max": float(x.max()), "n": int(x.size)}


def controller_sim(ticks: int, cfg=None, overshoot: float = 0.0, package: str = "icub_teleop"):
    """The DifferentialIkController of `package` (icub_teleop, or a copy of
    another revision of it in either layout, see revision.py) with config
    `cfg` (default: its controller.yaml) in a Simulator, its q_desired from
    UpperBodyReference and its plant_state fixed at the start posture.
    (simulator, controller, reference, config, plant, icub), initialised."""
    plant, icub = symbol(package, "MakeKinematicPlant")()
    cfg = cfg or symbol(package, "load_controller_config")()
    builder = DiagramBuilder()
    ctrl = builder.AddSystem(symbol(package, "DifferentialIkController")(plant, icub, cfg))
    names = symbol(package, "joint_groups")()
    idx = np.array([icub.joint_names.index(n) for g in UPPER_GROUPS for n in names[g]])
    q0 = plant.GetPositions(plant.CreateDefaultContext())
    amp = np.array([np.radians(4.0) if "wrist" in icub.joint_names[j] else np.radians(15.0)
                    for j in idx])
    ref = builder.AddSystem(UpperBodyReference(
        q0[icub.q_index], idx, icub.q_lower, icub.q_upper, amp, overshoot=overshoot,
        period_s=cfg.period_s, duration_s=(ticks + 2) * cfg.period_s))
    builder.Connect(ref.GetOutputPort("q_desired"), ctrl.GetInputPort("q_desired"))
    builder.Connect(ref.GetOutputPort("q_desired_rate"), ctrl.GetInputPort("q_desired_rate"))
    builder.ExportInput(ctrl.GetInputPort("plant_state"), "plant_state")
    diagram = builder.Build()
    sim = Simulator(diagram)
    ctx = sim.get_mutable_context()
    diagram.get_input_port(0).FixValue(ctx, np.concatenate([q0, np.zeros(plant.num_velocities())]))
    sim.Initialize()
    return sim, ctrl, ref, cfg, plant, icub


def run_alternating(variants: dict, ticks: int, chunk: int = 10, overshoot: float = 0.0) -> dict:
    """In-process A/B: one controller_sim per variant (label -> dict of
    controller_sim keyword arguments: cfg, package), advanced in turns of
    `chunk` ticks (the order reversed every turn), so that each sees the
    same machine. Per label: the LeafSystem tick's stats [ms], and the
    largest difference of its commands from the first variant's at the ends
    of the turns (0 when the variants compute the same)."""
    sims = {k: controller_sim(ticks, overshoot=overshoot, **kw) for k, kw in variants.items()}
    labels = list(sims)
    tick = {k: [] for k in labels}
    cmds = {k: [] for k in labels}
    for turn, k0 in enumerate(range(2, ticks, chunk)):
        for k in (labels if turn % 2 == 0 else labels[::-1]):
            sim, ctrl, _, cfg, _, _ = sims[k]
            cctx = ctrl.GetMyContextFromRoot(sim.get_context())
            i_tick = 2 * ctrl.num_levels
            for kk in range(k0, min(k0 + chunk, ticks)):
                sim.AdvanceTo(kk * cfg.period_s)
                tick[k].append(ctrl.GetOutputPort("status").Eval(cctx)[i_tick])
            cmds[k].append(ctrl.GetOutputPort("desired_state").Eval(cctx).copy())
    first = np.array(cmds[labels[0]])
    return {k: {"tick_ms": stats(tick[k]),
                "max_command_difference": float(np.abs(np.array(cmds[k]) - first).max())}
            for k in labels}


def run_ours(solver: str, ticks: int, overshoot: float = 0.0,
             stack: Optional[str] = None) -> dict:
    """The LeafSystem ticking in a Simulator; its status' tick_ms; then the
    stages of the same cascade re-solved outside the system on the logged
    configurations (same tasks, same references). solver: the config's
    (controller.CONTROLLER_SOLVERS); stack: a stack expression over
    controller.yaml's tasks (default: its own)."""
    cfg = replace(load_controller_config(), solver=solver)
    if stack is not None:
        cfg = replace(cfg, stack=stack)
    sim, ctrl, ref, cfg, plant, icub = controller_sim(ticks, cfg, overshoot)
    names = joint_groups()
    idx = np.array([icub.joint_names.index(n) for g in UPPER_GROUPS for n in names[g]])
    cctx = ctrl.GetMyContextFromRoot(sim.get_mutable_context())
    L = ctrl.num_levels
    tick_ms, configs, wall, viol = [], [], [], []
    for k in range(ticks):
        configs.append(ctrl.GetOutputPort("configuration").Eval(cctx).copy())
        t0 = time.perf_counter()
        sim.AdvanceTo(k * cfg.period_s)
        wall.append((time.perf_counter() - t0) * 1e3)
        st = ctrl.GetOutputPort("status").Eval(cctx)
        tick_ms.append(st[2 * L])
        cmd = ctrl.GetOutputPort("desired_state").Eval(cctx)
        viol.append(_limit_violation(cmd[:32], cmd[32:], icub))
    status = ctrl.GetOutputPort("status").Eval(cctx)
    q_cmd = ctrl.GetOutputPort("desired_state").Eval(cctx)[:32]
    q_ref = ref.at(sim.get_context().get_time())[0]
    # stages, on the same configurations and references
    hqp, kin = ctrl.hqp, ctrl.kin  # the (double-support) cascade the ticks ran
    jac, lev, total = [], [[] for _ in range(hqp.num_levels)], []
    for k in range(1, len(configs)):
        q, t = configs[k], k * cfg.period_s
        qr, qdr = ref.at(t)
        for name in ("head", "torso", "lArm", "rArm"):
            ctrl.tasks[name].set_reference(qr, qdr)
        t0 = time.perf_counter()
        kin.set_positions(q)
        lo, hi = ctrl.limits.velocity_bounds(kin.joint_positions(), cfg.period_s)
        res = hqp.solve(kin, lo, hi)
        total.append((time.perf_counter() - t0) * 1e3)
        jac.append(res.jacobian_ms)
        for i in range(hqp.num_levels):
            lev[i].append(res.level_ms[i])
    return {
        "solver": solver,
        "stack": cfg.stack,
        "tick_ms": stats(tick_ms[2:]),  # the first two: initialization and warm-up
        "sim_step_ms": stats(wall[2:]),
        "hqp_ms": stats(total[1:]),
        "jacobians_ms": stats(jac[1:]),
        "levels_ms": [stats(x[1:]) for x in lev],
        "fallbacks": float(status[2 * L + 1]),
        "solver_fallbacks": float(status[2 * L + 2]),
        "max_limit_violation": np.max(viol, axis=0).tolist(),  # [rad, rad/s]
        "upper_body_err_deg": float(np.degrees(np.abs(q_cmd[idx] - q_ref[idx]).max())),
    }


class PinkIk:
    """pink on the same URDF, tasks, gains, limits and reference motion (see
    the module docstring), one tick at a time: `tick(k)` -> (tick, target +
    forward kinematics + Jacobians, solve_ik) [ms]."""

    def __init__(self, backend: str, overshoot: float = 0.0) -> None:
        import pink
        import pinocchio as pin
        from pink.tasks import ComTask, FrameTask, PostureTask

        from icub_teleop.robot.mesh_cache import prepared_urdf

        self.pin, self.pink, self.backend = pin, pink, backend
        plant, icub = MakeKinematicPlant()
        self.icub = icub
        cfg = load_controller_config()
        dt = self.dt = cfg.period_s
        self.damping = cfg.damping
        prep = prepared_urdf(icub.config.robot)
        self.model = model = pin.buildModelFromUrdf(str(prep.urdf), pin.JointModelFreeFlyer())
        data = model.createData()
        # the same commanded ranges and speed limits
        self.jq = jq = np.array([model.joints[model.getJointId(n)].idx_q for n in icub.joint_names])
        self.jv = jv = np.array([model.joints[model.getJointId(n)].idx_v for n in icub.joint_names])
        model.lowerPositionLimit[jq] = icub.q_lower
        model.upperPositionLimit[jq] = icub.q_upper
        model.velocityLimit[jv] = icub.v_limit
        # start posture: Drake q = [qw qx qy qz x y z | joints], pinocchio [x y z qx qy qz qw | joints]
        qd = plant.GetPositions(plant.CreateDefaultContext())
        q = pin.neutral(model)
        q[:3] = qd[4:7]
        q[3:7] = [qd[1], qd[2], qd[3], qd[0]]
        q[jq] = qd[icub.q_index]
        self.q = q
        self.conf = conf = pink.Configuration(model, data, q)
        t_cfg = cfg.tasks
        W1 = 1000.0  # level-1 tasks dominate the single weighted QP
        feet = [FrameTask(t_cfg[n].frame, position_cost=np.sqrt(W1 * t_cfg[n].weight),
                          orientation_cost=np.sqrt(W1 * t_cfg[n].weight), gain=t_cfg[n].gain * dt)
                for n in ("lFoot", "rFoot")]
        for task in feet:
            task.set_target_from_configuration(conf)
        com = ComTask(cost=np.sqrt(t_cfg["com"].weight) * np.array([1.0, 1.0, 0.0]),
                      gain=t_cfg["com"].gain * dt)
        com.set_target(pin.centerOfMass(model, data, q))
        base = FrameTask("root_link",
                         position_cost=np.sqrt(t_cfg["base"].weight) * np.array([0, 0, 1.0]),
                         orientation_cost=np.sqrt(t_cfg["base"].weight),
                         gain=t_cfg["base"].gain * dt)
        base.set_target_from_configuration(conf)
        names = joint_groups()
        self.idx = idx = np.array([icub.joint_names.index(n) for g in UPPER_GROUPS
                                   for n in names[g]])
        head = set(icub.group_indices("head").tolist())
        cost = np.zeros(model.nv - 6)
        cost[jv[idx] - 6] = [np.sqrt((W1 if j in head else 1.0) * t_cfg["torso"].weight)
                             for j in idx]
        self.posture = posture = PostureTask(cost=cost, gain=t_cfg["torso"].gain * dt)
        amp = np.array([np.radians(4.0) if "wrist" in icub.joint_names[j] else np.radians(15.0)
                        for j in idx])
        self.ref = UpperBodyReference(qd[icub.q_index], idx, icub.q_lower, icub.q_upper, amp,
                                      overshoot=overshoot, period_s=dt, duration_s=0.0)
        self.tasks = [*feet, com, base, posture]
        self.viol: list = []
        self.qr = qd[icub.q_index]

    def tick(self, k: int) -> tuple[float, float, float]:
        pin, conf = self.pin, self.conf
        self.qr, _ = self.ref.at(k * self.dt)
        t0 = time.perf_counter()  # from the new reference, as our tick starts from its inputs
        target = conf.q.copy()
        target[self.jq] = self.qr
        self.posture.set_target(target)
        conf.update(self.q)
        t1 = time.perf_counter()
        v = self.pink.solve_ik(conf, self.tasks, self.dt, solver=self.backend,
                               damping=self.damping, safety_break=False)
        t2 = time.perf_counter()
        self.q = pin.integrate(self.model, conf.q, v * self.dt)
        t3 = time.perf_counter()
        self.viol.append(_limit_violation(self.q[self.jq], v[self.jv], self.icub))
        return (t3 - t0) * 1e3, (t1 - t0) * 1e3, (t2 - t1) * 1e3


def run_pink(ticks: int, backend: str, overshoot: float = 0.0) -> dict:
    p = PinkIk(backend, overshoot)
    tick, fk, solve = (list(x) for x in zip(*[p.tick(k) for k in range(ticks)]))
    return {"backend": backend, "tick_ms": stats(tick[2:]), "fk_jacobians_ms": stats(fk[2:]),
            "solve_ik_ms": stats(solve[2:]),
            "max_limit_violation": np.max(p.viol, axis=0).tolist(),
            "upper_body_err_deg": float(np.degrees(np.abs(p.q[p.jq][p.idx]
                                                          - p.qr[p.idx]).max()))}


def ours_vs_pink(ticks: int, backends: Sequence[str], stack: Optional[str] = None,
                 chunk: int = 10) -> dict:
    """Our LeafSystem tick and pink's, in alternating turns of `chunk` ticks
    in the same process (the order reversed every turn), on the same
    reference motion: {"ours": stats, "pink": {backend: stats}} [ms]."""
    cfg = load_controller_config()
    if stack is not None:
        cfg = replace(cfg, stack=stack)
    sim, ctrl, _, cfg, _, _ = controller_sim(ticks, cfg)
    cctx = ctrl.GetMyContextFromRoot(sim.get_mutable_context())
    i_tick = 2 * ctrl.num_levels
    pinks = {b: PinkIk(b) for b in backends}
    ours: list = []
    theirs: dict = {b: [] for b in backends}

    def run_ours_turn(k0, k1):
        for k in range(k0, k1):
            sim.AdvanceTo(k * cfg.period_s)
            ours.append(ctrl.GetOutputPort("status").Eval(cctx)[i_tick])

    turns = [("ours", None)] + [("pink", b) for b in backends]
    for turn, k0 in enumerate(range(2, ticks, chunk)):
        k1 = min(k0 + chunk, ticks)
        for who, b in (turns if turn % 2 == 0 else turns[::-1]):
            if who == "ours":
                run_ours_turn(k0, k1)
            else:
                theirs[b].extend(pinks[b].tick(k)[0] for k in range(k0, k1))
    return {"ours": stats(ours), "pink": {b: stats(v) for b, v in theirs.items()}}


def _limit_violation(q: np.ndarray, v: np.ndarray, icub) -> tuple[float, float]:
    """How far joint angles [rad] leave the commanded range and speeds [rad/s]
    exceed the limits (0 when inside)."""
    dq = max(float(np.max(icub.q_lower - q)), float(np.max(q - icub.q_upper)), 0.0)
    dv = max(float(np.max(np.abs(v) - icub.v_limit)), 0.0)
    return dq, dv


def _row(name: str, s: dict) -> str:
    return f"  {name:<38} {s['median']:8.3f} {s['p10']:8.3f} {s['p90']:8.3f} {s['p99']:8.3f}"


def main(argv=None) -> int:
    # pink logs a warning on every tick its OSQP leaves q a hair outside a limit
    logging.getLogger().setLevel(logging.ERROR)
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--ticks", type=int, default=2000)
    ap.add_argument("--json", default=None, help="write the results here")
    ap.add_argument("--motions", nargs="*", default=list(MOTIONS))
    args = ap.parse_args(argv)
    out: dict = {"ticks": args.ticks, "motions": {}}
    header = f"  {'[ms]':<38} {'median':>8} {'p10':>8} {'p90':>8} {'p99':>8}"
    try:
        import pink  # noqa: F401
        import qpsolvers
        backends = [b for b in ("osqp", "daqp", "quadprog", "proxqp", "clarabel")
                    if b in qpsolvers.available_solvers]
    except ImportError:
        backends = []
        print("pink not installed (pip install -e '.[bench]'): no baseline")
    solver = load_controller_config().solver
    for motion in args.motions:
        overshoot = MOTIONS[motion]
        res: dict = {"ours": [], "pink": []}
        out["motions"][motion] = res
        print(f"== motion {motion}: {args.ticks} ticks of 4 ms, 20 upper-body joints moving")
        r = run_ours(solver, args.ticks, overshoot)
        res["ours"].append(r)
        print(f"ours, solver={solver}  (held ticks {r['fallbacks']:.0f}, levels handed "
              f"to a fallback solver {r['solver_fallbacks']:.0f}, "
              f"final max |q_cmd - q_ref| {r['upper_body_err_deg']:.3f} deg, limits exceeded "
              f"by at most {r['max_limit_violation'][0]:.1e} rad, "
              f"{r['max_limit_violation'][1]:.1e} rad/s)")
        print(header)
        print(_row("controller tick (LeafSystem update)", r["tick_ms"]))
        L = len(r["levels_ms"])
        print(_row(f"HQP: Jacobians + {L} levels", r["hqp_ms"]))
        print(_row("  task Jacobians and errors", r["jacobians_ms"]))
        # one DAQP call for every level: its time is level 1's
        print(_row(f"  all {L} levels, one DAQP call", r["levels_ms"][0]))
        for b in backends:
            r = run_pink(args.ticks, b, overshoot)
            res["pink"].append(r)
            print(f"pink, one weighted QP, backend={b}  "
                  f"(final max |q - q_ref| {r['upper_body_err_deg']:.3f} deg, limits exceeded "
                  f"by at most {r['max_limit_violation'][0]:.1e} rad, "
                  f"{r['max_limit_violation'][1]:.1e} rad/s)")
            print(header)
            print(_row("tick (target+update+solve_ik+integrate)", r["tick_ms"]))
            print(_row("  target, forward kinematics, Jacobians", r["fk_jacobians_ms"]))
            print(_row("  solve_ik", r["solve_ik_ms"]))
        if res["ours"] and res["pink"]:
            res["ratio"] = {}
            print("ratio ours/pink, median tick (ours: the whole LeafSystem tick, shipped stack):")
            for o in res["ours"]:
                for pk in res["pink"]:
                    ratio = o["tick_ms"]["median"] / pk["tick_ms"]["median"]
                    res["ratio"][f"{o['solver']}/{pk['backend']}"] = ratio
                    print(f"  {o['solver']:>10} / pink[{pk['backend']}]: {ratio:.2f}")
        print()
    if args.json:
        with open(args.json, "w") as f:
            json.dump(out, f, indent=2)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
