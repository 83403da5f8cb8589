"""ICT-FaceKit (MIT licence, USC Institute for Creative Technologies) as a :class:`HeadModel`.

Two sources give the same model:

* :func:`load_ict_npz` reads the compact ``ict_facekit.npz`` (float16 deltas, centimetres).
* :func:`import_ict_folder` reads the original folder of OBJ files (``.obj`` or ``.obj.gz``):
  ``generic_neutral_mesh.obj`` plus one OBJ per blendshape with the neutral's topology; a file
  whose stem starts with ``identity`` is an identity mode, any other an expression; offsets are
  (blendshape - neutral). ``vertex_indices.json`` next to the files gives the landmarks.

Units and frame: centimetres become millimetres and the mesh is translated so that the origin is
the centre of the axis-aligned bounding box of the skin (parts ``face`` + ``head_and_neck``; the
whole mesh when the ICT part table does not apply): ``v_mm = 10 * (v_cm - c_cm)``. ICT is already
+Y up, face towards +Z, ``left`` = +X (subject's left).

UVs: ICT uses UDIM tiles side by side along u (tile 0 face, 1 back of head/neck and mouth/eye
sockets, 2 gums and tongue, 3 teeth, 4/5 lacrimal fluid, 6 eyelashes; eyeballs and eye
occlusion overlap the face in tile 0). :func:`pack_udim_uvs` packs them into [0, 1]: the first
tile at scale 0.75 in the top-left corner ([0, 0.75] x [0.25, 1]), the others at scale 0.25 in the
right column (top to bottom) and then the bottom row (left to right). Each eyeball then gets a
square of its own in the bottom-row slot that ICT's seven tiles leave free ([0.5, 0.625] x
[0.0625, 0.1875] the left eye, the next 0.125 along u the right one), so that no texel is
shared by two surfaces: each eyeball's chart covers most of the face tile, and painted there
it scattered iris and sclera colour across the skin (a face detector found no face in such
renders).

Faces: ICT's transparent helper shells (``eye_occlusion_*``, ``eye_blend_*``,
``lacrimal_fluid_*``: alpha-blended darkening and wetness layers of real-time engines) are
left out of ``faces``; drawn as opaque surfaces they would cover the eyes. Their vertices stay
(the blendshapes keep ICT's vertex order).

Parts: the 17 ICT parts by vertex range (``face``, ``head_and_neck``, ``mouth_socket``,
``eye_socket_left``, ...), plus semantic parts derived by documented rules (head frame, mm):

* ``mouth``: ``mouth_socket`` + ``gums_and_tongue`` + ``teeth`` + the lips area (``face`` vertices
  inside an ellipse around the mouth landmarks: half-width 0.5 * corner distance + 8 mm, half-height
  16 mm, centred between the corners at ``mouth_center``'s height, and in front of the plane 15 mm
  behind the corners);
* ``hair``: scalp / back of head, the ``head_and_neck`` vertices above the mouth-centre height;
* ``neck``: ``head_and_neck`` vertices below it, plus skin vertices 10 mm or more below the chin;
* ``eye_L`` / ``eye_R``: every ICT part of that eye (socket, eyeball, lacrimal fluid, blend,
  occlusion, lashes) plus ``face`` vertices within 16 mm of the eye landmark;
* ``nose``: ``face`` vertices with |x| < 20 mm between 12 mm below the nose tip and 5 mm below the
  eye landmarks, in front of the eye landmarks' depth;
* ``brows``: ``face`` vertices within the ellipse (25 mm in x, 9 mm in y) around each brow landmark,
  in front of the eye landmarks' depth;
* ``lips``: the lips area of ``mouth``.

Landmarks: when ``vertex_indices.json`` has the 68 iBUG landmarks (``idx_to_landmark_verts``):
``chin`` = 8, ``brow_R`` = 19, ``brow_L`` = 24, ``nose_tip`` = 30, ``mouth_corner_R`` = 48,
``mouth_corner_L`` = 54 and ``mouth_center`` = the ``face`` vertex nearest the midpoint of the
inner-lip points 62 and 66 (iBUG 36-41 is the subject's right eye). Otherwise geometric rules
(see :func:`geometric_ict_landmarks`). Always: ``eye_L`` / ``eye_R`` = the front-most (max z)
vertex of ``eyeball_left`` / ``eyeball_right`` (the pupil centre of a straight gaze), and
``forehead`` = among ``face`` vertices with |x| < 8 mm and within 8 mm of the height
``y_brow + 0.6 * (y_brow - y_nose_tip)``, the front-most one.
"""
from __future__ import annotations

