"""The bench as data, with no simulator: what the simulated and a real rig share.

`config` (strict YAML sections, `ConfigError`), `cameras` (pinhole models), `charuco` (the calibration boards),
`mic_array` (the 7-microphone array, defined once), `seeds` (the seed registry), `cli` and `files` (the rules every
command follows: one-line errors, checked and atomic outputs). Nothing here imports sim, perception or recovery.
"""
