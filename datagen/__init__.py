"""Dataset generation: the one job that needs both the simulator and perception (simulate, track, calibrate, write the paper's datasets)."""