import json
import re
from pathlib import Path

import numpy as np

from .model import NPZ_READ_ERRORS, HeadModel, first_line, open_npz
from .obj import read_obj, read_obj_vertices

__all__ = ["load_ict_npz", "import_ict_folder", "pack_udim_uvs", "ICT_PARTS",
           "ICT_NUM_VERTICES", "geometric_ict_landmarks"]

ICT_NUM_VERTICES = 26719
# (name, start, stop) vertex ranges of the ICT-FaceKit generic mesh (from its documentation).
ICT_PARTS = (
    ("face", 0, 9409), ("head_and_neck", 9409, 11248), ("mouth_socket", 11248, 13294),
    ("eye_socket_left", 13294, 13678), ("eye_socket_right", 13678, 14062),
    ("gums_and_tongue", 14062, 17039), ("teeth", 17039, 21451),
    ("eyeball_left", 21451, 23021), ("eyeball_right", 23021, 24591),
    ("lacrimal_fluid_left", 24591, 24795), ("lacrimal_fluid_right", 24795, 24999),
    ("eye_blend_left", 24999, 25023), ("eye_blend_right", 25023, 25047),
    ("eye_occlusion_left", 25047, 25199), ("eye_occlusion_right", 25199, 25351),
    ("eyelashes_left", 25351, 26035), ("eyelashes_right", 26035, 26719),
)
SKIN_PARTS = ("face", "head_and_neck")
#: transparent helper shells of ICT, left out of the faces (module docstring)
HELPER_SHELLS = ("eye_occlusion_left", "eye_occlusion_right", "eye_blend_left",
                 "eye_blend_right", "lacrimal_fluid_left", "lacrimal_fluid_right")
_IBUG = {"chin": 8, "brow_R": 19, "brow_L": 24, "nose_tip": 30, "mouth_corner_R": 48,
         "mouth_corner_L": 54}
_NEUTRAL_STEM = "generic_neutral_mesh"


