"""Small, fast Wavefront OBJ reader/writer for ``v``/``vt``/``f`` (numpy; ``.obj`` or ``.obj.gz``).

Polygons are fan-triangulated from their first corner: ``(c0, c1, c2), (c0, c2, c3), ...``, in
file order, so a quad-only file of P polygons gives 2P triangles with triangle ``2p`` and ``2p+1``
coming from polygon ``p``. Corners may be written ``v``, ``v/vt``, ``v//vn`` or ``v/vt/vn``;
negative (relative) indices are resolved. Normals, groups and materials are ignored.
"""
from __future__ import annotations

import gzip
import zlib
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from pica_mi.io import atomic_write_bytes

__all__ = ["ObjMesh", "read_obj", "read_obj_vertices", "write_obj", "fan_triangulate"]


@dataclass
class ObjMesh:
    """Triangulated OBJ contents.

    vertices: (V, 3) float64; uvs: (T, 2) float64 (T may be 0); faces, face_uvs: (F, 3) int32
    (face_uvs is -1 where a corner has no ``vt``); polygon_first_triangle: (P,) int32.
    """

    vertices: np.ndarray
    uvs: np.ndarray
    faces: np.ndarray
    face_uvs: np.ndarray
    polygon_first_triangle: np.ndarray


def _read_text(path: str | Path) -> str:
    """The text of an OBJ (gunzipped for ``.gz``); FileNotFoundError / ValueError naming the
    file when it is missing, unreadable, a truncated or corrupt gzip stream."""
    path = Path(path)
    opener = gzip.open if path.name.endswith(".gz") else open
    try:
        with opener(path, "rb") as fh:
            return fh.read().decode("utf-8", errors="replace")
    except FileNotFoundError:
        raise FileNotFoundError(f"{path}: file not found") from None
    except EOFError:
        raise ValueError(f"{path}: truncated gzip file (compressed stream ends early)"
                         ) from None
    except (OSError, zlib.error) as exc:  # gzip.BadGzipFile is an OSError
        raise ValueError(f"{path}: cannot read OBJ ({type(exc).__name__}: {exc})") from None


def _floats(lines: list[str], skip: int, ncols: int, path) -> np.ndarray:
    if not lines:
        return np.zeros((0, ncols), np.float64)
    kind = lines[0][:skip].strip()
    try:
        flat = np.array(" ".join(line[skip:] for line in lines).split(), dtype=np.float64)
        if flat.size == len(lines) * ncols:
            return flat.reshape(-1, ncols)
        # Some lines carry extra values (vertex colours, w, 3-component vt): keep the first
        # ncols.
        rows = [line[skip:].split() for line in lines]
        if any(len(r) < ncols for r in rows):
            raise ValueError(f"{path}: a '{kind}' line has fewer than {ncols} values")
        return np.array([r[:ncols] for r in rows], dtype=np.float64)
    except ValueError as exc:
        if str(exc).startswith(f"{path}: "):
            raise
        raise ValueError(f"{path}: non-numeric value in a '{kind}' line") from None


def read_obj_vertices(path: str | Path) -> np.ndarray:
    """Only the ``v`` lines of an OBJ, as (V, 3) float64 (fast path for blendshape files)."""
    text = _read_text(path)
    return _floats([ln for ln in text.splitlines() if ln.startswith("v ")], 2, 3, path)


