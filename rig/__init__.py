"""The bench as data, with no simulator: what the simulated and the real rig share (the seed registry first; camera
models, board definitions, microphone geometry and config helpers move here from sim, see shared DESIGN.md)."""
