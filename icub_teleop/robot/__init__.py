"""The robot: the real iCub from icub-models in a MultibodyPlant (`AddIcub`,
with meshes converted once and cached, PD position actuators, sole contact
points, joint groups and commanded limits: `IcubModel`, `RobotConfig` from
models/icub.yaml), its start posture (models/start_posture_*.yaml), and the
stations every diagram builds on: simulated with contact (`AddIcubStation`)
or kinematic only (`AddKinematicStation`, `MakeKinematicPlant`,
`KinematicRobot`).
"""

from .icub import (
           JOINT_NAMES,
           AddIcub,
           IcubModel,
           RobotConfig,
           joint_groups,
           load_robot_config,
)
from .kinematic_robot import KinematicRobot
from .start_posture import StartPosture, load_start_posture
from .station import AddIcubStation, AddKinematicStation, MakeKinematicPlant, Station

__all__ = ["JOINT_NAMES", "AddIcub", "AddIcubStation", "AddKinematicStation", "IcubModel",
           "KinematicRobot", "MakeKinematicPlant", "RobotConfig", "StartPosture", "Station",
           "joint_groups", "load_robot_config", "load_start_posture"]
