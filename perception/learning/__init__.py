"""Learning: training, checkpoints and the paper's metrics."""
