"""Drop audio: 7-channel, 48 kHz microphone-array clips synthesised from the simulation's contact events.

Modules, one concept each: `config` (settings), `calibration` (levels), `mic_array` (geometry), `modal` (impact
sound), `friction` (sliding noise), `propagation` (direct and table-image paths), `room` (reverberation), `noise`
(ambient, motors, self-noise) and `synth` (the entry point `synthesize_drop_audio`).
"""
from sim.audio.config import (AudioConfig, ClockConfig, FrictionSoundConfig, ImpactSoundConfig, MicArrayConfig,
                              NoiseConfig, RoomConfig, TablePlateConfig)
from rig.mic_array import mic_positions_m
from sim.audio.synth import AudioClip, synthesize_drop_audio

__all__ = ["AudioClip", "AudioConfig", "ClockConfig", "FrictionSoundConfig", "ImpactSoundConfig", "MicArrayConfig",
           "NoiseConfig", "RoomConfig", "TablePlateConfig", "mic_positions_m", "synthesize_drop_audio"]
