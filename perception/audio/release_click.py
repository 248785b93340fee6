"""The gripper's release click: a peak in the audio before the first impact, which is not an impact.

Under the `realistic` sensors (docs/sensor_realism.md) the 2F-85's fingers click when they open, 55-70 dB SPL at 1 m,
15-30 dB under the first impact. The peak picker (`perception.audio.features.detect_bounce_peaks`) finds that click
in about a quarter of the drops (26 of the 108 drops of HR, 2026-12-21): then the "first impact" of every audio
feature is the click, one fall time (0.24 s from 0.30 m) before the object reaches the table. The paper's bounce
duration (B1) grows by that fall time, and the localiser's per-impact features are shifted by one slot.

A clip does not say when the gripper opened (the recording is not synchronised with the cameras), so the click is
recognised from the audio alone, by what a falling object cannot do: its first impact is the hardest, because it
falls from the release height, and a later impact is louder only when it comes within a bounce of a glancing first
contact. A peak is a release click when the first peak at least `margin_db` louder than it follows it after between
`min_lead_s` and `max_lead_s` (the fall times from 5 cm to 1.8 m: sqrt(2 h / g)); one that comes sooner is the slap
after a glancing first contact. Leading peaks are tested in order, so a click heard twice (the fingers stopping, the
drive reversing) goes as a whole; the test stops at the first peak that passes as an impact.

The margin was chosen on HR: its 26 clicks were 10.8-29.8 dB under the impact that followed them (263-266 ms later),
and the rule fires on none of its 82 drops without a click. docs/results.md ("The gripper's release click") checks
it on TR, DC150 and the ideal DCI60.
"""
from __future__ import annotations

import numpy as np

MIN_LEAD_S = 0.10
"""Shortest fall time of a release (s): sqrt(2 x 0.05 m / 9.81 m/s^2), a release 5 cm above the table."""
MAX_LEAD_S = 0.60
"""Longest fall time considered (s): a release 1.8 m above the table."""
MARGIN_DB = 10.0
"""How much louder than a click the first impact is, at least (dB, in the peak picker's envelope levels)."""


def leading_release_clicks(times_s: np.ndarray, levels_db: np.ndarray, min_lead_s: float = MIN_LEAD_S,
                           max_lead_s: float = MAX_LEAD_S, margin_db: float = MARGIN_DB) -> int:
    """How many of the first peaks are release clicks (module docstring); 0 when the first peak is an impact.

    Args:
        times_s: (P,) peak times in ascending order (s, any origin).
        levels_db: (P,) their levels (dB; only differences matter).
    """
    t = np.asarray(times_s, dtype=float)
    lv = np.asarray(levels_db, dtype=float)
    if t.shape != lv.shape or t.ndim != 1:
        raise ValueError(f"times_s and levels_db must be two (P,) arrays, got {t.shape} and {lv.shape}")
    n = 0
    while n < len(t) - 1:
        louder = np.flatnonzero(lv[n + 1:] - lv[n] >= margin_db)
        if len(louder) == 0 or not min_lead_s <= t[n + 1 + louder[0]] - t[n] <= max_lead_s:
            break
        n += 1
    return n


def bounce_peaks(audio: np.ndarray, sample_rate: float, picker=None, clip=None):
    """`perception.audio.features.detect_bounce_peaks` of a clip from time 0 (a `BouncePeaks`, release clicks
    included). With `clip` (the clip's `HighpassedClip`), computed once per picker setting and kept on the clip, so
    the features that share it (the GCC crop, the localiser) pick the peaks once.

    Args:
        audio: (C, N) or (N,) samples. sample_rate: Hz. picker: a `PeakPickerConfig` (None: the default).
    """
    from perception.audio.features import PeakPickerConfig, detect_bounce_peaks

    picker = picker if picker is not None else PeakPickerConfig()
    if clip is None:
        return detect_bounce_peaks(audio, int(sample_rate), 0.0, picker)
    key = ("bounce_peaks", picker, int(sample_rate))
    if key not in clip.derived:
        clip.derived[key] = detect_bounce_peaks(audio, int(sample_rate), 0.0, picker, clip=clip)
    return clip.derived[key]


def impact_peaks(audio: np.ndarray, sample_rate: float, picker=None, reject_release_click: bool = True, clip=None):
    """The clip's impact peaks (a `BouncePeaks`): `bounce_peaks` without the leading release clicks, or with them
    when `reject_release_click` is False (settings saved before the rule)."""
    peaks = bounce_peaks(audio, sample_rate, picker, clip)
    return drop_release_clicks(peaks) if reject_release_click else peaks


def drop_release_clicks(peaks):
    """`peaks` (a `BouncePeaks`) without its leading release clicks (the same object when there are none)."""
    from perception.audio.features import BouncePeaks

    n = leading_release_clicks(peaks.times_s, peaks.levels_db)
    if n == 0:
        return peaks
    return BouncePeaks(peaks.times_s[n:], peaks.levels_db[n:], peaks.noise_floor)


__all__ = ["MARGIN_DB", "MAX_LEAD_S", "MIN_LEAD_S", "bounce_peaks", "drop_release_clicks", "impact_peaks",
           "leading_release_clicks"]
