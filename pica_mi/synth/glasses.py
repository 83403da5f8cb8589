"""Per-person glasses: a frame mesh in front of the eyes, rigid with the head.

The PVA paper's people differ in "glasses" among the local details a global identity code
cannot average (section 4.2). A corpus made with glasses (``SynthConfig.glasses``, the share of
people who wear them; ``pica-mi synth --preset pva --head ict`` gives a third of them glasses)
adds to those people one mesh made of swept tubes:

* two rims, superellipses ``|x/a|^n + |y/b|^n = 1`` of half-width ``a`` (20-27 mm), half-height
  ``b`` (13-21 mm) and exponent ``n`` (2 round .. 5 rectangular), centred 13-16 mm in front of
  each eye landmark and tilted 6-10 degrees (pantoscopic tilt);
* a bridge between the rims' inner points, arched 3 mm up;
* two temples from each rim's outer point back along the side of the head to 95 mm behind the
  eyes, 1.5 mm clear of the skin (and of the ears they rest on).

The tubes' radius (1.6-2.8 mm) gives frames of 3-6 mm, a pixel or two at the ``pva`` preset's
128 x 128; colours are those of acetate and metal frames (black, tortoise, navy, red, gold,
clear grey). There are no lenses: a lens's refraction is another problem than the one PVA's
comparison is about. Drawn from the identity seed through its own random stream, like the
styles; the tracked mesh stays the bare head, as a face-model fit of a real capture would.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

__all__ = ["GlassesParams", "glasses_params", "glasses_mesh", "FRAME_COLOURS"]

_STREAM = 0x61A55E5

#: frame colours (linear RGB)
FRAME_COLOURS = {
    "black": (0.015, 0.015, 0.018),
    "tortoise": (0.09, 0.035, 0.012),
    "navy": (0.01, 0.02, 0.08),
    "red": (0.30, 0.02, 0.02),
    "gold": (0.45, 0.30, 0.08),
    "grey": (0.20, 0.21, 0.23),
}


@dataclass
class GlassesParams:
    """One person's frames (mm, degrees); ``worn`` False: no glasses."""

    worn: bool
    half_width: float
    half_height: float
    exponent: float
    forward: float
    tilt_deg: float
    radius: float
    colour: str

    def to_json(self) -> dict:
        if not self.worn:
            return {"worn": False}
        return {"worn": True, "half_width_mm": round(self.half_width, 2),
                "half_height_mm": round(self.half_height, 2),
                "exponent": round(self.exponent, 2), "forward_mm": round(self.forward, 2),
                "tilt_deg": round(self.tilt_deg, 2), "radius_mm": round(self.radius, 2),
                "colour": self.colour}


def glasses_params(seed: int, share: float) -> GlassesParams:
    """The frames drawn for identity ``seed``; worn with probability ``share``."""
    rng = np.random.default_rng([int(seed) & 0xFFFFFFFF, _STREAM])
    worn = bool(rng.uniform() < share)
    return GlassesParams(
        worn=worn, half_width=float(rng.uniform(20.0, 27.0)),
        half_height=float(rng.uniform(13.0, 21.0)), exponent=float(rng.uniform(2.0, 5.0)),
        forward=float(rng.uniform(13.0, 16.0)), tilt_deg=float(rng.uniform(6.0, 10.0)),
        radius=float(rng.uniform(1.6, 2.8)),
        colour=list(FRAME_COLOURS)[int(rng.integers(len(FRAME_COLOURS)))])


def _rim(center, a, b, n, tilt, count=48) -> np.ndarray:
    """(count, 3) points of a tilted superellipse around ``center`` in the x-y plane."""
    phi = np.linspace(0, 2 * np.pi, count, endpoint=False)
    c, s = np.cos(phi), np.sin(phi)
    x = a * np.sign(c) * np.abs(c) ** (2 / n)
    y = b * np.sign(s) * np.abs(s) ** (2 / n)
    t = np.radians(tilt)  # the lower edge comes towards the face
    return center + np.stack([x, y * np.cos(t), -y * np.sin(t)], 1)


