"""Data: the drop-file format and loader, what a model may see (Observation, Calibration) apart from the truth, feature caches, torch datasets, statistics and the authors' import."""
