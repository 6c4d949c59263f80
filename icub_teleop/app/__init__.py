"""The application: what a user runs. A `Scenario` (diagrams/*.yaml, typed)
names the motion and every system's config; `MakeDiagram` builds its Drake
diagram (`BuiltDiagram`: the diagram with handles to its systems and
loggers); `run_scenario` simulates it and writes the run folder (summary,
signals, plots, Meshcat replay) and streams its log (`run_log`: log.mcap,
read back by `load_run`); `run_kinematic` is the fast path without physics
that calls the same per-tick code; `cli` is `icub-teleop`.
"""

from .diagrams import BuiltDiagram, MakeDiagram, MakeStandDiagram, MakeTeleopDiagram
from .kinematic import retarget_kinematic, run_kinematic
from .run import run_scenario
from .run_log import load_run, read_run_log
from .scenario import Scenario, load_scenario

__all__ = ["BuiltDiagram", "MakeDiagram", "MakeStandDiagram", "MakeTeleopDiagram", "Scenario",
           "load_run", "load_scenario", "read_run_log", "retarget_kinematic", "run_kinematic",
           "run_scenario"]
