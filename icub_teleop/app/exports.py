"""A run's robot motion for learners: resampled trajectories and the two
file layouts motion-imitation code loads.

From a replay's run folder (signals.npz, scenario.yaml, summary.json:
app/run.py) `export_run` writes:

  trajectory.npz  the whole run (lead-in included) on a uniform time base
                  at `rate_hz` (default the controller's: 1 / its period_s):
                  t_s (N,) [s]; joint_names (32,); q_joints_rad (N, 32);
                  p_WB_m (N, 3) and quat_WB_wxyz (N, 4) the floating base
                  (`root_link`, iCub's pelvis) in world; p_WCoM_m (N, 3)
                  the whole-body CoM in world (BalanceMonitor's); contact_mode
                  (N,) the operator's support as retargeted (0 double, 1 left,
                  2 right: contact_mode_names); motion_start_s, motion_end_s
                  [s] the span the recording plays in; units (K, 2) each
                  array's unit.
  motion.npz      the recording's span only, in the layout of whole-body
                  tracking code (BeyondMimic/mjlab motion files): fps;
                  joint_names (J,), joint_pos (T, J) [rad], joint_vel (T, J)
                  [rad/s]; body_names (B,), root_link first; body_pos_w
                  (T, B, 3) [m], body_quat_w (T, B, 4) (w, x, y, z),
                  body_lin_vel_w (T, B, 3) [m/s] of each body's origin,
                  body_ang_vel_w (T, B, 3) [rad/s], all in world.
  gmr.pkl         the same span in GMR's (general motion retargeting)
                  pickle layout: a dict with fps, root_pos (T, 3) [m],
                  root_rot (T, 4) in (x, y, z, w) order, dof_pos (T, J)
                  [rad], local_body_pos (T, B, 3) [m] each body's origin in
                  the root frame, link_body_list (B,) names; plus dof_names
                  (J,), the joint order, which GMR's readers ignore.

Resampling (to the time base k / rate_hz, k = 0, 1, ..., up to the run's
last logged sample): linear interpolation of joint positions, base position
and CoM, spherical interpolation of the base quaternion, zero-order hold of
the contact mode; a time within 1e-9 s of a logged sample takes that sample
as it is. Velocities are the time derivatives of the exported frames
(second-order central differences, one-sided at the ends, np.gradient);
the angular velocity from the quaternion's: w_W = 2 q' q* (vector part).
Body poses are the forward kinematics of the iCub model the run used.
"""

import functools
import io
import json
import pickle
from dataclasses import dataclass
from pathlib import Path
from typing import Optional

import numpy as np
from pydrake.common.yaml import yaml_load_typed

from ..balance.monitor import SLICES as BAL
from ..geometry.rotations import matrix_to_quat, quat_multiply, quat_to_matrix, slerp
from ..retargeting.contact import CONTACT_MODE_NAMES
from ..robot.icub import JOINT_NAMES, load_robot_config
from ..robot.station import MakeKinematicPlant
from .run_folder import atomic_write_bytes
from .scenario import Scenario, load_scenario_motion

__all__ = ["GMR_FILE", "MOTION_FILE", "TRAJECTORY_FILE", "ExportModel", "Trajectory",
           "body_motion", "controller_period_s", "export_run", "learner_exports",
           "resample_run", "trajectory_arrays"]

TRAJECTORY_FILE = "trajectory.npz"
MOTION_FILE = "motion.npz"
GMR_FILE = "gmr.pkl"
ROOT_BODY = "root_link"
_SNAP_S = 1e-9  # a grid time this close to a logged sample takes the sample


@dataclass
class Trajectory:
    """The robot's motion on a uniform time base (see the module docstring)."""

    t_s: np.ndarray  # (N,) [s]
    q_joints_rad: np.ndarray  # (N, 32), JOINT_NAMES order
    p_WB_m: np.ndarray  # (N, 3) root_link origin in world
    quat_WB_wxyz: np.ndarray  # (N, 4) root_link orientation in world
    p_WCoM_m: np.ndarray  # (N, 3)
    contact_mode: np.ndarray  # (N,) int
    rate_hz: float
    motion_start_s: float
    motion_end_s: float

    def window(self) -> np.ndarray:
        """Indices of the rows in [motion_start_s, motion_end_s]."""
        t = self.t_s
        return np.nonzero((t >= self.motion_start_s - _SNAP_S)
                          & (t <= self.motion_end_s + _SNAP_S))[0]


