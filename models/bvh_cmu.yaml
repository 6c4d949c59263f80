# BVH skeleton map: the CMU Graphics Lab motion-capture database in its BVH
# conversion (31 joints: Hips, LHipJoint, LeftUpLeg, ..., LowerBack, Spine,
# Spine1, Neck, Neck1, Head, LeftShoulder, LeftArm, LeftForeArm, LeftHand,
# LeftFingerBase, LeftHandIndex1, LThumb, ...). Typed: BvhSkeletonMap.
#
# Units: the CMU ASF skeletons are in "length 0.45" units, inches / 0.45, and
# the BVH keeps them: 0.0254 / 0.45 = 0.0564444 m per unit (thigh 7.6 units =
# 0.43 m). Rest pose: a T-pose with the legs splayed ~20 deg (rest_axis on the
# legs takes that out of the frames), Y up, facing +z.
#
# Where the CMU joints sit along the spine in the rest pose, above the
# midpoint of the hip joints, against MVN's layout in brackets (the Xsens BVH
# of andresfr_test_mocap, whose OFFSETs are MVN's segment points):
#   LowerBack 11.0 cm [jL5S1 11.4], Spine 22.3 [jL4L3 20.7], Spine1 33.6 with
#   the shoulder joints 7.0 above it [jT9T8 37.6, shoulders +6.7],
#   Neck1 43.6 [jT1C7 49.6], Head 53.6 [jC1Head 58.2], head end 63.7 [75.4].
# So L5 = LowerBack, L3 = Spine, T8 = Spine1 (the thorax the clavicles hang
# on), Neck = Neck1, Head = Head; T12, which CMU lacks, halfway between L3 and
# T8 (MVN: jL1T12 is halfway between jL4L3 and jT9T8). The Pelvis origin is
# the midpoint of the hip joints (MVN), its orientation the Hips joint's.
# The forearm takes RightHand's rotation: that joint only ever turns about
# its X channel, the forearm's long axis in the rest pose (CMU's "wrist" is
# the forearm twist; MVN puts pronation in the elbow); the hand takes
# RightFingerBase's. Frame 0 of these conversions is a T-pose (legs
# together, arms out) written before the motion: leading_tpose_frame.
name: cmu
description: "CMU mocap database BVH (Hips, LHipJoint, LeftUpLeg, ..., LowerBack, Spine, Spine1, Neck, Neck1, Head, ...)"
length_unit_m: 0.0564444    # inches / 0.45
rest_pose: tpose
leading_tpose_frame: true
segments:
  Pelvis: {joint: Hips, origin: [LeftUpLeg, RightUpLeg]}
  L5: {joint: LowerBack}
  L3: {joint: Spine}
  T12: {interpolate: [L3, T8], fraction: 0.5}
  T8: {joint: Spine1}
  Neck: {joint: Neck1}
  Head: {joint: Head}
  RightShoulder: {joint: RightShoulder}
  RightUpperArm: {joint: RightArm, rest_axis: "-z"}
  RightForeArm: {joint: RightHand, origin: [RightForeArm], tip: RightHand, rest_axis: "-z"}
  RightHand: {joint: RightFingerBase, origin: [RightHand], tip: RightHandIndex1/End, rest_axis: "-z"}
  LeftShoulder: {joint: LeftShoulder}
  LeftUpperArm: {joint: LeftArm, rest_axis: "-z"}
  LeftForeArm: {joint: LeftHand, origin: [LeftForeArm], tip: LeftHand, rest_axis: "-z"}
  LeftHand: {joint: LeftFingerBase, origin: [LeftHand], tip: LeftHandIndex1/End, rest_axis: "-z"}
  RightUpperLeg: {joint: RightUpLeg, rest_axis: "-z"}
  RightLowerLeg: {joint: RightLeg, rest_axis: "-z"}
  RightFoot: {joint: RightFoot}
  RightToe: {joint: RightToeBase}
  LeftUpperLeg: {joint: LeftUpLeg, rest_axis: "-z"}
  LeftLowerLeg: {joint: LeftLeg, rest_axis: "-z"}
  LeftFoot: {joint: LeftFoot}
  LeftToe: {joint: LeftToeBase}
