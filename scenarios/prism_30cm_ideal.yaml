# prism_30cm with the 'ideal' sensors: the simulator the paper's datasets were made with (bit-identical drops);
# keep it for reproducing the paper. The bundled prism_30cm.yaml uses the 'realistic' preset.
# The paper's Dataset T: a triangular block (the cube cut in half along a face diagonal) from 0.30 m.
name: prism_30cm_ideal
description: Red triangular wooden block, half of the 3 cm cube, released from 0.30 m (the paper's 115-drop Dataset T)
object:
  shape: prism
  size_m: 0.03
  density_kg_m3: 680.0      # half the cube: 9.2 g
release:
  height_m: 0.30
  xy_m: [0.50, 0.0]
sensors:
  preset: ideal
