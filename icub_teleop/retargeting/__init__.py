"""Retargeting: the operator's motion (Xsens MVN samples) -> the references
the robot's controller tracks, the paper's §IV-A to §IV-C (eq. 2-11).

The data flow, one module per step:

    checks.py      is the sample usable (alone, and after the last good one)?
    targets.py     the robot's and the operator's start (RobotTargets, HumanStart)
    joint_map.py   joint angles, eq. (2)-(3), from models/joint_map.yaml
    com.py         the CoM over the feet, eq. (4)-(7)
    base.py        the floating base's height and orientation, eq. (8)-(11)
    contact.py     double / left / right support
    retargeter.py  one sample -> one set of references (Retargeter, RetargetingConfig)
    smoother.py    the references across interrupted input (ReferenceSmoother)
    mapper.py      one tick (MapperTick) and the Drake system (RetargetingMapper)
"""

from .base import BaseConfig, BaseMap, heading_rotation
from .checks import (
    REJECTION_REASONS,
    SampleChecks,
    frame_problem,
    sample_interval,
    sample_problem,
    step_problem,
)
from .com import (
    ORTHOGONAL_REFERENCES,
    ComConfig,
    ComMap,
    com_offset,
    com_orthogonal_displacement,
    foot_heights,
    foot_points,
    forward_normal,
    human_com_range,
    line_extent_in_polygon,
    map_orthogonal_displacement,
    map_orthogonal_displacement_from_start,
    point_on_feet_line,
)
from .contact import (
    CONTACT_MODE_NAMES,
    DOUBLE_SUPPORT,
    LEFT_SUPPORT,
    RIGHT_SUPPORT,
    ContactConfig,
    ContactState,
    foot_lift,
    update_contact,
)
from .joint_map import (
    AXES,
    NUM_HUMAN_Q,
    JointMap,
    JointMapConfig,
    JointMapEntry,
    JointSource,
    load_joint_map,
    map_joints,
)
from .mapper import MapperTick, RetargetingMapper
from .numeric import wrap_angle
from .retargeter import (
    Retargeter,
    RetargetingConfig,
    RetargetingOutput,
    RetargetingState,
    load_retargeting_config,
    retarget_motion,
)
from .smoother import (
    BLEND,
    HOLD,
    SMOOTHER_MODE_NAMES,
    TRACK,
    WAIT,
    CommandedReferences,
    ReferenceSmoother,
    SmootherState,
    coast,
    smootherstep,
    smootherstep_slope,
)
from .targets import (
    CALIBRATION_TOLERANCES,
    HUMAN_START_MODES,
    HumanStart,
    RobotTargets,
    calibration_problem,
    start_frame,
)

__all__ = [
    "AXES", "BLEND", "CALIBRATION_TOLERANCES", "CONTACT_MODE_NAMES", "DOUBLE_SUPPORT", "HOLD", "HUMAN_START_MODES",
    "LEFT_SUPPORT", "NUM_HUMAN_Q", "ORTHOGONAL_REFERENCES", "REJECTION_REASONS",
    "RIGHT_SUPPORT", "SMOOTHER_MODE_NAMES", "TRACK", "WAIT",
    "BaseConfig", "BaseMap", "ComConfig", "ComMap", "CommandedReferences", "ContactConfig",
    "ContactState", "HumanStart", "JointMap", "JointMapConfig", "JointMapEntry", "JointSource",
    "MapperTick", "ReferenceSmoother", "Retargeter", "RetargetingConfig", "RetargetingMapper",
    "RetargetingOutput", "RetargetingState", "RobotTargets", "SampleChecks", "SmootherState",
    "calibration_problem", "coast", "com_offset", "com_orthogonal_displacement", "foot_heights", "foot_lift",
    "foot_points", "forward_normal", "frame_problem", "heading_rotation", "human_com_range",
    "line_extent_in_polygon", "load_joint_map", "load_retargeting_config", "map_joints",
    "map_orthogonal_displacement", "map_orthogonal_displacement_from_start",
    "point_on_feet_line", "retarget_motion", "sample_interval", "sample_problem",
    "smootherstep", "smootherstep_slope", "start_frame", "step_problem", "update_contact",
    "wrap_angle",
]
