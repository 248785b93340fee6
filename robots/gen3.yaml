# Kinova Gen3 7-DoF + Robotiq 2F-85 stand-in + wrist vision module: the robot facts every part reads.
# Sources: shared/facts/gen3.md (Kinova's ros_kortex gen3 description, the Gen3 user guide, Kinova's MoveIt config,
# the Kortex API docs). Angles in rad, lengths in m. Arm lists are in arm_joints order.

urdf: gen3_2f85.urdf            # relative to robots/urdf/; written for this project from the joint table of gen3.md

arm_joints: [joint_1, joint_2, joint_3, joint_4, joint_5, joint_6, joint_7]   # Kinova's names
finger_joints: [left_finger_joint, right_finger_joint]  # our prismatic stand-in; q = pad face to centre plane (m)

# Published position limits (gen3.md joint table = user guide +-128.9, +-147.8, +-120.3 deg); null = continuous.
joint_limits_rad:
  lower: [null, -2.24, null, -2.57, null, -2.09, null]
  upper: [null, 2.24, null, 2.57, null, 2.09, null]
# Our safety margin, taken off both ends of every limited joint (about 2.9 deg): commands stay clear of the hard
# stops even with tracking overshoot. Continuous joints get none.
limit_margin_rad: 0.05

# Kinova's MoveIt config: 0.8727 rad/s (50 deg/s) for every joint. The URDF maxima are 1.3963 (joints 1-4) and
# 1.2218 (joints 5-7); we plan with the lower MoveIt value.
velocity_limits_rad_s: [0.8727, 0.8727, 0.8727, 0.8727, 0.8727, 0.8727, 0.8727]
# Kinova's MoveIt config.
acceleration_limits_rad_s2: [1.0, 1.0, 1.0, 1.0, 10.0, 10.0, 10.0]
# Kinova publishes no jerk limit. Our choice: 10 x the acceleration limit, so a 0 -> a_max ramp takes 0.1 s
# (smooth for the large actuators, and still short next to a 0.87 s 0 -> v_max ramp at 1 rad/s^2).
jerk_limits_rad_s3: [10.0, 10.0, 10.0, 10.0, 100.0, 100.0, 100.0]

cartesian_limits:               # Kinova's MoveIt config / Kortex twist limits
  linear_m_s: 0.5
  angular_rad_s: 1.74

# Kinova's home, deg (0, 15, 180, 230, 0, 55, 90) in rad; joint_4's 230 deg wrapped to -130 deg to lie in its limits.
home_q_rad: [0.0, 0.261799, 3.141593, -2.268928, 0.0, 0.959931, 1.570796]
# Drop pose seed: grasp_frame at (0.50, 0.0, 0.315) m, end_effector_link z straight down (camera looking down),
# yaw 0 (sim.arm_pose.look_down_rotation); computed with sim.arm_pose.solve_look_down_pose from home, rounded
# to 1e-4 rad (that moves grasp_frame by < 0.1 mm).
drop_seed_q_rad: [-0.0029, 0.4648, 3.1486, -1.2447, 3.1384, 1.4321, 0.0038]

frames:                         # URDF link names
  base: base_link               # world frame: base_link on the table top, z up
  end_effector: end_effector_link   # Kinova's flange frame (user-guide DH frame 8)
  tool: tool_frame              # Kinova's: 0.120 m along end_effector_link z
  camera: camera_color_frame    # Kinova's colour-camera offset; optical z = end_effector_link z
  grasp: grasp_frame            # ours: midway between the pads, 0.135 m along end_effector_link z

gripper:
  stroke_m: 0.085               # Robotiq 2F-85 stroke
  pad_size_m: [0.022, 0.00635, 0.0375]   # Robotiq pad: width, thickness (closing axis), length (approach axis)
  finger_open_m: 0.0425         # per finger: pad gap 2 x 0.0425 = 85 mm
  finger_closed_m: 0.0          # pads touch

camera:                         # Gen3 vision module colour stream, Kinova's default 640x480 calibration (Kortex)
  width: 640
  height: 480
  fx: 653.7                     # horizontal FOV about 52.2 deg
  fy: 653.7
  cx: 319.5                     # image centre (pixel-centre convention, as in sim.cameras)
  cy: 239.5
  fps: 30

# The base (base_link: cylinder r 0.050 m, 0.150 m high) and the shoulder actuator above it (shoulder_link: r 0.045 m
# up to the second joint at 0.2848 m), as one vertical cylinder about the base axis that the recovery's gripper and
# forearm must keep clear of (recovery.envelope). Read from our URDF's collision primitives.
base_column:
  radius_m: 0.050
  height_m: 0.285
