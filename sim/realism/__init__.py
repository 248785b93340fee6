"""Sensor and physics realism of the simulator, chosen by a scenario's `sensors:` section (`ideal` or `realistic`).

Modules: `config` (the section and its ranges), `draw` (one drop's values from its own random stream), `materials`
(table tops), `audio` (noise, microphone errors, rooms, the gripper click, distributed table radiation, clipping),
`camera` (noise, motion blur, JPEG, lighting, dropped frames, timing, hand-eye error), `physics` (finger opening
speed, table contact values). Sources of every range: docs/sensor_realism.md.
"""
