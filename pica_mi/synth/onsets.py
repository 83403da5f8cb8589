"""Energy onsets of speech audio, to check phoneme onsets against the sound itself.

:func:`energy_onsets`: the signal's RMS envelope in a 10 ms window every 1 ms, in dB
relative to its loudest window; an onset is where the envelope rises through
``threshold_db`` (default -30 dB) after at least ``min_silence`` s (default 60 ms) below it.
:func:`phrase_onsets`: the phonemes that start speech after a pause (espeak-ng's ``_``) or
at the start of a clip. :func:`onset_errors`: for each phrase onset, the distance (s) to
the nearest energy onset.
"""
from __future__ import annotations

import numpy as np

from pica_mi.synth.speech import PAUSES

__all__ = ["energy_onsets", "phrase_onsets", "onset_errors"]


def energy_onsets(samples: np.ndarray, sample_rate: int, threshold_db: float = -30.0,
                  min_silence: float = 0.06, window: float = 0.01) -> np.ndarray:
    """Times (s) where speech starts after silence (module docstring)."""
    x = np.asarray(samples, np.float64)
    hop = max(1, sample_rate // 1000)
    win = max(hop, int(round(window * sample_rate)))
    c = np.concatenate([[0.0], np.cumsum(x * x)])
    starts = np.arange(0, max(len(x) - win, 0) + 1, hop)
    rms = np.sqrt((c[starts + win] - c[starts]) / win)
    db = 20 * np.log10(np.maximum(rms, 1e-12))
    db -= db.max()
    loud = db > threshold_db
    out, quiet = [], int(min_silence * 1000)
    run = quiet  # the start counts as after silence
    for k, on in enumerate(loud):
        if on:
            if run >= quiet:
                out.append((starts[k] + win / 2) / sample_rate)
            run = 0
        else:
            run += 1
    return np.array(out)


def phrase_onsets(phonemes) -> np.ndarray:
    """Onsets (s) of the phonemes [(mnemonic, onset s)] that follow a pause or start."""
    out, after_pause = [], True
    for p, t in phonemes:
        if p in PAUSES:
            after_pause = True
        elif after_pause:
            out.append(t)
            after_pause = False
    return np.array(out)


def onset_errors(phonemes, samples, sample_rate, **kw) -> np.ndarray:
    """|phrase onset - nearest energy onset| (s), one per phrase onset."""
    ref = phrase_onsets(phonemes)
    found = energy_onsets(samples, sample_rate, **kw)
    if len(ref) == 0 or len(found) == 0:
        return np.full(len(ref), np.inf)
    return np.abs(ref[:, None] - found[None, :]).min(1)
