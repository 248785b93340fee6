# A recovery limited to top-down views and grasps (recovery.max_tilt_deg: 0, e.g. a gripper whose camera or
# fingers must stay vertical) lets the cube go at full stretch: every trial's cube ends beyond the arm's top-down
# reach, and the right outcome is to ask for help with the reason out_of_reach.
#
# How: the release is 0.729 m from the base axis, just 5 cm above the table, with small disturbances (the gripper opens
# almost cleanly), so the cube lands within a few centimetres of the release point. The Gen3's top-down grasp reaches
# 0.734 m at table height, its pre-grasp (recovery.approach_height_m = 0.10 m above the grasp) 0.721 m, and the
# recovery also keeps recovery.reach_margin_m = 0.02 m from full stretch, so the top-down working reach is about
# 0.70 m. Over seeds 0-399 the cube ends 0.704-0.757 m from the base axis (min 4 mm beyond the working reach; the
# tests run seeds 0-5). The open fingers hide the falling cube from the wrist camera in most drops: the robot then
# predicts (the release point for search-only), looks once at the predicted spot (it can look where it cannot grasp),
# sees the cube and refuses it in the re-centring's reachability check; a cube the camera still sees is refused in
# the plan step, before the arm moves. With the default leaning views and grasps (max_tilt_deg 60) the same drops
# are grasped: the arm reaches about 0.9 m leaning 45-60 deg away from its base (tests/test_recovery_episodes.py).
name: unreachable
description: Top-down-only recovery, cube let go at full stretch (0.729 m) just above the table; every end is beyond the top-down reach
object:
  shape: cube
  size_m: 0.03
release:
  height_m: 0.05
  xy_m: [0.729, 0.0]
  lateral_speed_std_mps: 0.01
  spin_mean_rad_s: 0.0
  spin_std_rad_s: 0.3
  spin_vertical_std_rad_s: 0.3
  tilt_std_deg: 1.0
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
recovery:
  max_tilt_deg: 0.0         # straight down only: views and grasps may not lean
# Sensor realism (sim/realism/, docs/sensor_realism.md); unreachable_ideal.yaml keeps the paper's ideal sensors.
sensors:
  preset: realistic
