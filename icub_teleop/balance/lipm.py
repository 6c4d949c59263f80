"""The linear inverted pendulum (LIPM) of the paper's eq. (12), discretised
the way the ZMP corrector integrates it, and its divergent component.

Eq. (12), per horizontal axis, with c the CoM and p the ZMP on the ground
plane [m], h the pendulum height [m] and g gravity [m/s²]:

    c̈ = (g / h) (c − p)

Discretisation over one controller period T [s], LIPM gain k = T g / h
[1/s], semi-implicit Euler (the position uses the new velocity):

    v⁺ = v + k (c − p)          the constraint of eq. (13)
    c⁺ = c + T v⁺

so the LIPM ZMP of any sampled CoM trajectory is the centred second
difference  p_n = c_{n−1} − (h/g)(c_n − 2 c_{n−1} + c_{n−2}) / T²
(:func:`lipm_zmp_from_positions`): exactly what the corrector solved for on
tick n.

Discrete divergent component of motion (DCM, capture point): ξ = c + β v
with β the positive root of k β² + k T β − T = 0 evolves as
ξ⁺ = λ ξ − (λ − 1) p with λ = 1 + (T + β) k (:func:`dcm_coefficients`);
β → sqrt(h/g) and λ → 1 + T sqrt(g/h) as T → 0. The ZMP p = ξ keeps ξ
still, so a capture point inside the support polygon can always be held.

Plain numpy on (2,) arrays (or (N, 2) for the sampled trajectory), world xy.
"""

import math

import numpy as np

__all__ = ["dcm_coefficients", "lipm_gain", "lipm_step", "lipm_zmp", "lipm_zmp_from_positions"]


def lipm_gain(period_s: float, gravity_mps2: float, h_m: float) -> float:
    """k = T g / h [1/s]."""
    return period_s * gravity_mps2 / h_m


def lipm_step(p_CoM: np.ndarray, v_CoM: np.ndarray, p_Zmp: np.ndarray,
              k: float, period_s: float) -> tuple[np.ndarray, np.ndarray]:
    """One tick: v⁺ = v + k (c − p), c⁺ = c + T v⁺. Returns (c⁺, v⁺) [m, m/s]."""
    v_next = v_CoM + k * (p_CoM - p_Zmp)
    return p_CoM + period_s * v_next, v_next


def lipm_zmp(p_CoM: np.ndarray, v_CoM: np.ndarray, v_next: np.ndarray, k: float) -> np.ndarray:
    """The ZMP [m] that takes velocity v_CoM to v_next in one tick."""
    return p_CoM - (v_next - v_CoM) / k


def lipm_zmp_from_positions(p_CoM: np.ndarray, period_s: float, gravity_mps2: float,
                            h_m: float | np.ndarray) -> np.ndarray:
    """LIPM ZMP (N−2, 2) [m] of sampled CoM positions (N, 2) [m].

    Row n is the ZMP acting between samples n and n+2 (centred at n+1):
    c_{n+1} − (h/g)(c_{n+2} − 2 c_{n+1} + c_n)/T². h (scalar or (N−2,)) [m].
    """
    c = np.asarray(p_CoM, dtype=float)
    acc = (c[2:] - 2.0 * c[1:-1] + c[:-2]) / period_s**2
    h = np.asarray(h_m, dtype=float).reshape(-1, 1) if np.ndim(h_m) else h_m
    return c[1:-1] - h / gravity_mps2 * acc


def dcm_coefficients(period_s: float, k: float) -> tuple[float, float]:
    """(β [s], λ) of the discrete capture point ξ = c + β v, ξ⁺ = λ ξ − (λ−1) p.

    β solves k β² + k T β − T = 0 (β → sqrt(h/g) as T → 0); λ = 1 + (T + β) k.
    """
    T = period_s
    beta = (-k * T + math.sqrt(k * k * T * T + 4.0 * k * T)) / (2.0 * k)
    return beta, 1.0 + (T + beta) * k
