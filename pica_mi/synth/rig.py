"""Camera rigs of a face-capture stage: a dome of cameras on a spherical cap in front of the
subject. World units are millimetres, +Y up, and the subject faces +Z with the head centre at
the origin. (A monocular video is one fixed camera; the head's motion relative to it is in the
per-frame head poses, as a face tracker would report it.)"""
from __future__ import annotations

import numpy as np

from pica_mi.capture.camera import Camera, make_camera

__all__ = ["make_camera", "fibonacci_cap", "dome_rig"]  # make_camera: re-exported from capture


def fibonacci_cap(n: int, cap_deg: float) -> np.ndarray:
    """(n, 3) unit directions spread evenly over the cap of half-angle ``cap_deg`` around +Z."""
    i = np.arange(n) + 0.5
    cos_max = np.cos(np.radians(cap_deg))
    cos_t = 1 - (1 - cos_max) * i / n
    sin_t = np.sqrt(1 - cos_t**2)
    phi = i * np.pi * (3 - np.sqrt(5))
    return np.stack([sin_t * np.cos(phi), sin_t * np.sin(phi), cos_t], 1)


def dome_rig(n_cameras: int = 40, width: int = 128, height: int = 128, radius: float = 900.0,
             cap_deg: float = 70.0, fov_y_deg: float = 20.0, seed: int = 0,
             first_id: int = 400001) -> list[Camera]:
    """Cameras on a spherical cap in front of the head, each aimed near its centre.

    Each camera gets small per-device differences (aim, roll, focal length, principal point),
    as real rigs do; ids are six-digit numbers as in Multiface.
    """
    if n_cameras < 1:
        raise ValueError("a rig needs at least one camera")
    rng = np.random.default_rng(seed)
    dirs = fibonacci_cap(n_cameras, cap_deg)
    # squash the cap vertically: stages have more cameras around than above/below
    dirs[:, 1] *= 0.7
    dirs /= np.linalg.norm(dirs, axis=1, keepdims=True)
    cams = []
    for k, d in enumerate(dirs):
        eye = d * radius * rng.uniform(0.95, 1.05)
        target = rng.normal(0, 8.0, size=3)
        cams.append(make_camera(
            f"{first_id + k:06d}", eye, target, width, height, fov_y_deg,
            roll=np.radians(rng.normal(0, 1.5)),
            principal_offset=rng.normal(0, 0.01 * width, size=2),
            focal_scale=rng.uniform(0.97, 1.03)))
    return cams
