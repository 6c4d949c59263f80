"""icub_teleop: an Xsens MVN operator's whole-body motion on the iCub humanoid,
balanced, as a Drake systems diagram (Penco et al., Humanoids 2018).

The data flows through the subpackages in this order, each using only the
ones below it (import-linter checks it, pyproject.toml):

    app          scenarios, diagrams, runs, the kinematic fast path, CLI, plots
    control      differential IK: kinematics, tasks, limits, the prioritised QP
    balance      support polygon use, the ZMP/LIPM correction, monitor, support phases
    retargeting  human -> robot references: joints, CoM, base, contact mode
    robot        the iCub model, its start posture, the simulated station
    motion       human motion: data model, MVNX/BVH/YARP readers, MVN stream, synthetic
    geometry     rotations and support polygons
    errors, paths, records   the package's errors, where its files are, small helpers

Run it from the command line (`icub-teleop --help`) or from Python:

    from icub_teleop.app import load_scenario, run_scenario
    summary = run_scenario(load_scenario("squat"))
"""

from importlib.metadata import PackageNotFoundError, version

try:
    __version__ = version("icub_teleop")
except PackageNotFoundError:  # a source tree that was never installed
    __version__ = "0+unknown"

__all__ = ["__version__"]
