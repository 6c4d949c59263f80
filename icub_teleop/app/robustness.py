"""Run-level robustness: the safety figures of a teleoperation run
and the guard that stops a run whose controller cannot solve.

- `SafetyConfig`: the scenario's `safety:` section.
- `command_summary(signals, icub, config)`: is every command inside the
  safety envelope (positions in the commanded range, speeds within the
  limits), how large is the largest commanded-velocity step between two
  controller ticks, and how often does a step exceed
  `max_velocity_step_rad_s` (summary.json `command`).
- `input_summary(signals, systems, until_s)`: what the input did (summary.json
  `input`): samples used and rejected per reason by the mapper,
  interruptions and blends, the stream decoder's counters (live) and what a
  replay's fault injection put in (replay `--fault`).
- `controller_hold_monitor(controller, config)`: a Simulator monitor that
  fails the run (completed: false, with the reason) when the controller has
  held its last safe command for `abort_after_held_s` without a break.

The per-sample checks, the hold and the blend live in retargeting/ (the
mapper); the hold of a failed QP in control/ (the controller).
"""

import math
from dataclasses import dataclass
from typing import Callable, Optional

import numpy as np
from pydrake.systems.framework import EventStatus

from ..errors import ConfigError
from ..retargeting.checks import REJECTION_REASONS
from ..retargeting.mapper import (
    INPUT_BLENDS,
    INPUT_HELD_WEIGHT,
    INPUT_HOLDS,
    INPUT_MODE,
)
from ..retargeting.smoother import BLEND, HOLD, SMOOTHER_MODE_NAMES


@dataclass
class SafetyConfig:
    """Safety checks of a run (yaml_load_typed).

    max_velocity_step_rad_s: the largest change of a commanded joint
      velocity between two controller ticks that counts as smooth [rad/s]
      (at 4 ms ticks, 0.1 rad/s is 25 rad/s^2); summary.json `command`
      counts the steps above it.
    abort_after_held_s: the run stops (completed: false, with the reason)
      when the controller has held its last safe command (failed or
      non-finite QP, non-finite references) on every tick for this long [s];
      0: never stop.
    """

    max_velocity_step_rad_s: float = 0.1
    abort_after_held_s: float = 1.0

    def validate(self) -> None:
        if not (math.isfinite(self.max_velocity_step_rad_s) and self.max_velocity_step_rad_s > 0):
            raise ConfigError(f"safety.max_velocity_step_rad_s must be > 0, got"
                             f" {self.max_velocity_step_rad_s}")
        if not (math.isfinite(self.abort_after_held_s) and self.abort_after_held_s >= 0):
            raise ConfigError(f"safety.abort_after_held_s must be >= 0, got"
                             f" {self.abort_after_held_s}")


def velocity_steps(q_cmd: np.ndarray) -> np.ndarray:
    """(N - 1, 32) change of each commanded joint velocity between
    consecutive logged commands; q_cmd: (64, N) the logged desired_state
    [q (32) rad, v (32) rad/s] (logged at the controller period)."""
    v = np.asarray(q_cmd, dtype=float)[32:64].T
    return np.abs(np.diff(v, axis=0)) if v.shape[0] > 1 else np.zeros((0, 32))


def input_events(signals: dict) -> list[tuple[str, float, float]]:
    """[(kind, start [s], end [s])] from the mapper's logged input_status:
    "interruption" spans a hold of the references (no good sample), "resume"
    the first half of the blend back in that follows it (until the held
    references weigh less than the live ones; after that the references are
    the live stream's, with its own jitter)."""
    st = signals.get("mapper_input")
    if st is None or st.shape[1] < 2:
        return []
    mode = st[INPUT_MODE].astype(int)
    weight = st[INPUT_HELD_WEIGHT]
    t = signals["mapper_input.t"]
    out: list[tuple[str, float, float]] = []
    k, n = 1, mode.size
    while k < n:
        if mode[k] == HOLD and mode[k - 1] != HOLD:
            j = k
            while j + 1 < n and mode[j + 1] == HOLD:
                j += 1
            out.append(("interruption", float(t[k]), float(t[j])))
            if j + 1 < n:  # the blend back in (none when the run ends holding)
                b = j + 1
                while b + 1 < n and mode[b + 1] == BLEND and weight[b + 1] >= 0.5:
                    b += 1
                out.append(("resume", float(t[j + 1]), float(t[b])))
            k = j + 1
        else:
            k += 1
    return out


