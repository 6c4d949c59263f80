"""The robot's start posture, computed with Drake's InverseKinematics.

Requirements: both soles flat on the ground, feet parallel at the
robot's natural width (hip width: the soles straight under the hips), knees
slightly bent, the CoM over the middle of the support polygon, arms in an
N-pose like a human's (down by the sides), facing world +x.

`compute_start_posture()` solves it; `python -m icub_teleop.robot.start_posture`
writes the result to models/start_posture_<robot>.yaml, which
`load_start_posture()` reads (tests check the stored posture still satisfies
the requirements on today's model).
"""


import argparse
from dataclasses import dataclass, field
from pathlib import Path
from typing import Optional

import numpy as np
from pydrake.common.yaml import yaml_dump_typed, yaml_load_typed
from pydrake.math import RigidTransform, RollPitchYaw, RotationMatrix
from pydrake.multibody.inverse_kinematics import (
    ComPositionConstraint,
    InverseKinematics,
)
from pydrake.multibody.plant import MultibodyPlant
from pydrake.solvers import Solve

from ..errors import RobotConfigError
from ..paths import models_dir
from .icub import (
    JOINT_NAMES,
    AddIcub,
    IcubModel,
    RobotConfig,
    load_robot_config,
)

# Joints held at fixed values in the start posture [deg]: an N-pose.
N_POSE_DEG = {
    "torso_pitch": 0.0, "torso_roll": 0.0, "torso_yaw": 0.0,
    "neck_pitch": 0.0, "neck_roll": 0.0, "neck_yaw": 0.0,
    "shoulder_pitch": 0.0, "shoulder_roll": 12.0, "shoulder_yaw": 0.0,
    "elbow": 15.0, "wrist_prosup": 0.0, "wrist_pitch": 0.0, "wrist_yaw": 0.0,
    "hip_yaw": 0.0,
}
KNEE_DEG = -20.0  # "slightly bent"


@dataclass
class StartPosture:
    """models/start_posture_<robot>.yaml: base pose and joint angles."""

    robot: str = "iCubNancy01"
    p_WB: list[float] = field(default_factory=lambda: [0.0, 0.0, 0.6])  # root_link [m]
    rpy_WB_deg: list[float] = field(default_factory=lambda: [0.0, 0.0, 180.0])
    joints_deg: dict[str, float] = field(default_factory=dict)
    foot_separation_m: float = 0.136  # between the sole centres
    made_by: str = "python -m icub_teleop.robot.start_posture"

    def X_WB(self) -> RigidTransform:
        return RigidTransform(RollPitchYaw(np.radians(self.rpy_WB_deg)), self.p_WB)

    def joint_vector(self) -> np.ndarray:
        """(32,) joint angles [rad] in JOINT_NAMES order."""
        return np.radians([self.joints_deg[n] for n in JOINT_NAMES])


def posture_path(robot: str) -> Path:
    return models_dir() / f"start_posture_{robot}.yaml"


def load_start_posture(robot: str = "iCubNancy01") -> StartPosture:
    path = posture_path(robot)
    if not path.is_file():
        raise RobotConfigError(
            f"no start posture for {robot} at {path}; make it with "
            f"`python -m icub_teleop.robot.start_posture --robot {robot}`")
    sp = yaml_load_typed(schema=StartPosture, filename=str(path))
    missing = [n for n in JOINT_NAMES if n not in sp.joints_deg]
    if missing:
        raise RobotConfigError(f"{path}: missing joints {missing}")
    return sp


def set_start_posture(plant: MultibodyPlant, context, icub: IcubModel,
                      posture: StartPosture) -> None:
    """Write the posture into a plant context (positions; velocities zero)."""
    base = plant.GetBodyByName(icub.base_body_name, icub.model_instance)
    plant.SetFreeBodyPose(context, base, posture.X_WB())
    q = plant.GetPositions(context)
    q[icub.q_index] = posture.joint_vector()
    plant.SetPositions(context, q)
    plant.SetVelocities(context, np.zeros(plant.num_velocities()))


def set_default_start_posture(plant: MultibodyPlant, icub: IcubModel,
                              posture: StartPosture, X_WB: Optional[RigidTransform] = None
                              ) -> None:
    """Make the posture the plant's default state (every new context starts
    in it); X_WB overrides the base pose (e.g. raised for a drop test)."""
    base = plant.GetBodyByName(icub.base_body_name, icub.model_instance)
    plant.SetDefaultFloatingBaseBodyPose(base, X_WB if X_WB is not None else posture.X_WB())
    for name, q in zip(icub.joint_names, posture.joint_vector()):
        plant.GetJointByName(name, icub.model_instance).set_default_angle(q)


