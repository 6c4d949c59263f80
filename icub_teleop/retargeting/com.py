"""The CoM map, human -> iCub (the paper's eq. 4-7), and the feet it rests on.

Feet. The human's feet are the sole-centre stand-ins `foot_points()`: the
midpoint of the MVN Foot segment origin (the ankle joint, ~0.05 H above the
sole) and the Toe segment origin (the ball of the foot), projected on the
ground. The ankle alone sits at the back of the foot; the midpoint is
within ~1 cm of the middle of the sole, the point the robot's sole centre
stands for. The robot's feet are its sole-rectangle centres in the start
posture (`targets.RobotTargets.p_WSoles`).

CoM (`ComMap`). o is the human CoM's normalised position along the
left->right foot line (eq. 4: 0 at the left foot, 1 at the right), clamped
to `ComConfig.offset_range` and rebuilt on the robot's foot line (eq. 5).
The CoM's signed distance from that line along the forward normal (eq. 6)
is mapped from the human's back/forward range onto the robot's (eq. 7) and
clamped. The robot's range is where its support polygon (both sole
rectangles at the start posture, shrunk by the robot margins) crosses the
forward normal through the eq. (5) point; the human's comes from the config
(heel and toes behind/ahead of the ankle for a reference pelvis height,
scaled by the operator's), minus the measured ankle -> stand-in offset so
that it is relative to the same line. `ComConfig.orthogonal_reference =
"start"` anchors the map at the start instead (the start CoM maps onto the
robot's start CoM; same range ends). Points are world xy [m].
"""

import math
from dataclasses import dataclass, field

import numpy as np

from ..geometry import polygon
from ..motion.model import SEGMENT_INDEX

__all__ = ["ComConfig", "ComMap", "ORTHOGONAL_REFERENCES", "com_offset",
           "com_orthogonal_displacement", "foot_heights", "foot_points", "forward_normal",
           "human_com_range", "line_extent_in_polygon", "map_orthogonal_displacement",
           "map_orthogonal_displacement_from_start", "point_on_feet_line"]

ORTHOGONAL_REFERENCES = ("feet_line", "start")

_FOOT = (SEGMENT_INDEX["LeftFoot"], SEGMENT_INDEX["RightFoot"])
_TOE = (SEGMENT_INDEX["LeftToe"], SEGMENT_INDEX["RightToe"])
# index arrays (indexing by a list converts it on every call)
_FOOT_ROWS, _TOE_ROWS = np.array(_FOOT), np.array(_TOE)


@dataclass
class ComConfig:
    """CoM mapping (eq. 4-7).

    human_heel_back_m / human_toe_front_m: how far the operator's CoM may go
      behind / ahead of the ankle [m] (heel; ball of the foot) for a pelvis
      height of human_reference_pelvis_height_m (a 1.75 m person: 0.545 H);
      scaled by the operator's N-pose pelvis height when scale_human_range.
    robot_margin_m, robot_margin_y_m: the robot's support polygon is shrunk
      by these [m], fore-aft and sideways (world x, y: the polygon minus the
      box, as the ZMP corrector's margins; robot_margin_y_m < 0 uses
      robot_margin_m, a disc). The defaults are the ZMP corrector's margins
      (ZmpCorrectorConfig: margin_m, margin_y_m): the safe polygon is the
      corrector's ZMP polygon, where a CoM at rest is balanced by the
      corrector's own criterion (it passes one unchanged from its capture
      margin inside the boundary on, and moves one on the boundary by at
      most that margin); a larger safe polygon asks for CoMs the corrector
      never lets the robot reach.
    offset_range: o of eq. (4) is clamped to it (0 = left foot, 1 = right).
    orthogonal_reference: "feet_line": eq. (6)-(7) as in the paper, one
      linear map of [-back_H, forw_H] onto [-back_R, forw_R]; "start": the
      same ends, but the human's start displacement maps onto the robot's
      start CoM (piecewise linear), so the reference does not jump at the
      start when the operator's neutral CoM is not where the ranges put it.
    clamp: true keeps the reference inside the robot's safe polygon (o
      clamped to offset_range, o' of eq. 6 to [0, 1], the point projected
      onto the polygon shrunk by the robot margins); false is the paper's
      unclamped map: eq. (4)-(7) extrapolate linearly past the ranges' ends
      (the ends themselves unchanged), for ablations.
    """

    human_heel_back_m: float = 0.05
    human_toe_front_m: float = 0.15
    human_reference_pelvis_height_m: float = 0.954
    scale_human_range: bool = True
    robot_margin_m: float = 0.04  # fore-aft [m]
    robot_margin_y_m: float = 0.055  # sideways [m]; < 0: robot_margin_m
    offset_range: list[float] = field(default_factory=lambda: [0.0, 1.0])
    orthogonal_reference: str = "start"  # project default: no jump at the start
    clamp: bool = True


def foot_points(p_WS: np.ndarray) -> np.ndarray:
    """(2, 3) left, right sole-centre stand-ins [m]: midpoint of the MVN Foot
    (ankle) and Toe (ball of the foot) segment origins."""
    p = np.asarray(p_WS, dtype=float)
    return 0.5 * (p[_FOOT_ROWS] + p[_TOE_ROWS])


