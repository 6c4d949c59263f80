"""The whole-body controller: the paper's prioritised differential IK.

Tasks (control.tasks: frame poses, the CoM, the floating base, joint
postures) are stacked by priority (control.stack, the paper's syntax);
every tick solves them as a cascade of QPs within the joint limits
(control.limits, control.hqp: DAQP's hierarchical mode) over the robot's
kinematics (control.kinematics) and integrates the velocity
(control.differential_ik: one tick, a plain class). The
DifferentialIkController LeafSystem (control.controller) runs that tick in
a Drake diagram; the kinematic fast path runs the same one.
"""

from .controller import (
    BALANCE_FIRST_STACK,
    PAPER_STACK,
    DifferentialIkConfig,
    DifferentialIkController,
    TaskConfig,
    load_controller_config,
)
from .differential_ik import (
    DifferentialIk,
    DifferentialIkInputs,
    DifferentialIkState,
    IntegrationMode,
)
from .hqp import HierarchicalQp, HqpResult
from .kinematics import RobotKinematics
from .limits import JointLimits
from .stack import StackTerm, format_stack, parse_stack
from .tasks import BaseTask, ComTask, FramePoseTask, JointReference, PostureTask, Task

__all__ = [
    "BALANCE_FIRST_STACK", "PAPER_STACK", "BaseTask", "ComTask", "DifferentialIk",
    "DifferentialIkConfig", "DifferentialIkController", "DifferentialIkInputs",
    "DifferentialIkState", "FramePoseTask", "HierarchicalQp", "HqpResult", "IntegrationMode",
    "JointLimits", "JointReference", "PostureTask", "RobotKinematics", "StackTerm", "Task",
    "TaskConfig", "format_stack", "load_controller_config", "parse_stack",
]
