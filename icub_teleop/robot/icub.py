"""iCub in a Drake MultibodyPlant: the real URDF of `icub-models`, PD
position-direct actuators, foot contact on a ground half-space.

Frames (iCub conventions):
- The floating base is `root_link`, iCub's waist/pelvis (its URDF's massless
  `base_link` is welded to it). It is the robot's counterpart of the MVN
  Pelvis, so the paper's floating-base task (eq. 8-11) is a task on this
  frame. Its axes are x backward, y right, z up; the start posture turns it
  by 180 deg about z so that the robot faces world +x.
- `l_sole` / `r_sole`: x forward, z up out of the sole, origin on the sole
  surface (iCub's contact frames). Note that the `upmc` foot meshes end
  2.6 cm above the sole frame (the force/torque-sensor sole plate is not in
  the mesh); a thin visual plate is added so the robot does not look as if
  it floated.

Foot contact: four small spheres at the corners of each sole rectangle (the
`feet` section of models/icub.yaml), not a box. With point contact, Drake
reports a single contact point for a box resting flat on a half-space, so
the centre of pressure and the support polygon would be ill-defined; four
corner points give exactly the sole rectangle as support polygon and a
well-defined CoP, and are cheap for SAP. Every other link's collision mesh is
optional (`link_collisions`), with collisions between kinematic neighbours
(up to two joints apart) filtered out.

Bodies: the URDF's welded links without mass or geometry (sensor, DH and
skin frames, the soles) are Drake frames on the body they are welded to
(`lump_massless_links`, on by default): 38 bodies instead of 60, the same
dynamics, every frame under its own name.
"""


import dataclasses
import logging
import xml.etree.ElementTree as ET
from dataclasses import dataclass, field
from pathlib import Path
from typing import Optional

import numpy as np
from pydrake.common.yaml import yaml_load_typed
from pydrake.geometry import (
    Box,
    CollisionFilterDeclaration,
    HalfSpace,
    ProximityProperties,
    SceneGraph,
    Sphere,
)
from pydrake.math import RigidTransform
from pydrake.multibody.parsing import Parser
from pydrake.multibody.plant import CoulombFriction, MultibodyPlant
from pydrake.multibody.tree import ModelInstanceIndex, PdControllerGains

from ..errors import RobotConfigError
from ..paths import models_dir
from .mesh_cache import prepared_urdf, robot_names, source_urdf

log = logging.getLogger(__name__)

SIDES = ("l", "r")
GROUPS = ("torso", "head", "left_arm", "right_arm", "left_leg", "right_leg")
_GROUP_JOINTS = {
    "torso": ["torso_pitch", "torso_roll", "torso_yaw"],
    "head": ["neck_pitch", "neck_roll", "neck_yaw"],
    "arm": ["shoulder_pitch", "shoulder_roll", "shoulder_yaw", "elbow",
            "wrist_prosup", "wrist_pitch", "wrist_yaw"],
    "leg": ["hip_pitch", "hip_roll", "hip_yaw", "knee", "ankle_pitch", "ankle_roll"],
}


def joint_groups() -> dict[str, list[str]]:
    """The robot's 32 actuated joints by group, in the project's order."""
    return {
        "torso": list(_GROUP_JOINTS["torso"]),
        "head": list(_GROUP_JOINTS["head"]),
        "left_arm": [f"l_{j}" for j in _GROUP_JOINTS["arm"]],
        "right_arm": [f"r_{j}" for j in _GROUP_JOINTS["arm"]],
        "left_leg": [f"l_{j}" for j in _GROUP_JOINTS["leg"]],
        "right_leg": [f"r_{j}" for j in _GROUP_JOINTS["leg"]],
    }


JOINT_NAMES: tuple[str, ...] = tuple(j for g in GROUPS for j in joint_groups()[g])
UPPER_BODY_GROUPS = ("torso", "head", "left_arm", "right_arm")  # retargeted joint by joint


def upper_body_indices() -> list[int]:
    """Indices in JOINT_NAMES of the upper body's joints (UPPER_BODY_GROUPS)."""
    return [JOINT_NAMES.index(n) for g in UPPER_BODY_GROUPS for n in joint_groups()[g]]


