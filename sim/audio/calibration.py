"""Level conversions between pressure (Pa), dB SPL and the recorder's full-scale units (FS).

dBFS follows AES17: a full-scale sine (peak 1.0 FS) reads 0 dBFS, so a signal of rms x FS reads 20 log10(sqrt(2) x).
With the Azure Kinect's -22 dBFS at 94 dB SPL, 1 Pa rms reads 10^(-22/20) / sqrt(2) = 0.0562 FS rms, and full scale
(peak 1.0 FS = 17.8 Pa) is 116 dB SPL, the array's overload point.
"""
from __future__ import annotations

import math

import numpy as np

P_REF_PA = 20e-6  # reference pressure of dB SPL (Pa)
DB_SPL_AT_1PA = 20.0 * math.log10(1.0 / P_REF_PA)  # 93.98 dB SPL


def fs_per_pa(sensitivity_dbfs_at_94db_spl: float) -> float:
    """Full-scale units per pascal (FS/Pa): multiply a pressure signal by this to get samples."""
    return 10.0 ** (sensitivity_dbfs_at_94db_spl / 20.0) / math.sqrt(2.0)


def db_spl_to_pa_rms(level_db_spl: float) -> float:
    """Rms pressure (Pa) of a level in dB SPL re 20 µPa."""
    return P_REF_PA * 10.0 ** (level_db_spl / 20.0)


def dbfs_to_rms_fs(level_dbfs: float) -> float:
    """Rms value (FS) of a level in dBFS (AES17)."""
    return 10.0 ** (level_dbfs / 20.0) / math.sqrt(2.0)


def rms_dbfs(samples: np.ndarray) -> float:
    """Level (dBFS, AES17) of samples in FS units, over all elements; -inf for silence."""
    rms = float(np.sqrt(np.mean(np.square(np.asarray(samples, dtype=float)))))
    return -math.inf if rms == 0.0 else 20.0 * math.log10(math.sqrt(2.0) * rms)


def expected_dbfs(level_db_spl: float, sensitivity_dbfs_at_94db_spl: float) -> float:
    """Reading (dBFS) of a sound at `level_db_spl` for a microphone of the given sensitivity."""
    return level_db_spl - DB_SPL_AT_1PA + sensitivity_dbfs_at_94db_spl
