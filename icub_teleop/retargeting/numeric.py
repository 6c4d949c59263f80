"""Small array helpers the retargeting modules share: angle wrapping and
row norms.

`wrap_angle` maps angles [rad] into (-pi, pi]: pi - mod(pi - a, 2 pi).
`wrap_angle_float` is the same on one Python float (float % is np.mod's
algorithm: fmod, then the divisor's sign, so the same bits), `row_norms` the
Euclidean norm of each row of an (N, k) array by np.linalg.norm's own
formula (sqrt of the row sums of x * x, the same bits) without its per-call
overhead; both are used once per sample.
"""

import math

import numpy as np

__all__ = ["row_norms", "wrap_angle", "wrap_angle_float"]


def wrap_angle(a):
    """Angles [rad] wrapped into (-pi, pi]."""
    return np.pi - np.mod(np.pi - np.asarray(a, dtype=float), 2.0 * np.pi)


def row_norms(x: np.ndarray) -> np.ndarray:
    """np.linalg.norm(x, axis=1) of a real (N, k) array, by its own formula
    (sqrt of the row sums of x * x: the same bits) without its overhead."""
    return np.sqrt(np.add.reduce(x * x, axis=1))


def wrap_angle_float(a: float) -> float:
    """wrap_angle of one angle [rad] on Python floats: float % is np.mod's
    algorithm (fmod, then the divisor's sign), so the same bits."""
    return math.pi - (math.pi - a) % (2.0 * math.pi)
