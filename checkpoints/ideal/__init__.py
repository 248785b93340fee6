"""Checkpoints trained on the paper's ideal-sensor dataset S (`*.pt`, by the commands in docs/results.md, "How the
ideal-sensor models were made"): the models of the paper's tables; `Predictor.load("ideal/multimodal")`."""
