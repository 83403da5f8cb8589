"""Face motion of the synthetic talking heads: phonemes -> visemes -> ICT blendshape weights
with coarticulation, blinks, and head motion, sampled at the video frame rate.

**Visemes.** The 15 visemes of the common lip-sync set (``sil``; consonants ``PP`` p b m,
``FF`` f v, ``TH`` th, ``DD`` t d, ``kk`` k g ng, ``CH`` ch j sh zh, ``SS`` s z, ``nn`` n l,
``RR`` r; vowels ``aa``, ``E``, ``ih``, ``oh``, ``ou``). :data:`PHONEME_VISEMES` maps
espeak-ng's English phoneme mnemonics to them; a diphthong maps to two visemes, the first
for the first half of the phoneme, the second for the rest (``aI`` -> ``aa``, ``ih``). A
mnemonic not in the table is looked up without its trailing marks (digits, ``#``, ``;``,
``-``: ``@2`` -> ``@``), then by its first letter; anything else is ``nn`` (a weak, nearly
neutral shape). :data:`VISEME_WEIGHTS` gives each viseme's ICT-FaceKit blendshape weights
(``jawOpen``, ``mouthClose``, ``mouthFunnel``, ``mouthPucker``, ``mouthStretch_L/R``,
``mouthPress_L/R``, ``mouthRollLower``, ``mouthSmile_L/R``, ...).

**Coarticulation** (dominance blending after Cohen and Massaro): each phoneme ``i`` spanning
``[s_i, e_i)`` (its onset to the next phoneme's onset) has a dominance
``D_i(t) = a_i * r(|t - c_i|)`` with ``c_i`` the span's centre and ``r`` a raised-cosine
ramp: 1 inside the span, ``0.5 (1 + cos(pi (d - h_i) / w_i))`` within ``w_i`` beyond it
(``h_i`` half the span), 0 further away; the weights at time ``t`` are
``sum_i D_i(t) W_i / sum_i D_i(t)``. Strong visemes (lip closures ``PP``, ``FF``, rounded
``ou``) have a large ``a`` and reach their targets; weak ones (``kk``, ``nn``, ``DD``, ``h``)
take the shape of their neighbours, as in real speech. Ramps are :data:`RAMP_S` (80 ms)
for consonants and 100 ms for vowels; pauses (``_``) are ``sil`` (neutral mouth).

**Blinks** come at log-normal intervals (median 2.8 s, sigma 0.5, at least 0.8 s: the
blink rate of people speaking, about 20 a minute); each closes in 80-100 ms, stays closed
20-40 ms and opens in 150-220 ms (raised-cosine edges), to ``eyeBlink_L/R`` 0.85-1.

**Head motion**: yaw / pitch / roll and translation are each a sum of four sinusoids of
random frequency (0.05-0.6 Hz) and phase, scaled to a standard deviation of
``motion_deg`` / 2 (yaw; pitch 0.75 of it, roll 0.5) and ``motion_mm`` / 2; on top, at
exponential intervals (mean :data:`TURN_INTERVAL_S`), an occasional larger turn of
10-20 degrees yaw (either side, 0.5-0.8 s raised-cosine ramps, held 0.6-1.6 s).
"""
from __future__ import annotations

import numpy as np

__all__ = ["VISEMES", "PHONEME_VISEMES", "VISEME_WEIGHTS", "VISEME_DOMINANCE", "viseme_of",
           "viseme_track", "mouth_weights", "blink_weights", "head_motion", "RAMP_S"]

VISEMES = ("sil", "PP", "FF", "TH", "DD", "kk", "CH", "SS", "nn", "RR",
           "aa", "E", "ih", "oh", "ou")

