# DifferentialIkController configuration (typed: icub_teleop.control.controller.DifferentialIkConfig).
#
# The stack of the paper (Penco et al., Humanoids 2018, §IV), in its own syntax:
# `+` soft (weighted) priority inside a level, `/` hard (strict) priority
# between levels, highest first; `w*task` scales a task's weight.
# Every task asks J v = gain * e + feed-forward (gain in 1/s; with the 4 ms
# tick the discrete error decays by (1 - gain * period_s) per tick).
# Joint position limits (as velocity bounds over the tick, scaled by
# joint_limit_gain) and joint speed limits (models/icub.yaml) on every level.
period_s: 0.004
# The paper's stack is "(lFoot + rFoot + head) / (com + base + torso + lArm + rArm)".
# Here the CoM gets a level of its own, above the base: with the paper's
# stack the base height/orientation task (soft, same level) pulls the CoM off
# its balanced reference whenever the two conflict (joint limits: the ankles
# stop at -30 deg in a deep drop), and in the fall_back scenario the robot
# sat back over its heels and fell (README, "The paper's experiments").
# Balance first, then mimicry of the base.
stack: "(lFoot + rFoot + head) / com / (base + torso + lArm + rArm)"
# Single support, per stance side; the support phase manager
# (icub_teleop/balance/support_phase.py) picks the stack. The stance foot
# keeps its contact task; the swing sole gets a hard swing task: flat,
# above its contact pose by the lift of the retargeted leg (the human's
# hip/knee/ankle in q_desired, at least a clearance; support_phase.py). The
# CoM keeps its own level: balance first. With `rows: [rx, ry, z]` on the swing tasks and
# `+ rLeg` (`+ lLeg`) on the last level, the swing leg's posture would follow
# the operator's in x, y and yaw too; not the default: the operator's leg
# then moves the robot's foot sideways, and the reaction pushes the ZMP out
# of the stance sole (README, "Single support").
single_support_stacks:
  left: "(lFoot + rSwing + head) / com / (base + torso + lArm + rArm)"
  right: "(rFoot + lSwing + head) / com / (base + torso + lArm + rArm)"
stack_blend_s: 1.0         # a task a stack switch adds blends in over this [s] (minimum jerk)
damping: 1.0e-4            # weight of |v|^2 on every level of hdaqp's fallback (the per-level cascade)
joint_limit_gain: 0.05     # a tick may cover at most this fraction of the way to a limit (80 ms time constant: no jerk at a limit)
integration: open_loop     # open_loop (own configuration) | measured (from plant_state)
# hdaqp: every level in one call of DAQP's hierarchical mode (each level's
# weighted least squares exact, ties broken by the smallest |v|; `damping`
# then only acts in its fallback). A tick it does not solve goes to the
# cascade level by level with the damping, each level by DAQP's dual active
# set; a level DAQP reports infeasible (degenerate: legs at their limits
# under the feet rows) to Clarabel (interior point); a level neither solves
# keeps the level above's optimum (icub_teleop/control/hqp.py).
solver: hdaqp              # the only one
velocity_feedforward: true # v_cmd = solved joint speeds, for the PD's damping term
tasks:
  # feet: each sole held at its pose at the controller's initialization (6D, world)
  lFoot: {type: frame_pose, frame: l_sole, expressed_in: world, gain: 10.0, weight: 1.0}
  rFoot: {type: frame_pose, frame: r_sole, expressed_in: world, gain: 10.0, weight: 1.0}
  # swing soles (single support): the contact pose raised by the support phase
  # manager's feet_offset (flat sole, x, y, yaw of the contact pose)
  lSwing: {type: frame_pose, frame: l_sole, expressed_in: world, gain: 10.0, weight: 1.0}
  rSwing: {type: frame_pose, frame: r_sole, expressed_in: world, gain: 10.0, weight: 1.0}
  # joint postures: references from q_desired (retargeting mapper), feed-forward q_desired_rate
  head: {type: posture, groups: [head], gain: 20.0, weight: 1.0}
  torso: {type: posture, groups: [torso], gain: 20.0, weight: 1.0}
  lArm: {type: posture, groups: [left_arm], gain: 20.0, weight: 1.0}
  rArm: {type: posture, groups: [right_arm], gain: 20.0, weight: 1.0}
  # legs: the swing leg's retargeted hip/knee/ankle (single support)
  lLeg: {type: posture, groups: [left_leg], gain: 10.0, weight: 1.0}
  rLeg: {type: posture, groups: [right_leg], gain: 10.0, weight: 1.0}
  # CoM ground projection: p_WCoM_ref / v_WCoM_ref from the ZMP corrector
  com: {type: com, rows: [x, y], gain: 10.0, weight: 10.0}
  # base_sub: root_link height [m] and roll/pitch/yaw [rad] from the mapper (base_ref)
  base: {type: base, rows: [height, roll, pitch, yaw], gain: 10.0, weight: 1.0}
