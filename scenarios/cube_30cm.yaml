# The paper's main dataset (S): a red 3 cm wooden cube released from 0.30 m above the table.
# Every key not given here takes the default documented in sim/scenario.py and sim/audio/config.py.
name: cube_30cm
description: Red 3 cm wooden cube released from 0.30 m (the paper's 1404-drop dataset)
object:
  shape: cube
  size_m: 0.03
  density_kg_m3: 680.0      # wood 600-750 kg/m^3 -> 18.4 g
  color_rgba: [0.8, 0.05, 0.05, 1.0]
  lateral_friction: 0.3
  restitution: 0.53         # calibrated with the release disturbances below (docs/drop_statistics.md)
  rolling_friction: 0.0005
  spinning_friction: 0.0005
release:
  height_m: 0.30            # the cube's lowest point above the table at release
  xy_m: [0.50, 0.0]
  arm_yaw_deg: 0.0
  lateral_speed_std_mps: 0.05
  spin_mean_rad_s: 3.2      # tumbling spin about a random horizontal axis, |N(3.2, 0.8)| rad/s
  spin_std_rad_s: 0.8
  spin_vertical_std_rad_s: 1.0
  tilt_std_deg: 6.0
  yaw_std_deg: 5.0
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
# Sensor realism (sim/realism/, docs/sensor_realism.md); cube_30cm_ideal.yaml keeps the paper's ideal sensors.
sensors:
  preset: realistic
