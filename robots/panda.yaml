# Franka Emika Panda with the Franka Hand, from the example-robot-data package, plus a wrist camera added here.
# Sources: Franka's FCI documentation "Robot and interface specifications" (joint position, velocity, acceleration
# and jerk limits; Cartesian limits), the panda_description URDF of example-robot-data (joints, links, finger pads),
# Intel's RealSense D435 datasheet (the colour camera that is commonly mounted on the hand). Angles in rad,
# lengths in m. Arm lists are in arm_joints order.

urdf: "example-robot-data:robots/panda_description/urdf/panda.urdf"   # the installed package's share folder

arm_joints: [panda_joint1, panda_joint2, panda_joint3, panda_joint4, panda_joint5, panda_joint6, panda_joint7]
finger_joints: [panda_finger_joint1, panda_finger_joint2]   # prismatic; q = pad face to centre plane (0 .. 0.04)

# Franka's published position limits (the URDF has the same values). No continuous joints.
joint_limits_rad:
  lower: [-2.8973, -1.7628, -2.8973, -3.0718, -2.8973, -0.0175, -2.8973]
  upper: [2.8973, 1.7628, 2.8973, -0.0698, 2.8973, 3.7525, 2.8973]
limit_margin_rad: 0.05          # as on the Gen3: about 2.9 deg off both ends of every joint

# Franka's published joint limits (FCI): dq_max, ddq_max, dddq_max.
velocity_limits_rad_s: [2.1750, 2.1750, 2.1750, 2.1750, 2.6100, 2.6100, 2.6100]
acceleration_limits_rad_s2: [15.0, 7.5, 10.0, 12.5, 15.0, 20.0, 20.0]
jerk_limits_rad_s3: [7500.0, 3750.0, 5000.0, 6250.0, 7500.0, 10000.0, 10000.0]

cartesian_limits:               # Franka's published end-effector limits
  linear_m_s: 1.7
  angular_rad_s: 2.5

# Franka's "ready" pose (0, -pi/4, 0, -3 pi/4, 0, pi/2, pi/4).
home_q_rad: [0.0, -0.785398, 0.0, -2.356194, 0.0, 1.570796, 0.785398]
# Drop pose seed: grasp_frame at (0.50, 0.0, 0.315) m with the wrist camera looking straight down at yaw 0
# (sim.arm_pose.solve_look_down_pose from home), rounded to 1e-4 rad.
drop_seed_q_rad: [0.0, -0.1267, 0.0, -2.2505, 0.0, 2.1238, 0.7854]

frames:
  base: panda_link0
  end_effector: panda_link8     # the flange
  tool: panda_hand_tcp          # the URDF's tool centre point, between the fingertips
  camera: camera_color_frame    # added below
  grasp: grasp_frame            # added below

# Frames the URDF lacks (parent link + offset, URDF rpy convention).
added_frames:
  # Midway between the finger pads, at the URDF's TCP, turned so that x is the fingers' closing axis (the hand's
  # y axis) and z the approach, the convention of the Gen3's grasp_frame.
  grasp_frame:
    parent: panda_hand_tcp
    xyz_m: [0.0, 0.0, 0.0]
    rpy_rad: [0.0, 0.0, 1.5707963267948966]
  # A colour camera on the side of the hand (outside its housing), its optical z axis along the approach
  # (OpenCV axes: x along the hand's x, y along the hand's y). 0.065 m off the flange axis keeps the fingers out
  # of its view.
  camera_color_frame:
    parent: panda_hand
    xyz_m: [0.065, 0.0, 0.04]
    rpy_rad: [0.0, 0.0, 0.0]

gripper:
  stroke_m: 0.08                # Franka Hand: 80 mm
  pad_size_m: [0.0175, 0.0152, 0.0185]   # the URDF's rubber fingertip box: width, thickness (closing), length
  finger_open_m: 0.04
  finger_closed_m: 0.0

camera:                         # RealSense D435 colour stream at 640x480 (about 55 deg horizontal field of view)
  width: 640
  height: 480
  fx: 615.0
  fy: 615.0
  cx: 319.5
  cy: 239.5
  fps: 30
