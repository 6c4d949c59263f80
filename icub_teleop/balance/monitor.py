"""BalanceMonitor: what the feet and the CoM are doing, from the plant.

At a fixed period it reads the plant state and contact results and latches:
- the centre of pressure of the feet's contact forces, p_WCoP (xy) [m],
- the support polygon: convex hull of the sole corner points that carry a
  normal force above a threshold (None when fewer than three corners do);
  this is the physical criterion the runs are judged by,
- the feet polygon: hull of the whole soles of the stance feet of the
  planned contact mode (input `contact_mode`; unconnected: of the feet that
  touch the ground), made again only when a corner moved 0.1 mm from where
  it was when the hull was made (polygon.HeldHull). This is what the ZMP corrector plans with: it does not
  collapse when a foot rocks onto an edge or unloads, which would otherwise
  close a loop (polygon shrinks to one foot -> CoM kept over that foot ->
  the other foot stays unloaded),
- the CoM position and velocity, p_WCoM, v_WCoM [m, m/s],
- the ZMP of the measured CoM motion under the LIPM,
  p_WZmp = p_CoM - (h / g) a_CoM, with a_CoM a low-passed finite difference,
- the centroidal angular momentum L_WCoM (about the CoM, world frame)
  [kg m²/s] and the ZMP shift its rate makes, which the LIPM leaves out:
  with the multibody ZMP on flat ground
      p_x = c_x − h ẍ/(g + z̈) − L̇_y/(m (g + z̈)),
      p_y = c_y − h ÿ/(g + z̈) + L̇_x/(m (g + z̈)),
  zmp_angular_offset = (−L̇_y, L̇_x)/(m g) [m], L̇ the finite difference of
  L over the period, the shift low-passed at angular_offset_filter_hz (z̈
  left out as in the LIPM). Its L is the plant's (angular_offset_source
  "measured") or that of the controller's model configuration and its
  step (input `reference_configuration`, "reference"); L_WCoM is always
  the plant's. The ZMP corrector can keep p + shift in the polygon
  (ZmpCorrectorConfig.angular_momentum_offset),
- each foot's tilt [rad] (angle of its sole normal from world z) and slip [m]
  (horizontal displacement of its sole origin from the start),
- a latched `fell` flag: the base dropped more than fall_base_drop_m below its
  start height, or a foot tilted past fall_foot_tilt_deg.
"""

import math
from dataclasses import dataclass
from typing import Optional

import numpy as np
from pydrake.common.value import Value
from pydrake.multibody.plant import ContactResults, MultibodyPlant
from pydrake.systems.framework import BasicVector, LeafSystem

from ..errors import BalanceConfigError, DegeneratePolygonError
from ..geometry import polygon
from ..robot.icub import IcubModel

__all__ = ["MAX_POLYGON_VERTICES", "SLICES", "STATE_SIZE", "BalanceConfig", "BalanceMonitor",
           "angular_zmp_shift", "low_pass"]

GRAVITY = 9.81

# Layout of the discrete state / `balance` output vector.
_FIELDS = (
    ("p_WCoP", 2), ("p_WCoM", 3), ("v_WCoM", 3), ("p_WZmp_lipm", 2),
    ("a_WCoM_filtered", 2), ("foot_tilt", 2), ("foot_slip", 2),
    ("base_height", 1), ("fell", 1), ("num_contacts", 1), ("normal_force", 1),
    ("polygon_margin_cop", 1), ("polygon_margin_zmp", 1),
    ("L_WCoM", 3), ("zmp_angular_offset", 2),
)
MAX_POLYGON_VERTICES = 8
SLICES = {}
_i = 0
for _name, _n in _FIELDS:
    SLICES[_name] = slice(_i, _i + _n)
    _i += _n
STATE_SIZE = _i