def fan_triangulate(corner_counts: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Fan triangulation of polygons stored as one flat corner list.

    corner_counts: (P,) corners per polygon (>= 3). Returns (F, 3) indices into the flat corner
    list and (P,) the index of each polygon's first triangle.
    """
    counts = np.asarray(corner_counts, np.int64)
    if counts.size and counts.min() < 3:
        raise ValueError("a polygon has fewer than 3 corners")
    ntri = counts - 2
    start = np.concatenate([[0], np.cumsum(counts)[:-1]])
    first_tri = np.concatenate([[0], np.cumsum(ntri)[:-1]]).astype(np.int32)
    poly = np.repeat(np.arange(counts.size), ntri)
    k = np.arange(ntri.sum()) - np.repeat(first_tri, ntri)
    s = start[poly]
    tri = np.stack([s, s + k + 1, s + k + 2], axis=1)
    return tri, first_tri


def _parse_corners(tokens: list[str]) -> np.ndarray:
    """(N, 2) int64 [v, vt] (vt 0 when absent, OBJ 1-based / negative as written)."""
    first = tokens[0]
    nslash = first.count("/")
    uniform = all(t.count("/") == nslash for t in tokens) and ("//" in first) == all(
        "//" in t for t in tokens
    )
    if uniform:
        joined = " ".join(tokens).replace("//", "/0/").replace("/", " ")
        per = nslash + 1
        vals = np.array(joined.split(), dtype=np.int64).reshape(-1, per)
        vt = vals[:, 1] if per > 1 else np.zeros(len(vals), np.int64)
        return np.stack([vals[:, 0], vt], axis=1)
    out = np.zeros((len(tokens), 2), np.int64)
    for i, t in enumerate(tokens):
        p = t.split("/")
        out[i, 0] = int(p[0])
        if len(p) > 1 and p[1]:
            out[i, 1] = int(p[1])
    return out


def read_obj(path: str | Path) -> ObjMesh:
    """Read an OBJ (optionally gzip-compressed, by a ``.gz`` suffix) and fan-triangulate it.
    A missing, truncated or malformed file raises FileNotFoundError / ValueError naming it."""
    text = _read_text(path)
    lines = text.splitlines()
    kinds = np.array([2 if ln.startswith("f ") else 1 if ln.startswith("vt ") else
                      0 if ln.startswith("v ") else -1 for ln in lines], np.int8)
    v_lines = [lines[i] for i in np.flatnonzero(kinds == 0)]
    vt_lines = [lines[i] for i in np.flatnonzero(kinds == 1)]
    f_idx = np.flatnonzero(kinds == 2)
    vertices = _floats(v_lines, 2, 3, path)
    uvs = _floats(vt_lines, 3, 2, path)
    if f_idx.size == 0:
        z = np.zeros((0, 3), np.int32)
        return ObjMesh(vertices, uvs, z, z.copy(), np.zeros(0, np.int32))
    f_tokens = [lines[i].split()[1:] for i in f_idx]
    counts = np.array([len(t) for t in f_tokens], np.int64)
    if counts.min() < 3:
        raise ValueError(f"{path}: a face has fewer than 3 corners")
    try:
        corners = _parse_corners([t for toks in f_tokens for t in toks])
    except ValueError:
        raise ValueError(f"{path}: non-integer index in an 'f' line") from None
    vi, ti = corners[:, 0], corners[:, 1]
    if (vi < 0).any() or (ti < 0).any():
        # Relative indices count back from the elements defined before that face line.
        nv_before = np.cumsum(kinds == 0)[f_idx]
        nt_before = np.cumsum(kinds == 1)[f_idx]
        vi = np.where(vi < 0, np.repeat(nv_before, counts) + vi + 1, vi)
        ti = np.where(ti < 0, np.repeat(nt_before, counts) + ti + 1, ti)
    if vi.min() < 1 or vi.max() > len(vertices):
        raise ValueError(f"{path}: face vertex index out of range 1..{len(vertices)}")
    if ti.max() > len(uvs):
        raise ValueError(f"{path}: face texture index out of range 1..{len(uvs)}")
    tri, first_tri = fan_triangulate(counts)
    faces = (vi - 1)[tri].astype(np.int32)
    face_uvs = (ti - 1)[tri].astype(np.int32)
    return ObjMesh(vertices, uvs, faces, face_uvs, first_tri)


def write_obj(path: str | Path, vertices: np.ndarray, faces: np.ndarray,
              uvs: np.ndarray | None = None, face_uvs: np.ndarray | None = None,
              mtllib: str | None = None, material: str | None = None) -> Path:
    """Write a triangle (or polygon, (F, K)) mesh; gzip-compressed when ``path`` ends in ``.gz``.

    vertices (V, 3); faces (F, K) 0-based; uvs (T, 2) and face_uvs (F, K) optional. The file
    is written atomically (:func:`pica_mi.io.atomic_write_bytes`).
    """
    path = Path(path)
    vertices = np.asarray(vertices, np.float64)
    faces = np.asarray(faces, np.int64)
    parts = []
    if mtllib:
        parts.append(f"mtllib {mtllib}\n")
    parts.append("".join(f"v {x:.6f} {y:.6f} {z:.6f}\n" for x, y, z in vertices.tolist()))
    if uvs is not None:
        uv_rows = np.asarray(uvs, np.float64).tolist()
        parts.append("".join(f"vt {u:.7f} {v:.7f}\n" for u, v in uv_rows))
    if material:
        parts.append(f"usemtl {material}\n")
    if uvs is not None and face_uvs is not None:
        pairs = np.stack([faces + 1, np.asarray(face_uvs, np.int64) + 1], axis=-1)
        parts.append("".join("f " + " ".join(f"{a}/{b}" for a, b in row) + "\n"
                             for row in pairs.tolist()))
    else:
        parts.append("".join("f " + " ".join(str(a) for a in row) + "\n"
                             for row in (faces + 1).tolist()))
    data = "".join(parts).encode()
    if path.name.endswith(".gz"):
        data = gzip.compress(data, compresslevel=6)
    return atomic_write_bytes(path, data)
