# Hostile single support: the synthetic operator lifts the right foot as in one_foot, but the CoM in the stream never shifts; the robot must delay the lift until its own CoM is over the left foot.
name: one_foot_sudden
description: "Hostile: one_foot with the operator's CoM shift removed (the foot lifts with the CoM between the feet); the lift is delayed, logged in summary.json support_phase."
mode: teleop
robot: iCubNancy01
duration_s: 11.0
motion:
  source: "synthetic:one_foot"
  variant: "no_com_shift"
  height_m: 1.75
  rate_hz: 240.0
  hold_start_s: 0.5
