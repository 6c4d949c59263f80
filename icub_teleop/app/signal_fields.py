"""Names and units of the rows of each logged signal, for the run log's
schemas (run_log.SignalFields). A signal not listed here, or whose size
differs from the layout below, gets generic names (x0, x1, ...)."""

from typing import Optional

from ..balance.monitor import SLICES as BALANCE_SLICES
from ..balance.support_planner import LOG_NAMES as SUPPORT_PHASE_NAMES
from ..balance.support_planner import LOG_UNITS as SUPPORT_PHASE_UNITS
from ..robot.icub import JOINT_NAMES
from .human_segments import segment_fields
from .run_log import SignalFields
from .stage_stamps import STAMP_NAMES, STAMP_UNITS

__all__ = ["signal_fields"]

_XYZ = "xyz"
_BALANCE_UNITS = {"p_WCoP": "m", "p_WCoM": "m", "v_WCoM": "m/s", "p_WZmp_lipm": "m",
                  "a_WCoM_filtered": "m/s^2", "foot_tilt": "rad", "foot_slip": "m",
                  "base_height": "m", "fell": "", "num_contacts": "", "normal_force": "N",
                  "polygon_margin_cop": "m", "polygon_margin_zmp": "m",
                  "L_WCoM": "kg m^2/s", "zmp_angular_offset": "m"}
_SOURCE = (("sample_age", "s"), ("fresh", ""), ("sample_index", ""))
_MAPPER = (("frames_mapped", ""), ("frames_rejected", ""), ("human_start_set", ""))
_ZMP = (("constraint_active", ""), ("solve_ok", ""), ("fallback_count", ""),
        ("solve_time", "ms"))


def _balance() -> SignalFields:
    names, units = [], []
    for name, sl in sorted(BALANCE_SLICES.items(), key=lambda kv: kv[1].start):
        n = sl.stop - sl.start
        for k in range(n):
            names.append(name if n == 1 else f"{name}_{_XYZ[k] if n <= 3 else k}")
            units.append(_BALANCE_UNITS.get(name, ""))
    return SignalFields(names, units)


def _joints(unit: str, suffix: str = "") -> SignalFields:
    return SignalFields([f"{j}{suffix}" for j in JOINT_NAMES], [unit] * len(JOINT_NAMES))


def _pairs(rows, prefix="") -> SignalFields:
    return SignalFields([prefix + n for n, _ in rows], [u for _, u in rows])


def _xy(unit: str, name: str) -> SignalFields:
    return SignalFields([f"{name}_x", f"{name}_y"], [unit, unit])


def _polygon(n: int) -> SignalFields:
    return SignalFields([f"v{k // 2}_{'xy'[k % 2]}" for k in range(n)], ["m"] * n)


def _plant_state(plant) -> Optional[SignalFields]:
    try:
        q = list(plant.GetPositionNames(add_model_instance_prefix=False))
        v = list(plant.GetVelocityNames(add_model_instance_prefix=False))
    except Exception:  # an older Drake: generic names
        return None

    def unit(name: str, velocity: bool) -> str:
        tail = name.rsplit("_", 1)[-1]
        if tail in ("qw", "qx", "qy", "qz"):
            return ""
        if tail in ("x", "y", "z"):
            return "m"
        if tail in ("vx", "vy", "vz"):
            return "m/s"
        if tail in ("wx", "wy", "wz") or velocity:
            return "rad/s"
        return "rad"

    return SignalFields(q + v, [unit(n, False) for n in q] + [unit(n, True) for n in v])


def signal_fields(plant=None, controller=None) -> dict[str, SignalFields]:
    """Row names and units of the logged signals; plant_state's from
    `plant` (the MultibodyPlant whose state is logged) and
    controller_status's from `controller` (DifferentialIkController), when
    given."""
    out = {
        "balance": _balance(),
        "q_desired": _joints("rad"),
        "q_desired_rate": _joints("rad/s"),
        "clamp_counts": _joints(""),
        "q_cmd": SignalFields([*(_joints("rad").names), *(_joints("rad/s", "_rate").names)],
                              ["rad"] * len(JOINT_NAMES) + ["rad/s"] * len(JOINT_NAMES)),
        "source_status": _pairs(_SOURCE),
        "mapper_status": _pairs(_MAPPER),
        "zmp_status": _pairs(_ZMP),
        "com_desired": _xy("m", "p_WCoM"),
        "com_planned": _xy("m", "p_WCoM"),
        "com_corrected": _xy("m", "p_WCoM"),
        "com_velocity_corrected": _xy("m/s", "v_WCoM"),
        "zmp_corrector": _xy("m", "p_WZmp"),
        "support_polygon": _polygon(16),
        "zmp_polygon": _polygon(16),
        "contact_mode": SignalFields(["contact_mode"], [""]),
        "contact_mask": SignalFields([f"{foot}_corner_{k}" for foot in ("l_sole", "r_sole")
                                      for k in range(4)], [""] * 8),
        "support_phase": SignalFields(list(SUPPORT_PHASE_NAMES), list(SUPPORT_PHASE_UNITS)),
        "stage_stamps": SignalFields(list(STAMP_NAMES), list(STAMP_UNITS)),
        "human_segments": segment_fields(),
    }
    fields = _plant_state(plant) if plant is not None else None
    if fields is not None:
        out["plant_state"] = fields
    if controller is not None:
        try:
            names = list(controller.status_names())
            out["controller_status"] = SignalFields(
                names, ["ms" if n == "tick_ms" else "" for n in names])
        except Exception:
            pass
    return out