#: espeak-ng English phoneme mnemonic -> viseme (or two visemes for a diphthong).
PHONEME_VISEMES: dict[str, str | tuple[str, str]] = {
    # pauses
    "_": "sil", "_:": "sil", "_!": "sil", "_|": "sil", "||": "sil", "|": "sil",
    # bilabials, labiodentals, dentals
    "p": "PP", "b": "PP", "m": "PP",
    "f": "FF", "v": "FF",
    "T": "TH", "D": "TH",
    # alveolar stops and nasals, velars, glottals
    "t": "DD", "d": "DD", "t#": "DD", "t2": "DD", "d#": "DD",
    "n": "nn", "l": "nn", "@L": "nn", "n-": "nn", "l-": "nn",
    "k": "kk", "g": "kk", "N": "kk", "x": "kk", "h": "kk", "?": "kk",
    # postalveolars, sibilants, approximants
    "tS": "CH", "dZ": "CH", "S": "CH", "Z": "CH",
    "s": "SS", "z": "SS",
    "r": "RR", "r-": "RR", "@r": "RR", "3": "RR", "3:": "RR",
    "w": "ou", "j": "ih", ";": "ih",  # ";": espeak-ng's palatalisation (a brief j)
    # vowels
    "a": "aa", "aa": "aa", "A:": "aa", "A@": "aa", "V": "aa",
    "@": "E", "a#": "E", "E": "E", "e@": "E", "e": "E",
    "I": "ih", "I#": "ih", "i": "ih", "i:": "ih",
    "0": "oh", "O": "oh", "O:": "oh", "O@": "oh", "o@": "oh",
    "U": "ou", "u:": "ou", "U@": "ou",
    # diphthongs
    "eI": ("E", "ih"), "aI": ("aa", "ih"), "aI@": ("aa", "ih"), "OI": ("oh", "ih"),
    "oU": ("oh", "ou"), "aU": ("aa", "ou"), "aU@": ("aa", "ou"), "i@": ("ih", "E"),
}

#: viseme -> ICT-FaceKit blendshape weights (left and right alike).
VISEME_WEIGHTS: dict[str, dict[str, float]] = {
    "sil": {},
    "PP": {"jawOpen": 0.04, "mouthPress_L": 0.45, "mouthPress_R": 0.45,
           "mouthRollUpper": 0.1, "mouthRollLower": 0.15},
    "FF": {"jawOpen": 0.1, "mouthRollLower": 0.55, "mouthUpperUp_L": 0.25,
           "mouthUpperUp_R": 0.25},
    "TH": {"jawOpen": 0.18, "mouthStretch_L": 0.1, "mouthStretch_R": 0.1},
    "DD": {"jawOpen": 0.2, "mouthStretch_L": 0.15, "mouthStretch_R": 0.15},
    "kk": {"jawOpen": 0.25, "mouthStretch_L": 0.1, "mouthStretch_R": 0.1},
    "CH": {"jawOpen": 0.15, "mouthFunnel": 0.5, "mouthPucker": 0.25},
    "SS": {"jawOpen": 0.08, "mouthStretch_L": 0.3, "mouthStretch_R": 0.3,
           "mouthSmile_L": 0.1, "mouthSmile_R": 0.1},
    "nn": {"jawOpen": 0.18, "mouthStretch_L": 0.1, "mouthStretch_R": 0.1},
    "RR": {"jawOpen": 0.15, "mouthPucker": 0.35, "mouthFunnel": 0.25},
    "aa": {"jawOpen": 0.6, "mouthLowerDown_L": 0.2, "mouthLowerDown_R": 0.2},
    "E": {"jawOpen": 0.35, "mouthStretch_L": 0.3, "mouthStretch_R": 0.3,
          "mouthSmile_L": 0.12, "mouthSmile_R": 0.12},
    "ih": {"jawOpen": 0.2, "mouthStretch_L": 0.35, "mouthStretch_R": 0.35,
           "mouthSmile_L": 0.2, "mouthSmile_R": 0.2},
    "oh": {"jawOpen": 0.4, "mouthFunnel": 0.55, "mouthPucker": 0.2},
    "ou": {"jawOpen": 0.15, "mouthPucker": 0.8, "mouthFunnel": 0.3},
}

