# A shift for perception.robustness under realistic sensors: cube_30cm in a room outside the realistic preset's
# ranges: smaller (2.8-3.6 x 2.6-3.4 x 2.3-2.5 m against 4-10 x 3.5-8 x 2.6-3.5) and more reverberant (RT60 0.7-0.95 s,
# above the 0.16-0.61 s measured in a lab, shared/facts/sensors.md: a small hard-walled workshop). Everything else,
# the other ranges included, as cube_30cm.
# Every key not given here takes the default documented in sim/scenario.py and sim/audio/config.py.
name: cube_30cm_realistic_other_room
description: cube_30cm under realistic sensors in a small reverberant room (RT60 0.7-0.95 s; robustness shift)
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
sensors:
  preset: realistic
  audio:
    room_size_x_m_range: [2.8, 3.6]
    room_size_y_m_range: [2.6, 3.4]
    room_size_z_m_range: [2.3, 2.5]
    rt60_s_range: [0.7, 0.95]