@dataclass
class BalanceConfig:
    """BalanceMonitor settings: when the robot counts as fallen, the filters
    of the measured ZMP and of the angular momentum's ZMP shift."""

    period_s: float = 0.004
    # base below its start height by this much: deeper than any squat the
    # retargeting may command (base height_range_m goes down to -0.30 m)
    fall_base_drop_m: float = 0.35
    fall_foot_tilt_deg: float = 20.0  # a foot tilted past this
    contact_force_threshold_n: float = 1.0  # a corner point is "in contact" above it
    lipm_zmp_filter_hz: float = 20.0  # low-pass of the measured-CoM LIPM ZMP
    angular_offset_filter_hz: float = 20.0  # low-pass of the angular momentum's ZMP shift
    # the shift's L: "measured" (the plant's) or "reference" (the
    # controller's model configuration, input reference_configuration)
    angular_offset_source: str = "measured"
    kinematic_contact_height_m: float = 0.005  # kinematic mode: corner "in contact" below

    def validate(self) -> None:
        """Raises BalanceConfigError naming a bad field."""
        if self.angular_offset_source not in ("measured", "reference"):
            raise BalanceConfigError(
                f"BalanceConfig.angular_offset_source: {self.angular_offset_source!r} not in "
                "['measured', 'reference']")


