# The paper's Dataset H: the same cube released 5 cm higher (0.35 m).
name: cube_35cm
description: Red 3 cm wooden cube released from 0.35 m (the paper's 108-drop Dataset H)
object:
  shape: cube
  size_m: 0.03
  density_kg_m3: 680.0
release:
  height_m: 0.35
  xy_m: [0.50, 0.0]
# Sensor realism (sim/realism/, docs/sensor_realism.md); cube_35cm_ideal.yaml keeps the paper's ideal sensors.
sensors:
  preset: realistic
