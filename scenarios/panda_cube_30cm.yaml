# cube_30cm with the Franka Panda (robots/panda.yaml: example-robot-data's Panda with a wrist camera added in the
# robot file) in place of the Gen3: the same drop, the same recovery code; everything arm-specific (joints, limits,
# frames, gripper, camera) comes from the robot file.
name: panda_cube_30cm
description: Red 3 cm wooden cube released from 0.30 m by a Franka Panda
robot: panda
object:
  shape: cube
  size_m: 0.03
  density_kg_m3: 680.0
  color_rgba: [0.8, 0.05, 0.05, 1.0]
  lateral_friction: 0.3
  restitution: 0.53
  rolling_friction: 0.0005
  spinning_friction: 0.0005
release:
  height_m: 0.30
  xy_m: [0.50, 0.0]
physics:
  time_step_s: 0.001
  duration_s: 3.0
wrist_camera:
  width: 320
  height: 240
  fps: 30.0
ceiling_camera:
  width: 320
  height: 240
  fps: 30.0
# Sensor realism (sim/realism/, docs/sensor_realism.md); panda_cube_30cm_ideal.yaml keeps the paper's ideal sensors.
sensors:
  preset: realistic
