# The paper's Dataset T: a triangular block (the cube cut in half along a face diagonal) from 0.30 m.
name: prism_30cm
description: Red triangular wooden block, half of the 3 cm cube, released from 0.30 m (the paper's 115-drop Dataset T)
object:
  shape: prism
  size_m: 0.03
  density_kg_m3: 680.0      # half the cube: 9.2 g
release:
  height_m: 0.30
  xy_m: [0.50, 0.0]
# Sensor realism (sim/realism/, docs/sensor_realism.md); prism_30cm_ideal.yaml keeps the paper's ideal sensors.
sensors:
  preset: realistic
