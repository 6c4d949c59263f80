# Made by `python -m icub_teleop.start_posture` (InverseKinematics); do not edit by hand.
robot: iCubNancy01
p_WB: [-0.007832, -4.4e-06, 0.6163671]
rpy_WB_deg: [0.0, 0.028912, -179.999983]
joints_deg:
  l_ankle_pitch: -13.84307
  l_ankle_roll: -0.000377
  l_elbow: 15.0
  l_hip_pitch: 6.128431
  l_hip_roll: 0.000924
  l_hip_yaw: 0.0
  l_knee: -20.0
  l_shoulder_pitch: 0.0
  l_shoulder_roll: 12.0
  l_shoulder_yaw: 0.0
  l_wrist_pitch: 0.0
  l_wrist_prosup: 0.0
  l_wrist_yaw: 0.0
  neck_pitch: 0.0
  neck_roll: 0.0
  neck_yaw: 0.0
  r_ankle_pitch: -13.842652
  r_ankle_roll: 0.0006
  r_elbow: 15.0
  r_hip_pitch: 6.127584
  r_hip_roll: -0.000744
  r_hip_yaw: 0.0
  r_knee: -20.0
  r_shoulder_pitch: 0.0
  r_shoulder_roll: 12.0
  r_shoulder_yaw: 0.0
  r_wrist_pitch: 0.0
  r_wrist_prosup: 0.0
  r_wrist_yaw: 0.0
  torso_pitch: 0.0
  torso_roll: 0.0
  torso_yaw: 0.0
foot_separation_m: 0.1362
made_by: python -m icub_teleop.start_posture