def config_key(joint_name: str) -> str:
    """Key of a joint in models/icub.yaml (limb joints without l_/r_)."""
    if joint_name[:2] in ("l_", "r_"):
        return joint_name[2:]
    return joint_name


@dataclass
class JointConfig:
    """One joint (both sides for limb joints). Units in the names."""

    limits_deg: list[float] = field(default_factory=lambda: [-180.0, 180.0])
    velocity_limit_deg_s: float = 100.0
    kp: float = 100.0  # N m / rad
    kd: float = 1.0  # N m s / rad
    reflected_inertia: float = 0.0  # kg m^2
    urdf_sign: float = 1.0
    plant_limits_deg: list[float] = field(default_factory=list)  # override URDF
    damping: float = -1.0  # joint viscous damping [N m s/rad]; < 0: keep the URDF's


@dataclass
class FeetConfig:
    """Sole contact points, in the sole frame [m], and their contact law."""

    x_back: float = -0.040
    x_front: float = 0.110
    half_width: float = 0.027
    sphere_radius: float = 0.003
    friction: float = 1.0
    point_contact_stiffness: float = 3.0e5  # N/m
    hunt_crossley_dissipation: float = 20.0  # s/m


@dataclass
class RobotConfig:
    """models/icub.yaml, typed."""

    robot: str = "iCubNancy01"
    joints: dict[str, JointConfig] = field(default_factory=dict)
    feet: FeetConfig = field(default_factory=FeetConfig)
    link_collisions: bool = False
    # the massless, geometry-free welded links (sensor, DH and skin frames,
    # the soles) as frames instead of bodies: the same physics, 38 bodies
    # instead of 60 (mesh_cache.lump_massless_links)
    lump_massless_links: bool = True


def load_robot_config(path: Optional[Path | str] = None, robot: Optional[str] = None
                      ) -> RobotConfig:
    """Read models/icub.yaml (or `path`); `robot` overrides its robot name."""
    path = Path(path) if path else models_dir() / "icub.yaml"
    try:
        cfg = yaml_load_typed(schema=RobotConfig, filename=str(path))
    except Exception as e:  # yaml_load_typed raises several kinds
        raise RobotConfigError(f"{path}: {type(e).__name__}: {e}") from None
    if robot is not None:
        cfg = dataclasses.replace(cfg, robot=robot)
    missing = [j for j in JOINT_NAMES if config_key(j) not in cfg.joints]
    if missing:
        raise RobotConfigError(f"{path}: no configuration for joints {missing}")
    for key, jc in cfg.joints.items():
        if len(jc.limits_deg) != 2 or jc.limits_deg[0] >= jc.limits_deg[1]:
            raise RobotConfigError(f"{path}: joints.{key}.limits_deg must be [lower, upper]")
        if jc.velocity_limit_deg_s <= 0 or jc.kp < 0 or jc.kd < 0:
            raise RobotConfigError(f"{path}: joints.{key}: velocity limit must be > 0, gains >= 0")
    return cfg


@dataclass(frozen=True)
class IcubModel:
    """The joint data of iCub in a finalized plant, for controllers and logs.

    Per-joint arrays are in JOINT_NAMES order, which is also the actuator
    order: the plant's desired-state input is [q_d (32), v_d (32)] in it.
    """

    model_instance: ModelInstanceIndex
    config: RobotConfig
    joint_names: tuple[str, ...]
    q_lower: np.ndarray  # commanded range [rad]
    q_upper: np.ndarray
    v_limit: np.ndarray  # commanded speed limit [rad/s]
    q_index: np.ndarray  # index of each joint in the plant's q
    v_index: np.ndarray  # index of each joint in the plant's v
    p_SC: np.ndarray  # (4, 3) sole contact corners in the sole frame [m]
    base_body_name: str = "root_link"
    sole_frame_names: tuple[str, str] = ("l_sole", "r_sole")

    @staticmethod
    def from_plant(plant: MultibodyPlant, instance: ModelInstanceIndex,
                   config: RobotConfig) -> "IcubModel":
        if not plant.is_finalized():
            raise RuntimeError("IcubModel.from_plant needs a finalized plant")
        act = tuple(plant.get_joint_actuator(i).joint().name()
                    for i in plant.GetJointActuatorIndices(instance))
        if act != JOINT_NAMES:
            raise RuntimeError(f"actuator order {act} differs from JOINT_NAMES")
        joints = [plant.GetJointByName(n, instance) for n in JOINT_NAMES]
        lo, hi = commanded_limits(config, plant, instance)
        return IcubModel(
            model_instance=instance, config=config, joint_names=JOINT_NAMES,
            q_lower=lo, q_upper=hi,
            v_limit=np.radians([config.joints[config_key(n)].velocity_limit_deg_s
                                for n in JOINT_NAMES]),
            q_index=np.array([j.position_start() for j in joints]),
            v_index=np.array([j.velocity_start() for j in joints]),
            p_SC=sole_corners(config.feet))

    def joint_index(self, name: str) -> int:
        return self.joint_names.index(name)

    def group_indices(self, group: str) -> np.ndarray:
        return np.array([self.joint_names.index(n) for n in joint_groups()[group]])


