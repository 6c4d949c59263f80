# The paper's grasping motion: torso bend, knee bend, reach down with the right arm (Fig. 5-7, down).
name: grasp
description: "The paper's grasping motion: torso bend, knee bend, reach down with the right arm (Fig. 5-7, down)."
mode: teleop
robot: iCubNancy01
duration_s: 0   # 0: the whole motion plus its lead-in
motion:
  source: "synthetic:grasp"
  height_m: 1.75
  rate_hz: 240.0
  hold_start_s: 0.5
