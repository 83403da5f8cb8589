"""View-averaged unwrapped UV textures, by back-projecting camera images onto a mesh.

Serves real captures as well as synthetic ones: for every texel of the mesh's UV layout, the
texel's 3D point is projected into each camera; it contributes where it is visible (its depth
agrees with the mesh's depth buffer rendered from that camera, and it lies inside the image and
the foreground mask, if any), weighted by how frontally the camera sees it.
"""
from __future__ import annotations

import numpy as np

from pica_mi.head.preview import vertex_normals
from pica_mi.head.uvmap import UVRaster, dilate, rasterize_uv


def _bilinear(image: np.ndarray, u: np.ndarray, v: np.ndarray) -> np.ndarray:
    """Sample (H, W, C) at OpenCV pixel coordinates (centres at integers)."""
    H, W = image.shape[:2]
    u = np.clip(u, 0, W - 1.001)
    v = np.clip(v, 0, H - 1.001)
    u0, v0 = np.floor(u).astype(int), np.floor(v).astype(int)
    du, dv = (u - u0)[:, None], (v - v0)[:, None]
    return ((1 - du) * (1 - dv) * image[v0, u0] + du * (1 - dv) * image[v0, u0 + 1]
            + (1 - du) * dv * image[v0 + 1, u0] + du * dv * image[v0 + 1, u0 + 1])


class TextureUnwrapper:
    """Back-projects images onto a fixed mesh topology.

    ``faces`` (F, 3) vertex indices, ``uvs`` (T, 2) and ``face_uvs`` (F, 3) the UV layout,
    ``size`` the texture resolution S. The UV rasterization is done once.
    """

    def __init__(self, faces: np.ndarray, uvs: np.ndarray, face_uvs: np.ndarray, size: int = 256):
        self.faces = np.asarray(faces, dtype=np.int64)
        self.size = int(size)
        self.raster: UVRaster = rasterize_uv(uvs, face_uvs, self.size)

    def __call__(self, images, cameras, vertices_world: np.ndarray, masks=None,
                 depth_maps=None, depth_tolerance: float = 3.0, grazing_power: float = 2.0):
        """Returns (texture (S, S, 3) float32, weight (S, S) float32).

        images: list of (H, W, 3) linear images; cameras: matching list of cameras;
        vertices_world: (V, 3) mesh in world coordinates; masks: optional list of (H, W);
        depth_maps: optional list of (H, W) z-depth buffers of this mesh (rendered with the
        raster path when not given); depth_tolerance in scene units.
        """
        if len(images) != len(cameras):
            raise ValueError(f"{len(images)} images for {len(cameras)} cameras")
        verts = np.asarray(vertices_world, dtype=np.float64)
        valid = self.raster.valid
        P = self.raster.interpolate(verts, self.faces)[valid]
        N = self.raster.interpolate(vertex_normals(verts, self.faces), self.faces)[valid]
        N /= np.maximum(np.linalg.norm(N, axis=1, keepdims=True), 1e-12)
        if depth_maps is None:
            depth_maps = self._depth_maps(verts, cameras)
        acc = np.zeros((len(P), 3))
        wsum = np.zeros(len(P))
        for k, (img, cam) in enumerate(zip(images, cameras)):
            uv, z = cam.project(P)
            H, W = img.shape[:2]
            inside = (z > 0) & (uv[:, 0] >= 0) & (uv[:, 0] <= W - 1) & (uv[:, 1] >= 0) & (uv[:, 1] <= H - 1)
            iu = np.clip(np.round(uv[:, 0]).astype(int), 0, W - 1)
            iv = np.clip(np.round(uv[:, 1]).astype(int), 0, H - 1)
            visible = inside & (np.abs(depth_maps[k][iv, iu] - z) < depth_tolerance)
            if masks is not None and masks[k] is not None:
                visible &= masks[k][iv, iu] > 0.5
            view = cam.center[None, :] - P
            view /= np.maximum(np.linalg.norm(view, axis=1, keepdims=True), 1e-12)
            w = np.clip(np.sum(N * view, axis=1), 0, 1) ** grazing_power * visible
            if not np.any(w > 0):
                continue
            sel = w > 0
            acc[sel] += w[sel, None] * _bilinear(img, uv[sel, 0], uv[sel, 1])
            wsum[sel] += w[sel]
        S = self.size
        texture = np.zeros((S, S, 3), np.float32)
        weight = np.zeros((S, S), np.float32)
        seen = wsum > 0
        tex_valid = np.zeros(len(P), np.float32)
        tex_valid[seen] = 1
        vals = np.zeros((len(P), 3))
        vals[seen] = acc[seen] / wsum[seen, None]
        texture[valid] = vals
        weight[valid] = wsum
        filled = np.zeros((S, S), bool)
        filled[valid] = seen
        texture = dilate(texture, filled, iterations=8)
        return texture.astype(np.float32), weight

    def _depth_maps(self, verts, cameras):
        from pica_mi.render.raster import RasterRenderer

        r = RasterRenderer(verts.astype(np.float32), self.faces, None, cameras,
                           buffers=("mask", "depth"))
        out = []
        for k in range(len(cameras)):
            b = r.render_buffers(k).numpy()
            out.append(np.where(b["mask"] > 0.5, b["depth"], np.inf))
        return out
