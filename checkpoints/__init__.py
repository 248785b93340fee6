"""Shipped model checkpoints (`*.pt`), trained on Dataset S by the commands in docs/results.md."""