def command_summary(signals: dict, q_lower: np.ndarray, q_upper: np.ndarray,
                    v_limit: np.ndarray, config: SafetyConfig,
                    joint_names: Optional[list[str]] = None,
                    logged_float32: bool = False) -> dict:
    """The safety envelope of the commands sent to the robot (see module).
    The velocity steps are reported over the whole run and over each input
    event (input_events; an interruption from 50 ms before it starts).
    logged_float32: q_cmd was logged as float32 (LogConfig.float32_signals);
    the limits are then rounded to float32 the same way before the
    comparison (rounding to nearest is monotonic: a command within a limit
    is within it after both are rounded, and one at it stays at it)."""
    q_cmd = np.asarray(signals["q_cmd"], dtype=float)
    t = np.asarray(signals["q_cmd.t"], dtype=float)
    q, v = q_cmd[:32].T, q_cmd[32:64].T
    if logged_float32:
        q_lower, q_upper, v_limit = (np.asarray(x, np.float32).astype(float)
                                     for x in (q_lower, q_upper, v_limit))
    finite = bool(np.isfinite(q_cmd).all())
    tol = 1e-9
    inside_range = bool(np.all((q >= q_lower[None] - tol) & (q <= q_upper[None] + tol)))
    inside_speed = bool(np.all(np.abs(v) <= v_limit[None] + tol))
    steps = velocity_steps(q_cmd)
    out = {"finite": finite, "positions_inside_range": inside_range,
           "velocities_inside_limits": inside_speed,
           "max_speed_fraction_of_limit": (float(np.max(np.abs(v) / v_limit[None]))
                                           if v.size else None),
           "velocity_step_limit_rad_s": config.max_velocity_step_rad_s,
           "max_velocity_step_rad_s": float(steps.max()) if steps.size else 0.0,
           "velocity_steps_over_limit": int(np.sum(steps.max(axis=1)
                                                   > config.max_velocity_step_rad_s))
           if steps.size else 0}
    if steps.size:
        k, j = np.unravel_index(int(np.argmax(steps)), steps.shape)
        out["max_velocity_step_at_s"] = float(t[k + 1])
        out["max_velocity_step_joint"] = joint_names[j] if joint_names else int(j)
    events = []
    for kind, t0, t1 in input_events(signals):
        lead = 0.05 if kind == "interruption" else 0.0
        sel = (t[1:] >= t0 - lead) & (t[1:] <= t1)
        step = float(steps[sel].max()) if steps.size and sel.any() else 0.0
        events.append({"kind": kind, "start_s": t0, "end_s": t1,
                       "max_velocity_step_rad_s": step})
    out["input_events"] = events
    out["max_velocity_step_at_input_events_rad_s"] = max(
        (e["max_velocity_step_rad_s"] for e in events), default=None)
    return out


def input_summary(signals: dict, source=None, until_s: Optional[float] = None) -> dict:
    """What the input did (see module). source: the run's MvnSource (its
    receiver's counters in live mode, its FaultyMotion's plan in replay);
    until_s: stream time the run reached [s] (the replay faults injected
    up to then)."""
    out: dict = {}
    rej = signals.get("mapper_rejections")
    if rej is not None and rej.shape[1]:
        last = rej[:, -1]
        out["rejected_by_reason"] = {r: int(n) for r, n in zip(REJECTION_REASONS, last) if n}
    st = signals.get("mapper_input")
    if st is not None and st.shape[1]:
        out["interruptions"] = int(st[INPUT_HOLDS, -1])
        out["blends"] = int(st[INPUT_BLENDS, -1])
        modes = st[INPUT_MODE].astype(int)
        out["time_fraction_by_mode"] = {
            name: float(np.mean(modes == k)) for k, name in enumerate(SMOOTHER_MODE_NAMES)
            if np.any(modes == k)}
    receiver = getattr(source, "receiver", None)
    if receiver is not None:
        out["stream"] = receiver.stats.as_dict()
        out["stream"]["character_id"] = receiver.character_id
        out["stream"]["recent_overflow"] = receiver.recent_overflow
    plan = getattr(getattr(source, "_motion", None), "plan", None)
    if plan is not None:
        out["injected"] = {"spec": plan.spec.describe(), **plan.counts(until_s).as_dict()}
    return out


def controller_hold_monitor(controller, config: SafetyConfig
                            ) -> Optional[Callable]:
    """A Simulator monitor (Simulator.set_monitor) failing the simulation
    when `controller` (a DifferentialIkController in the simulated diagram)
    has held its command on every tick for config.abort_after_held_s; None
    when that is 0."""
    if not config.abort_after_held_s > 0:
        return None
    i_held = controller.status_names().index("fallback_count")
    period = controller.dt
    limit = max(1, int(math.ceil(config.abort_after_held_s / period - 1e-9)))
    memo = {"count": 0.0, "ticks": 0, "held": 0}

    def monitor(root_context) -> EventStatus:
        ctx = controller.GetMyContextFromRoot(root_context)
        ticks = int(math.floor(root_context.get_time() / period + 1e-9)) + 1
        if ticks == memo["ticks"]:
            return EventStatus.Succeeded()
        count = float(controller.GetOutputPort("status").Eval(ctx)[i_held])
        new_ticks, new_held = ticks - memo["ticks"], count - memo["count"]
        memo["held"] = memo["held"] + new_ticks if new_held >= new_ticks else 0
        memo["ticks"], memo["count"] = ticks, count
        if memo["held"] >= limit:
            # no System given: pydrake crashes formatting a Python system's name
            return EventStatus.Failed(
                None, f"{controller.get_name()}: the controller held its last safe command"
                f" (failed or non-finite QP, or non-finite references) on every tick for"
                f" {memo['held'] * period:.3f} s (safety.abort_after_held_s ="
                f" {config.abort_after_held_s:g} s)")
        return EventStatus.Succeeded()

    return monitor


__all__ = ["SafetyConfig", "command_summary", "controller_hold_monitor", "input_events",
           "input_summary", "velocity_steps"]
