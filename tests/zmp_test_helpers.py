"""Shared pieces of the ZMP corrector tests: iCub-sized support polygons,
CoM references, LIPM quantities and the QP's exact solution (an
enumeration oracle), recomputed independently of icub_teleop.balance."""

from __future__ import annotations

import numpy as np

from icub_teleop.balance.correction import CorrectorState, ZmpCorrection
from icub_teleop.balance.corrector import ZmpCorrectorConfig
from icub_teleop.errors import DegeneratePolygonError
from icub_teleop.geometry.polygon import (
    SupportPolygon,
    convex_hull,
    rect_corners,
    shrink,
)

T = 0.004  # controller period [s]
G = 9.81
H_COM = 0.48  # iCub CoM height [m]
FOOT = (0.12, 0.05)  # iCub sole length x width [m]
HALF_STANCE = 0.07  # feet centres at y = ±0.07 m


def double_support(yaw_deg: float = 0.0) -> SupportPolygon:
    """Both feet, toes turned out by yaw_deg (left +yaw, right −yaw)."""
    yaw = np.deg2rad(yaw_deg)
    return convex_hull(np.vstack([rect_corners([0.0, HALF_STANCE], FOOT, yaw),
                                  rect_corners([0.0, -HALF_STANCE], FOOT, -yaw)]))


def single_support(yaw_deg: float = 10.0) -> SupportPolygon:
    """The left foot alone, turned by yaw_deg."""
    return convex_hull(rect_corners([0.0, HALF_STANCE], FOOT, np.deg2rad(yaw_deg)))


POLYGONS = {
    "double_aligned": double_support(0.0),
    "double_rotated_20deg": double_support(20.0),
    "single_left": single_support(10.0),
}


def desired_zmp(D: np.ndarray, h: np.ndarray | float, T: float = T, g: float = G) -> np.ndarray:
    """The LIPM ZMP the corrector sees on each tick n of the desired D (N, 2),
    the reference at rest on D[0] before tick 0:
    p_n = D[n−1] − (h_n/g)(D[n] − 2 D[n−1] + D[n−2])/T² (D[−1] = D[−2] = D[0])."""
    X = np.vstack([D[:1], D[:1], D])
    hh = np.broadcast_to(np.asarray(h, float), (D.shape[0],))[:, None]
    return X[1:-1] - hh / g * (X[2:] - 2 * X[1:-1] + X[:-2]) / T**2


def capture_point(D: np.ndarray, h: np.ndarray | float, T: float = T, g: float = G) -> np.ndarray:
    """The discrete capture point c + β v the desired reaches at the end of
    each tick n (c = D[n], v = (D[n] − D[n−1])/T), β the positive root of
    k β² + k T β − T = 0 (k = T g / h_n)."""
    X = np.vstack([D[:1], D])
    c = X[1:]
    v = (X[1:] - X[:-1]) / T
    hh = np.broadcast_to(np.asarray(h, float), (D.shape[0],))
    beta = np.array([max(np.roots([k, k * T, -T]).real) for k in T * g / hh])
    return c + beta[:, None] * v


def corrected_zmp(C: np.ndarray, c0: np.ndarray, h: np.ndarray | float,
                  T: float = T, g: float = G) -> np.ndarray:
    """LIPM ZMP of the corrected positions C (N, 2) by centred second
    differences, the reference at rest on c0 before the first tick."""
    X = np.vstack([c0, c0, C])
    hh = np.broadcast_to(np.asarray(h, float), (C.shape[0],))[:, None]
    return X[1:-1] - hh / g * (X[2:] - 2 * X[1:-1] + X[:-2]) / T**2


def solve_qp2_exact(Q: np.ndarray, q: np.ndarray, G: np.ndarray, h: np.ndarray,
                    feas_tol: float = 1e-12) -> tuple[np.ndarray, tuple[int, ...]]:
    """The tests' oracle: exact min ½xᵀQx + qᵀx s.t. G x ≤ h for x ∈ R², Q ≻ 0.

    Enumerates every active set of size 0, 1, 2 (vectorised) and returns the
    feasible candidate of least cost (the optimum is one of them) and its
    active rows. Raises ValueError if no candidate is feasible.
    """
    Q = np.asarray(Q, float)
    q = np.asarray(q, float)
    G = np.asarray(G, float)
    h = np.asarray(h, float)
    keep = np.linalg.norm(G, axis=1) > 0
    idx = np.flatnonzero(keep)
    G, h = G[keep], h[keep]
    m = G.shape[0]
    Qi = np.linalg.inv(Q)
    x_unc = -Qi @ q
    # Singles: x = x_unc − Q⁻¹g (g·x_unc − h)/(gᵀQ⁻¹g).
    QiG = G @ Qi.T  # rows Q⁻¹ g_i
    mu = (G @ x_unc - h) / np.einsum("ij,ij->i", G, QiG)
    X1 = x_unc[None, :] - mu[:, None] * QiG
    # Pairs: the vertex of rows i, j (Cramer), skipping parallel rows.
    i, j = np.triu_indices(m, k=1)
    det = G[i, 0] * G[j, 1] - G[i, 1] * G[j, 0]
    ok = np.abs(det) > 1e-12
    i, j, det = i[ok], j[ok], det[ok]
    X2 = np.column_stack([(h[i] * G[j, 1] - G[i, 1] * h[j]) / det,
                          (G[i, 0] * h[j] - h[i] * G[j, 0]) / det])
    X = np.vstack([x_unc[None, :], X1, X2])
    sets: list[tuple[int, ...]] = [()] + [(int(idx[k]),) for k in range(m)] + \
        [(int(idx[a]), int(idx[b])) for a, b in zip(i, j)]
    scale = 1.0 + (np.max(np.abs(h)) if m else 0.0)
    feas = np.all(X @ G.T <= h[None, :] + feas_tol * scale, axis=1)
    if not np.any(feas):
        raise ValueError("QP infeasible: no point satisfies G x <= h")
    cost = 0.5 * np.einsum("ij,jk,ik->i", X, Q, X) + X @ q
    cost[~feas] = np.inf
    k = int(np.argmin(cost))
    return X[k].copy(), sets[k]


