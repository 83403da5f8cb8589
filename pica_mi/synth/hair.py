"""Per-person hair volume: the scalp pushed out into a hair shell of the person's own shape.

The PVA paper's comparison (section 4.2) names "hair length" among the local details a global
identity code loses on unseen people; in a real capture it changes the head's silhouette,
and so the largest share of a whole-image error. The procedural head's hair is a thin layer
painted on the scalp, the same shape for everyone. A corpus made with hair volume
(``SynthConfig.hair_volume``, ``pica-mi synth --hair-volume on``; off by default) moves each
``hair`` vertex outwards, away from the centre of the sphere fitted to the scalp, by

    t(v) = w(v) (base + sum_k a_k exp((cos angle(u(v), d_k) - 1) / s_k^2))

* ``u(v)``: the unit direction from the scalp centre to the vertex; the direction depends on
  the position only, so the copies of a vertex at a UV seam move together and no crack opens;
* ``w(v)``: 0 at the hairline rising smoothly to 1 ``ramp_mm`` inside the hair part (distance
  to the nearest vertex outside it), so hair starts at the hairline as a step of its own height;
* ``base``: an even layer of 2-10 mm; ``a_k, d_k, s_k``: one to three lobes of extra volume of
  5-30 mm towards the sides or the back, at most 40 degrees above the horizontal, of angular
  width ``s_k`` (0.35-0.8 rad): a bob, hair swept to one side, a bun; at most 40 mm in all.
  The head stays inside PVA's volume (half extent 160 mm around the head frame's origin): no
  vertex moves past 150 mm from it along any axis (the crown, at 144 mm, barely rises).

Drawn from the identity seed through its own random stream, like the styles. The tracked mesh
of the capture stays the bare head, as a face-model fit of a real capture would.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from pica_mi.synth.paint import smoothstep, sphere_fit

__all__ = ["HairVolume", "hair_volume", "hair_weights", "scalp_center", "displace_hair",
           "beard_thickness", "vertex_uv_lookup", "displace_along_normals"]

_STREAM = 0x4A1E


@dataclass
class HairVolume:
    """The thickness field of one person's hair (mm, head frame: +Y up, +Z forward)."""

    base_mm: float
    directions: np.ndarray  # (K, 3) unit lobe directions
    amplitudes_mm: np.ndarray  # (K,)
    widths: np.ndarray  # (K,) angular widths s_k (rad)
    ramp_mm: float = 12.0
    max_thickness_mm: float = 40.0
    max_extent_mm: float = 150.0

    def thickness(self, u: np.ndarray) -> np.ndarray:
        """(N,) mm of hair along the unit directions ``u`` (N, 3), before the hairline ramp."""
        cos = u @ self.directions.T  # (N, K)
        lobes = self.amplitudes_mm * np.exp((cos - 1.0) / self.widths ** 2)
        return np.minimum(self.base_mm + lobes.sum(1), self.max_thickness_mm)

    def to_json(self) -> dict:
        return {"base_mm": round(float(self.base_mm), 3),
                "lobes": [{"direction": [round(float(x), 4) for x in d],
                           "amplitude_mm": round(float(a), 3), "width_rad": round(float(s), 4)}
                          for d, a, s in zip(self.directions, self.amplitudes_mm, self.widths)],
                "ramp_mm": self.ramp_mm, "max_thickness_mm": self.max_thickness_mm,
                "max_extent_mm": self.max_extent_mm}


def hair_volume(seed: int) -> HairVolume:
    """The hair volume drawn for identity ``seed`` (deterministic)."""
    rng = np.random.default_rng([seed, _STREAM])
    k = int(rng.integers(1, 4))
    # 0 is the face (+Z): lobes keep 60 degrees away from it, towards the sides and the back
    azimuth = rng.uniform(np.radians(60), np.radians(300), k)
    elevation = rng.uniform(np.radians(-15), np.radians(40), k)
    d = np.stack([np.cos(elevation) * np.sin(azimuth), np.sin(elevation),
                  np.cos(elevation) * np.cos(azimuth)], 1)
    return HairVolume(base_mm=float(rng.uniform(2.0, 10.0)), directions=d,
                      amplitudes_mm=rng.uniform(5.0, 30.0, k), widths=rng.uniform(0.35, 0.8, k))


def hair_weights(vertices: np.ndarray, hair_index: np.ndarray, ramp_mm: float) -> np.ndarray:
    """(N,) hairline ramp ``w``: 0 outside the hair part, smoothstep(0, ramp_mm, distance to the
    nearest vertex outside it) inside."""
    from scipy.spatial import cKDTree

    n = len(vertices)
    inside = np.zeros(n, bool)
    inside[np.asarray(hair_index, np.int64)] = True
    w = np.zeros(n)
    if inside.any() and (~inside).any():
        dist, _ = cKDTree(vertices[~inside]).query(vertices[inside])
        w[inside] = smoothstep(0.0, ramp_mm, dist)
    return w


