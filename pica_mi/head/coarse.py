"""A coarse tracking mesh derived from a dense head model.

:func:`coarse_mesh` keeps the faces of the parts worth tracking, decimates them with MeshLab's
quadric edge collapse that preserves the UV layout (``meshing_decimation_quadric_edge_collapse_
with_texture`` on per-wedge texture coordinates, open boundaries preserved), projects every coarse
vertex onto the closest point of the selected dense surface and transfers everything through
that closest point's barycentric coordinates:

* neutral and every identity / expression delta: ``sum_k b_k * dense[tri_k]``, so
  ``coarse.shape(a, w) == mapping.apply(dense.shape(a, w))`` exactly (up to float rounding);
* parts: a coarse vertex belongs to the parts of the dense vertex with the largest barycentric
  weight (every dense part name is kept, possibly empty);
* landmarks: the coarse vertex nearest to the dense landmark's neutral position.

The result is deterministic for a given input.
"""
from __future__ import annotations

import tempfile
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from scipy.spatial import cKDTree

from .model import HeadModel

__all__ = ["coarse_mesh", "CoarseMapping", "closest_points_on_mesh", "default_tracking_parts"]


@dataclass
class CoarseMapping:
    """How coarse vertices sit on the dense neutral.

    triangles: (V', 3) int64 dense vertex indices of the closest dense triangle of each coarse
    vertex; barycentric: (V', 3) float32 weights of the closest point; nearest_vertex: (V',)
    int64 dense vertex with the largest weight; distance: (V',) float32 mm from the decimated
    position to the dense surface (before the projection); parts: the dense parts that were kept
    (None = all); num_dense_vertices: V.
    """

    triangles: np.ndarray
    barycentric: np.ndarray
    nearest_vertex: np.ndarray
    distance: np.ndarray
    parts: tuple[str, ...] | None
    num_dense_vertices: int

    def apply(self, values: np.ndarray) -> np.ndarray:
        """Interpolate per-dense-vertex values (V, ...) -> (V', ...), or batches (N, V, ...) ->
        (N, V', ...)."""
        values = np.asarray(values)
        b = self.barycentric
        n = self.num_dense_vertices
        if values.shape[0] != n:
            if values.ndim < 2 or values.shape[1] != n:
                raise ValueError(f"expected (V, ...) or (N, V, ...) with V = {n}, "
                                 f"got {values.shape}")
            g = values[:, self.triangles]                       # (N, V', 3, ...)
            w = b.reshape(1, *b.shape, *([1] * (values.ndim - 2)))
            return (g * w).sum(axis=2).astype(values.dtype, copy=False)
        g = values[self.triangles]                              # (V', 3, ...)
        w = b.reshape(*b.shape, *([1] * (values.ndim - 1)))
        return (g * w).sum(axis=1).astype(values.dtype, copy=False)


def default_tracking_parts(head: HeadModel) -> tuple[str, ...] | None:
    """The parts a tracking mesh keeps by default: ICT's skin (``face`` + ``head_and_neck``,
    without eyeballs, teeth, sockets, lashes...) when the model has them, else all (None)."""
    if "face" in head.parts and "head_and_neck" in head.parts:
        return ("face", "head_and_neck")
    return None


