"""The errors icub_teleop raises on purpose, in one place.

Every one derives from `IcubTeleopError`: the command line prints it as one
line (``icub-teleop: error: ...``) and exits with code 2, because it is
about the user's input (a file, a stream, a configuration, a flag) and its
message names the input and what is wrong with it. Any other exception is a
bug and keeps its traceback.

The data and configuration errors also derive from `ValueError`, the
standard library's "right type, wrong value", so that callers that catch
ValueError keep working.

    IcubTeleopError
    ├── UsageError               a command-line flag or argument that cannot work
    │   └── RunFolderError       a run folder that cannot be read (not a run) or
    │                            written (--out holds another run)
    ├── ConfigError (ValueError) a configuration file or value
    │   ├── ScenarioError        a scenario: unknown name, bad YAML, bad value
    │   ├── ControllerConfigError  the controller's config (models/controller.yaml)
    │   ├── BalanceConfigError   the ZMP corrector's or the support phases' config
    │   ├── StackSyntaxError     a stack expression that does not parse
    │   ├── JointMapError        a joint map (models/joint_map.yaml)
    │   ├── RobotConfigError     the robot's configuration (models/icub.yaml, a
    │   │                        start posture) or a robot model file it reads
    │   ├── UnknownRobotError    a robot name icub-models does not have
    │   └── FaultSpecError       a fault-injection spec (--fault, motion.fault)
    ├── MotionDataError (ValueError)  human-motion data: a recording or a stream
    │   └── DatagramError        one malformed MVN network datagram (a live
    │                            receiver counts and drops it; never fatal)
    └── DegeneratePolygonError (ValueError)  points that span no area
"""

__all__ = [
    "BalanceConfigError",
    "ConfigError", "ControllerConfigError", "DatagramError", "DegeneratePolygonError",
    "FaultSpecError", "IcubTeleopError", "JointMapError", "MotionDataError",
    "RobotConfigError", "RunFolderError", "ScenarioError", "StackSyntaxError", "UnknownRobotError",
    "UsageError",
]


class IcubTeleopError(Exception):
    """Base of the package's errors: the message is for the user."""


class UsageError(IcubTeleopError):
    """A command-line flag or argument that cannot work (e.g. --duration 0)."""


class RunFolderError(UsageError):
    """A run folder that is not one (nothing to read), or an --out folder
    that holds files and may not be replaced."""


class ConfigError(IcubTeleopError, ValueError):
    """A configuration value that cannot work: the message names the file or
    the field."""


class ScenarioError(ConfigError):
    """A scenario that cannot be loaded: unknown name, bad YAML, bad value."""


class ControllerConfigError(ConfigError):
    """The controller's configuration (stack, tasks, gains, solver)."""


class BalanceConfigError(ConfigError):
    """The ZMP corrector's or the support phases' configuration (the
    scenario's `zmp:` and `support_phase:`): the message names the field."""


class StackSyntaxError(ConfigError):
    """A stack expression that does not parse, or names an unknown task."""


class JointMapError(ConfigError):
    """A joint map names an unknown joint or axis, or a sign other than +-1."""


class RobotConfigError(ConfigError):
    """The robot's configuration (models/icub.yaml, a start posture) or a
    robot model file that lacks what the package needs."""


class UnknownRobotError(ConfigError):
    """A robot name that the installed icub-models does not have."""


class FaultSpecError(ConfigError):
    """A fault-injection spec (``--fault``, a scenario's motion.fault) that
    does not parse, or a fault that the chosen input cannot take."""


class MotionDataError(IcubTeleopError, ValueError):
    """Bad human-motion data: the message names the source and what is wrong."""


class DatagramError(MotionDataError):
    """A malformed datagram. `reason` is short and machine-readable
    ("short_header", "bad_magic", "payload_size_mismatch", ...)."""

    def __init__(self, reason: str, detail: str = ""):
        super().__init__(f"{reason}: {detail}" if detail else reason)
        self.reason = reason
        self.detail = detail


class DegeneratePolygonError(IcubTeleopError, ValueError):
    """The points span no area (fewer than 3 non-collinear points), or a
    shrink margin leaves nothing of the polygon."""