def sole_corners(feet: FeetConfig) -> np.ndarray:
    """(4, 3) sole rectangle corners in the sole frame [m], CCW from the
    back-right one."""
    xb, xf, w = feet.x_back, feet.x_front, feet.half_width
    return np.array([[xb, -w, 0.0], [xf, -w, 0.0], [xf, w, 0.0], [xb, w, 0.0]])


def commanded_limits(cfg: RobotConfig, plant: MultibodyPlant,
                     instance: ModelInstanceIndex) -> tuple[np.ndarray, np.ndarray]:
    """Commanded range [rad]: robot-software limits (times urdf_sign) within
    the plant's joint limits (after the plant_limits_deg overrides)."""
    lo, hi = [], []
    for name in JOINT_NAMES:
        jc = cfg.joints[config_key(name)]
        a, b = np.radians(jc.limits_deg) * jc.urdf_sign
        a, b = min(a, b), max(a, b)
        joint = plant.GetJointByName(name, instance)
        pl, pu = joint.position_lower_limits()[0], joint.position_upper_limits()[0]
        lo.append(max(a, pl))
        hi.append(min(b, pu))
        if lo[-1] >= hi[-1]:
            raise RobotConfigError(f"joint {name}: commanded range {jc.limits_deg} deg does not "
                             f"overlap the plant's [{np.degrees(pl):.1f}, {np.degrees(pu):.1f}]")
    return np.array(lo), np.array(hi)


def AddIcub(plant: MultibodyPlant, scene_graph: Optional[SceneGraph] = None,
            config: Optional[RobotConfig] = None) -> ModelInstanceIndex:
    """Add iCub to `plant` (not yet finalized): URDF (OBJ meshes from the
    cache), 32 PD-actuated revolute joints with the URDF's effort limits,
    corner contact points on both soles. Call AddGround() for the floor and,
    after plant.Finalize(), IcubModel.from_plant() for the joint data."""
    cfg = config or load_robot_config()
    prep = prepared_urdf(cfg.robot, link_collisions=cfg.link_collisions,
                         lump_massless=cfg.lump_massless_links)
    if prep.inertia_fixes:
        log.info("%s URDF: repaired inertias Drake rejects (%s)", cfg.robot,
                 "; ".join(prep.inertia_fixes))
    parser = Parser(plant, scene_graph)
    parser.package_map().Add("iCub", str(prep.package_root))
    parser.SetAutoRenaming(True)
    (instance,) = parser.AddModels(str(prep.urdf))

    effort = _urdf_efforts(source_urdf(cfg.robot))
    for name in JOINT_NAMES:
        jc = cfg.joints[config_key(name)]
        joint = plant.GetJointByName(name, instance)
        if jc.plant_limits_deg:
            lo, hi = np.radians(jc.plant_limits_deg)
            joint.set_position_limits([lo], [hi])
        if jc.damping >= 0:
            joint.set_default_damping(jc.damping)
        # the URDF's 100 rad/s is a placeholder; the plant keeps a physical cap
        vmax = 4.0 * np.radians(jc.velocity_limit_deg_s)
        joint.set_velocity_limits([-vmax], [vmax])
        actuator = plant.AddJointActuator(f"{name}_motor", joint, effort[name])
        actuator.set_controller_gains(PdControllerGains(p=jc.kp, d=jc.kd))
        actuator.set_default_rotor_inertia(jc.reflected_inertia)
        actuator.set_default_gear_ratio(1.0)

    if plant.geometry_source_is_registered():
        _add_sole_contacts(plant, instance, cfg.feet, sole_corners(cfg.feet))
        if cfg.link_collisions and scene_graph is not None:
            _filter_neighbour_collisions(plant, scene_graph, instance)
    return instance