#: viseme -> dominance ``a`` (how strongly it holds its shape against its neighbours).
VISEME_DOMINANCE: dict[str, float] = {
    "sil": 0.6, "PP": 10.0, "FF": 4.0, "TH": 0.5, "DD": 0.3, "kk": 0.25, "CH": 0.7,
    "SS": 0.6, "nn": 0.3, "RR": 0.6, "aa": 0.7, "E": 0.6, "ih": 0.6, "oh": 0.7, "ou": 0.8,
}
#: phonemes whose dominance differs from their viseme's
PHONEME_DOMINANCE = {"h": 0.08, "?": 0.08, "@": 0.35, "a#": 0.35, "j": 0.4, "w": 0.8}
#: raised-cosine ramp (s) beyond a phoneme's span: consonants; vowels and pauses: VOWEL_RAMP_S
RAMP_S = 0.08
VOWEL_RAMP_S = 0.10
TURN_INTERVAL_S = 10.0
_VOWEL_VISEMES = {"aa", "E", "ih", "oh", "ou", "sil"}


def viseme_of(phoneme: str) -> str | tuple[str, str]:
    """The viseme (or diphthong's two visemes) of an espeak-ng mnemonic (module docstring)."""
    p = phoneme.strip().lstrip("',%=")
    if p in PHONEME_VISEMES:
        return PHONEME_VISEMES[p]
    q = p.rstrip("0123456789#;-")
    if q in PHONEME_VISEMES:
        return PHONEME_VISEMES[q]
    if p[:1] in PHONEME_VISEMES:
        return PHONEME_VISEMES[p[:1]]
    return "nn"


def viseme_track(phonemes, duration: float) -> list[tuple[str, float, float, float]]:
    """[(viseme, start s, end s, dominance)]: the phonemes [(mnemonic, onset s)] of a clip
    of ``duration`` s as viseme spans; silence before the first phoneme and diphthongs split
    in two."""
    track = []
    phonemes = sorted(phonemes, key=lambda p: p[1])
    if not phonemes or phonemes[0][1] > 0:
        track.append(("sil", 0.0, phonemes[0][1] if phonemes else duration,
                      VISEME_DOMINANCE["sil"]))
    for k, (p, start) in enumerate(phonemes):
        end = phonemes[k + 1][1] if k + 1 < len(phonemes) else max(duration, start)
        v = viseme_of(p)
        key = p.strip().lstrip("',%=")
        if isinstance(v, tuple):
            mid = 0.5 * (start + end)
            for part, a, b in ((v[0], start, mid), (v[1], mid, end)):
                track.append((part, a, b, PHONEME_DOMINANCE.get(key, VISEME_DOMINANCE[part])))
        else:
            track.append((v, start, end, PHONEME_DOMINANCE.get(key, VISEME_DOMINANCE[v])))
    return track


def _ramp(d: np.ndarray, half: float, width: float) -> np.ndarray:
    x = np.clip((d - half) / width, 0.0, 1.0)
    return 0.5 * (1.0 + np.cos(np.pi * x))


def mouth_weights(phonemes, duration: float, times: np.ndarray,
                  names=None) -> dict[str, np.ndarray]:
    """Blendshape weight curves {name: (T,)} at ``times`` (s) of the mouth speaking
    ``phonemes`` [(mnemonic, onset s)], coarticulated by dominance blending (module
    docstring). ``names``: the head model's expression names (others are left out)."""
    times = np.asarray(times, np.float64)
    track = viseme_track(phonemes, duration)
    keys = sorted({k for v, *_ in track for k in VISEME_WEIGHTS[v]})
    if names is not None:
        known = set(names)
        keys = [k for k in keys if k in known]
    num = np.zeros((len(times), len(keys)))
    den = np.full(len(times), 1e-9)
    for v, start, end, a in track:
        width = VOWEL_RAMP_S if v in _VOWEL_VISEMES else RAMP_S
        d = np.abs(times - 0.5 * (start + end))
        dom = a * _ramp(d, 0.5 * (end - start), width)
        den += dom
        target = np.array([VISEME_WEIGHTS[v].get(k, 0.0) for k in keys])
        num += dom[:, None] * target[None, :]
    w = num / den[:, None]
    return {k: w[:, j] for j, k in enumerate(keys)}


