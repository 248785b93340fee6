"""Vision: colour tracking of both cameras, ChArUco calibration of the table plane, the paper's trajectories and features of an observed track."""