# ---------------------------------------------------------------------------- closest points
def _closest_on_triangles(p, a, b, c):
    """Closest points on triangles (a, b, c) to points p, all (N, 3); returns barycentrics (N, 3)
    (Ericson, Real-Time Collision Detection, 5.1.5)."""
    ab, ac, ap = b - a, c - a, p - a
    d1, d2 = (ab * ap).sum(1), (ac * ap).sum(1)
    bp = p - b
    d3, d4 = (ab * bp).sum(1), (ac * bp).sum(1)
    cp = p - c
    d5, d6 = (ab * cp).sum(1), (ac * cp).sum(1)
    va = d3 * d6 - d5 * d4
    vb = d5 * d2 - d1 * d6
    vc = d1 * d4 - d3 * d2
    n = len(p)
    bary = np.zeros((n, 3))
    done = np.zeros(n, bool)

    def put(mask, w):
        nonlocal done
        m = mask & ~done
        bary[m] = w[m]
        done |= m

    eps = 1e-30
    one = np.ones(n)
    zero = np.zeros(n)
    put((d1 <= 0) & (d2 <= 0), np.stack([one, zero, zero], 1))
    put((d3 >= 0) & (d4 <= d3), np.stack([zero, one, zero], 1))
    put((d6 >= 0) & (d5 <= d6), np.stack([zero, zero, one], 1))
    v = d1 / np.where(np.abs(d1 - d3) > eps, d1 - d3, eps)
    put((vc <= 0) & (d1 >= 0) & (d3 <= 0), np.stack([1 - v, v, zero], 1))
    w = d2 / np.where(np.abs(d2 - d6) > eps, d2 - d6, eps)
    put((vb <= 0) & (d2 >= 0) & (d6 <= 0), np.stack([1 - w, zero, w], 1))
    den = (d4 - d3) + (d5 - d6)
    w = (d4 - d3) / np.where(np.abs(den) > eps, den, eps)
    put((va <= 0) & ((d4 - d3) >= 0) & ((d5 - d6) >= 0), np.stack([zero, 1 - w, w], 1))
    s = va + vb + vc
    s = np.where(np.abs(s) > eps, s, eps)
    v, w = vb / s, vc / s
    put(np.ones(n, bool), np.stack([1 - v - w, v, w], 1))
    return bary


