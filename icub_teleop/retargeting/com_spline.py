"""The CoM reference between the samples of a source slower than the mapper
ticks: a C1 quadratic B-spline on the samples' own time stamps.

Why: the ZMP corrector's LIPM (eq. 12-13) reads the reference's
acceleration over one tick T, c − (h/g)(c_{k+1} − 2 c_k + c_{k−1})/T²,
i.e. h/(g T²) ≈ 3000 m of ZMP per metre of second difference at T = 4 ms.
A reference held between samples (zero-order hold) has a second difference
of the whole sample step at every sample and minus it a tick later, so its
ZMP swings by metres whatever the operator does; a first-order hold still
jumps by the extrapolation error a Δ² at every sample. The curve below has,
over each sample interval, exactly the samples' own acceleration, so its
ZMP at any tick rate is the samples' (held over the interval).

Samples x_0, x_1, x_2 (oldest first) at stamps t_0 < t_1 < t_2, spacing
Δ = t_2 − t_1. On [t_1, t_2], s = (u − t_1)/Δ:

    c(u) = ½ (1 − s)² x_0 + (½ + s − s²) x_1 + ½ s² x_2

c(t_1) = (x_0 + x_1)/2, c(t_2) = (x_1 + x_2)/2; the velocity ramps
linearly from (x_1 − x_0)/(t_1 − t_0) to (x_2 − x_1)/Δ (continuous across
intervals for uniform stamps); the acceleration over the interval is the
second difference (x_2 − 2 x_1 + x_0)/Δ² (uniform stamps). The curve is a
convex combination of the three samples.

It is evaluated at u = now − D, D the largest age now − t_2 of the latest
sample seen at any tick (`com_delay`): the source's latency, its latch's
jitter and one sample interval, so that the interval containing u is the
latest one [t_1, t_2] while the samples keep coming: the reference is D +
Δ/2 behind the samples (1.5 intervals and two ticks for a recording
replayed at 100 Hz through the 4 ms latch). A sample that has not come by
u = t_2 continues the curve at its end velocity for at most one more
interval, then the curve holds (a source that stopped: the mapper's hold
takes over after its hold time). Before the first interval (u < t_1) the
curve waits at c(t_1).

Plain functions on numpy arrays; units: s, m.
"""

import numpy as np

__all__ = ["com_delay", "com_on_spline", "push_sample"]


def push_sample(t: tuple, x: tuple, t_new: float, x_new) -> tuple[tuple, tuple]:
    """The three latest samples (t: 3 stamps [s], x: 3 (x, y) [m], oldest
    first, as tuples of floats) after x_new at t_new [s]; with no history
    (t empty) the new sample three times."""
    p = (float(x_new[0]), float(x_new[1]))
    if len(t) != 3:
        t_new = float(t_new)
        return (t_new, t_new, t_new), (p, p, p)
    return (t[1], t[2], float(t_new)), (x[1], x[2], p)


def com_delay(delay_s: float, now: float, t: tuple, shrink_per_s: float = 0.0,
              since_s: float = 0.0) -> float:
    """The curve's delay D [s] at tick `now` for the samples' stamps t (3):
    the largest age now − t_2 of the latest sample seen (NaN: none yet),
    allowed to shrink by shrink_per_s × since_s (a stream whose clock drifts
    from the simulation's; 0 for a recording replayed on the simulation's
    clock). A fresh start (the one sample repeated) starts again from its
    own age."""
    age = now - t[2]
    if delay_s != delay_s or t[0] == t[2]:  # NaN, or a fresh start
        return age
    return max(delay_s - shrink_per_s * since_s, age)


def com_on_spline(t: tuple, x: tuple, u: float) -> np.ndarray:
    """The curve of the module docstring at u [s] on the stamps' clock, for
    samples t (3 stamps [s]) and x (3 (x, y) [m]), oldest first; (2,) [m]."""
    t1, t2 = t[1], t[2]
    d = t2 - t1
    (x0, y0), (x1, y1), (x2, y2) = x
    if not d > 0.0:  # a single sample (or repeated stamps): hold it
        return np.array([x2, y2])
    s = (u - t1) / d
    if s <= 0.0:
        return np.array([0.5 * (x0 + x1), 0.5 * (y0 + y1)])
    if s <= 1.0:
        a = 0.5 * (1.0 - s) * (1.0 - s)
        c = 0.5 * s * s
        b = 1.0 - a - c
        return np.array([a * x0 + b * x1 + c * x2, a * y0 + b * y1 + c * y2])
    # past the last interval: on at the end velocity for one interval at most
    e = min(s - 1.0, 1.0)
    return np.array([0.5 * (x1 + x2) + e * (x2 - x1), 0.5 * (y1 + y2) + e * (y2 - y1)])
