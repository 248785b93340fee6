"""Drop audio: 7-channel, 48 kHz microphone-array clips synthesised from the simulation's contact events.

Modules, one concept each: `config` (settings), `calibration` (levels), `modal` (impact sound), `friction` (sliding
noise), `propagation` (direct and table-image paths), `room` (reverberation), `noise` (ambient, motors, self-noise)
and `synth` (the entry point `synthesize_drop_audio`). The array's geometry is the rig's (`rig.mic_array`). Nothing
is imported here, so that reading a scenario does not load the synthesis (scipy.signal takes about 2 s).
"""
