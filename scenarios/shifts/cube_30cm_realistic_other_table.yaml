# A shift for perception.robustness under realistic sensors: cube_30cm on the other table of
# cube_30cm_other_table.yaml (1.2 x 0.8 m, 18 mm top, against the 1.4 x 1.0 m, 25 mm one of every training drop).
# The realistic preset draws the top's material per drop (sim/realism/materials.py), so the plate's stiffness and
# density come from that draw; its size and thickness are the shift. Everything else as cube_30cm.
# Every key not given here takes the default documented in sim/scenario.py and sim/audio/config.py.
name: cube_30cm_realistic_other_table
description: cube_30cm under realistic sensors on a 1.2 x 0.8 m table with an 18 mm top (robustness shift)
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
table:
  size_m: [1.2, 0.8]
  center_xy_m: [0.45, 0.0]
  thickness_m: 0.018
audio:
  impact:
    table:
      centre_xy_m: [0.45, 0.0]
      size_m: [1.2, 0.8]
      thickness_m: 0.018
      youngs_modulus_pa: 7.0e+9
      density_kg_m3: 550.0
sensors:
  preset: realistic
