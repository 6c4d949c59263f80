"""The contact mode: double, left or right support, from the human's feet.

From the source's foot-contact flags when it has them (MVNX v4
`footContacts`: a foot is down when its heel or its toe is) and
`ContactConfig.use_source_contacts`, else from each foot's height above the
lower foot (`foot_lift`: heights relative to the start frame) and speed,
with hysteresis: a foot in contact is lifted once higher than
`lift_height_m`, a lifted foot is down again when lower than
`touch_height_m` and slower than `touch_speed_m_s`. A new mode is reported
once it held `min_dwell_s`; no foot down keeps the previous mode.
`update_contact` is one step of the detector on the immutable
`ContactState`. The mapper reports the mode (its `contact_mode` port); the
support phase manager acts on it.
"""

import math
from dataclasses import dataclass, field
from typing import Optional

import numpy as np

from .com import foot_heights
from .numeric import row_norms

__all__ = ["CONTACT_MODE_NAMES", "DOUBLE_SUPPORT", "LEFT_SUPPORT", "RIGHT_SUPPORT",
           "ContactConfig", "ContactState", "foot_lift", "mode_of", "update_contact"]

# contact_mode output values
DOUBLE_SUPPORT, LEFT_SUPPORT, RIGHT_SUPPORT = 0, 1, 2
CONTACT_MODE_NAMES = ("double", "left", "right")


@dataclass
class ContactConfig:
    """Contact-mode detection.

    use_source_contacts: use the frame's foot_contacts when present.
    lift_height_m: a foot in contact is lifted once it is this high [m]
      above the lower foot (heights relative to the start frame).
    touch_height_m, touch_speed_m_s: a lifted foot is in contact again when
      lower than this [m] and slower than this [m/s] (hysteresis).
    min_dwell_s: a new mode must hold this long [s] before it is reported.
    """

    use_source_contacts: bool = True
    lift_height_m: float = 0.04
    touch_height_m: float = 0.02
    touch_speed_m_s: float = 0.3
    min_dwell_s: float = 0.15


@dataclass(frozen=True)
class ContactState:
    """Contact detector memory. in_contact: (left, right); mode: reported;
    candidate: the mode the feet show now, since candidate_since [s];
    p_last, t_last: last stand-in positions (2, 3) [m] and their time [s];
    speed: (2,) foot speeds [m/s]."""

    in_contact: tuple[bool, bool] = (True, True)
    mode: int = DOUBLE_SUPPORT
    candidate: int = DOUBLE_SUPPORT
    candidate_since: float = 0.0
    p_last: Optional[np.ndarray] = None
    t_last: float = -math.inf
    speed: np.ndarray = field(default_factory=lambda: np.zeros(2))


def mode_of(in_contact: tuple[bool, bool], previous: int) -> int:
    """Support mode shown by the feet; no foot down keeps `previous`."""
    left, right = in_contact
    if left and right:
        return DOUBLE_SUPPORT
    if left:
        return LEFT_SUPPORT
    if right:
        return RIGHT_SUPPORT
    return previous


def update_contact(state: ContactState, cfg: ContactConfig, t: float,
                   p_feet: np.ndarray, lift: np.ndarray,
                   source_contacts: Optional[np.ndarray]) -> ContactState:
    """One detector step at frame time t [s]. p_feet: (2, 3) stand-ins [m];
    lift: (2,) foot heights above the lower foot [m]; source_contacts: (4,)
    flags (FOOT_CONTACT_NAMES order) or None."""
    speed = state.speed
    if state.p_last is not None and t > state.t_last:
        speed = row_norms(p_feet - state.p_last) / (t - state.t_last)
    if source_contacts is not None and cfg.use_source_contacts:
        f = np.asarray(source_contacts, dtype=bool)
        contact = (bool(f[0] or f[1]), bool(f[2] or f[3]))
    else:
        contact = tuple(
            (h <= cfg.lift_height_m) if was else
            (h < cfg.touch_height_m and v < cfg.touch_speed_m_s)
            for was, h, v in zip(state.in_contact, lift, speed))
    cand = mode_of(contact, state.candidate)
    since = state.candidate_since
    if cand != state.candidate or t < since:
        since = t
    mode = state.mode
    if cand != mode and t - since >= cfg.min_dwell_s:
        mode = cand
    return ContactState(in_contact=contact, mode=mode, candidate=cand,
                        candidate_since=since, p_last=np.array(p_feet, dtype=float),
                        t_last=t, speed=np.asarray(speed, dtype=float))


def foot_lift(p_WS: np.ndarray, foot_z_start: np.ndarray) -> np.ndarray:
    """(2,) left, right foot height [m] above the lower foot, both relative
    to their start heights foot_z_start (2,) [m] (foot_heights of the start
    frame); p_WS: (23, 3) segment positions [m]."""
    lift = (foot_heights(p_WS) - foot_z_start)
    return lift - lift.min()