def _matrix(X) -> np.ndarray:
    return np.asarray(X.GetAsMatrix4(), dtype=float)


def _axis_rotations(axis: np.ndarray, angle: np.ndarray) -> np.ndarray:
    """(T, 3, 3) rotations by angle (T,) [rad] about the unit axis (3,)
    (Rodrigues: I + sin(a) K + (1 - cos(a)) K^2)."""
    x, y, z = axis
    K = np.array([[0.0, -z, y], [z, 0.0, -x], [-y, x, 0.0]])
    s, c = np.sin(angle)[:, None, None], np.cos(angle)[:, None, None]
    return np.eye(3) + s * K + (1.0 - c) * (K @ K)


class ExportModel:
    """iCub's kinematic plant for the exports' forward kinematics: the body
    order (root_link first, then the plant's), the floating base's slots in
    q, and each body's inboard joint. One per robot name
    (`ExportModel.for_robot`, cached).

    `body_poses` is Drake's forward kinematics written out over many
    configurations at once: X_WC = X_WP X_PF X_FM(q) X_MC for each joint
    from parent body P to child body C (F, M its frames on P and C; X_FM
    a rotation by q about the axis of a revolute joint, fixed for a weld, the
    pose (quaternion, position) of the floating base)."""

    def __init__(self, robot: str) -> None:
        self.plant, self.icub = MakeKinematicPlant(load_robot_config(robot=robot))
        plant = self.plant
        self.context = plant.CreateDefaultContext()
        root = plant.GetBodyByName(ROOT_BODY, self.icub.model_instance)
        if not root.has_quaternion_dofs():
            raise ValueError(f"{ROOT_BODY} is not a quaternion floating base")
        s = root.floating_positions_start()
        self.quat_slice = slice(s, s + 4)  # (w, x, y, z)
        self.pos_slice = slice(s + 4, s + 7)
        others = [plant.get_body(b) for b in plant.GetBodyIndices(self.icub.model_instance)
                  if plant.get_body(b).name() != ROOT_BODY]
        self.bodies = [root] + others
        self.body_names = [b.name() for b in self.bodies]
        self.q_index = np.asarray(self.icub.q_index)
        self.nq = plant.num_positions()
        # the joints in an order where every parent body comes before its child
        column = {int(b.index()): k for k, b in enumerate(self.bodies)}
        joints = {int(plant.get_joint(j).child_body().index()): plant.get_joint(j)
                  for j in plant.GetJointIndices(self.icub.model_instance)}
        self._chain = []  # (child column, parent column or -1 (world), kind, A, B, data)
        done = {int(plant.world_body().index())}
        while len(done) < len(column) + 1:
            progressed = False
            for child, joint in joints.items():
                parent = int(joint.parent_body().index())
                if child in done or parent not in done:
                    continue
                A = _matrix(joint.frame_on_parent().GetFixedPoseInBodyFrame())  # X_PF
                B = np.linalg.inv(_matrix(joint.frame_on_child().GetFixedPoseInBodyFrame()))
                kind = joint.type_name()
                if kind == "revolute":
                    data = (joint.position_start(), np.asarray(joint.revolute_axis(), float))
                elif kind == "weld":
                    data = _matrix(joint.X_FM())
                elif kind == "quaternion_floating":
                    data = None
                else:
                    raise ValueError(f"joint {joint.name()}: {kind} joints are not exported")
                self._chain.append((column[child], column.get(parent, -1), kind, A, B, data))
                done.add(child)
                progressed = True
            if not progressed:
                raise ValueError("bodies not connected to the world")

    @staticmethod
    @functools.lru_cache(maxsize=4)
    def for_robot(robot: str) -> "ExportModel":
        return ExportModel(robot)

    def configurations(self, traj: "Trajectory", rows: np.ndarray) -> np.ndarray:
        """(len(rows), nq) the plant's q of the trajectory's rows."""
        q = np.zeros((len(rows), self.nq))
        q[:, self.quat_slice] = traj.quat_WB_wxyz[rows]
        q[:, self.pos_slice] = traj.p_WB_m[rows]
        q[:, self.q_index] = traj.q_joints_rad[rows]
        return q

    def body_poses(self, q: np.ndarray) -> np.ndarray:
        """(T, B, 4, 4) X_W<body> of the (T, nq) configurations, bodies in
        `body_names` order (the base quaternion normalised, as Drake does)."""
        T = len(q)
        X = np.empty((T, len(self.bodies), 4, 4))
        for child, parent, kind, A, B, data in self._chain:
            M = np.zeros((T, 4, 4))
            M[:, 3, 3] = 1.0
            if kind == "revolute":
                start, axis = data
                M[:, :3, :3] = _axis_rotations(axis, q[:, start])
            elif kind == "weld":
                M[:] = data
            else:
                M[:, :3, :3] = quat_to_matrix(q[:, self.quat_slice], normalize=True)
                M[:, :3, 3] = q[:, self.pos_slice]
            # the fixed factors as one (4 T, 4) x (4, 4) product each
            X_WF = (np.broadcast_to(A, (T, 4, 4)) if parent < 0
                    else (X[:, parent].reshape(-1, 4) @ A).reshape(T, 4, 4))
            X[:, child] = ((X_WF @ M).reshape(-1, 4) @ B).reshape(T, 4, 4)
        return X