def AddGround(plant: MultibodyPlant, friction: float = 1.0,
              stiffness: float = 3.0e5, dissipation: float = 20.0) -> None:
    """The floor: a half-space z <= 0 welded to the world."""
    props = _contact_properties(friction, stiffness, dissipation)
    plant.RegisterCollisionGeometry(
        plant.world_body(), RigidTransform(), HalfSpace(), "ground", props)
    plant.RegisterVisualGeometry(
        plant.world_body(), RigidTransform([0, 0, -0.005]), Box(2.5, 2.5, 0.01),
        "ground_visual", np.array([0.55, 0.6, 0.65, 1.0]))


def _contact_properties(friction, stiffness, dissipation) -> ProximityProperties:
    props = ProximityProperties()
    props.AddProperty("material", "coulomb_friction", CoulombFriction(friction, friction))
    props.AddProperty("material", "point_contact_stiffness", stiffness)
    props.AddProperty("material", "hunt_crossley_dissipation", dissipation)
    return props


def _add_sole_contacts(plant, instance, feet: FeetConfig, p_SC) -> None:
    props = _contact_properties(feet.friction, feet.point_contact_stiffness,
                                feet.hunt_crossley_dissipation)
    r = feet.sphere_radius
    for side in SIDES:
        sole = plant.GetFrameByName(f"{side}_sole", instance)
        body = sole.body()
        X_BS = sole.GetFixedPoseInBodyFrame()
        for k, p in enumerate(p_SC):
            X_BC = X_BS.multiply(RigidTransform(p + [0.0, 0.0, r]))
            plant.RegisterCollisionGeometry(
                body, X_BC, Sphere(r), f"{side}_sole_contact_{k}", props)
        # visual sole plate between the sole surface and the foot mesh
        plate = RigidTransform([(feet.x_back + feet.x_front) / 2, 0, 0.013])
        plant.RegisterVisualGeometry(
            body, X_BS.multiply(plate),
            Box(feet.x_front - feet.x_back + 0.006, 2 * feet.half_width + 0.006, 0.026),
            f"{side}_sole_plate", np.array([0.25, 0.25, 0.28, 1.0]))


def _filter_neighbour_collisions(plant, scene_graph, instance, hops: int = 2) -> None:
    """No collisions between bodies at most `hops` joints apart."""
    bodies = plant.GetBodyIndices(instance)
    adj = {b: set() for b in bodies}
    for ji in plant.GetJointIndices(instance):
        j = plant.get_joint(ji)
        a, c = j.parent_body().index(), j.child_body().index()
        if a in adj and c in adj:
            adj[a].add(c)
            adj[c].add(a)
    decl = CollisionFilterDeclaration()
    for b in bodies:
        near, frontier = {b}, {b}
        for _ in range(hops):
            frontier = {n for f in frontier for n in adj[f]} - near
            near |= frontier
        decl.ExcludeWithin(plant.CollectRegisteredGeometries(
            [plant.get_body(i) for i in near]))
    scene_graph.collision_filter_manager().Apply(decl)


def _urdf_efforts(urdf: Path) -> dict[str, float]:
    efforts = {}
    for j in ET.parse(urdf).getroot().iter("joint"):
        lim = j.find("limit")
        if j.get("type") == "revolute" and lim is not None:
            efforts[j.get("name")] = float(lim.get("effort", "inf"))
    missing = [n for n in JOINT_NAMES if n not in efforts]
    if missing:
        raise RobotConfigError(f"{urdf}: no revolute joints named {missing}")
    return efforts


__all__ = [
    "AddGround", "AddIcub", "IcubModel", "JOINT_NAMES",
    "RobotConfig", "joint_groups", "load_robot_config", "robot_names",
]