def _tube(path: np.ndarray, radius: float, closed: bool, sides: int = 8):
    """(vertices (P*sides, 3), faces) of a tube of ``radius`` swept along ``path`` (P, 3) with
    parallel-transported frames."""
    P = len(path)
    tangents = np.roll(path, -1, 0) - np.roll(path, 1, 0)
    if not closed:
        tangents[0], tangents[-1] = path[1] - path[0], path[-1] - path[-2]
    tangents /= np.linalg.norm(tangents, axis=1, keepdims=True)
    ref = np.array([0.0, 0.0, 1.0]) if abs(tangents[0, 2]) < 0.9 else np.array([1.0, 0.0, 0.0])
    normal = np.cross(tangents[0], ref)
    normal /= np.linalg.norm(normal)
    ring = np.linspace(0, 2 * np.pi, sides, endpoint=False)
    verts = []
    for k in range(P):
        normal -= tangents[k] * (normal @ tangents[k])
        normal /= np.linalg.norm(normal)
        binormal = np.cross(tangents[k], normal)
        verts.append(path[k] + radius * (np.cos(ring)[:, None] * normal
                                         + np.sin(ring)[:, None] * binormal))
    verts = np.concatenate(verts)
    faces = []
    segments = P if closed else P - 1
    for k in range(segments):
        k1 = (k + 1) % P
        for j in range(sides):
            j1 = (j + 1) % sides
            a, b = k * sides + j, k * sides + j1
            c, d = k1 * sides + j, k1 * sides + j1
            faces += [(a, c, b), (b, c, d)]
    return verts, np.asarray(faces, np.int64)


def _temple(v: np.ndarray, start: np.ndarray, outward: float, mid: np.ndarray,
            radius: float, count: int = 16) -> np.ndarray:
    """(count, 3) path of one temple: from the rim's outer point ``start`` back to 95 mm behind
    the eyes, keeping ``radius`` + 1.5 mm outside the head's side (the widest vertex within
    6 mm of the temple's height and depth, never narrowing towards the back)."""
    z = np.linspace(start[2] - 4.0, mid[2] - 95.0, count)
    band = v[(np.abs(v[:, 1] - start[1]) < 6.0) & (outward * v[:, 0] > 0)]
    side = np.empty(count)
    for k, zk in enumerate(z):
        near = band[np.abs(band[:, 2] - zk) < 6.0]
        side[k] = np.abs(near[:, 0]).max() if len(near) else 0.0
    side = np.maximum.accumulate(np.maximum(side + radius + 1.5, abs(start[0])))
    path = np.stack([outward * side, np.full(count, start[1]), z], 1)
    path[:, 1] += np.linspace(0.0, 3.0, count)
    return np.concatenate([start[None], path])


def glasses_mesh(vertices: np.ndarray, landmarks: dict, prm: GlassesParams
                 ) -> tuple[np.ndarray, np.ndarray]:
    """(positions (V, 3) float32, faces (F, 3) int32) of ``prm``'s frames on the head whose
    neutral ``vertices`` (N, 3) (mm, head frame: +Y up, +Z forward) and landmark vertex indices
    ``landmarks`` (``eye_L``, ``eye_R``) are given."""
    v = np.asarray(vertices, np.float64)
    eye_l, eye_r = v[landmarks["eye_L"]], v[landmarks["eye_R"]]
    mid = 0.5 * (eye_l + eye_r)
    parts_v, parts_f, offset = [], [], 0

    def add(path, closed):
        nonlocal offset
        pv, pf = _tube(path, prm.radius, closed)
        parts_v.append(pv)
        parts_f.append(pf + offset)
        offset += len(pv)

    rims = []
    for eye in (eye_l, eye_r):
        # the lens centre sits a little outward of the pupil, as frames are wider than the eyes
        outward = np.sign(eye[0] - mid[0])
        c = np.array([eye[0] + outward * 0.12 * prm.half_width, eye[1] - 1.0,
                      eye[2] + prm.forward])
        rim = _rim(c, prm.half_width, prm.half_height, prm.exponent, prm.tilt_deg)
        rims.append((rim, outward))
        add(rim, closed=True)
    inner = [rim[np.argmin(outward * rim[:, 0])] for rim, outward in rims]
    s = np.linspace(0, 1, 12)[:, None]
    bridge = inner[0] * (1 - s) + inner[1] * s
    bridge[:, 1] += 3.0 * np.sin(np.pi * s[:, 0])
    add(bridge, closed=False)
    for rim, outward in rims:
        start = rim[np.argmax(outward * rim[:, 0])]
        add(_temple(v, start, outward, mid, prm.radius), closed=False)
    return (np.concatenate(parts_v).astype(np.float32),
            np.concatenate(parts_f).astype(np.int32))
