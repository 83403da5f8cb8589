"""The correspondence between MediaPipe's 468 face-mesh landmarks and the ICT-FaceKit head.

``mediapipe_ict.npz`` (next to this module, made by :mod:`pica_mi.track.make_ict_map`) holds,
for landmark ``k``, a point on the ICT surface: ``vertices[k]`` (three ICT vertex indices of
a ``face``-part triangle) and ``barycentric[k]`` (their weights, summing to 1), so that the
landmark of any ICT shape ``S`` (V, 3) is ``sum_j barycentric[k, j] * S[vertices[k, j]]``.
It follows the surface through identity and expression changes. ``spread_mm[k]`` is the
median distance from that point of where MediaPipe put landmark ``k`` across the views and
people the map was built from, and ``weights[k] = 1 / (1 + (spread_mm[k] / 2)^2)`` (lower for
the face outline, which MediaPipe places on the silhouette); the fit weights its residuals by
it.
"""
from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache
from pathlib import Path

import numpy as np

__all__ = ["MAP_PATH", "LandmarkMap", "load_map", "LandmarkBasis", "landmark_basis"]

MAP_PATH = Path(__file__).with_name("mediapipe_ict.npz")


@dataclass(frozen=True)
class LandmarkMap:
    vertices: np.ndarray      # (468, 3) int64 ICT vertex indices
    barycentric: np.ndarray   # (468, 3) float64
    weights: np.ndarray       # (468,) float64 in [0, 1]
    spread_mm: np.ndarray     # (468,) float64: median distance of the views' hits to the point

    def points(self, shape: np.ndarray) -> np.ndarray:
        """(..., 468, 3) landmark positions of ICT shapes ``shape`` (..., V, 3)."""
        corners = np.asarray(shape)[..., self.vertices, :].astype(np.float64)
        return np.einsum("...kjc,kj->...kc", corners, self.barycentric)


@lru_cache(maxsize=4)
def load_map(path: str | Path = MAP_PATH) -> LandmarkMap:
    path = Path(path)
    try:
        with np.load(path) as d:
            m = LandmarkMap(d["vertices"].astype(np.int64), d["barycentric"].astype(np.float64),
                            d["weights"].astype(np.float64), d["spread_mm"].astype(np.float64))
    except (OSError, KeyError, ValueError) as exc:
        raise ValueError(f"{path}: not a MediaPipe-to-ICT landmark map ({exc})") from None
    if m.vertices.shape != (468, 3) or m.barycentric.shape != (468, 3):
        raise ValueError(f"{path}: expected 468 landmarks, got {m.vertices.shape}")
    return m


@dataclass(frozen=True)
class LandmarkBasis:
    """The ICT head restricted to the landmarks: ``mean + id @ identity + ex @ expression``
    (head frame, mm)."""

    mean: np.ndarray          # (468, 3)
    identity: np.ndarray      # (I, 468, 3)
    expression: np.ndarray    # (E, 468, 3)
    identity_names: list
    expression_names: list

    def points(self, identity: np.ndarray, expression: np.ndarray) -> np.ndarray:
        return (self.mean + np.tensordot(identity, self.identity, axes=1)
                + np.tensordot(expression, self.expression, axes=1))


def landmark_basis(head, lmap: LandmarkMap | None = None) -> LandmarkBasis:
    """The :class:`LandmarkBasis` of an ICT-FaceKit :class:`~pica_mi.head.model.HeadModel`."""
    from pica_mi.head.ict import ICT_NUM_VERTICES

    lmap = lmap or load_map()
    if head.num_vertices != ICT_NUM_VERTICES:
        raise ValueError(f"the landmark map is for the ICT-FaceKit head ({ICT_NUM_VERTICES} "
                         f"vertices); head {head.name!r} has {head.num_vertices}")
    mean = lmap.points(head.vertices)
    ident = lmap.points(head.identity_deltas)
    expr = lmap.points(head.expression_deltas)
    return LandmarkBasis(mean, ident, expr, list(head.identity_names),
                         list(head.expression_names))
