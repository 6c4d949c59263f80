# Replay any recording onto the robot: icub-teleop run replay --input PATH
# (an .mvnx or .bvh file, or a YARP-dump folder such as ../shared/data/yarp/N-squat).
name: replay
description: "Replay a recording given with --input onto the simulated robot."
mode: teleop
robot: iCubNancy01
duration_s: 0   # 0: the whole recording plus its lead-in
requires_input: true
motion:
  source: ""
  hold_start_s: 0.5