def scalp_center(vertices: np.ndarray, hair_index: np.ndarray) -> np.ndarray:
    """(3,) centre of the sphere fitted (least squares) to the hair part's vertices."""
    c, _ = sphere_fit(np.asarray(vertices, np.float64)[np.asarray(hair_index, np.int64)])
    return c


def displace_hair(vertices: np.ndarray, weights: np.ndarray, center: np.ndarray,
                  volume: HairVolume) -> np.ndarray:
    """``vertices`` (N, 3) with each moved ``weights * thickness`` mm away from ``center``
    (none further than it can go while each coordinate stays within ``volume.max_extent_mm``)."""
    idx = np.flatnonzero(weights > 0)
    if idx.size == 0:
        return vertices.copy()
    v = np.asarray(vertices, np.float64)
    out = v.copy()
    r = v[idx] - center
    u = r / np.maximum(np.linalg.norm(r, axis=1, keepdims=True), 1e-9)
    t = weights[idx] * volume.thickness(u)
    with np.errstate(divide="ignore", invalid="ignore"):
        room = (np.sign(u) * volume.max_extent_mm - v[idx]) / u  # t at which each axis hits it
    room = np.where(np.isfinite(room), np.maximum(room, 0.0), np.inf).min(1)
    t = np.minimum(t, room)
    out[idx] = v[idx] + u * t[:, None]
    return out.astype(vertices.dtype)


# ------------------------------------------------------------------ beards with volume
#: thickness ranges (mm) of each facial-hair style of :data:`pica_mi.synth.styles.BEARDS`
BEARD_THICKNESS_MM = {"moustache": (3.0, 6.0), "goatee": (4.0, 10.0), "circle": (4.0, 10.0),
                      "full": (6.0, 14.0)}


def beard_thickness(seed: int, beard: str) -> float:
    """The mm a person's facial hair stands off the skin (0 without any), from the identity
    seed through a stream of its own."""
    if beard not in BEARD_THICKNESS_MM:
        return 0.0
    lo, hi = BEARD_THICKNESS_MM[beard]
    return float(np.random.default_rng([int(seed) & 0xFFFFFFFF, _STREAM, 2]).uniform(lo, hi))


def vertex_uv_lookup(head, texture: np.ndarray) -> np.ndarray:
    """(N,) ``texture`` (S, S) at each of ``head``'s vertices: the mean over the faces around
    the vertex of a bilinear sample a fifth of the way from the vertex's uv to the face's uv
    centroid (inside the face's chart, so a vertex on a chart's edge does not read the
    texels of the chart next to it; row 0 of the texture is v = 1)."""
    faces, face_uvs = np.asarray(head.faces, np.int64), np.asarray(head.face_uvs, np.int64)
    uvs = np.asarray(head.uvs, np.float64)
    corner = uvs[face_uvs]  # (F, 3, 2)
    inside = 0.8 * corner + 0.2 * corner.mean(1, keepdims=True)
    S = texture.shape[0]
    x = np.clip(inside[..., 0] * S - 0.5, 0, S - 1)
    y = np.clip((1.0 - inside[..., 1]) * S - 0.5, 0, S - 1)
    x0, y0 = np.floor(x).astype(int), np.floor(y).astype(int)
    x1, y1 = np.minimum(x0 + 1, S - 1), np.minimum(y0 + 1, S - 1)
    fx, fy = x - x0, y - y0
    t = np.asarray(texture, np.float64)
    value = ((t[y0, x0] * (1 - fx) + t[y0, x1] * fx) * (1 - fy)
             + (t[y1, x0] * (1 - fx) + t[y1, x1] * fx) * fy)  # (F, 3)
    n = len(head.vertices)
    total = np.bincount(faces.ravel(), weights=value.ravel(), minlength=n)
    count = np.bincount(faces.ravel(), minlength=n)
    return total / np.maximum(count, 1)


def vertex_normals(vertices: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """(N, 3) area-weighted unit vertex normals."""
    v = np.asarray(vertices, np.float64)
    f = np.asarray(faces, np.int64)
    n = np.cross(v[f[:, 1]] - v[f[:, 0]], v[f[:, 2]] - v[f[:, 0]])
    out = np.zeros_like(v)
    for k in range(3):
        np.add.at(out, f[:, k], n)
    return out / np.maximum(np.linalg.norm(out, axis=1, keepdims=True), 1e-12)


def displace_along_normals(vertices: np.ndarray, faces: np.ndarray,
                           offsets: np.ndarray) -> np.ndarray:
    """``vertices`` (N, 3) moved ``offsets`` (N,) mm along their normals (a beard's volume:
    the offsets follow the face through every expression, as the normals do)."""
    idx = np.flatnonzero(offsets > 0)
    if idx.size == 0:
        return vertices.copy()
    out = np.asarray(vertices, np.float64).copy()
    out[idx] += vertex_normals(vertices, faces)[idx] * offsets[idx, None]
    return out.astype(vertices.dtype)