def run(cfg: ZmpCorrectorConfig, D: np.ndarray, poly: SupportPolygon | None,
        h: np.ndarray | float = H_COM, measured_v: np.ndarray | None = None
        ) -> tuple[ZmpCorrection, list[CorrectorState]]:
    """Tick a ZmpCorrection along D; returns it and the states after each tick."""
    corr = ZmpCorrection(cfg)
    hh = np.broadcast_to(np.asarray(h, float), (D.shape[0],))
    s = corr.initial_state(D[0])
    out = []
    for n, d in enumerate(D):
        m = np.r_[0.0, 0.0, hh[n], 0.0, 0.0, 0.0]
        s = corr.tick(s, d, m, poly)
        out.append(s)
    return corr, out


def stack(states: list[CorrectorState], name: str) -> np.ndarray:
    return np.array([getattr(s, name) for s in states])


def min_jerk_path(waypoints: np.ndarray, durations: np.ndarray, t0: float = 0.5,
                  tail: float = 1.0) -> np.ndarray:
    """(N, 2) samples every T of rest, min-jerk moves through waypoints
    (starting from waypoints[0]), and rest."""
    segs = [np.repeat(waypoints[:1], int(round(t0 / T)), axis=0)]
    for a, b, dur in zip(waypoints[:-1], waypoints[1:], durations):
        n = max(2, int(round(dur / T)))
        s = np.linspace(0.0, 1.0, n + 1)[1:]
        w = 10 * s**3 - 15 * s**4 + 6 * s**5
        segs.append(a + w[:, None] * (b - a))
    segs.append(np.repeat(waypoints[-1:], int(round(tail / T)), axis=0))
    return np.vstack(segs)


def hip_roll_reference(amplitude_m: float, duration_s: float = 6.0,
                       period_s: float = 2.6) -> np.ndarray:
    """Lateral sway ±amplitude about the stance centre, faded in over 1 s."""
    t = np.arange(0.0, duration_s, T)
    return np.c_[0.0 * t, amplitude_m * np.sin(2 * np.pi * t / period_s) * np.minimum(t, 1.0)]


def fall_back_reference(behind_heels_m: float = 0.08, duration_s: float = 4.0) -> np.ndarray:
    """The CoM drifts backwards past the heels (x = −0.06 m) and stays there."""
    t = np.arange(0.0, duration_s, T)
    r = np.clip((t - 0.5) / 1.2, 0.0, 1.0)
    x_end = -(FOOT[0] / 2 + behind_heels_m)
    return np.c_[x_end * (3 * r**2 - 2 * r**3), 0.0 * t]


def synthetic_reference(name: str, lateral_gain: float = 1.0) -> np.ndarray | None:
    """The synthetic operator's CoM (icub_teleop.motion.synthetic) mapped
    onto the robot: ground offset from the mid-feet point, scaled by the
    ratio of the half stances (robot 0.07 m / human), lateral offsets times
    lateral_gain, resampled every T with a cubic spline. None if the module
    is not available."""
    try:
        from icub_teleop.motion.model import SEGMENT_INDEX
        from icub_teleop.motion.synthetic import make_motion
    except ImportError:
        return None
    from scipy.interpolate import CubicSpline

    m = make_motion(name)
    lf = m.p_WS[0, SEGMENT_INDEX["LeftFoot"], :2]
    rf = m.p_WS[0, SEGMENT_INDEX["RightFoot"], :2]
    mid = 0.5 * (lf + rf)
    scale = HALF_STANCE / (0.5 * np.linalg.norm(lf - rf))
    off = (m.p_WCoM[:, :2] - mid) * scale
    off[:, 1] *= lateral_gain
    t = np.arange(m.t[0], m.t[-1], T)
    return CubicSpline(m.t, off, axis=0)(t)


def shrunk(poly: SupportPolygon, cfg: ZmpCorrectorConfig) -> tuple[SupportPolygon, SupportPolygon]:
    """(ZMP polygon, capture polygon) of a config: the capture margin is
    halved until the polygon keeps some area (narrow single support)."""
    P = shrink(poly, cfg.margin_m)
    m = cfg.capture_margin_m
    while m >= 5e-4:
        try:
            return P, shrink(P, m)
        except DegeneratePolygonError:
            m /= 2
    return P, P


def zmp_test_config(**kw):
    """The corrector configuration these tests were designed around: a 2 cm
    margin all round. (The shipped default, 4 cm fore-aft and 5.5 cm
    sideways, is for the closed loop on iCub: it leaves no area of a single
    6 cm wide sole, which several tests here use.)"""
    kw.setdefault("margin_m", 0.02)
    kw.setdefault("margin_y_m", -1.0)
    return ZmpCorrectorConfig(**kw)
