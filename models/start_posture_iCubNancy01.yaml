# Made by `python -m icub_teleop.robot.start_posture` (InverseKinematics); do not edit by hand.
robot: iCubNancy01
p_WB: [-0.007832029, -4.371e-06, 0.616367095]
rpy_WB_deg: [-4.56e-07, 0.02891176, -179.999983402]
joints_deg:
  l_ankle_pitch: -13.843069663
  l_ankle_roll: -0.000376885
  l_elbow: 15.0
  l_hip_pitch: 6.128431065
  l_hip_roll: 0.000924397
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
  r_ankle_pitch: -13.842651951
  r_ankle_roll: 0.000599569
  r_elbow: 15.0
  r_hip_pitch: 6.12758423
  r_hip_roll: -0.000744468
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
made_by: python -m icub_teleop.robot.start_posture
