"""Mitsuba meshes from numpy arrays (one place for the uv-convention flip)."""
from __future__ import annotations

import numpy as np


def mitsuba_mesh(name: str, positions: np.ndarray, faces: np.ndarray,
                 uvs: np.ndarray | None = None, normals: np.ndarray | None = None,
                 bsdf: dict | None = None):
    """A ``mi.Mesh`` with one uv per vertex.

    positions: (V, 3); faces: (F, 3) int; uvs: (V, 2) in OpenGL/OBJ convention (v = 1 at the
    top row of the texture). Mitsuba's texture lookups put v = 0 at the top row, so v is
    flipped here, as Mitsuba's own OBJ loader does. normals: (V, 3) or None (flat shading).
    """
    import drjit as dr
    import mitsuba as mi

    positions = np.ascontiguousarray(positions, dtype=np.float32)
    faces = np.ascontiguousarray(faces, dtype=np.uint32)
    props = mi.Properties()
    if bsdf is not None:
        props["bsdf"] = mi.load_dict(bsdf) if isinstance(bsdf, dict) else bsdf
    mesh = mi.Mesh(name, len(positions), len(faces), props,
                   has_vertex_normals=normals is not None,
                   has_vertex_texcoords=uvs is not None)
    params = mi.traverse(mesh)
    params["vertex_positions"] = dr.ravel(mi.Point3f(positions.T))
    params["faces"] = dr.ravel(mi.Vector3u(faces.T))
    if uvs is not None:
        uv = np.ascontiguousarray(uvs, dtype=np.float32).copy()
        uv[:, 1] = 1.0 - uv[:, 1]
        params["vertex_texcoords"] = dr.ravel(mi.Point2f(uv.T))
    if normals is not None:
        params["vertex_normals"] = dr.ravel(mi.Normal3f(np.asarray(normals, np.float32).T))
    params.update()
    return mesh


def uv_to_mitsuba(uvs: np.ndarray) -> np.ndarray:
    """(N, 2) OpenGL/OBJ uv -> Mitsuba uv (v flipped)."""
    out = np.array(uvs, dtype=np.float32, copy=True)
    out[..., 1] = 1.0 - out[..., 1]
    return out