def blink_times(duration: float, rng) -> list[tuple[float, float, float, float, float]]:
    """[(start s, close s, hold s, open s, depth)] of the blinks in ``duration`` s."""
    out = []
    t = rng.uniform(0.3, 2.0)
    while t < duration:
        close, hold, opening = rng.uniform(0.08, 0.10), rng.uniform(0.02, 0.04), \
            rng.uniform(0.15, 0.22)
        out.append((t, close, hold, opening, rng.uniform(0.85, 1.0)))
        t += max(0.8, float(rng.lognormal(np.log(2.8), 0.5)))
    return out


def blink_weights(duration: float, times: np.ndarray, rng) -> tuple[np.ndarray, list]:
    """(T,) ``eyeBlink`` weight at ``times`` and the blinks (:func:`blink_times`)."""
    times = np.asarray(times, np.float64)
    blinks = blink_times(duration, rng)
    w = np.zeros(len(times))
    for start, close, hold, opening, depth in blinks:
        u = times - start
        rise = 0.5 * (1 - np.cos(np.pi * np.clip(u / close, 0, 1)))
        fall = 0.5 * (1 + np.cos(np.pi * np.clip((u - close - hold) / opening, 0, 1)))
        inside = (u >= 0) & (u <= close + hold + opening)
        w = np.maximum(w, np.where(inside, depth * np.minimum(rise, fall), 0.0))
    return w, blinks


def _wander(times: np.ndarray, rng, std: float) -> np.ndarray:
    freq = rng.uniform(0.05, 0.6, size=4)
    phase = rng.uniform(0, 2 * np.pi, size=4)
    amp = rng.uniform(0.5, 1.0, size=4)
    x = (amp[None] * np.sin(2 * np.pi * freq[None] * times[:, None] + phase[None])).sum(1)
    norm = np.sqrt(0.5 * (amp ** 2).sum())  # the sum's standard deviation over a long clip
    return std * x / norm


def head_motion(duration: float, times: np.ndarray, rng, motion_deg: float = 3.0,
                motion_mm: float = 3.0, turn_deg: tuple[float, float] = (10.0, 20.0)
                ) -> tuple[np.ndarray, np.ndarray, list]:
    """(angles (T, 3) yaw, pitch, roll in degrees; translation (T, 3) mm; turns
    [(start s, ramp s, hold s, yaw deg)]) at ``times``: the wander and occasional turns of
    the module docstring."""
    times = np.asarray(times, np.float64)
    s = motion_deg / 2
    angles = np.stack([_wander(times, rng, s), _wander(times, rng, 0.75 * s),
                       _wander(times, rng, 0.5 * s)], 1)
    trans = np.stack([_wander(times, rng, motion_mm / 2) for _ in range(3)], 1)
    turns = []
    t = rng.exponential(TURN_INTERVAL_S * 0.6)
    while t < duration and turn_deg[1] > 0:
        ramp, hold = rng.uniform(0.5, 0.8), rng.uniform(0.6, 1.6)
        yaw = rng.uniform(*turn_deg) * rng.choice([-1.0, 1.0])
        turns.append((float(t), float(ramp), float(hold), float(yaw)))
        u = times - t
        up = 0.5 * (1 - np.cos(np.pi * np.clip(u / ramp, 0, 1)))
        down = 0.5 * (1 + np.cos(np.pi * np.clip((u - ramp - hold) / ramp, 0, 1)))
        angles[:, 0] += yaw * np.minimum(up, down)
        t += 2 * ramp + hold + rng.exponential(TURN_INTERVAL_S)
    return angles, trans, turns
