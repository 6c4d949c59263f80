# BVH skeleton map: MVN Studio's BVH export (typed: icub_teleop.motion.bvh.BvhSkeletonMap).
#
# MVN's BVH hierarchy is its own 23-segment model under other names; the
# OFFSETs are MVN's segment points (checked on andresfr_test_mocap.bvh against
# its MVNX twin: Chest OFFSET = the Pelvis point jL5S1, ...), so every MVN
# segment is one BVH joint, its origin that joint. Rest pose: MVN's T-pose
# (arms along the file's x axis, palms down), Y up, facing +z; MVN writes it
# in cm. Frame 0 of an MVN BVH export is the body model's T-pose (the MVNX
# `tpose` calibration frame, pelvis at its calibrated height), not a motion
# sample: leading_tpose_frame drops it from the motion and makes it the
# calibration frame when calibration_frame is 0.
#
# Per segment: joint = BVH joint whose global rotation is the segment's;
# its origin is that joint. No rest_axis: the rest skeleton is MVN's T-pose
# itself, in which MVN's segment frames are exactly the T-pose frames the
# reader assumes (aligning the frames with the bones instead would tilt
# them by up to 0.04 deg, the bones being slightly off the axes).
name: xsens
description: "MVN Studio BVH export (Hips, Chest..Chest4, collars, shoulders, elbows, wrists, hips, knees, ankles, toes)"
length_unit_m: 0.0          # detect (MVN writes cm)
rest_pose: tpose
leading_tpose_frame: true
segments:
  Pelvis: {joint: Hips}
  L5: {joint: Chest}
  L3: {joint: Chest2}
  T12: {joint: Chest3}
  T8: {joint: Chest4}
  Neck: {joint: Neck}
  Head: {joint: Head}
  RightShoulder: {joint: RightCollar}
  RightUpperArm: {joint: RightShoulder}
  RightForeArm: {joint: RightElbow}
  RightHand: {joint: RightWrist}
  LeftShoulder: {joint: LeftCollar}
  LeftUpperArm: {joint: LeftShoulder}
  LeftForeArm: {joint: LeftElbow}
  LeftHand: {joint: LeftWrist}
  RightUpperLeg: {joint: RightHip}
  RightLowerLeg: {joint: RightKnee}
  RightFoot: {joint: RightAnkle}
  RightToe: {joint: RightToe}
  LeftUpperLeg: {joint: LeftHip}
  LeftLowerLeg: {joint: LeftKnee}
  LeftFoot: {joint: LeftAnkle}
  LeftToe: {joint: LeftToe}
