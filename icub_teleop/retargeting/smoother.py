"""The references the mapper sends, made smooth across interrupted input
(`ReferenceSmoother`, run by the mapper every tick).

Tracking: between samples q_desired moves on from the latest target at its
rate (first-order hold), the CoM along com_spline's C1 curve through the
latest samples (their own acceleration, a fixed delay behind). Interrupted input: when no new good sample came
for the mapper's hold time (the longer of `rate_hold_s` and
`hold_after_frames` sample intervals of a slow source), the references
hold: q_desired coasts to rest with its rate ramped smoothly to zero over
`rate_decay_s` (`coast`), CoM and base hold. When good samples return (or
after rejected ones), the references blend from that held trajectory to
the live ones over `blend_s` with the quintic weight 1 - smootherstep
(no jump in position or velocity). `ReferenceSmoother.tick` is one tick on
the immutable `SmootherState`; the modes are TRACK, HOLD, BLEND and WAIT (no
good sample yet), named by SMOOTHER_MODE_NAMES.
"""

import math
from dataclasses import dataclass
from typing import Optional

import numpy as np

from ..geometry import polygon
from ..records import fast_replace
from .com_spline import com_delay, com_on_spline
from .retargeter import RetargetingOutput

__all__ = ["BLEND", "HOLD", "SMOOTHER_MODE_NAMES", "TRACK", "WAIT", "CommandedReferences",
           "ReferenceSmoother", "SmootherState", "coast", "smootherstep", "smootherstep_slope"]


def smootherstep(s: float) -> float:
    """Quintic 0 -> 1 on [0, 1] (zero slope and curvature at both ends)."""
    s = min(max(s, 0.0), 1.0)
    return s * s * s * (s * (6.0 * s - 15.0) + 10.0)


def smootherstep_slope(s: float) -> float:
    """d smootherstep / ds."""
    if not 0.0 < s < 1.0:
        return 0.0
    return 30.0 * s * s * (1.0 - s) * (1.0 - s)


def coast(tau: float, decay_s: float) -> tuple[float, float]:
    """(distance per unit initial speed [s], speed gain [-]) after tau [s] of
    a coast whose speed ramps 1 -> 0 as 1 - smootherstep(tau / decay_s)
    (decay_s = inf: constant speed)."""
    if tau <= 0.0:
        return 0.0, 1.0
    if math.isinf(decay_s):
        return tau, 1.0
    if decay_s <= 0.0:
        return 0.0, 0.0
    s = min(tau / decay_s, 1.0)
    integral_S = s ** 6 - 3.0 * s ** 5 + 2.5 * s ** 4  # int_0^s smootherstep
    return decay_s * (s - integral_S), 1.0 - smootherstep(s)


TRACK, HOLD, BLEND, WAIT = 0, 1, 2, 3  # ReferenceSmoother modes
SMOOTHER_MODE_NAMES = ("track", "hold", "blend", "wait")


@dataclass(frozen=True)
class CommandedReferences:
    """What the mapper sends on: q_desired (32,) [rad], q_desired_rate (32,)
    [rad/s], p_WCoM_desired (2,) [m], base_ref (4,) [m, rad]."""

    q_desired: np.ndarray
    q_desired_rate: np.ndarray
    p_WCoM_desired: np.ndarray
    base_ref: np.ndarray

    @staticmethod
    def of(out: RetargetingOutput) -> "CommandedReferences":
        return CommandedReferences(out.q_desired, out.q_desired_rate, out.p_WCoM_desired,
                                   out.base_ref)


