# off_table with the 'ideal' sensors: the simulator the paper's datasets were made with (bit-identical drops);
# keep it for reproducing the paper. The bundled off_table.yaml uses the 'realistic' preset.
# The arm lets a dull (barely bouncing) cube go right over the table's +y edge: every trial's cube either falls to
# the floor or stays balanced within 3 cm of the edge, and the right outcome is to ask for help with the reason
# off_table.
#
# How: the release point (0.35, 0.50) lies on the table's edge line (the table spans y in [-0.5, 0.5]), 5 cm above the
# table; with restitution 0.05 the cube does not bounce back across the table but tips off the edge or settles on
# it. Over seeds 0-199, 149 fell to the floor and 51 stayed with their centres 0.4-24 mm inside the edge, all within
# recovery.table_edge_margin_m = 0.03 m, where a top-down grasp would reach past the edge. A cube on the floor that
# the wrist camera still sees is back-projected onto the table plane beyond the edge; a lost one is predicted (the
# release point for search-only, 0 mm inside the edge): either way the target is off the table.
name: off_table_ideal
description: Dull cube let go over the table's edge; it falls off or stays on the edge
object:
  shape: cube
  size_m: 0.03
  restitution: 0.05
  lateral_friction: 0.6
release:
  height_m: 0.05
  xy_m: [0.35, 0.50]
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
  preset: ideal
