"""The colour of a camera training never saw, from its background plate.

PVA learns a gain and a bias per training camera (section 3.5): the pixel is
``gain I_rgb + I_alpha bias + (1 - I_alpha) I_bg``. A held-out camera was never a target, so
training leaves it at gain 1, bias 0, while its true response differs from the reference
camera's by a few percent, an error that lands on every method alike. A capture stage has an
empty plate per camera (real captures too); the stage wall behind the head is one surface that
every camera sees, so its colour, read through each training camera's learned response, tells
the held-out camera's. Per channel, with ``m_j(P)`` the mean of band j (of 16 horizontal
bands) of plate P over the pixels between the band's 20th and 80th percentiles (robust to the
stands in front of the wall; a median would be a value of the 8-bit plate, whose steps are 2 %
of a dark wall):

    w_j = median_k ((m_j(P_k) - bias_k) / gain_k)   over the training cameras k
    m_j(P_h) = gain_h w_j + bias_h                  least squares over the bands j

The wall's light falls off from top to bottom, which gives the fit the range to tell gain from
bias; where it does not (a flat wall: the fitted gain outside 0.5-2), the bias is the training
cameras' mean and the gain matches the plate's mean level. Test images are never read.
"""
from __future__ import annotations

import json
from pathlib import Path

import numpy as np

__all__ = ["plate_colour", "plates_as_recorded", "true_relative_colour", "response_error"]


def plates_as_recorded(capture) -> bool:
    """Whether ``capture``'s plates went through the cameras' colour as its images did: a
    real capture's (or ``prepare``'s) do; a synthetic capture's only when its manifest says
    ``plates: observed`` (older corpora wrote the stage's linear light)."""
    path = Path(capture.root) / "manifest.json"
    try:
        manifest = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError, json.JSONDecodeError):
        return True
    if not isinstance(manifest, dict) or "synthetic" not in str(manifest.get("format", "")):
        return True
    return (manifest.get("config") or {}).get("plates") == "observed"


def plate_colour(plates: dict, trained: dict, targets: list[str], bands: int = 16) -> dict:
    """``{camera: (gain (3,), bias (3,))}`` of each of ``targets``.

    ``plates``: camera -> (H, W, 3) observed plate; ``trained``: camera -> (gain (3,),
    bias (3,)) learned for the training cameras. ValueError when a camera lacks a plate."""
    lacking = [c for c in list(trained) + list(targets) if plates.get(c) is None]
    if lacking:
        raise ValueError(f"cameras {lacking[:5]} have no background plate")
    if not trained:
        raise ValueError("no trained camera to read the stage wall through")
    levels = {c: _band_means(plates[c], bands) for c in list(trained) + list(targets)}
    wall = np.median(np.stack([(levels[c] - np.asarray(b, np.float64)) / np.asarray(g, np.float64)
                               for c, (g, b) in trained.items()]), 0)  # (bands, 3)
    mean_bias = np.mean([np.asarray(b, np.float64) for _, b in trained.values()], 0)
    out = {}
    for c in targets:
        gain, bias = np.empty(3), np.empty(3)
        for ch in range(3):
            A = np.stack([wall[:, ch], np.ones(len(wall))], 1)
            (g, b), *_ = np.linalg.lstsq(A, levels[c][:, ch], rcond=None)
            if not 0.5 <= g <= 2.0:
                b = mean_bias[ch]
                g = (levels[c][:, ch].mean() - b) / max(wall[:, ch].mean(), 1e-6)
            gain[ch], bias[ch] = np.clip(g, 0.5, 2.0), b
        out[c] = (gain, bias)
    return out


def _band_means(plate, bands: int) -> np.ndarray:
    """(bands, 3): :func:`_trimmed_mean` of each of ``bands`` horizontal bands of ``plate``."""
    p = np.asarray(plate, np.float64)[..., :3]
    edges = np.linspace(0, p.shape[0], min(bands, p.shape[0]) + 1).astype(int)
    return np.stack([_trimmed_mean(p[a:b]) for a, b in zip(edges[:-1], edges[1:])])


def _trimmed_mean(plate) -> np.ndarray:
    """(3,) per channel, the mean of the pixels between the 20th and 80th percentiles."""
    px = np.sort(np.asarray(plate, np.float64)[..., :3].reshape(-1, 3), 0)
    n = len(px)
    return px[int(0.2 * n):max(int(0.8 * n), int(0.2 * n) + 1)].mean(0)


def true_relative_colour(capture, reference: str) -> dict | None:
    """A synthetic capture's true camera responses relative to camera ``reference``'s (what a
    model whose reference camera is fixed at gain 1, bias 0 can learn: a field that renders
    ``gain_ref L + bias_ref`` seen by camera k is ``g_k L + b_k``), camera -> (gain (3,),
    bias (3,)); None for a capture without that record."""
    try:
        manifest = json.loads((Path(capture.root) / "manifest.json").read_text(encoding="utf-8"))
        cams = manifest["cameras"]
        g0 = np.asarray(cams[reference]["gain"], np.float64)
        b0 = np.asarray(cams[reference]["bias"], np.float64)
        out = {}
        for c, v in cams.items():
            g = np.asarray(v["gain"], np.float64) / g0
            out[c] = (g, np.asarray(v["bias"], np.float64) - g * b0)
        return out
    except (OSError, UnicodeDecodeError, json.JSONDecodeError, KeyError, TypeError):
        return None


#: the linear values (in the reference camera's units) at which a response error is read
RESPONSE_LEVELS = (0.05, 0.1, 0.2, 0.4)


def response_error(gain, bias, true_gain, true_bias) -> float:
    """The mean relative error of the observed value ``gain x + bias`` against the true
    response, over x in :data:`RESPONSE_LEVELS` and the channels."""
    x = np.asarray(RESPONSE_LEVELS)[:, None]
    return float(np.mean(np.abs((np.asarray(gain) * x + bias)
                                / (np.asarray(true_gain) * x + true_bias) - 1)))
