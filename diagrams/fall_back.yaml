# The operator falls backwards (CoM behind the heels, pelvis drops); the robot must not (Fig. 10).
name: fall_back
description: "The operator falls backwards (CoM behind the heels, pelvis drops); the robot must not (Fig. 10)."
mode: teleop
robot: iCubNancy01
duration_s: 0   # 0: the whole motion plus its lead-in
motion:
  source: "synthetic:fall_back"
  height_m: 1.75
  rate_hz: 240.0
  hold_start_s: 0.5
