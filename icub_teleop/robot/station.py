"""The robot station: iCub in a MultibodyPlant, starting in its start posture.

`AddIcubStation`: iCub on the ground with contact (SAP, discrete), the plant
every simulated scenario builds on. `AddKinematicStation`: iCub for
kinematics and drawing only (continuous, never simulated), posed from q by
MultibodyPositionToGeometryPose. `MakeKinematicPlant`: iCub alone in a
geometry-free plant, the controller's model in the kinematic fast path,
tests and benchmarks.
"""

from dataclasses import dataclass
from typing import Optional

import numpy as np
from pydrake.geometry import SceneGraph
from pydrake.math import RigidTransform
from pydrake.multibody.plant import (
    AddMultibodyPlant,
    MultibodyPlant,
    MultibodyPlantConfig,
)
from pydrake.systems.framework import DiagramBuilder
from pydrake.systems.rendering import MultibodyPositionToGeometryPose

from .icub import AddGround, AddIcub, IcubModel, RobotConfig, load_robot_config
from .start_posture import StartPosture, load_start_posture, set_default_start_posture


@dataclass
class Station:
    plant: MultibodyPlant
    scene_graph: SceneGraph
    icub: IcubModel
    posture: StartPosture
    X_WB_start: RigidTransform  # the base pose the simulation starts from
    # kinematic stations: the system that poses the scene from q (its input port)
    to_geometry_pose: Optional[MultibodyPositionToGeometryPose] = None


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


def AddKinematicStation(builder: DiagramBuilder, robot_config: Optional[RobotConfig] = None
                        ) -> Station:
    """iCub in a continuous plant for kinematics and geometry only (not
    simulated): the scene is posed from q by the station's
    `to_geometry_pose` system (connect q [nq] to its input port)."""
    cfg = robot_config or load_robot_config()
    scene_graph = builder.AddSystem(SceneGraph())
    scene_graph.set_name("scene_graph")
    plant = MultibodyPlant(0.0)
    plant.set_name("plant")
    plant.RegisterAsSourceForSceneGraph(scene_graph)
    instance = AddIcub(plant, scene_graph, cfg)
    plant.Finalize()
    icub = IcubModel.from_plant(plant, instance, cfg)
    posture = load_start_posture(cfg.robot)
    set_default_start_posture(plant, icub, posture)
    to_pose = builder.AddSystem(MultibodyPositionToGeometryPose(plant))
    to_pose.set_name("to_geometry_pose")
    builder.Connect(to_pose.get_output_port(), scene_graph.get_source_pose_port(plant.get_source_id()))
    return Station(plant, scene_graph, icub, posture, posture.X_WB(), to_geometry_pose=to_pose)


def MakeKinematicPlant(robot_config: Optional[RobotConfig] = None
                       ) -> tuple[MultibodyPlant, IcubModel]:
    """iCub alone in a continuous, geometry-free plant in its start posture
    (default positions): for the controller's model, tests and benchmarks."""
    cfg = robot_config or load_robot_config()
    plant = MultibodyPlant(0.0)
    instance = AddIcub(plant, None, cfg)
    plant.Finalize()
    icub = IcubModel.from_plant(plant, instance, cfg)
    set_default_start_posture(plant, icub, load_start_posture(cfg.robot))
    return plant, icub
