"""The simulated robot station: iCub on the ground in a MultibodyPlant with
contact (SAP, discrete), starting in its start posture. Every scenario builds
on it; the teleoperation diagram adds the controllers around it.
"""

from dataclasses import dataclass, field
from typing import Optional

import numpy as np
from pydrake.geometry import SceneGraph
from pydrake.math import RigidTransform
from pydrake.multibody.plant import AddMultibodyPlant, MultibodyPlant, MultibodyPlantConfig
from pydrake.systems.framework import DiagramBuilder

from .robot import AddGround, AddIcub, IcubModel, RobotConfig, load_robot_config
from .start_posture import StartPosture, load_start_posture, set_default_start_posture


@dataclass
class Station:
    plant: MultibodyPlant
    scene_graph: SceneGraph
    icub: IcubModel
    posture: StartPosture
    X_WB_start: RigidTransform  # the base pose the simulation starts from
    extras: dict = field(default_factory=dict)  # e.g. kinematic mode's pose system


def AddIcubStation(builder: DiagramBuilder, plant_config: MultibodyPlantConfig,
                   robot_config: Optional[RobotConfig] = None, *,
                   base_height_offset_m: float = 0.0,
                   ground: bool = True) -> Station:
    """iCub (+ ground) in a new plant in `builder`, its default state the start
    posture (raised by base_height_offset_m for drop tests), finalized."""
    cfg = robot_config or load_robot_config()
    plant, scene_graph = AddMultibodyPlant(plant_config, builder)
    plant.set_name("plant")
    scene_graph.set_name("scene_graph")
    instance = AddIcub(plant, scene_graph, cfg)
    if ground:
        f = cfg.feet
        AddGround(plant, f.friction, f.point_contact_stiffness, f.hunt_crossley_dissipation)
    plant.Finalize()
    icub = IcubModel.from_plant(plant, instance, cfg)
    posture = load_start_posture(cfg.robot)
    X_WB = posture.X_WB()
    X_WB = RigidTransform(X_WB.rotation(), X_WB.translation() + [0, 0, base_height_offset_m])
    set_default_start_posture(plant, icub, posture, X_WB)
    return Station(plant, scene_graph, icub, posture, X_WB)


def desired_state_for(icub: IcubModel, q_joints: np.ndarray,
                      v_joints: Optional[np.ndarray] = None) -> np.ndarray:
    """The plant's desired-state input [q_d, v_d] (64,) for joint values in
    JOINT_NAMES order."""
    v = np.zeros_like(q_joints) if v_joints is None else v_joints
    return np.concatenate([q_joints, v])
