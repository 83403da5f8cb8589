"""Exporting decoded avatar meshes (OBJ and PLY, with UVs)."""
from __future__ import annotations

from pathlib import Path

import numpy as np

from pica_mi.io import atomic_path
from pica_mi.capture.multiface import write_obj
from pica_mi.render.mesh import split_uv_seams


def export_meshes(out: Path, names, meshes, data) -> list[Path]:
    """meshes: list of (V, 3) head-local vertices in the tracking topology of ``data``."""
    import trimesh

    out.mkdir(parents=True, exist_ok=True)
    pos_index, r_uvs, r_faces = split_uv_seams(data.faces, data.face_uvs, data.uvs)
    written = []
    for name, verts in zip(names, meshes):
        written.append(write_obj(out / f"{name}.obj", verts, data.faces, data.uvs, data.face_uvs))
        mesh = trimesh.Trimesh(np.asarray(verts)[pos_index], r_faces, process=False,
                               visual=trimesh.visual.TextureVisuals(uv=r_uvs))
        path = out / f"{name}.ply"
        with atomic_path(path) as tmp:
            tmp.write_bytes(trimesh.exchange.ply.export_ply(mesh, encoding="binary"))
        written.append(path)
    return written