def foot_heights(p_WS: np.ndarray) -> np.ndarray:
    """(2,) left, right lowest point of Foot/Toe origins, z [m]."""
    p = np.asarray(p_WS, dtype=float)
    return np.minimum(p[_FOOT_ROWS, 2], p[_TOE_ROWS, 2])


def forward_normal(p_WL: np.ndarray, p_WR: np.ndarray) -> np.ndarray:
    """(2,) unit ground normal of the left->right foot line, pointing
    forward (the line direction turned +90 deg about z)."""
    u = np.asarray(p_WR, dtype=float)[:2] - np.asarray(p_WL, dtype=float)[:2]
    return _forward_normal_of(u)


def _forward_normal_of(u: np.ndarray) -> np.ndarray:
    """forward_normal of the (2,) left->right direction u [m]
    (math.sqrt(u.dot(u)) is np.linalg.norm's own formula)."""
    u = u / math.sqrt(u.dot(u))
    return np.array([-u[1], u[0]])


def _com_on_feet_line(p_WCoM: np.ndarray, p_WL: np.ndarray, p_WR: np.ndarray
                      ) -> tuple[float, float]:
    """(o of eq. 4, Delta_CoM of eq. 6 [m]): com_offset and
    com_orthogonal_displacement from one pass over the xy of the points."""
    l = np.asarray(p_WL, dtype=float)[:2]
    d = np.asarray(p_WR, dtype=float)[:2] - l
    c_l = np.asarray(p_WCoM, dtype=float)[:2] - l
    return float(c_l.dot(d) / d.dot(d)), float(c_l.dot(_forward_normal_of(d)))


def com_offset(p_WCoM: np.ndarray, p_WL: np.ndarray, p_WR: np.ndarray) -> float:
    """Eq. (4): normalised position o of the CoM ground projection along the
    feet line, 0 at the left foot, 1 at the right (xy of 3-D points used)."""
    return _com_on_feet_line(p_WCoM, p_WL, p_WR)[0]


def point_on_feet_line(o: float, p_WL: np.ndarray, p_WR: np.ndarray) -> np.ndarray:
    """Eq. (5): (2,) p_L + o (p_R - p_L) [m]."""
    l = np.asarray(p_WL, dtype=float)[:2]
    return l + o * (np.asarray(p_WR, dtype=float)[:2] - l)


def com_orthogonal_displacement(p_WCoM: np.ndarray, p_WL: np.ndarray,
                                p_WR: np.ndarray) -> float:
    """Delta_CoM of eq. (6): signed distance [m] of the CoM ground projection
    from the feet line, positive forward."""
    return _com_on_feet_line(p_WCoM, p_WL, p_WR)[1]


def map_orthogonal_displacement(delta_H: float, back_H: float, forw_H: float,
                                back_R: float, forw_R: float, clamp: bool = True
                                ) -> tuple[float, float]:
    """Eq. (6)-(7): the human's displacement delta_H in [-back_H, forw_H] [m]
    onto the robot's [-back_R, forw_R]; returns (o', Delta_CoM,R [m]) with o'
    clamped to [0, 1] (so the robot's stays in its range); clamp=False: the
    linear map extrapolated past the ends."""
    o2 = (delta_H + back_H) / (forw_H + back_H)
    if clamp:
        o2 = min(max(o2, 0.0), 1.0)
    return o2, o2 * (forw_R + back_R) - back_R


def map_orthogonal_displacement_from_start(
        delta_H: float, delta_H0: float, back_H: float, forw_H: float,
        delta_R0: float, back_R: float, forw_R: float, clamp: bool = True
        ) -> tuple[float, float]:
    """Eq. (6)-(7) anchored at the start: [-back_H, delta_H0, forw_H] onto
    [-back_R, delta_R0, forw_R], piecewise linear, clamped [m] (clamp=False:
    each piece extrapolated past its end). The starts are first pulled 1 % of
    the range inside it. Returns (o', Delta_CoM,R) with o' the robot's
    normalised position in its range."""
    eh, er = 0.01 * (forw_H + back_H), 0.01 * (forw_R + back_R)
    h0 = min(max(delta_H0, -back_H + eh), forw_H - eh)
    r0 = min(max(delta_R0, -back_R + er), forw_R - er)
    if delta_H >= h0:
        d = r0 + ((min(delta_H, forw_H) if clamp else delta_H) - h0) / (forw_H - h0) * (forw_R - r0)
    else:
        d = r0 - (h0 - (max(delta_H, -back_H) if clamp else delta_H)) / (h0 + back_H) * (r0 + back_R)
    return (d + back_R) / (forw_R + back_R), d


def line_extent_in_polygon(poly: polygon.SupportPolygon, p0: np.ndarray,
                           n: np.ndarray) -> tuple[float, float]:
    """(t_min, t_max) [m] such that p0 + t n is inside the polygon, n a unit
    direction; raises ValueError when the line misses the polygon."""
    An = poly.A @ n
    s = poly.b - poly.A @ p0
    lo, hi = -math.inf, math.inf
    for a, r in zip(An.tolist(), s.tolist()):
        if abs(a) < 1e-12:
            if r < 0:
                raise ValueError("the line misses the support polygon")
        elif a > 0:
            hi = min(hi, r / a)
        else:
            lo = max(lo, r / a)
    if not lo <= hi:
        raise ValueError("the line misses the support polygon")
    return lo, hi