class BalanceMonitor(LeafSystem):
    """Inputs: `plant_state` (q, v), `contact_results` (abstract).
    Outputs: `balance` (vector, see SLICES), `p_WCoP`, `com_state` (6:
    p_WCoM, v_WCoM), `p_WZmp_lipm`, `zmp_angular_offset` (2, module
    docstring), `foot_tilt_slip` (4: tilts [rad] l, r,
    slips [m] l, r), `fell`, `support_polygon` (abstract
    Optional[SupportPolygon]), `feet_polygon` (abstract: hull of the whole
    sole rectangles of the feet touching the ground — the ZMP corrector's
    polygon, robust to a foot rocking on an edge), `support_polygon_vertices` (16, NaN-padded,
    for logs), `contact_mask` (8: sole corners in contact, l then r)."""

    def __init__(self, plant: MultibodyPlant, icub: IcubModel, config: BalanceConfig,
                 scene_graph=None):
        super().__init__()
        config.validate()
        self.set_name("balance_monitor")
        self._plant = plant
        self._icub = icub
        self._cfg = config
        self._ctx = plant.CreateDefaultContext()
        inst = icub.model_instance
        self._soles = [plant.GetFrameByName(n, inst) for n in icub.sole_frame_names]
        self._base = plant.GetBodyByName(icub.base_body_name, inst)
        self._foot_bodies = [s.body().index() for s in self._soles]
        self._foot_of = {int(b): k for k, b in enumerate(self._foot_bodies)}  # body -> foot
        self._alpha = 1.0 - np.exp(-2 * np.pi * config.lipm_zmp_filter_hz * config.period_s)
        self._alpha_L = 1.0 - np.exp(-2 * np.pi * config.angular_offset_filter_hz
                                     * config.period_s)
        self._mg = plant.CalcTotalMass(self._ctx) * GRAVITY  # [N]

        nx = plant.num_multibody_states()
        self._state_in = self.DeclareVectorInputPort("plant_state", nx)
        self._contacts_in = self.DeclareAbstractInputPort(
            "contact_results", Value(ContactResults()))
        # optional: the planned contact mode (0 double, 1 left, 2 right
        # support, from the retargeting mapper) selects the feet of
        # `feet_polygon`; unconnected, the feet touching the ground do.
        self._mode_in = self.DeclareVectorInputPort("contact_mode", 1)
        self._ref_in = self.DeclareVectorInputPort("reference_configuration",
                                                   plant.num_positions())
        self._ctx_ref = plant.CreateDefaultContext()
        # the reference's previous configuration and angular momentum
        self._ref_prev = self.DeclareDiscreteState(plant.num_positions() + 4)
        self._x = self.DeclareDiscreteState(STATE_SIZE)
        self._poly = self.DeclareAbstractState(Value[object](None))
        # the feet polygon held while the corners move less than 0.1 mm
        self._feet_hull = self.DeclareAbstractState(Value[object](polygon.HeldHull()))
        self._mask = self.DeclareDiscreteState(8)
        # start poses of the soles (xy of origin), base height; set at init
        self._start = self.DeclareDiscreteState(5)
        self.DeclareInitializationUnrestrictedUpdateEvent(self._initialize)
        self.DeclarePeriodicUnrestrictedUpdateEvent(config.period_s, 0.0, self._update)

        self.DeclareStateOutputPort("balance", self._x)
        self.DeclareStateOutputPort("contact_mask", self._mask)
        for name in ("p_WCoP", "p_WZmp_lipm", "zmp_angular_offset"):
            self.DeclareVectorOutputPort(name, 2, self._slice_output(name),
                                         {self.all_state_ticket()})
        self.DeclareVectorOutputPort(
            "com_state", 6,
            lambda ctx, out: out.SetFromVector(np.concatenate([
                self._get(ctx, "p_WCoM"), self._get(ctx, "v_WCoM")])),
            {self.all_state_ticket()})
        self.DeclareVectorOutputPort(
            "foot_tilt_slip", 4,
            lambda ctx, out: out.SetFromVector(np.concatenate([
                self._get(ctx, "foot_tilt"), self._get(ctx, "foot_slip")])),
            {self.all_state_ticket()})
        self.DeclareVectorOutputPort("fell", 1, self._slice_output("fell"),
                                     {self.all_state_ticket()})
        self.DeclareAbstractOutputPort(
            "feet_polygon", lambda: Value[object](None),
            lambda ctx, out: out.set_value(
                ctx.get_abstract_state(self._feet_hull).get_value().polygon),
            {self.all_state_ticket()})
        self.DeclareVectorOutputPort(
            "support_polygon_vertices", 2 * MAX_POLYGON_VERTICES, self._calc_vertices,
            {self.all_state_ticket()})
        self.DeclareAbstractOutputPort(
            "support_polygon", lambda: Value[object](None),
            lambda ctx, out: out.set_value(ctx.get_abstract_state(self._poly).get_value()),
            {self.all_state_ticket()})

    def _calc_vertices(self, ctx, out: BasicVector):
        """Polygon vertices x0 y0 x1 y1 ... (CCW), NaN-padded, for logging."""
        v = np.full(2 * MAX_POLYGON_VERTICES, np.nan)
        poly = ctx.get_abstract_state(self._poly).get_value()
        if poly is not None:
            V = np.asarray(poly.vertices)[:MAX_POLYGON_VERTICES]
            v[:V.size] = V.ravel()
        out.SetFromVector(v)

    def _get(self, ctx, name):
        return ctx.get_discrete_state(self._x).value()[SLICES[name]]

    def _slice_output(self, name):
        def calc(ctx, out: BasicVector):
            out.SetFromVector(self._get(ctx, name))
        return calc

    # ---- events ---------------------------------------------------------
    def _kinematics(self, context):
        x = self._state_in.Eval(context)
        self._plant.SetPositionsAndVelocities(self._ctx, x)

    def _initialize(self, context, state):
        self._kinematics(context)
        p = [s.CalcPoseInWorld(self._ctx).translation() for s in self._soles]
        h = self._base.EvalPoseInWorld(self._ctx).translation()[2]
        state.get_mutable_discrete_state(self._start).set_value(
            [p[0][0], p[0][1], p[1][0], p[1][1], h])
        self._update(context, state, first=True)

    def _update(self, context, state, first: bool = False):
        plant, ctx, cfg = self._plant, self._ctx, self._cfg
        self._kinematics(context)
        x = state.get_mutable_discrete_state(self._x).get_mutable_value()
        prev = x.copy()
        start = state.get_discrete_state().get_vector(self._start).value()

        p_WCoM = plant.CalcCenterOfMassPositionInWorld(ctx)
        v_WCoM = plant.CalcCenterOfMassTranslationalVelocityInWorld(ctx)
        x[SLICES["p_WCoM"]] = p_WCoM
        x[SLICES["v_WCoM"]] = v_WCoM
        # xy CoM acceleration [m/s^2]: the low-passed finite difference of
        # v_WCoM; the LIPM ZMP p_CoM - (h / g) a (on Python floats, per axis
        # the same operations as on the arrays)
        if first:
            a = [0.0, 0.0]
        else:
            a = [a_prev + self._alpha * ((v - v_prev) / cfg.period_s - a_prev)
                 for v, v_prev, a_prev in zip(v_WCoM[:2].tolist(),
                                              prev[SLICES["v_WCoM"]][:2].tolist(),
                                              prev[SLICES["a_WCoM_filtered"]].tolist())]
        x[SLICES["a_WCoM_filtered"]] = a
        h_over_g = max(float(p_WCoM[2]), 1e-3) / GRAVITY
        x[SLICES["p_WZmp_lipm"]] = [p - h_over_g * a_i for p, a_i in zip(p_WCoM[:2].tolist(), a)]
        # the angular momentum's ZMP shift (−L̇_y, L̇_x)/(m g), low-passed
        L = plant.CalcSpatialMomentumInWorldAboutPoint(ctx, p_WCoM).rotational()
        x[SLICES["L_WCoM"]] = L
        L_prev = None if first else prev[SLICES["L_WCoM"]]
        if cfg.angular_offset_source == "reference":
            L, L_prev = self._reference_momentum(context, state)
        x[SLICES["zmp_angular_offset"]] = (
            [0.0, 0.0] if L_prev is None else
            low_pass(prev[SLICES["zmp_angular_offset"]].tolist(),
                     angular_zmp_shift(L, L_prev, cfg.period_s, self._mg), self._alpha_L))

        corners_in_contact, mask = [], np.zeros(8)
        X_WS = [s.CalcPoseInWorld(ctx) for s in self._soles]
        # tilt: the angle of the sole normal from world z; slip: |xy - start|
        # (sqrt of the dot product: np.linalg.norm of a vector, bit for bit)
        tilts = np.arccos([min(max(X.rotation().matrix()[2, 2], -1.0), 1.0)
                           for X in X_WS]).tolist()
        slips = []
        for k, X in enumerate(X_WS):
            d_xy = X.translation()[:2] - start[2 * k:2 * k + 2]
            slips.append(math.sqrt(d_xy.dot(d_xy)))
        x[SLICES["foot_tilt"]] = tilts
        x[SLICES["foot_slip"]] = slips

        # contact forces on the feet
        p_WC_all = [X.multiply(self._icub.p_SC.T).T for X in X_WS]  # (4,3) per foot
        corners_xy = [p_WC[:, :2].tolist() for p_WC in p_WC_all]
        if not self._contacts_in.HasValue(context):
            # kinematic mode (no contact model): the corners on the ground are
            # in contact; the CoP is the LIPM ZMP (the only estimate there is).
            for foot in range(2):
                for c in range(4):
                    if p_WC_all[foot][c, 2] < cfg.kinematic_contact_height_m:
                        mask[4 * foot + c] = 1
                        corners_in_contact.append(corners_xy[foot][c])
            f_total = self._mg
            m_xy = (f_total * x[SLICES["p_WZmp_lipm"]]).tolist()
        else:
            f_total, m_xy = self._feet_contacts(self._contacts_in.Eval(context), corners_xy,
                                                mask, corners_in_contact)
        x[SLICES["normal_force"]] = f_total
        x[SLICES["num_contacts"]] = len(corners_in_contact)
        x[SLICES["p_WCoP"]] = ([m / f_total for m in m_xy] if f_total > 1e-6
                               else p_WCoM[:2])
        poly: Optional[polygon.SupportPolygon] = None
        if len(corners_in_contact) >= 3:
            try:
                poly = polygon.convex_hull(np.array(corners_in_contact))
            except DegeneratePolygonError:
                poly = None
        for field_name, point in (("polygon_margin_cop", "p_WCoP"),
                                  ("polygon_margin_zmp", "p_WZmp_lipm")):
            x[SLICES[field_name]] = (float(polygon.signed_distance(poly, x[SLICES[point]]))
                                     if poly is not None else -np.inf)
        state.get_mutable_abstract_state(self._poly).set_value(poly)
        # the whole sole rectangles of the planned stance feet (or, without a
        # plan, of the feet touching the ground)
        if self._mode_in.HasValue(context):
            mode = int(round(float(self._mode_in.Eval(context)[0])))
            feet = {1: [0], 2: [1]}.get(mode, [0, 1])
        else:
            feet = [k for k in range(2) if mask[4 * k:4 * k + 4].any()]
        # held while no corner moved 0.1 mm: the same polygon object tick after
        # tick while the feet stand still, drifting by micrometres (its
        # consumers cache their shrinks on it)
        held = (polygon.HeldHull() if first
                else state.get_abstract_state(self._feet_hull).get_value())
        held = (held.update(np.concatenate([p_WC_all[k][:, :2] for k in feet])) if feet
                else polygon.HeldHull())
        state.get_mutable_abstract_state(self._feet_hull).set_value(held)
        state.get_mutable_discrete_state(self._mask).set_value(mask)

        h = self._base.EvalPoseInWorld(ctx).translation()[2]
        x[SLICES["base_height"]] = h
        fell = prev[SLICES["fell"]][0] > 0.5 and not first
        if h < start[4] - cfg.fall_base_drop_m or max(tilts) > np.radians(cfg.fall_foot_tilt_deg):
            fell = True
        x[SLICES["fell"]] = 1.0 if fell else 0.0

    def _reference_momentum(self, context, state) -> tuple[np.ndarray, np.ndarray | None]:
        """(L, L_prev) [kg m²/s] of the controller's model configuration
        (input reference_configuration) about its CoM: the velocity from its
        step over the period; L_prev None for the first two ticks (or when
        the input is not connected)."""
        if not self._ref_in.HasValue(context):
            return np.zeros(3), None
        plant, cr, T = self._plant, self._ctx_ref, self._cfg.period_s
        q = self._ref_in.Eval(context)
        nq = q.size
        # layout: q_prev (nq), ticks seen (1), L_prev (3)
        rp = state.get_mutable_discrete_state(self._ref_prev).get_mutable_value()
        seen = rp[nq]
        L, L_prev = np.zeros(3), None
        plant.SetPositions(cr, q)
        if seen >= 1:
            plant.SetVelocities(cr, plant.MapQDotToVelocity(cr, (q - rp[:nq]) / T))
            L = plant.CalcSpatialMomentumInWorldAboutPoint(
                cr, plant.CalcCenterOfMassPositionInWorld(cr)).rotational()
            if seen >= 2:
                L_prev = rp[nq + 1:].copy()
            rp[nq + 1:] = L
        rp[:nq] = q
        rp[nq] = min(seen + 1, 2)
        return L, L_prev

    def _feet_contacts(self, results: ContactResults, corners_xy: list, mask: np.ndarray,
                       corners_in_contact: list) -> tuple[float, list]:
        """The feet's point contacts in `results` (ones pushing the foot up):
        their total normal force f_total [N] and its moment arm sum
        m_xy = sum fz p_xy [N m] (the CoP is m_xy / f_total). A contact above
        the force threshold loads its foot's nearest sole corner (corners_xy:
        per foot the 4 corners' world xy [m]): marked in mask (8, l then r),
        its xy appended to corners_in_contact once. Python floats: the same
        arithmetic as the arrays, contact by contact."""
        threshold = self._cfg.contact_force_threshold_n
        f_total, m_x, m_y = 0.0, 0.0, 0.0
        for i in range(results.num_point_pair_contacts()):
            info = results.point_pair_contact_info(i)
            foot = self._foot_of.get(int(info.bodyB_index()))
            if foot is not None:
                fz = info.contact_force()[2]
            else:  # the foot is body A: the force on it is minus the one on B
                foot = self._foot_of.get(int(info.bodyA_index()))
                if foot is None:
                    continue
                fz = -info.contact_force()[2]
            if fz <= 0:
                continue
            p_x, p_y, _ = info.contact_point().tolist()
            fz = float(fz)
            f_total += fz
            m_x += fz * p_x
            m_y += fz * p_y
            if fz > threshold:
                c = _nearest(corners_xy[foot], p_x, p_y)
                if mask[4 * foot + c] == 0:
                    mask[4 * foot + c] = 1
                    corners_in_contact.append(corners_xy[foot][c])
        return f_total, [m_x, m_y]


def angular_zmp_shift(L: np.ndarray, L_prev: np.ndarray, dt: float, mg: float
                      ) -> list[float]:
    """The ZMP shift [m] of the centroidal angular momentum's rate,
    (−L̇_y, L̇_x)/(m g), with L̇ = (L − L_prev)/dt (L about the CoM, world
    frame [kg m²/s]; dt [s]; mg the weight [N])."""
    return [-(float(L[1]) - float(L_prev[1])) / (dt * mg),
            (float(L[0]) - float(L_prev[0])) / (dt * mg)]


def low_pass(y_prev: list[float], u: list[float], alpha: float) -> list[float]:
    """One step of the first-order filter y += alpha (u − y), per entry."""
    return [y + alpha * (ui - y) for y, ui in zip(y_prev, u)]


def _nearest(points_xy: list, x: float, y: float) -> int:
    """Index of the point [m] nearest to (x, y) [m], as np.argmin of the
    distances picks it: the first minimum (a NaN distance first of all)."""
    best, d_best = 0, math.inf
    for i, (px, py) in enumerate(points_xy):
        dx, dy = px - x, py - y
        d = math.sqrt(dx * dx + dy * dy)
        if d != d:
            return i
        if d < d_best:
            best, d_best = i, d
    return best
