"""The controller's velocity-level tasks: one kind per module, all keeping
the contract of `base.Task` (rows, Jacobian, error, target b = gain e +
feed-forward, units)."""

from .base import Task, TaskError, TaskTarget, select_rows
from .com import COM_ROWS, ComTask
from .floating_base import BASE_ROWS, BaseTask
from .frame_pose import FRAME_ROWS, FramePoseTask
from .posture import JointReference, PostureTask

__all__ = [
    "BASE_ROWS", "COM_ROWS", "FRAME_ROWS", "BaseTask", "ComTask", "FramePoseTask",
    "JointReference", "PostureTask", "Task", "TaskError", "TaskTarget", "select_rows",
]
