"""Balance: the retargeted CoM kept dynamically balanced on the robot's feet
(the paper's §IV-D, eq. 12-13), what the feet and the CoM do, and the
support phases that let the robot stand on one foot.

The data flow, one module per step:

    lipm.py            eq. (12): the LIPM, its discretisation, the capture point
    zmp_qp.py          eq. (13): the ZMP QP on the support polygon (DAQP, Clarabel)
    correction.py      one corrector tick, pure in its state (ZmpCorrection)
    corrector.py       the Drake system (ZmpCorrector) and its ZmpCorrectorConfig
    monitor.py         measured CoP, ZMP, support polygon, tilt, fall (BalanceMonitor)
    support_planner.py the support phases on plain arrays (SupportPhasePlanner)
    support_phase.py   the Drake system (SupportPhaseManager) and its SupportPhaseConfig
    support_summary.py the single-support figures of a run, from its logs
"""

from .correction import (
    CorrectorState,
    ReferenceSource,
    RegularisationTarget,
    ZmpCorrection,
)
from .corrector import ZmpCorrector, ZmpCorrectorConfig
from .lipm import (
    dcm_coefficients,
    lipm_gain,
    lipm_step,
    lipm_zmp,
    lipm_zmp_from_positions,
)
from .monitor import SLICES, BalanceConfig, BalanceMonitor
from .support_phase import SupportPhaseConfig, SupportPhaseManager
from .support_planner import (
    LOG,
    LOG_NAMES,
    PHASE_NAMES,
    Phase,
    PlannerInputs,
    PlannerState,
    SupportPhasePlanner,
    double_support_com,
)
from .support_summary import support_phase_summary
from .zmp_qp import SOLVERS, ZmpQp, ZmpQpSolution

__all__ = [
    "LOG", "LOG_NAMES", "PHASE_NAMES", "SLICES", "SOLVERS", "BalanceConfig", "BalanceMonitor",
    "CorrectorState", "Phase", "PlannerInputs", "PlannerState", "ReferenceSource",
    "RegularisationTarget", "SupportPhaseConfig", "SupportPhaseManager", "SupportPhasePlanner",
    "ZmpCorrection", "ZmpCorrector", "ZmpCorrectorConfig", "ZmpQp", "ZmpQpSolution",
    "dcm_coefficients", "double_support_com", "lipm_gain", "lipm_step", "lipm_zmp",
    "lipm_zmp_from_positions", "support_phase_summary",
]
