"""Shipped model checkpoints (`*.pt`), trained on dataset SR (the bundled scenarios' realistic sensors) by the commands
in docs/results.md; `ideal/` holds those trained on the paper's ideal-sensor dataset S."""
