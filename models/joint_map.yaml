# Human (Xsens MVN) -> iCub joint map, read by icub_teleop.retargeting.joint_map.load_joint_map
# (typed: JointMapConfig). Eq. (2)-(3) of the paper, per iCub joint j:
#   q_R[j] = q_start_R[j] + sum over sources of sign * wrap(q_H - q_start_H)[joint.axis]
# MVN joint angles (x, y, z) as in icub_teleop/motion/joint_angles.py: x ~ abduction /
# lateral bending, y ~ internal / axial rotation, z ~ flexion (ISB signs, so
# equal values on both sides are mirror images). URDF: icub-models iCubNancy01,
# urdf_sign = +1 everywhere (models/icub.yaml).
#
# stack: true  = the controller's stack tracks it (torso, neck, arms: the paper's
#                torso_sub, head_sub, lArm_sub, rArm_sub);
#        false = retargeted for logs and comparison only (legs: the stack moves
#                them through the CoM and base tasks).
#
# Every sign is proven against today's URDF by tests/test_retargeting_directions.py:
# a single-joint human motion (synthetic skeleton FK) must move the robot (plant FK
# at the start posture) the same way in the world, and flipping any sign below makes
# a case fail (test_every_sign_of_the_map_is_tested); the leg signs also from a half
# squat (test_every_leg_sign_is_tested_from_a_half_squat).
#
# The torso, neck, shoulder, elbow and leg entries are those of the reference map
# of ../shared/DESIGN.md §5 (the original Inria code), hip_roll included (its URDF
# *range* is mirrored, not its axis: models/icub.yaml). The three wrist entries
# differ from it (see the arm section).
joints:
  # --- torso: sums over the lumbar/thoracic joints, as in the paper --------------
  torso_pitch:      # + = bend forward
    stack: true
    sources:
    - {joint: jL4L3, axis: z, sign: 1}
    - {joint: jL1T12, axis: z, sign: 1}
    - {joint: jT9T8, axis: z, sign: 1}
  torso_roll:       # + = lean left; MVN x + = bend right
    stack: true
    sources:
    - {joint: jL4L3, axis: x, sign: -1}
    - {joint: jL1T12, axis: x, sign: -1}
    - {joint: jT9T8, axis: x, sign: -1}
  torso_yaw:        # + = turn right (URDF axis -z); MVN y + = twist left
    stack: true
    sources:
    - {joint: jL5S1, axis: y, sign: -1}
    - {joint: jL4L3, axis: y, sign: -1}
    - {joint: jL1T12, axis: y, sign: -1}
    - {joint: jT9T8, axis: y, sign: -1}
  # --- neck -------------------------------------------------------------------------
  neck_pitch:       # + = head back (URDF axis -y); MVN z + = head forward
    stack: true
    sources:
    - {joint: jC1Head, axis: z, sign: -1}
  neck_roll:        # + = tilt right; MVN x + = tilt right
    stack: true
    sources:
    - {joint: jC1Head, axis: x, sign: 1}
  neck_yaw:         # + = turn left; MVN y + = turn left
    stack: true
    sources:
    - {joint: jC1Head, axis: y, sign: 1}
  # --- arms -------------------------------------------------------------------------
  # shoulder_pitch + = arm backward; shoulder_roll + = abduction; shoulder_yaw + =
  # internal rotation; elbow + = flexion (both sides).
  #
  # Wrists. The reference map's wrist_prosup = Wrist.y, wrist_pitch = -Wrist.x,
  # wrist_yaw = -Wrist.z fail the direction tests (MVN wrist flexion would move the
  # robot hand forward instead of towards the palm). In real MVN data the N-pose
  # has the forearms pronated: jElbow.y ~ +90 deg in every real take
  # (test_retargeting_real.py::test_real_npose_forearms_are_pronated),
  # the forearm and hand frames turned 90 deg about the arm, so the wrist's MVN
  # flexion axis points forward there (checked on the MVNX export:
  # test_real_mvnx_forearm_frames_have_the_wrist_flexion_axis_forward) and
  # - MVN Wrist.z (flexion) moves the hand towards the palm (medially), which is
  #   iCub's wrist_pitch (+ = medially, both sides)  -> wrist_pitch = +Wrist.z;
  # - MVN Wrist.x (radial/ulnar deviation) moves the hand forward/backward,
  #   iCub's wrist_yaw (+ = backward)                -> wrist_yaw = -Wrist.x;
  # - MVN reports pronation/supination at the elbow (jElbow.y, the forearm's axial
  #   rotation in the upper arm, ~90 deg at rest); iCub's wrist_prosup also turns
  #   the forearm link in the upper arm (+ = pronation)
  #                                                  -> wrist_prosup = Elbow.y + Wrist.y.
  l_shoulder_pitch:
    stack: true
    sources:
    - {joint: jLeftShoulder, axis: z, sign: -1}
  l_shoulder_roll:
    stack: true
    sources:
    - {joint: jLeftShoulder, axis: x, sign: 1}
  l_shoulder_yaw:
    stack: true
    sources:
    - {joint: jLeftShoulder, axis: y, sign: 1}
  l_elbow:
    stack: true
    sources:
    - {joint: jLeftElbow, axis: z, sign: 1}
  l_wrist_prosup:   # reference map: jLeftWrist.y alone
    stack: true
    sources:
    - {joint: jLeftElbow, axis: y, sign: 1}
    - {joint: jLeftWrist, axis: y, sign: 1}
  l_wrist_pitch:    # reference map: -jLeftWrist.x
    stack: true
    sources:
    - {joint: jLeftWrist, axis: z, sign: 1}
  l_wrist_yaw:      # reference map: -jLeftWrist.z
    stack: true
    sources:
    - {joint: jLeftWrist, axis: x, sign: -1}
  r_shoulder_pitch:
    stack: true
    sources:
    - {joint: jRightShoulder, axis: z, sign: -1}
  r_shoulder_roll:
    stack: true
    sources:
    - {joint: jRightShoulder, axis: x, sign: 1}
  r_shoulder_yaw:
    stack: true
    sources:
    - {joint: jRightShoulder, axis: y, sign: 1}
  r_elbow:
    stack: true
    sources:
    - {joint: jRightElbow, axis: z, sign: 1}
  r_wrist_prosup:   # reference map: jRightWrist.y alone
    stack: true
    sources:
    - {joint: jRightElbow, axis: y, sign: 1}
    - {joint: jRightWrist, axis: y, sign: 1}
  r_wrist_pitch:    # reference map: -jRightWrist.x
    stack: true
    sources:
    - {joint: jRightWrist, axis: z, sign: 1}
  r_wrist_yaw:      # reference map: -jRightWrist.z
    stack: true
    sources:
    - {joint: jRightWrist, axis: x, sign: -1}
  # --- legs (logged only) -----------------------------------------------------------
  # hip_pitch + = flexion; hip_roll + = abduction (both sides, URDF checked in
  # tests/test_robot.py too); hip_yaw + = external rotation (MVN y + = internal);
  # knee - = flexion (MVN z + = flexion); ankle_pitch + = plantarflexion (MVN z + =
  # dorsiflexion); ankle_roll and MVN Ankle.x + both lift the outer edge of the foot.
  l_hip_pitch:
    stack: false
    sources:
    - {joint: jLeftHip, axis: z, sign: 1}
  l_hip_roll:
    stack: false
    sources:
    - {joint: jLeftHip, axis: x, sign: 1}
  l_hip_yaw:
    stack: false
    sources:
    - {joint: jLeftHip, axis: y, sign: -1}
  l_knee:
    stack: false
    sources:
    - {joint: jLeftKnee, axis: z, sign: -1}
  l_ankle_pitch:
    stack: false
    sources:
    - {joint: jLeftAnkle, axis: z, sign: -1}
  l_ankle_roll:
    stack: false
    sources:
    - {joint: jLeftAnkle, axis: x, sign: 1}
  r_hip_pitch:
    stack: false
    sources:
    - {joint: jRightHip, axis: z, sign: 1}
  r_hip_roll:
    stack: false
    sources:
    - {joint: jRightHip, axis: x, sign: 1}
  r_hip_yaw:
    stack: false
    sources:
    - {joint: jRightHip, axis: y, sign: -1}
  r_knee:
    stack: false
    sources:
    - {joint: jRightKnee, axis: z, sign: -1}
  r_ankle_pitch:
    stack: false
    sources:
    - {joint: jRightAnkle, axis: z, sign: -1}
  r_ankle_roll:
    stack: false
    sources:
    - {joint: jRightAnkle, axis: x, sign: 1}
