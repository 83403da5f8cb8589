"""The capture stage around the head: lighting, per-camera backgrounds and per-camera colour.

Everything is procedural and deterministic by seed. Backgrounds are what each camera sees of
the stage behind the subject; the colour model is the one PVA corrects for: the observed
linear image is ``gain * I + bias`` with a per-camera, per-channel gain and bias.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass
class CameraColour:
    """Per-camera sensor response: observed = gain * linear + bias, per RGB channel."""

    gain: np.ndarray  # (3,)
    bias: np.ndarray  # (3,)

    def apply(self, image: np.ndarray) -> np.ndarray:
        return np.clip(image * self.gain + self.bias, 0.0, 1.0).astype(np.float32)

    def to_json(self) -> dict:
        return {"gain": [float(v) for v in self.gain], "bias": [float(v) for v in self.bias]}


def camera_colours(n: int, seed: int, gain_sigma: float = 0.035,
                   bias_sigma: float = 0.008) -> list[CameraColour]:
    """Residual per-camera colour differences of a calibrated stage (a few percent)."""
    rng = np.random.default_rng([seed, 101])
    out = []
    for _ in range(n):
        overall = rng.normal(1.0, gain_sigma)
        gain = overall * rng.normal(1.0, gain_sigma / 2, size=3)
        out.append(CameraColour(gain=np.clip(gain, 0.7, 1.3), bias=rng.normal(0, bias_sigma, 3)))
    return out


def _smooth_noise(shape, rng, scale: int) -> np.ndarray:
    from scipy.ndimage import zoom

    h, w = shape
    coarse = rng.normal(size=(max(2, h // scale + 2), max(2, w // scale + 2)))
    up = zoom(coarse, (h / (coarse.shape[0] - 1), w / (coarse.shape[1] - 1)), order=3)
    return up[:h, :w]


def background_image(width: int, height: int, seed: int,
                     wall: np.ndarray | None = None) -> np.ndarray:
    """(H, W, 3) linear RGB: a studio wall with a soft vertical gradient, lighting falloff,
    panels and fixtures, as one camera of the stage sees it.

    ``wall`` (3,), the colour of a stage wall every camera of the rig sees (``backdrop
    "shared"``, :func:`stage_wall`): an evenly lit cyclorama, as capture stages light
    theirs (the same vertical gradient for every camera, +-1 % of falloff and texture), with
    only thin stands in front of it, so each camera's plate has the wall's colour statistics
    up to its own colour response; None: every camera sees a wall of its own."""
    rng = np.random.default_rng([seed, 202])
    y = np.linspace(0, 1, height)[:, None]
    x = np.linspace(0, 1, width)[None, :]
    base = rng.uniform(0.12, 0.35) * np.array([1.0, rng.uniform(0.9, 1.05), rng.uniform(0.85, 1.1)])
    shared = wall is not None
    if shared:
        base = np.asarray(wall, np.float64)
    grad = 1.0 + 0.35 * (0.5 - y) + 0.1 * rng.normal() * (x - 0.5) * (not shared)
    cx, cy = rng.uniform(0.2, 0.8, size=2)
    falloff = np.exp(-((x - cx) ** 2 + (y - cy) ** 2) / 0.25)
    light = (0.99 + 0.02 * falloff) if shared else (0.8 + 0.4 * falloff)
    img = base[None, None, :] * (grad * light)[..., None]
    texture = 0.01 if shared else 0.08
    img *= (1.0 + texture * _smooth_noise((height, width), rng, max(4, width // 8)))[..., None]
    for _ in range(rng.integers(2, 6)):  # panels, stands and light fixtures
        x0, x1 = np.sort(rng.uniform(0, 1, 2))
        y0, y1 = np.sort(rng.uniform(0, 1, 2))
        if shared or rng.uniform() < 0.5:
            x1 = x0 + rng.uniform(0.01, 0.05)  # a thin vertical stand
        colour = rng.uniform(0.02, 0.7, size=3) * rng.uniform(0.3, 1.0)
        inside = (x >= x0) & (x <= x1) & (y >= y0) & (y <= y1)
        img = np.where(inside[..., None], colour[None, None, :], img)
    img += rng.normal(0, 0.004, size=img.shape)
    return np.clip(img, 0.0, 1.0).astype(np.float32)


def stage_wall(seed: int) -> np.ndarray:
    """(3,) linear RGB of the wall of stage ``seed``: a neutral to warm grey."""
    rng = np.random.default_rng([seed, 203])
    return rng.uniform(0.15, 0.3) * np.array([1.0, rng.uniform(0.95, 1.02), rng.uniform(0.9, 1.0)])


def environment_map(seed: int, width: int = 128) -> np.ndarray:
    """(W/2, W, 3) linear equirectangular environment: a lit studio dome, brighter above,
    with a few soft-box highlights."""
    rng = np.random.default_rng([seed, 303])
    h = width // 2
    theta = (np.arange(h) + 0.5) / h * np.pi  # 0 at the top
    phi = (np.arange(width) + 0.5) / width * 2 * np.pi
    T, P = np.meshgrid(theta, phi, indexing="ij")
    d = np.stack([np.sin(T) * np.sin(P), np.cos(T), -np.sin(T) * np.cos(P)], -1)
    env = 0.25 + 0.35 * np.clip(d[..., 1], 0, 1)[..., None] * np.ones(3)
    env *= np.array([1.0, 0.97, 0.92])
    for _ in range(3):
        a = rng.normal(size=3); a[1] = abs(a[1]) + 0.3; a /= np.linalg.norm(a)
        lobe = np.exp((d @ a - 1.0) / 0.02)
        env += 2.0 * lobe[..., None] * rng.uniform(0.8, 1.0, size=3)
    return env.astype(np.float32)


def stage_emitters(seed: int) -> dict:
    """Mitsuba descriptions of the stage lights: environment plus key and fill area lights."""
    import mitsuba as mi

    rng = np.random.default_rng([seed, 404])
    key_dir = np.array([rng.uniform(0.4, 0.8), rng.uniform(0.3, 0.6), 1.0])
    fill_dir = np.array([-rng.uniform(0.6, 1.0), rng.uniform(0.0, 0.3), 0.8])

    def area(direction, radiance, size):
        d = direction / np.linalg.norm(direction)
        pos = d * 1200.0
        return {
            "type": "rectangle",
            "to_world": mi.ScalarTransform4f.look_at(origin=pos.tolist(), target=[0, 0, 0],
                                                     up=[0, 1, 0]) @
                        mi.ScalarTransform4f.scale([size, size, 1.0]),
            "emitter": {"type": "area", "radiance": {"type": "rgb", "value": radiance}},
        }

    return {
        "environment": {"type": "envmap", "bitmap": mi.Bitmap(environment_map(seed)),
                        "scale": 1.2},
        "key_light": area(key_dir, [6.0, 5.85, 5.55], 300.0),
        "fill_light": area(fill_dir, [2.4, 2.55, 2.85], 400.0),
    }