# ---------------------------------------------------------------------------- helpers
def pack_udim_uvs(uvs: np.ndarray, face_uvs: np.ndarray) -> np.ndarray:
    """(T, 2) uvs in [0, 1] from UDIM uvs (tile = floor(u) + 10 * floor(v), decided per face).

    Layout in the module docstring; uvs already inside [0, 1] are returned unchanged. More than
    eight tiles fall back to an n x n grid of equal tiles.
    """
    uvs = np.asarray(uvs, np.float64)
    if uvs.size == 0 or (uvs.min() >= 0 and uvs.max() <= 1):
        return uvs.astype(np.float32)
    centroid = uvs[face_uvs].mean(axis=1)
    face_tile = np.floor(centroid).astype(np.int64)
    uv_tile = np.floor(np.clip(uvs, 0, None)).astype(np.int64)
    uv_tile = np.minimum(uv_tile, np.maximum(face_tile.max(axis=0), 0))
    uv_tile[face_uvs.ravel()] = np.repeat(face_tile, 3, axis=0)
    tid = uv_tile[:, 0] + 10 * uv_tile[:, 1]
    tiles = np.unique(tid)
    local = np.clip(uvs - uv_tile, 0, 1)
    out = np.empty_like(uvs)
    if tiles.size <= 8:
        slots = [(0.0, 0.25, 0.75)] + [(0.75, y, 0.25) for y in (0.75, 0.5, 0.25, 0.0)] + \
                [(x, 0.0, 0.25) for x in (0.0, 0.25, 0.5)]
    else:
        n = int(np.ceil(np.sqrt(tiles.size)))
        slots = [((i % n) / n, 1 - (i // n + 1) / n, 1 / n) for i in range(tiles.size)]
    for t, (x0, y0, s) in zip(tiles, slots):
        m = tid == t
        out[m] = np.array([x0, y0]) + s * local[m]
    return np.clip(out, 0, 1).astype(np.float32)


EYE_SQUARES = {"eyeball_left": (0.5, 0.0625), "eyeball_right": (0.625, 0.0625)}
EYE_SQUARE_SIZE = 0.125


def separate_eyeball_uvs(uvs: np.ndarray, faces: np.ndarray, face_uvs: np.ndarray,
                         parts: dict[str, np.ndarray]) -> tuple[np.ndarray, np.ndarray]:
    """Moves each eyeball's uv chart into its own square (:data:`EYE_SQUARES`), scaled
    uniformly to fit. uv entries an eyeball shares with other faces are copied first.
    Returns the new (T', 2) uvs and (F, 3) face_uvs."""
    uvs, face_uvs = np.array(uvs, np.float32), np.array(face_uvs)
    for part, (x0, y0) in EYE_SQUARES.items():
        if part not in parts:
            continue
        on = np.isin(faces[:, 0], parts[part])
        idx = np.unique(face_uvs[on])
        shared = np.intersect1d(idx, np.unique(face_uvs[~on]))
        if shared.size:
            copy = np.arange(len(uvs), len(uvs) + shared.size)
            remap = dict(zip(shared.tolist(), copy.tolist()))
            uvs = np.concatenate([uvs, uvs[shared]])
            face_uvs[on] = np.vectorize(lambda k: remap.get(k, k))(face_uvs[on])
            idx = np.unique(face_uvs[on])
        lo, hi = uvs[idx].min(0), uvs[idx].max(0)
        scale = 0.98 * EYE_SQUARE_SIZE / max(float((hi - lo).max()), 1e-9)
        centre = np.array([x0, y0]) + EYE_SQUARE_SIZE / 2
        uvs[idx] = centre + (uvs[idx] - (lo + hi) / 2) * scale
    return uvs, face_uvs


def _ict_parts(nv: int) -> dict[str, np.ndarray]:
    if nv != ICT_NUM_VERTICES:
        return {"all": np.arange(nv)}
    return {n: np.arange(a, b) for n, a, b in ICT_PARTS}


def _skin_center_cm(vertices_cm: np.ndarray, parts: dict[str, np.ndarray]) -> np.ndarray:
    idx = (np.concatenate([parts[p] for p in SKIN_PARTS]) if all(p in parts for p in SKIN_PARTS)
           else np.arange(len(vertices_cm)))
    v = vertices_cm[idx].astype(np.float64)
    return (v.min(axis=0) + v.max(axis=0)) / 2


def _boundary_loops(faces: np.ndarray) -> list[np.ndarray]:
    """Vertex loops of the boundary edges of a triangle set (unordered vertex sets)."""
    e = np.concatenate([faces[:, [0, 1]], faces[:, [1, 2]], faces[:, [2, 0]]])
    key = np.sort(e, axis=1)
    uniq, cnt = np.unique(key, axis=0, return_counts=True)
    be = uniq[cnt == 1]
    if be.size == 0:
        return []
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import connected_components

    verts, inv = np.unique(be, return_inverse=True)
    inv = inv.reshape(-1, 2)
    g = coo_matrix((np.ones(len(inv)), (inv[:, 0], inv[:, 1])), shape=(len(verts),) * 2)
    n, lab = connected_components(g, directed=False)
    return [verts[lab == i] for i in range(n)]


def _forehead(v: np.ndarray, face_idx: np.ndarray, brow_y: float, nose_y: float) -> int:
    target = brow_y + 0.6 * (brow_y - nose_y)
    fv = v[face_idx]
    m = (np.abs(fv[:, 0]) < 8) & (np.abs(fv[:, 1] - target) < 8)
    if not m.any():
        m = np.abs(fv[:, 0]) < 8
    cand = face_idx[m]
    return int(cand[np.argmax(v[cand, 2])])


def geometric_ict_landmarks(vertices: np.ndarray, faces: np.ndarray,
                            parts: dict[str, np.ndarray]) -> dict[str, int]:
    """Landmarks from geometry alone (head frame, mm; used without ``vertex_indices.json``).

    ``nose_tip``: front-most ``face`` vertex; ``eye_*``: front-most eyeball vertex (or, without
    eyeball parts, the vertex of the smallest ``face`` hole on that side above the nose tip nearest
    the hole's centroid); mouth: the smallest ``face`` hole centred within 10 mm of the midline
    below the nose tip (its extreme-x vertices are the corners, its vertex nearest the hole's
    centroid the centre); ``chin``: among midline ``face`` vertices (|x| < 5 mm) at least 10 mm
    below the mouth centre and at most 15 mm behind it, the extreme one in direction (0, -1, 1);
    ``brow_*``: the front-most ``face`` vertex within 6 mm in x of 1.15 * the eye's x and 15-35 mm
    above the eye; ``forehead`` as in the module docstring.
    """
    v = np.asarray(vertices, np.float64)
    face_idx = parts.get("face", np.arange(len(v)))
    face_mask = np.zeros(len(v), bool)
    face_mask[face_idx] = True
    ff = faces[face_mask[faces].all(axis=1)]
    lm: dict[str, int] = {}
    nose = int(face_idx[np.argmax(v[face_idx, 2])])
    lm["nose_tip"] = nose
    loops = [lp for lp in _boundary_loops(ff) if 10 <= len(lp)]
    cents = [v[lp].mean(axis=0) for lp in loops]
    for side, sign, part in (("L", 1, "eyeball_left"), ("R", -1, "eyeball_right")):
        if part in parts:
            idx = parts[part]
            lm[f"eye_{side}"] = int(idx[np.argmax(v[idx, 2])])
        else:
            cand = [i for i, c in enumerate(cents) if sign * c[0] > 10 and c[1] > v[nose, 1]]
            best = min(cand, key=lambda i: len(loops[i]))
            lp = loops[best]
            lm[f"eye_{side}"] = int(lp[np.argmin(np.linalg.norm(v[lp] - cents[best], axis=1))])
    cand = [i for i, c in enumerate(cents) if abs(c[0]) < 10 and c[1] < v[nose, 1] - 5]
    if not cand:
        raise ValueError("geometric landmarks: no mouth opening found in the 'face' part")
    best = min(cand, key=lambda i: np.ptp(v[loops[i]], axis=0).max())
    lp = loops[best]
    lm["mouth_corner_L"] = int(lp[np.argmax(v[lp, 0])])
    lm["mouth_corner_R"] = int(lp[np.argmin(v[lp, 0])])
    lm["mouth_center"] = int(lp[np.argmin(np.linalg.norm(v[lp] - cents[best], axis=1))])
    my = v[lm["mouth_center"], 1]
    fv = v[face_idx]
    m = (np.abs(fv[:, 0]) < 5) & (fv[:, 1] < my - 10) & (fv[:, 2] > v[lm["mouth_center"], 2] - 15)
    lm["chin"] = int(face_idx[m][np.argmax(fv[m, 2] - fv[m, 1])])
    for side in ("L", "R"):
        e = v[lm[f"eye_{side}"]]
        m = (np.abs(fv[:, 0] - 1.15 * e[0]) < 6) & (fv[:, 1] > e[1] + 15) & (fv[:, 1] < e[1] + 35)
        lm[f"brow_{side}"] = int(face_idx[m][np.argmax(fv[m, 2])])
    brow_y = (v[lm["brow_L"], 1] + v[lm["brow_R"], 1]) / 2
    lm["forehead"] = _forehead(v, face_idx, brow_y, v[nose, 1])
    return lm


def _json_landmarks(v: np.ndarray, parts: dict[str, np.ndarray], info: dict) -> dict[str, int]:
    ibug = np.asarray(info["idx_to_landmark_verts"], np.int64)
    lm = {k: int(ibug[i]) for k, i in _IBUG.items()}
    face_idx = parts["face"]
    mid = (v[ibug[62]] + v[ibug[66]]) / 2
    lm["mouth_center"] = int(face_idx[np.argmin(np.linalg.norm(v[face_idx] - mid, axis=1))])
    for side, part in (("L", "eyeball_left"), ("R", "eyeball_right")):
        idx = parts[part]
        lm[f"eye_{side}"] = int(idx[np.argmax(v[idx, 2])])
    brow_y = (v[lm["brow_L"], 1] + v[lm["brow_R"], 1]) / 2
    lm["forehead"] = _forehead(v, face_idx, brow_y, v[lm["nose_tip"], 1])
    return lm


def _usable_json(info: dict | None, nv: int) -> bool:
    if not info or "idx_to_landmark_verts" not in info:
        return False
    ibug = info["idx_to_landmark_verts"]
    return len(ibug) == 68 and all(isinstance(i, int) and 0 <= i < nv for i in ibug)


def _semantic_parts(v: np.ndarray, parts: dict[str, np.ndarray],
                    lm: dict[str, int]) -> dict[str, np.ndarray]:
    nv = len(v)

    def mask(names):
        m = np.zeros(nv, bool)
        for n in names:
            m[parts[n]] = True
        return m

    face = mask(["face"])
    head = mask(["head_and_neck"])
    skin = face | head
    cl, cr, mc = v[lm["mouth_corner_L"]], v[lm["mouth_corner_R"]], v[lm["mouth_center"]]
    centre = np.array([(cl[0] + cr[0]) / 2, mc[1]])
    ax = 0.5 * abs(cl[0] - cr[0]) + 8.0
    lips = face & (((v[:, 0] - centre[0]) / ax) ** 2 + ((v[:, 1] - centre[1]) / 16.0) ** 2 < 1) \
        & (v[:, 2] > min(cl[2], cr[2]) - 15.0)
    mouth = lips | mask(["mouth_socket", "gums_and_tongue", "teeth"])
    hair = head & (v[:, 1] > mc[1])
    neck = (head & ~hair) | (skin & (v[:, 1] < v[lm["chin"], 1] - 10.0))
    out = {"mouth": mouth, "lips": lips, "hair": hair, "neck": neck}
    eye_z = (v[lm["eye_L"], 2] + v[lm["eye_R"], 2]) / 2
    eye_y = (v[lm["eye_L"], 1] + v[lm["eye_R"], 1]) / 2
    for side, word in (("L", "left"), ("R", "right")):
        own = mask([n for n, _, _ in ICT_PARTS if n.endswith(f"_{word}")])
        near = face & (np.linalg.norm(v - v[lm[f"eye_{side}"]], axis=1) < 16.0)
        out[f"eye_{side}"] = own | near
    ny = v[lm["nose_tip"], 1]
    out["nose"] = face & (np.abs(v[:, 0]) < 20) & (v[:, 1] > ny - 12) & (v[:, 1] < eye_y - 5) \
        & (v[:, 2] > eye_z)
    brows = np.zeros(nv, bool)
    for side in ("L", "R"):
        b = v[lm[f"brow_{side}"]]
        brows |= (((v[:, 0] - b[0]) / 25.0) ** 2 + ((v[:, 1] - b[1]) / 9.0) ** 2 < 1)
    out["brows"] = face & brows & (v[:, 2] > eye_z)
    return {k: np.flatnonzero(m) for k, m in out.items()}


def _build(name: str, vertices_cm: np.ndarray, faces: np.ndarray, uvs: np.ndarray,
           face_uvs: np.ndarray, identity_names: list[str], identity_cm: np.ndarray,
           expression_names: list[str], expression_cm: np.ndarray,
           parts: dict[str, np.ndarray], info: dict | None, landmarks: str) -> HeadModel:
    centre = _skin_center_cm(vertices_cm, parts)
    v = ((vertices_cm.astype(np.float64) - centre) * 10.0).astype(np.float32)
    if landmarks not in ("auto", "json", "geometric"):
        raise ValueError(f"landmarks must be 'auto', 'json' or 'geometric', got {landmarks!r}")
    ict_topology = len(v) == ICT_NUM_VERTICES
    if landmarks == "json" and not (_usable_json(info, len(v)) and ict_topology):
        raise ValueError("landmarks='json' but vertex_indices.json has no usable 68-point list")
    if landmarks != "geometric" and ict_topology and _usable_json(info, len(v)):
        lm = _json_landmarks(v.astype(np.float64), parts, info)
    else:
        lm = geometric_ict_landmarks(v, faces, parts)
    uvs = pack_udim_uvs(uvs, face_uvs)
    if ict_topology:
        parts = {**parts, **_semantic_parts(v.astype(np.float64), parts, lm)}
        opaque = ~np.isin(faces[:, 0], np.concatenate([parts[p] for p in HELPER_SHELLS]))
        faces, face_uvs = faces[opaque], face_uvs[opaque]
        uvs, face_uvs = separate_eyeball_uvs(uvs, faces, face_uvs, parts)
    head = HeadModel(
        name=name, vertices=v, faces=faces, uvs=uvs, face_uvs=face_uvs,
        identity_names=identity_names, identity_deltas=_to_mm(identity_cm),
        expression_names=expression_names, expression_deltas=_to_mm(expression_cm),
        parts=parts, landmarks=lm, units="mm",
    )
    return head.validate()


def _to_mm(deltas_cm: np.ndarray) -> np.ndarray:
    out = np.empty(deltas_cm.shape, np.float32)
    for i in range(deltas_cm.shape[0]):
        np.multiply(deltas_cm[i], 10.0, out=out[i], dtype=np.float32, casting="unsafe")
    return out


def _read_json(path: Path) -> dict | None:
    if path.is_file():
        try:
            with open(path, encoding="utf-8") as fh:
                data = json.load(fh)
        except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
            raise ValueError(f"{path}: not valid JSON ({first_line(exc)})") from None
        return data if isinstance(data, dict) else None
    return None


# ---------------------------------------------------------------------------- public
_ICT_NPZ_KEYS = ("vertices", "faces", "uvs", "face_uvs", "expression_names", "expression_deltas",
                 "identity_names", "identity_deltas", "part_names", "part_vertex_ranges")


def load_ict_npz(path_or_dir: str | Path, landmarks: str = "auto",
                 vertex_indices: str | Path | None = None) -> HeadModel:
    """ICT-FaceKit from the compact npz (a file, or a folder holding ``ict_facekit.npz``).

    ``vertex_indices`` defaults to ``vertex_indices.json`` next to the npz; ``landmarks`` is
    ``"auto"`` (json when usable, else geometric), ``"json"`` or ``"geometric"``. Deltas become
    float32 millimetres. Returns a validated model named ``"ict"``.
    """
    path = Path(path_or_dir)
    if path.is_dir():
        path = path / "ict_facekit.npz"
    if not path.is_file():
        raise FileNotFoundError(f"ICT-FaceKit npz not found: {path}")
    with open_npz(path) as d:
        missing = [k for k in _ICT_NPZ_KEYS[:8] if k not in d.files]
        if missing:
            raise ValueError(f"{path} is not an ICT-FaceKit npz: missing keys {missing}")
        units = str(d["units"]) if "units" in d.files else "cm"
        if units != "cm":
            raise ValueError(f"{path}: expected units 'cm', got {units!r}")
        try:
            arrays = {k: d[k] for k in _ICT_NPZ_KEYS if k in d.files}
        except NPZ_READ_ERRORS as exc:
            raise ValueError(f"{path}: cannot read the ICT-FaceKit npz ({first_line(exc)})"
                             ) from None
    _check_ict_arrays(path, arrays)
    nv = arrays["vertices"].shape[0]
    if "part_names" in arrays and "part_vertex_ranges" in arrays:
        parts = {str(n): np.arange(a, b) for n, (a, b)
                 in zip(arrays["part_names"], arrays["part_vertex_ranges"])}
    else:
        parts = _ict_parts(nv)
    info = _read_json(Path(vertex_indices) if vertex_indices else
                      path.parent / "vertex_indices.json")
    return _named(path, lambda: _build(
        "ict", arrays["vertices"], arrays["faces"].astype(np.int32), arrays["uvs"],
        arrays["face_uvs"].astype(np.int32), [str(n) for n in arrays["identity_names"]],
        arrays["identity_deltas"], [str(n) for n in arrays["expression_names"]],
        arrays["expression_deltas"], parts, info, landmarks))


def _named(path: Path, build):
    """``build()``, its ValueError / IndexError / KeyError as one ValueError naming ``path``."""
    try:
        return build()
    except (ValueError, IndexError, KeyError) as exc:
        msg = str(exc.args[0]) if isinstance(exc, KeyError) and exc.args else str(exc)
        if isinstance(exc, ValueError) and msg.startswith(f"{path}"):
            raise
        raise ValueError(f"{path}: {msg if isinstance(exc, ValueError) else first_line(exc)}"
                         ) from None


def _check_ict_arrays(path: Path, a: dict[str, np.ndarray]) -> None:
    """Shapes and index ranges of the arrays of an ICT-FaceKit npz; ValueError naming
    ``path`` and the key."""
    def fail(problem):
        raise ValueError(f"{path}: {problem}")

    def numeric(key):
        if a[key].dtype.kind not in "iuf":
            fail(f"{key} must be numeric, got dtype {a[key].dtype}")

    def indices(key, count, what):
        numeric(key)
        x = a[key]
        if x.ndim != 2 or x.shape[1] != 3:
            fail(f"{key} must be (F, 3), got shape {x.shape}")
        if x.size and (x.min() < 0 or x.max() >= count):
            fail(f"{key} index {int(x.max() if x.max() >= count else x.min())} out of range for "
                 f"{count} {what}")

    numeric("vertices")
    v = a["vertices"]
    if v.ndim != 2 or v.shape[1] != 3 or v.shape[0] == 0:
        fail(f"vertices must be (V, 3) with V > 0, got shape {v.shape}")
    nv = v.shape[0]
    numeric("uvs")
    if a["uvs"].ndim != 2 or a["uvs"].shape[1] != 2:
        fail(f"uvs must be (T, 2), got shape {a['uvs'].shape}")
    indices("faces", nv, "vertices")
    indices("face_uvs", len(a["uvs"]), "uvs")
    if a["face_uvs"].shape != a["faces"].shape:
        fail(f"face_uvs shape {a['face_uvs'].shape} differs from faces {a['faces'].shape}")
    for kind in ("expression", "identity"):
        names, deltas = a[f"{kind}_names"], a[f"{kind}_deltas"]
        numeric(f"{kind}_deltas")
        if names.ndim != 1 or deltas.shape != (len(names), nv, 3):
            fail(f"{kind}_deltas must be ({len(names)}, {nv}, 3) for {len(names)} "
                 f"{kind}_names and {nv} vertices, got shape {deltas.shape}")
    if "part_vertex_ranges" in a and "part_names" in a:
        numeric("part_vertex_ranges")
        r = a["part_vertex_ranges"]
        if r.ndim != 2 or r.shape != (len(a["part_names"]), 2):
            fail(f"part_vertex_ranges must be ({len(a['part_names'])}, 2), got shape {r.shape}")
        for name, (lo, hi) in zip(a["part_names"], r.tolist()):
            if not 0 <= lo <= hi <= nv:
                fail(f"part {str(name)!r} vertex range [{lo}, {hi}) is not within [0, {nv})")


def _obj_stem(p: Path) -> str | None:
    m = re.fullmatch(r"(.+)\.obj(\.gz)?", p.name, flags=re.IGNORECASE)
    return m.group(1) if m else None


def import_ict_folder(folder: str | Path, landmarks: str = "auto") -> HeadModel:
    """ICT-FaceKit from its original folder of OBJ files (``.obj`` or ``.obj.gz``, not recursive).

    ``generic_neutral_mesh.obj`` is the neutral; every other OBJ is a blendshape (stems starting
    with ``identity`` -> identity modes, the rest -> expressions, each sorted by name); an OBJ
    whose vertex count differs from the neutral's raises ValueError. Parts follow the ICT vertex
    ranges when the neutral has 26719 vertices (else one part ``all``).
    """
    folder = Path(folder)
    if not folder.is_dir():
        raise FileNotFoundError(f"ICT-FaceKit folder not found: {folder}")
    objs = {}
    for p in sorted(folder.iterdir()):
        stem = _obj_stem(p)
        if stem is not None and p.is_file():
            if stem in objs:
                raise ValueError(f"{folder}: both {objs[stem].name} and {p.name} exist")
            objs[stem] = p
    if _NEUTRAL_STEM not in objs:
        raise FileNotFoundError(f"{folder} has no {_NEUTRAL_STEM}.obj(.gz)")
    neutral_path = objs.pop(_NEUTRAL_STEM)
    neutral = read_obj(neutral_path)
    nv = len(neutral.vertices)
    if nv == 0:
        raise ValueError(f"{neutral_path}: no vertices")
    id_names, id_d, ex_names, ex_d = [], [], [], []
    for stem, p in objs.items():
        bv = read_obj_vertices(p)
        if len(bv) != nv:
            raise ValueError(f"{p}: blendshape {p.name} has {len(bv)} vertices but "
                             f"{neutral_path.name} has {nv}")
        delta = (bv - neutral.vertices).astype(np.float32)
        if stem.lower().startswith("identity"):
            id_names.append(stem)
            id_d.append(delta)
        else:
            ex_names.append(stem)
            ex_d.append(delta)
    if (neutral.face_uvs < 0).any():
        raise ValueError(f"{neutral_path}: some faces have no texture coordinates")
    stack = lambda ds: np.stack(ds) if ds else np.zeros((0, nv, 3), np.float32)  # noqa: E731
    return _named(folder, lambda: _build(
        "ict", neutral.vertices, neutral.faces, neutral.uvs, neutral.face_uvs, id_names,
        stack(id_d), ex_names, stack(ex_d), _ict_parts(nv),
        _read_json(folder / "vertex_indices.json"), landmarks))
