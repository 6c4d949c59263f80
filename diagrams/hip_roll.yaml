# The paper's exaggerated hip-roll motion: lateral hip sway of the synthetic operator (Fig. 5-7, up-right).
name: hip_roll
description: "The paper's exaggerated hip-roll motion: lateral hip sway of the synthetic operator (Fig. 5-7, up-right)."
mode: teleop
robot: iCubNancy01
duration_s: 0   # 0: the whole motion plus its lead-in
motion:
  source: "synthetic:hip_roll"
  height_m: 1.75
  rate_hz: 240.0
  hold_start_s: 0.5
