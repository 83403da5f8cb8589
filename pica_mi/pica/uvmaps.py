"""UV-space maps of a fixed mesh topology: position maps from vertices and S(G), the bilinear
lookup of a position map at the vertices' uvs.

UV-space images put v = 1 on row 0 (OBJ/OpenGL; :mod:`pica_mi.head.uvmap`).
"""
from __future__ import annotations

import numpy as np
import torch
from torch.nn import functional as F

from pica_mi.head.uvmap import dilate, rasterize_uv


def vertex_uvs(faces: np.ndarray, face_uvs: np.ndarray, uvs: np.ndarray, n_vertices: int) -> np.ndarray:
    """(V, 2): one uv per vertex (its first corner's), so S(G) gives one position per vertex
    and the mesh stays closed across UV seams."""
    out = np.full((n_vertices, 2), np.nan, np.float32)
    fv, fu = np.asarray(faces).ravel(), np.asarray(face_uvs).ravel()
    order = np.argsort(fv, kind="stable")
    first = np.unique(fv[order], return_index=True)
    out[first[0]] = np.asarray(uvs, np.float32)[fu[order][first[1]]]
    if np.isnan(out).any():
        raise ValueError(f"{int(np.isnan(out[:, 0]).sum())} vertices belong to no face")
    return out


class PositionMapper:
    """Position maps (w, w, 3) of meshes with a fixed topology, and S(G)."""

    def __init__(self, faces, uvs, face_uvs, n_vertices: int, size: int):
        self.faces = np.asarray(faces, np.int64)
        self.size = size
        self.raster = rasterize_uv(uvs, face_uvs, size)
        vuv = vertex_uvs(faces, face_uvs, uvs, n_vertices)
        grid = np.stack([2 * vuv[:, 0] - 1, 2 * (1 - vuv[:, 1]) - 1], 1)
        self.grid = torch.tensor(grid, dtype=torch.float32)[None, None]  # (1, 1, V, 2)

    def position_map(self, vertices: np.ndarray) -> np.ndarray:
        """(V, 3) -> (w, w, 3) float32, filled outside the UV islands by dilation."""
        pm = self.raster.interpolate(np.asarray(vertices, np.float64), self.faces)
        return dilate(pm.astype(np.float32), self.raster.valid, iterations=None)

    def sample(self, G: torch.Tensor) -> torch.Tensor:
        """S(G): (B, 3, w, w) -> (B, V, 3), bilinear at the vertex uvs (on G's device)."""
        if self.grid.device != G.device:
            self.grid = self.grid.to(G.device)
        grid = self.grid.expand(G.shape[0], -1, -1, -1)
        out = F.grid_sample(G, grid, mode="bilinear", padding_mode="border", align_corners=False)
        return out[:, :, 0, :].permute(0, 2, 1)
