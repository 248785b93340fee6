"""Robustness of the shipped models: task success and TDE under sensor faults, noise and shifted setups.

`perturbations` holds the seeded perturbations of a drop's recording, `evaluation` runs and scores them, and
`python -m perception.robustness` is the command line (see its module `perception.robustness.__main__`).
"""
