# The paper's simulated squat: deep squat of the synthetic operator (Fig. 5-7, up-left).
name: squat
description: "The paper's simulated squat: deep squat of the synthetic operator (Fig. 5-7, up-left)."
mode: teleop
robot: iCubNancy01
duration_s: 0   # 0: the whole motion plus its lead-in
motion:
  source: "synthetic:squat"
  height_m: 1.75
  rate_hz: 240.0
  hold_start_s: 0.5