def _interp_rows(t_log: np.ndarray, t: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """For each time t: the logged row i and the fraction f in [0, 1] of the
    way to row i + 1 (f = 0 exactly within _SNAP_S of a sample)."""
    n = len(t_log)
    if n == 1:
        return np.zeros(len(t), int), np.zeros(len(t))
    i = np.clip(np.searchsorted(t_log, t, side="right") - 1, 0, n - 2)
    f = (t - t_log[i]) / (t_log[i + 1] - t_log[i])
    f = np.clip(f, 0.0, 1.0)
    near_next = np.abs(t - t_log[i + 1]) <= _SNAP_S
    i = np.where(near_next, i + 1, i)
    f = np.where(near_next | (np.abs(t - t_log[i]) <= _SNAP_S), 0.0, f)
    return i, f


def _lerp(x: np.ndarray, i: np.ndarray, f: np.ndarray) -> np.ndarray:
    """(len(i), d) x[i] + f (x[i + 1] - x[i]); the row itself where f = 0."""
    out = x[i].copy()
    m = f > 0
    if m.any():
        a, b = x[i[m]], x[i[m] + 1]
        out[m] = a + f[m, None] * (b - a)
    return out


def _slerp_rows(q: np.ndarray, i: np.ndarray, f: np.ndarray) -> np.ndarray:
    out = q[i].copy()
    m = f > 0
    if m.any():
        out[m] = slerp(q[i[m]], q[i[m] + 1], f[m, None])
    return out


def controller_period_s(summary: dict, scenario: Scenario) -> float:
    """The period [s] the run's controller ticked at: the kinematic fast
    path's tick (summary tick_s: one per recording frame), else the
    scenario's controller.period_s."""
    return float(summary.get("tick_s") or scenario.controller.period_s)


def resample_run(signals: dict, summary: dict, scenario: Scenario, model: ExportModel,
                 motion_duration_s: float, rate_hz: Optional[float] = None) -> Trajectory:
    """The run's trajectory at rate_hz [Hz] (default the controller's,
    controller_period_s) from its signals (signals.npz), summary and
    scenario; the recording plays from motion.hold_start_s (the lead-in) for
    motion_duration_s [s] (its first to last sample)."""
    period = 1.0 / float(rate_hz) if rate_hz else controller_period_s(summary, scenario)
    if not (np.isfinite(period) and period > 0):
        raise ValueError(f"export rate must be > 0 Hz, got {rate_hz}")
    if list(summary.get("q_index", model.q_index)) != [int(i) for i in model.q_index]:
        raise ValueError("the run's joint layout (summary q_index) is not the export model's")
    x = np.asarray(signals["plant_state"], dtype=float).T  # (N, nq + nv)
    t_x = np.asarray(signals["plant_state.t"], dtype=float)
    n = int(np.floor(t_x[-1] / period + _SNAP_S / period)) + 1
    t = np.arange(n) * period
    i, f = _interp_rows(t_x, t)
    q = x[:, :model.nq]
    quat = q[:, model.quat_slice]
    balance = np.asarray(signals["balance"], dtype=float).T
    from_ = _interp_rows(np.asarray(signals["balance.t"], dtype=float), t)
    com = _lerp(balance[:, BAL["p_WCoM"]], *from_)
    t_mode = np.asarray(signals["contact_mode.t"], dtype=float)
    mode_rows = np.clip(np.searchsorted(t_mode, t + _SNAP_S, side="right") - 1, 0, len(t_mode) - 1)
    mode = np.asarray(signals["contact_mode"], dtype=float)[0, mode_rows].astype(int)
    start = max(float(scenario.motion.hold_start_s), 0.0)
    end = start + float(motion_duration_s)
    return Trajectory(
        t_s=t, q_joints_rad=_lerp(q[:, model.q_index], i, f),
        p_WB_m=_lerp(q[:, model.pos_slice], i, f), quat_WB_wxyz=_slerp_rows(quat, i, f),
        p_WCoM_m=com, contact_mode=mode, rate_hz=1.0 / period,
        motion_start_s=start, motion_end_s=min(end, float(t[-1])))


def _continuous(quat: np.ndarray) -> np.ndarray:
    """(T, ..., 4) quaternions with each one's sign chosen nearest the
    previous frame's (q and -q are one rotation), so that they can be
    differentiated."""
    if len(quat) < 2:
        return quat.copy()
    turn = np.sum(quat[1:] * quat[:-1], axis=-1) < 0  # this frame flips w.r.t. the last
    sign = np.cumprod(np.where(turn, -1.0, 1.0), axis=0)
    return np.concatenate([quat[:1], quat[1:] * sign[..., None]])


def _angular_velocity_W(quat: np.ndarray, dt: float) -> np.ndarray:
    """(T, ..., 3) w_W [rad/s] of continuous (T, ..., 4) quaternions (w, x,
    y, z), R_WB(q): w_W = 2 q' q*."""
    if len(quat) < 2:
        return np.zeros(quat.shape[:-1] + (3,))
    dq = np.gradient(quat, dt, axis=0)
    conj = quat * np.array([1.0, -1.0, -1.0, -1.0])
    return 2.0 * quat_multiply(dq, conj)[..., 1:]


def body_motion(model: ExportModel, traj: Trajectory, rows: np.ndarray) -> dict:
    """Forward kinematics of the rows: body_pos_w (T, B, 3), body_quat_w
    (T, B, 4) (w, x, y, z, continuous in sign), body_lin_vel_w, body_ang_vel_w
    (T, B, 3) by differentiation at the trajectory's rate."""
    X = model.body_poses(model.configurations(traj, rows))
    pos = X[:, :, :3, 3].copy()
    quat = _continuous(matrix_to_quat(X[:, :, :3, :3]))
    dt = 1.0 / traj.rate_hz
    lin = np.gradient(pos, dt, axis=0) if len(rows) > 1 else np.zeros_like(pos)
    return {"body_pos_w": pos, "body_quat_w": quat, "body_lin_vel_w": lin,
            "body_ang_vel_w": _angular_velocity_W(quat, dt)}


def _npz_bytes(arrays: dict) -> bytes:
    """An uncompressed .npz: the low bits of float trajectories barely
    compress, and zlib would cost more time than the exports themselves."""
    buf = io.BytesIO()
    np.savez(buf, **arrays)
    return buf.getvalue()


_UNITS = (("t_s", "s"), ("q_joints_rad", "rad"), ("p_WB_m", "m"), ("quat_WB_wxyz", "1"),
          ("p_WCoM_m", "m"), ("contact_mode", "enum (contact_mode_names)"),
          ("rate_hz", "Hz"), ("motion_start_s", "s"), ("motion_end_s", "s"))


def trajectory_arrays(traj: Trajectory) -> dict[str, np.ndarray]:
    """trajectory.npz's arrays (names, units and order explicit)."""
    return {
        "t_s": traj.t_s, "joint_names": np.array(JOINT_NAMES), "q_joints_rad": traj.q_joints_rad,
        "base_body": np.array(ROOT_BODY), "p_WB_m": traj.p_WB_m,
        "quat_WB_wxyz": traj.quat_WB_wxyz, "p_WCoM_m": traj.p_WCoM_m,
        "contact_mode": traj.contact_mode, "contact_mode_names": np.array(CONTACT_MODE_NAMES),
        "rate_hz": np.array(traj.rate_hz), "motion_start_s": np.array(traj.motion_start_s),
        "motion_end_s": np.array(traj.motion_end_s), "units": np.array(_UNITS),
    }


def learner_exports(model: ExportModel, traj: Trajectory) -> tuple[dict, dict]:
    """(motion.npz's arrays, gmr.pkl's dict) over the recording's span."""
    rows = traj.window()
    dt = 1.0 / traj.rate_hz
    joint_pos = traj.q_joints_rad[rows]
    joint_vel = np.gradient(joint_pos, dt, axis=0) if len(rows) > 1 else np.zeros_like(joint_pos)
    bodies = body_motion(model, traj, rows)
    motion = {"fps": np.array([traj.rate_hz]), "joint_names": np.array(JOINT_NAMES),
              "joint_pos": joint_pos, "joint_vel": joint_vel,
              "body_names": np.array(model.body_names), **bodies}
    root_pos = bodies["body_pos_w"][:, 0]
    root_quat = bodies["body_quat_w"][:, 0]
    R_WB = quat_to_matrix(root_quat)  # (T, 3, 3)
    local = np.einsum("tji,tbj->tbi", R_WB, bodies["body_pos_w"] - root_pos[:, None, :])
    gmr = {"fps": float(traj.rate_hz), "root_pos": root_pos.copy(),
           "root_rot": root_quat[:, [1, 2, 3, 0]].copy(), "dof_pos": joint_pos.copy(),
           "local_body_pos": local, "link_body_list": list(model.body_names),
           "dof_names": list(JOINT_NAMES)}
    return motion, gmr


def export_run(run_dir: Path, scenario: Optional[Scenario] = None,
               summary: Optional[dict] = None, rate_hz: Optional[float] = None, *,
               motion_duration_s: Optional[float] = None) -> dict[str, str]:
    """Write trajectory.npz, motion.npz and gmr.pkl into a completed
    replay's run folder; returns {"trajectory" | "motion" | "gmr": path}.
    scenario, summary: the run's (default: its scenario.yaml, summary.json);
    motion_duration_s: the replayed recording's first to last sample [s]
    (default: the scenario's recording, loaded)."""
    run_dir = Path(run_dir)
    if summary is None:
        summary = json.loads((run_dir / "summary.json").read_text())
    if scenario is None:
        scenario = yaml_load_typed(schema=Scenario, filename=str(run_dir / "scenario.yaml"))
    if motion_duration_s is None:
        motion = load_scenario_motion(scenario)
        if motion is None:
            raise ValueError(f"{run_dir}: a live run has no recording to export")
        motion_duration_s = float(motion.t[-1] - motion.t[0])
    with np.load(run_dir / "signals.npz") as z:
        signals = {k: z[k] for k in ("plant_state", "plant_state.t", "balance", "balance.t",
                                     "contact_mode", "contact_mode.t")}
    model = ExportModel.for_robot(scenario.robot)
    traj = resample_run(signals, summary, scenario, model, motion_duration_s, rate_hz)
    motion, gmr = learner_exports(model, traj)
    out = {"trajectory": run_dir / TRAJECTORY_FILE, "motion": run_dir / MOTION_FILE,
           "gmr": run_dir / GMR_FILE}
    atomic_write_bytes(out["trajectory"], _npz_bytes(trajectory_arrays(traj)))
    atomic_write_bytes(out["motion"], _npz_bytes(motion))
    atomic_write_bytes(out["gmr"], pickle.dumps(gmr, protocol=4))
    return {k: str(v) for k, v in out.items()}