def sole_centre_S(cfg: RobotConfig) -> np.ndarray:
    """Centre of the sole rectangle in the sole frame [m]."""
    f = cfg.feet
    return np.array([(f.x_back + f.x_front) / 2, 0.0, 0.0])


def compute_start_posture(config: Optional[RobotConfig] = None) -> StartPosture:
    """Solve the start-posture IK for config.robot (see module docstring)."""
    cfg = config or load_robot_config()
    plant = MultibodyPlant(0.0)
    instance = AddIcub(plant, None, cfg)
    plant.Finalize()
    ctx = plant.CreateDefaultContext()

    # Natural width: the soles straight below the hips.
    p_B_lhip = plant.GetJointByName("l_hip_pitch", instance).frame_on_parent() \
        .GetFixedPoseInBodyFrame().translation()
    width = 2.0 * abs(p_B_lhip[1])

    ik = InverseKinematics(plant, ctx, with_joint_limits=True)
    q = ik.q()
    prog = ik.get_mutable_prog()
    c = sole_centre_S(cfg)
    for side, y in (("l", width / 2), ("r", -width / 2)):
        sole = plant.GetFrameByName(f"{side}_sole", instance)
        # sole centres at (0, ±width/2, 0), soles flat, facing +x.
        ik.AddPositionConstraint(sole, c, plant.world_frame(), [0, y, 0], [0, y, 0])
        ik.AddOrientationConstraint(sole, RotationMatrix(), plant.world_frame(),
                                    RotationMatrix(), 0.0)
    # CoM over the middle of the support polygon (the origin).
    com = ComPositionConstraint(plant, None, plant.world_frame(), ctx)
    r = prog.NewContinuousVariables(3, "p_WCoM")
    prog.AddConstraint(com, np.concatenate([q, r]))
    prog.AddBoundingBoxConstraint([0.0, 0.0, 0.2], [0.0, 0.0, 0.8], r)

    q0 = plant.GetPositions(ctx).copy()
    fixed = {n: N_POSE_DEG.get(n[2:] if n[:2] in ("l_", "r_") else n) for n in JOINT_NAMES}
    for n in JOINT_NAMES:
        if n.endswith("knee"):
            fixed[n] = KNEE_DEG
    for n, deg in fixed.items():
        if deg is None:
            continue
        i = plant.GetJointByName(n, instance).position_start()
        prog.AddBoundingBoxConstraint(np.radians(deg), np.radians(deg), q[i])
        q0[i] = np.radians(deg)
    # Upright base: cost on the base quaternion away from yaw 180 deg.
    base = plant.GetBodyByName("root_link", instance)
    quat_nominal = RollPitchYaw(0, 0, np.pi).ToQuaternion().wxyz()
    qs = base.floating_positions_start()
    q0[qs:qs + 4] = quat_nominal
    q0[qs + 4:qs + 7] = [0, 0, 0.58]
    prog.AddQuadraticErrorCost(np.eye(4), quat_nominal, q[qs:qs + 4])
    prog.AddQuadraticErrorCost(1e-3 * np.eye(len(q0)), q0, q)
    prog.SetInitialGuess(q, q0)
    prog.SetInitialGuess(r, [0, 0, 0.45])
    result = Solve(prog)
    if not result.is_success():
        raise RuntimeError(f"start-posture IK failed: {result.get_solution_result()}")
    q_sol = result.GetSolution(q)
    plant.SetPositions(ctx, q_sol)
    X_WB = base.EvalPoseInWorld(ctx)
    def clean(x, digits=9):  # drop solver noise below 1e-9 (deg or m)
        return float(round(float(x), digits)) + 0.0

    joints = {n: clean(np.degrees(q_sol[plant.GetJointByName(n, instance).position_start()]))
              for n in JOINT_NAMES}
    return StartPosture(
        robot=cfg.robot,
        p_WB=[clean(v) for v in X_WB.translation()],
        rpy_WB_deg=[clean(v) for v in np.degrees(RollPitchYaw(X_WB.rotation()).vector())],
        joints_deg=joints, foot_separation_m=float(width))


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--robot", default=None)
    ap.add_argument("--print-only", action="store_true")
    args = ap.parse_args(argv)
    cfg = load_robot_config(robot=args.robot)
    sp = compute_start_posture(cfg)
    text = yaml_dump_typed(sp)
    if args.print_only:
        print(text)
    else:
        path = posture_path(cfg.robot)
        path.write_text("# Made by `python -m icub_teleop.robot.start_posture` (InverseKinematics);"
                        " do not edit by hand.\n" + text)
        print(f"wrote {path}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
