# iCub joint configuration read by icub_teleop.robot.icub (typed: RobotConfig).
#
# Per joint, limb joints written once without their l_/r_ prefix:
#   limits_deg: the real robot software's position limits of the Nancy iCub
#     (DESIGN.md §5), in the robot-software convention. The commanded range is
#     this interval (times urdf_sign) intersected with the URDF's limits.
#   urdf_sign: +1 when the URDF joint turns the same way as the robot software.
#     All joints were checked against the URDF's kinematics
#     (tests/test_robot.py::test_joint_directions): positive hip_roll is
#     abduction in both, but the URDF's hip_roll *range* is mirrored
#     ([-119, 17] deg, i.e. mostly adduction, which the leg cannot do):
#     plant_limits_deg below overrides it with the mechanical [-17, 119].
#   velocity_limit_deg_s: commanded joint speed limit (the URDF's 100 rad/s is
#     a placeholder, not a property of the robot).
#   kp [N m/rad], kd [N m s/rad]: position-direct PD gains of the simulated
#     actuator (PdControllerGains, implicit in SAP).
#   reflected_inertia [kg m^2]: rotor inertia times gear ratio squared
#     (iCub's brushless/brushed motors with 100:1 to 160:1 harmonic drives).
#   damping [N m s/rad] (optional): joint viscous damping replacing the URDF's
#     placeholder `damping="1"` on every joint. For the wrists that value is
#     absurd: with 0.45-0.65 N m of effort it caps them near 26 deg/s, so
#     they get 0.02.
robot: iCubNancy01
# the welded links without mass or geometry (sensor, DH and skin frames, the
# soles) as Drake frames instead of bodies: the same physics, 38 bodies
# instead of 60 (mesh_cache.lump_massless_links); the frames keep their names
lump_massless_links: true
joints:
  torso_pitch: {limits_deg: [-20, 70], velocity_limit_deg_s: 60, kp: 800, kd: 10, reflected_inertia: 0.05}
  torso_roll: {limits_deg: [-30, 30], velocity_limit_deg_s: 60, kp: 800, kd: 10, reflected_inertia: 0.05}
  torso_yaw: {limits_deg: [-50, 50], velocity_limit_deg_s: 60, kp: 600, kd: 8, reflected_inertia: 0.05}
  neck_pitch: {limits_deg: [-30, 17], velocity_limit_deg_s: 100, kp: 60, kd: 1, reflected_inertia: 0.01}
  neck_roll: {limits_deg: [-20, 20], velocity_limit_deg_s: 100, kp: 60, kd: 1, reflected_inertia: 0.01}
  neck_yaw: {limits_deg: [-45, 45], velocity_limit_deg_s: 100, kp: 60, kd: 1, reflected_inertia: 0.01}
  shoulder_pitch: {limits_deg: [-95, 10], velocity_limit_deg_s: 100, kp: 400, kd: 5, reflected_inertia: 0.03}
  shoulder_roll: {limits_deg: [0, 160], velocity_limit_deg_s: 100, kp: 400, kd: 5, reflected_inertia: 0.03}
  shoulder_yaw: {limits_deg: [-37, 80], velocity_limit_deg_s: 100, kp: 200, kd: 3, reflected_inertia: 0.02}
  elbow: {limits_deg: [15, 106], velocity_limit_deg_s: 100, kp: 200, kd: 3, reflected_inertia: 0.02}
  wrist_prosup: {damping: 0.02, limits_deg: [-60, 60], velocity_limit_deg_s: 120, kp: 10, kd: 0.1, reflected_inertia: 0.002}
  wrist_pitch: {damping: 0.02, limits_deg: [-80, 25], velocity_limit_deg_s: 120, kp: 10, kd: 0.1, reflected_inertia: 0.002}
  wrist_yaw: {damping: 0.02, limits_deg: [-20, 25], velocity_limit_deg_s: 120, kp: 10, kd: 0.1, reflected_inertia: 0.002}
  hip_pitch: {limits_deg: [-35, 85], velocity_limit_deg_s: 100, kp: 1500, kd: 15, reflected_inertia: 0.08}
  hip_roll: {limits_deg: [-15, 90], velocity_limit_deg_s: 100, kp: 1500, kd: 15, reflected_inertia: 0.08,
             plant_limits_deg: [-17, 119]}
  hip_yaw: {limits_deg: [-70, 70], velocity_limit_deg_s: 100, kp: 800, kd: 8, reflected_inertia: 0.05}
  knee: {limits_deg: [-100, 0], velocity_limit_deg_s: 100, kp: 1500, kd: 15, reflected_inertia: 0.08}
  ankle_pitch: {limits_deg: [-30, 30], velocity_limit_deg_s: 100, kp: 1500, kd: 15, reflected_inertia: 0.05}
  ankle_roll: {limits_deg: [-20, 20], velocity_limit_deg_s: 100, kp: 1000, kd: 10, reflected_inertia: 0.05}
feet:
  # Contact points at the four corners of each sole, in the sole frame
  # ({l,r}_sole: x forward, z up out of the sole, origin on the sole surface).
  # The footprint of the foot mesh in the sole frame is x in [-0.043, 0.113],
  # y in [-0.030, 0.031] m; the points sit 3 mm inside it.
  x_back: -0.040
  x_front: 0.110
  half_width: 0.027
  sphere_radius: 0.003
  friction: 1.0
  point_contact_stiffness: 3.0e5   # N/m per point
  hunt_crossley_dissipation: 20.0  # s/m