@dataclass(frozen=True)
class SmootherState:
    """ReferenceSmoother memory (immutable).

    refs: the references sent at the last tick. mode: TRACK, HOLD, BLEND or
    WAIT (no good sample yet). The held trajectory (HOLD, and the start of a
    BLEND): q_desired = q0 + v0 * coast(t - t_coast, decay_s) (clamped to
    the range), CoM com0 and base base0. t_blend, blend_s, progress: start
    [s], nominal length [s] and progress (0 -> 1) of the blend.
    weight: the held trajectory's weight in the last output (1 holding,
    1 -> 0 blending, 0 tracking). com_delay_s: how far the CoM reference
    runs behind the tick on its samples' curve (com_spline.com_delay) [s].
    """

    refs: CommandedReferences
    mode: int = WAIT
    q0: Optional[np.ndarray] = None
    v0: Optional[np.ndarray] = None
    com0: Optional[np.ndarray] = None
    base0: Optional[np.ndarray] = None
    t_coast: float = 0.0
    decay_s: float = 0.0
    t_blend: float = 0.0
    blend_s: float = 0.0
    progress: float = 0.0  # of the blend, 0 -> 1 (at 1 / blend_s per second, or slower)
    t_refs: float = 0.0  # the time refs stand for (tracking: the target's mapping time)
    clock_ratio: float = 1.0  # stream seconds per tick second (live, see ReferenceSmoother)
    clock_estimate: float = 1.0
    clock_ref: Optional[tuple] = None  # (tick time, frame time) of the estimate's start
    clock_updates: int = 0
    holds: int = 0
    blends: int = 0
    weight: float = 1.0
    com_delay_s: float = math.nan

    def __deepcopy__(self, memo) -> "SmootherState":
        return self  # immutable (see RetargetingState)


