"""Mitsuba meshes from numpy arrays (one place for the uv-convention flip)."""
from __future__ import annotations

import numpy as np


def mitsuba_mesh(name: str, positions: np.ndarray, faces: np.ndarray,
                 uvs: np.ndarray | None = None, normals: np.ndarray | None = None,
                 bsdf: dict | None = None, emitter: dict | None = None):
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
    if emitter is not None:
        props["emitter"] = mi.load_dict(emitter) if isinstance(emitter, dict) else emitter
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


def split_uv_seams(faces: np.ndarray, face_uvs: np.ndarray, uvs: np.ndarray):
    """Split vertices at UV seams so that each render vertex has one uv.

    faces (F, 3) vertex indices, face_uvs (F, 3) uv indices, uvs (T, 2). Returns
    ``positions_index`` (V',) int64 into the original vertices, ``uvs`` (V', 2) float32 and
    ``faces`` (F, 3) int32 into the render vertices; render positions are
    ``vertices[positions_index]``.
    """
    faces = np.asarray(faces, dtype=np.int64)
    face_uvs = np.asarray(face_uvs, dtype=np.int64)
    t = max(int(len(uvs)), 1)
    key = faces * t + face_uvs
    uniq, inverse = np.unique(key.ravel(), return_inverse=True)
    return uniq // t, np.asarray(uvs, np.float32)[uniq % t], inverse.reshape(-1, 3).astype(np.int32)
