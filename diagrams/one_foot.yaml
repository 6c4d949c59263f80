# Single support, beyond the paper (its §III-B leaves it as future work): the synthetic operator shifts onto the left foot and lifts the right one ~13 cm for ~2.5 s; the robot does the same, safely.
name: one_foot
description: "Single support: weight onto the left foot, right foot lifted ~13 cm for ~2.5 s, back."
mode: teleop
robot: iCubNancy01
duration_s: 11.0   # the motion (8.4 s) plus its lead-in and 2 s to settle back in double support
motion:
  source: "synthetic:one_foot"
  height_m: 1.75
  rate_hz: 240.0
  hold_start_s: 0.5