class ReferenceSmoother:
    """The references the mapper sends, made smooth across interrupted input
    (see the module docstring): `tick(state, now, target, since_good_s,
    hold_after_s, resumed)` once per mapper tick.

    - Tracking: q_desired moves on from the latest target at its rate
      until the next sample (first-order hold: no staircase between
      samples, none when samples arrive irregularly). The CoM follows
      com_spline's curve through the target's latest samples (com_t,
      com_x), com_delay_s behind the tick (the latest sample's largest
      age; live, it may shrink by COM_DELAY_SHRINK per second), kept in
      com_polygon.
    - Interrupted (no good sample for hold_after_s): HOLD. q_desired coasts
      from the last references, its rate ramping to zero over decay_s [s];
      CoM and base hold.
    - Good samples again: BLEND from that held trajectory to the live
      references over blend_s [s] with the quintic weight w = 1 -
      smootherstep(tau / blend_s): out = w h + (1 - w) x and its rate
      w h' + (1 - w) x' + w' (h - x), continuous in position and velocity.
    - A good sample after rejected ones (no interruption): BLEND from the
      last references extrapolated at their rate, over blend_s *
      sqrt(offset / step_rad) (offset: the largest joint offset to the live
      references; a full one-sample jump step_rad blends over blend_s, a
      smaller one faster with the same peak acceleration), so that an
      accepted step never jumps and a dropped sample costs no lag.

    - clock_compensation (live): the target's rate is per second of the
      stream's time codes; when the simulation runs slower than real time
      the operator moves faster in simulated time. The ratio of stream time
      to tick time is measured over >= CLOCK_BASELINE_S between good samples
      and the rate (and its first-order hold) scaled by it, the ratio
      slewing by at most CLOCK_SLEW per tick (1 at real time; replay: 1).

    - A blend progresses at 1 / blend_s, or slower while its own rate on
      the offset (at most 1.875 x progress rate x offset) would need more
      than BLEND_SPEED_FRACTION of a joint's speed limit v_limit beside the
      target's rate; a hold coasts from a rate within v_limit: the robot is
      never asked to move faster than it can (it would lag, then stop with
      a jolt).

    q_lower, q_upper: (32,) commanded range [rad]; step_rad: the one-sample
    joint jump bound [rad] (SampleChecks.max_joint_step_deg); v_limit: (32,)
    joint speed limits [rad/s] or None; com_polygon: the polygon the CoM
    reference stays in (the retargeter's safe polygon) or None.
    """

    CLOCK_BASELINE_S = 0.25
    CLOCK_SLEW = 0.005
    COM_DELAY_SHRINK = 1e-3  # live: the CoM curve's delay may shrink this fast [s/s]
    BLEND_SPEED_FRACTION = 0.9

    def __init__(self, q_lower: np.ndarray, q_upper: np.ndarray, decay_s: float,
                 blend_s: float, step_rad: float = math.radians(30.0),
                 clock_compensation: bool = False,
                 v_limit: Optional[np.ndarray] = None,
                 com_polygon: Optional[polygon.SupportPolygon] = None) -> None:
        self.q_lower, self.q_upper = np.asarray(q_lower), np.asarray(q_upper)
        self.com_polygon = com_polygon
        self.decay_s, self.blend_s = float(decay_s), float(blend_s)
        self.step_rad = float(step_rad)
        self.clock_compensation = bool(clock_compensation)
        self.v_limit = None if v_limit is None else np.asarray(v_limit, dtype=float)

    def _progress_rate(self, nominal_s: float, offset: np.ndarray,
                       target_rate: np.ndarray) -> float:
        """d(blend progress)/dt [1/s]: 1 / nominal_s, or slower so that the
        blend's own rate on the offset (32,) [rad] between the held and the
        live references (at most 1.875 x progress rate x offset) stays
        within what the target moving at target_rate (32,) [rad/s] leaves of
        BLEND_SPEED_FRACTION of the speed limits (at least a quarter)."""
        rate = 1.0 / nominal_s
        if self.v_limit is None:
            return rate
        room = np.maximum(self.BLEND_SPEED_FRACTION * self.v_limit - np.abs(target_rate),
                          0.25 * self.v_limit)
        e = np.abs(offset)
        moving = e > 1e-12
        if moving.any():
            rate = min(rate, float(np.min(room[moving] / (1.875 * e[moving]))))
        return rate

    def _clock(self, st: SmootherState, now: float, t_target: float,
               frame_t: float) -> SmootherState:
        """Update the stream-to-tick clock ratio (when a good sample was
        mapped this tick) and slew the ratio used towards the estimate."""
        est, ref, n = st.clock_estimate, st.clock_ref, st.clock_updates
        if t_target == now and math.isfinite(frame_t):
            if ref is None or frame_t < ref[1] or now < ref[0]:  # start, restarted time base
                ref = (now, frame_t)
            elif now - ref[0] >= self.CLOCK_BASELINE_S:
                r = (frame_t - ref[1]) / (now - ref[0])
                if 0.1 <= r <= 10.0:
                    est = r if n == 0 else 0.7 * est + 0.3 * r
                    n += 1
                ref = (now, frame_t)
        ratio = st.clock_ratio + min(max(est - st.clock_ratio, -self.CLOCK_SLEW),
                                     self.CLOCK_SLEW)
        return fast_replace(st, clock_ratio=ratio, clock_estimate=est, clock_ref=ref,
                            clock_updates=n)

    def initial_state(self, out: RetargetingOutput) -> SmootherState:
        return SmootherState(CommandedReferences.of(out))

    def _held(self, st: SmootherState, now: float) -> CommandedReferences:
        d, g = coast(now - st.t_coast, st.decay_s)
        q = st.q0 + d * st.v0
        qc = q.clip(self.q_lower, self.q_upper)
        v = np.where(qc == q, g * st.v0, 0.0)
        return CommandedReferences(qc, v, st.com0, st.base0)

    def _hold_from(self, st: SmootherState, refs: CommandedReferences, now: float,
                   **changes) -> SmootherState:
        v0 = refs.q_desired_rate
        if self.v_limit is not None:
            v0 = np.clip(v0, -self.v_limit, self.v_limit)
        return fast_replace(st, q0=refs.q_desired, v0=v0,
                            com0=refs.p_WCoM_desired, base0=refs.base_ref,
                            t_coast=now, **changes)

    def _moving(self, st: SmootherState, target: RetargetingOutput, t_target: float,
                now: float) -> CommandedReferences:
        """The target moved on at its rate (in tick time: times the clock
        ratio) since it was mapped (first-order hold; the tick never sees
        more than hold_after_s of it); the CoM on the curve through its
        latest samples (com_spline)."""
        v = target.q_desired_rate * st.clock_ratio
        q = target.q_desired + v * max(0.0, now - t_target)
        qc = q.clip(self.q_lower, self.q_upper)
        return CommandedReferences(qc, np.where(qc == q, v, 0.0),
                                   self._com(target, now, st.com_delay_s), target.base_ref)

    def _com(self, target: RetargetingOutput, now: float, delay_s: float) -> np.ndarray:
        """The CoM reference at now [s]: com_spline's curve delay_s behind
        the tick (SmootherState.com_delay_s), kept in com_polygon (only its
        continuation past the latest interval can leave it); the latest
        sample when the target has no samples."""
        t = target.com_t
        if len(t) != 3 or not math.isfinite(delay_s):
            return target.p_WCoM_desired
        u = now - delay_s
        c = com_on_spline(t, target.com_x, u)
        if (u > t[2] and self.com_polygon is not None
                and polygon.signed_distance(self.com_polygon, c) < 0.0):
            c = polygon.project(self.com_polygon, c)
        return c

    def tick(self, st: SmootherState, now: float, target: RetargetingOutput,
             t_target: float, hold_after_s: float, resumed: bool,
             blend_first: bool = False, frame_t: float = math.nan) -> SmootherState:
        """One tick at time now [s]. target: the retargeter's latest output,
        mapped at t_target [s] (-inf: no good sample yet) from a sample time
        stamped frame_t [s]; resumed: a good sample came after rejected ones
        this tick; blend_first: the first good sample blends in from the
        initial references (a live start, the operator may be moving)
        instead of being taken at once."""
        if self.clock_compensation:
            st = self._clock(st, now, t_target, frame_t)
        if len(target.com_t) == 3:
            delay = com_delay(st.com_delay_s, now, target.com_t,
                              self.COM_DELAY_SHRINK if self.clock_compensation else 0.0,
                              now - st.t_refs)
            if delay != st.com_delay_s:
                st = fast_replace(st, com_delay_s=delay)
        interrupted = now - t_target > hold_after_s
        mode = st.mode
        if mode == WAIT:
            if interrupted:
                return st
            if blend_first:
                st = self._hold_from(st, st.refs, now, mode=HOLD, decay_s=self.decay_s)
                mode = HOLD
            else:
                return fast_replace(st, refs=self._moving(st, target, t_target, now),
                                    mode=TRACK, weight=0.0, t_refs=now)
        if interrupted:
            if mode != HOLD:  # from the references sent last, moving on from then
                st = self._hold_from(st, st.refs, min(st.t_refs, now), mode=HOLD,
                                     holds=st.holds + 1, decay_s=self.decay_s)
            return fast_replace(st, refs=self._held(st, now), weight=1.0, t_refs=now)
        if mode == HOLD:  # good samples again: blend from the held trajectory
            st = fast_replace(st, mode=BLEND, t_blend=now, blends=st.blends + 1,
                              blend_s=self.blend_s, progress=0.0)
        elif resumed:  # after rejected samples: from the last references, extrapolated
            st = self._hold_from(st, st.refs, st.t_refs, mode=BLEND, t_blend=now,
                                 decay_s=math.inf, blends=st.blends + 1, progress=0.0)
            e = float(np.max(np.abs(self._moving(st, target, t_target, now).q_desired
                                    - self._held(st, now).q_desired)))
            st = fast_replace(st, blend_s=self.blend_s * math.sqrt(min(1.0, e / self.step_rad)))
        if st.mode == BLEND and st.blend_s > 0.0:
            h = self._held(st, now)
            x = self._moving(st, target, t_target, now)
            rate = self._progress_rate(st.blend_s, h.q_desired - x.q_desired, x.q_desired_rate)
            s = st.progress + (rate * (now - st.t_refs) if now > st.t_blend else 0.0)
            if s < 1.0:
                w = 1.0 - smootherstep(s)
                dw = -smootherstep_slope(s) * rate
                q = w * h.q_desired + (1.0 - w) * x.q_desired
                v = (w * h.q_desired_rate + (1.0 - w) * x.q_desired_rate
                     + dw * (h.q_desired - x.q_desired))
                refs = CommandedReferences(
                    q.clip(self.q_lower, self.q_upper), v,
                    w * h.p_WCoM_desired + (1.0 - w) * x.p_WCoM_desired,
                    w * h.base_ref + (1.0 - w) * x.base_ref)
                return fast_replace(st, refs=refs, weight=w, t_refs=now, progress=s)
        if st.mode == BLEND:
            st = fast_replace(st, mode=TRACK)
        return fast_replace(st, refs=self._moving(st, target, t_target, now), weight=0.0,
                            t_refs=now)