def closest_points_on_mesh(points: np.ndarray, vertices: np.ndarray, faces: np.ndarray,
                           k: int = 12) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Closest points of a triangle mesh to query points.

    points (N, 3); vertices (V, 3); faces (F, 3). Candidates are the triangles around the k
    nearest mesh vertices of each point. Returns face index (N,), barycentrics (N, 3) and
    distances (N,).
    """
    points = np.asarray(points, np.float64)
    vertices = np.asarray(vertices, np.float64)
    faces = np.asarray(faces, np.int64)
    k = min(k, len(vertices))
    _, nn = cKDTree(vertices).query(points, k=k)
    nn = nn.reshape(len(points), k)
    # vertex -> incident faces (CSR)
    order = np.argsort(faces.ravel(), kind="stable")
    fid_sorted = order // 3
    counts = np.bincount(faces.ravel(), minlength=len(vertices))
    start = np.concatenate([[0], np.cumsum(counts)])
    qi, fi = [], []
    for col in range(k):
        v = nn[:, col]
        c = counts[v]
        q = np.repeat(np.arange(len(points)), c)
        off = np.arange(c.sum()) - np.repeat(np.cumsum(c) - c, c)
        qi.append(q)
        fi.append(fid_sorted[np.repeat(start[v], c) + off])
    qi, fi = np.concatenate(qi), np.concatenate(fi)
    pair = np.unique(qi * len(faces) + fi)
    qi, fi = pair // len(faces), pair % len(faces)
    tri = vertices[faces[fi]]
    bary = _closest_on_triangles(points[qi], tri[:, 0], tri[:, 1], tri[:, 2])
    cp = (bary[:, :, None] * tri).sum(1)
    d = np.linalg.norm(cp - points[qi], axis=1)
    # per query, the candidate with the smallest distance (ties -> lowest face index)
    o = np.lexsort((fi, d, qi))
    first = np.ones(len(o), bool)
    first[1:] = qi[o][1:] != qi[o][:-1]
    sel = o[first]
    return fi[sel], bary[sel], d[sel]


# ---------------------------------------------------------------------------- decimation
def _decimate(vertices, faces, uvs, face_uvs, target_vertices: int, workdir: Path):
    import pymeshlab

    from .obj import write_obj

    (workdir / "m.mtl").write_text("newmtl m0\nKd 1 1 1\nmap_Kd m0.png\n")
    obj = write_obj(workdir / "m.obj", vertices, faces, uvs, face_uvs, mtllib="m.mtl",
                    material="m0")
    target_faces = max(8, int(round(len(faces) * target_vertices / len(vertices))))
    for _ in range(4):
        ms = pymeshlab.MeshSet()
        ms.load_new_mesh(str(obj))
        ms.meshing_decimation_quadric_edge_collapse_with_texture(
            targetfacenum=target_faces, qualitythr=0.3, extratcoordw=1.0,
            preserveboundary=True, boundaryweight=1.0, optimalplacement=True,
            preservenormal=True, planarquadric=False)
        ms.meshing_remove_null_faces()
        ms.meshing_remove_unreferenced_vertices()
        m = ms.current_mesh()
        got = m.vertex_number()
        if abs(got - target_vertices) <= 0.03 * target_vertices:
            break
        target_faces = max(8, int(round(target_faces * target_vertices / got)))
    return m.vertex_matrix(), m.face_matrix(), m.wedge_tex_coord_matrix()


def coarse_mesh(head: HeadModel, target_vertices: int = 3000,
                parts: tuple[str, ...] | list[str] | str | None = "auto",
                name: str | None = None) -> tuple[HeadModel, CoarseMapping]:
    """Coarse tracking mesh of ``head`` with about ``target_vertices`` vertices.

    ``parts``: "auto" (:func:`default_tracking_parts`), None (whole mesh) or part names; only
    faces whose vertices all lie in them are kept. Returns the coarse :class:`HeadModel` (same
    blendshape names, parts and landmark names) and the :class:`CoarseMapping`.
    """
    if (not isinstance(target_vertices, (int, np.integer)) or isinstance(target_vertices, bool)
            or target_vertices < 4):
        raise ValueError(f"target_vertices must be an integer >= 4, got {target_vertices!r}")
    if parts == "auto":
        parts = default_tracking_parts(head)
    elif isinstance(parts, str):
        parts = (parts,)
    parts = tuple(parts) if parts is not None else None
    fmask = head.part_face_mask(parts) if parts else np.ones(head.num_faces, bool)
    sub_faces = head.faces[fmask]
    sub_fuv = head.face_uvs[fmask]
    used = np.unique(sub_faces)
    if used.size <= target_vertices:
        raise ValueError(f"target_vertices={target_vertices} is not below the "
                         f"{used.size} vertices of the selected parts {parts}")
    remap = np.full(head.num_vertices, -1, np.int64)
    remap[used] = np.arange(used.size)
    dense_v = head.vertices.astype(np.float64)
    with tempfile.TemporaryDirectory(prefix="pica_mi_coarse_") as tmp:
        cv, cf, wuv = _decimate(dense_v[used], remap[sub_faces], head.uvs, sub_fuv,
                                target_vertices, Path(tmp))
    cf = cf.astype(np.int64)
    # Wedge uvs -> (uvs, face_uvs), one uv per distinct (vertex, uv) pair.
    wuv = np.clip(wuv, 0.0, 1.0).astype(np.float32)
    wkey = np.concatenate([cf.reshape(-1, 1).astype(np.float64), wuv.astype(np.float64)], 1)
    ukey, inv = np.unique(wkey, axis=0, return_inverse=True)
    uvs = ukey[:, 1:].astype(np.float32)
    face_uvs = inv.reshape(-1, 3).astype(np.int32)

    fi, bary, dist = closest_points_on_mesh(cv, dense_v, sub_faces)
    tris = sub_faces[fi].astype(np.int64)
    bary = bary.astype(np.float32)
    mapping = CoarseMapping(triangles=tris, barycentric=bary,
                            nearest_vertex=tris[np.arange(len(tris)), bary.argmax(1)],
                            distance=dist.astype(np.float32), parts=parts,
                            num_dense_vertices=head.num_vertices)
    verts = mapping.apply(head.vertices.astype(np.float64)).astype(np.float32)
    ident = mapping.apply(head.identity_deltas) if len(head.identity_names) else None
    expr = mapping.apply(head.expression_deltas) if len(head.expression_names) else None
    nearest = mapping.nearest_vertex
    cparts = {}
    for pname, idx in head.parts.items():
        member = np.zeros(head.num_vertices, bool)
        member[idx] = True
        cparts[pname] = np.flatnonzero(member[nearest])
    tree = cKDTree(verts)
    landmarks = {ln: int(tree.query(head.vertices[i])[1]) for ln, i in head.landmarks.items()}
    coarse = HeadModel(
        name=name or f"{head.name}_coarse{len(verts)}", vertices=verts, faces=cf.astype(np.int32),
        uvs=uvs, face_uvs=face_uvs, identity_names=head.identity_names, identity_deltas=ident,
        expression_names=head.expression_names, expression_deltas=expr, parts=cparts,
        landmarks=landmarks, units=head.units,
    )
    return coarse.validate(), mapping
