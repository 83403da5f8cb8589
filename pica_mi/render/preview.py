"""Preview renders of a capture: the tracked mesh with its view-averaged texture, seen from
capture cameras or an orbit, through the raster path."""
from __future__ import annotations

import numpy as np

from pica_mi.capture.camera import make_camera


def orbit_cameras(n: int, like, radius: float, center=(0.0, 0.0, 0.0),
                  sweep_deg: float = 70.0, elevation_deg: float = 8.0) -> list:
    """``n`` cameras swinging from -sweep to +sweep degrees of yaw and back (a turntable of
    the face), with the resolution and field of view of camera ``like``."""
    center = np.asarray(center, float)
    fov = np.degrees(2 * np.arctan(0.5 * like.height / like.fy))
    cams = []
    for k in range(n):
        yaw = np.radians(sweep_deg) * np.sin(2 * np.pi * k / n)
        el = np.radians(elevation_deg)
        eye = center + radius * np.array([np.sin(yaw) * np.cos(el), np.sin(el),
                                          np.cos(yaw) * np.cos(el)])
        cams.append(make_camera(f"orbit{k:03d}", eye, center, like.width, like.height, fov))
    return cams


def textured_mesh_renders(vertices_world, faces, uvs, face_uvs, texture, cameras,
                          backgrounds=None, progress: bool = True) -> list[np.ndarray]:
    """(H, W, 3) linear renders of a textured mesh, composited over ``backgrounds`` (list of
    (H, W, 3) or None for mid grey)."""
    import mitsuba as mi
    from tqdm.auto import tqdm

    from pica_mi.render.mesh import split_uv_seams
    from pica_mi.render.raster import RasterRenderer

    pos_index, r_uvs, r_faces = split_uv_seams(faces, face_uvs, uvs)
    bsdf = {"type": "diffuse", "reflectance": {
        "type": "bitmap", "bitmap": mi.Bitmap(np.ascontiguousarray(texture, np.float32)),
        "raw": True, "filter_type": "bilinear"}}
    renderer = RasterRenderer(np.asarray(vertices_world, np.float32)[pos_index], r_faces, r_uvs,
                              cameras, bsdf=bsdf, buffers=("mask",))
    out = []
    for k in tqdm(range(len(cameras)), disable=not progress, desc="render", unit="view"):
        b = renderer.render_buffers(k).numpy()
        bg = backgrounds[k] if backgrounds is not None and backgrounds[k] is not None \
            else np.full(b["rgb"].shape, 0.18, np.float32)
        a = b["alpha"][..., None]
        out.append((b["rgb"] + (1 - a) * bg).astype(np.float32))
    return out
