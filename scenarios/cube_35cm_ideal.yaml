# cube_35cm with the 'ideal' sensors: the simulator the paper's datasets were made with (bit-identical drops);
# keep it for reproducing the paper. The bundled cube_35cm.yaml uses the 'realistic' preset.
# The paper's Dataset H: the same cube released 5 cm higher (0.35 m).
name: cube_35cm_ideal
description: Red 3 cm wooden cube released from 0.35 m (the paper's 108-drop Dataset H)
object:
  shape: cube
  size_m: 0.03
  density_kg_m3: 680.0
release:
  height_m: 0.35
  xy_m: [0.50, 0.0]
sensors:
  preset: ideal