def human_com_range(cfg: ComConfig, pelvis_height: float, foot_ahead_m: float
                    ) -> tuple[float, float]:
    """(back, forward) [m] of the human CoM relative to its feet line, for
    an operator whose N-pose pelvis stands pelvis_height [m] above the
    ground and whose stand-ins lie foot_ahead_m [m] ahead of the ankles."""
    c = cfg
    s = pelvis_height / c.human_reference_pelvis_height_m if c.scale_human_range else 1.0
    return s * c.human_heel_back_m + foot_ahead_m, s * c.human_toe_front_m - foot_ahead_m


class ComMap:
    """Eq. (4)-(7) onto one robot (see the module docstring).

    robot: targets.RobotTargets (its sole centres, support polygon and start
    CoM); cfg: ComConfig. safe_polygon: the support polygon shrunk by
    cfg.robot_margin_m (fore-aft) and robot_margin_y_m (sideways), inside
    which every output lies (with cfg.clamp).
    """

    def __init__(self, robot, cfg: ComConfig) -> None:
        self.config = cfg
        self.p_WCoM_start = robot.p_WCoM_start
        # robot feet line and its safe polygon
        self.p_WL_R, self.p_WR_R = robot.p_WSoles[0, :2], robot.p_WSoles[1, :2]
        self.n_R = forward_normal(self.p_WL_R, self.p_WR_R)
        self.safe_polygon = polygon.shrink(
            robot.support, cfg.robot_margin_m if cfg.robot_margin_y_m < 0
            else (cfg.robot_margin_m, cfg.robot_margin_y_m))
        self._safe_centroid = polygon.centroid(self.safe_polygon)

    def human_range(self, start) -> tuple[float, float]:
        """(back, forward) [m] of the human CoM relative to its feet line
        (human_com_range of the targets.HumanStart `start`)."""
        return human_com_range(self.config, start.pelvis_height, start.foot_ahead_m)

    def initial(self) -> tuple[np.ndarray, float]:
        """(p_WCoM_desired (2,) [m], o): the robot's start CoM projected into
        the safe polygon, and its eq. (4) offset."""
        o0 = com_offset(self.p_WCoM_start, self.p_WL_R, self.p_WR_R)
        p0 = polygon.project(self.safe_polygon, self.p_WCoM_start[:2])
        return p0, float(o0)

    def map(self, start, p_WCoM: np.ndarray, p_WFeet: np.ndarray
            ) -> tuple[np.ndarray, float, float]:
        """(p_WCoM_desired (2,) [m], o of eq. 4 clamped, o' of eq. 7) for the
        human CoM p_WCoM (3,) [m] over the stand-ins p_WFeet (2, 3) [m]
        (foot_points), start: the targets.HumanStart."""
        c = self.config
        o, delta_H = _com_on_feet_line(p_WCoM, p_WFeet[0], p_WFeet[1])  # eq. (4), (6)
        o_c = min(max(o, c.offset_range[0]), c.offset_range[1])
        p_line = point_on_feet_line(o_c, self.p_WL_R, self.p_WR_R)
        # unclamped (the paper's map): the ranges of eq. (7) are still those
        # through the clamped point; the point itself moves on past them
        p_line_raw = None if c.clamp else point_on_feet_line(o, self.p_WL_R, self.p_WR_R)
        if polygon.signed_distance(self.safe_polygon, p_line) < 0:
            # onto the polygon, then 1 um inside: on the boundary itself an
            # edge a few urad off parallel to n would bound the extent at t = 0
            p_line = polygon.project(self.safe_polygon, p_line)
            inward = self._safe_centroid - p_line
            p_line = p_line + 1e-6 * inward / max(math.sqrt(inward.dot(inward)), 1e-12)
        t_lo, t_hi = line_extent_in_polygon(self.safe_polygon, p_line, self.n_R)
        back_H, forw_H = self.human_range(start)
        if c.orthogonal_reference == "start":
            d_R0 = min(max(float((self.p_WCoM_start[:2] - p_line) @ self.n_R), t_lo), t_hi)
            o2, delta_R = map_orthogonal_displacement_from_start(
                delta_H, start.com_delta_m, back_H, forw_H, d_R0, -t_lo, t_hi, c.clamp)
        else:
            o2, delta_R = map_orthogonal_displacement(delta_H, back_H, forw_H, -t_lo, t_hi,
                                                      c.clamp)
        if c.clamp:
            p_com = p_line + delta_R * self.n_R
            if polygon.signed_distance(self.safe_polygon, p_com) < 0:  # rounding only
                p_com = polygon.project(self.safe_polygon, p_com)
        else:
            o_c = o
            p_com = p_line_raw + delta_R * self.n_R
        return np.asarray(p_com, dtype=float), float(o_c), float(o2)
