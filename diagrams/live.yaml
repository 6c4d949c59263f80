# Live teleoperation from an Xsens MVN network stream (UDP). Start a streamer
# (MVN Analyze, or `icub-teleop stream FILE`), then: icub-teleop run live
# The simulator is paced at real time, so sample ages are wall-clock ages.
name: live
description: "Live teleoperation from the MVN network stream on udp://127.0.0.1:9763."
mode: teleop
robot: iCubNancy01
duration_s: 60.0
simulator_config:
  target_realtime_rate: 1.0
motion:
  source: "udp://127.0.0.1:9763"
  hold_start_s: 0.0
mvn_source:
  mode: live
  timeout_s: 0.1
