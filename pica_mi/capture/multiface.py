"""The Multiface capture layout: reader (:class:`MultifaceCapture`) and writer
(:class:`MultifaceWriter`).

Layout under the capture root (frames are 6-digit zero-padded, e.g. ``000102``)::

    KRT                                           cameras (format below)
    frame_list.txt                                optional: which frames exist, "<segment> <frame>"
    images/<segment>/<cam>/<frame>.png            8/16-bit sRGB photos (or linear .exr)
    masks/<segment>/<cam>/<frame>.png             optional foreground masks
    backgrounds/<cam>.png                         optional background plates
    tracked_mesh/<segment>/<frame>.obj            HEAD-LOCAL vertices, shared topology
    tracked_mesh/<segment>/<frame>.bin            the same vertices as float32 x y z (V * 3)
    tracked_mesh/<segment>/<frame>_transform.txt  head pose [R | t], 3x4, x_world = R x_head + t
    tracked_mesh/parts.json                       optional named parts: {name: [vertex, ...]}
    unwrapped_uv_1024/<segment>/average/<frame>.png  view-averaged UV texture
    unwrapped_uv_1024/<segment>/<cam>/<frame>.png    one camera's unwrapped texture
    tex_mean.png, tex_var.txt                     texture mean (0-255) and scalar variance
    vert_mean.bin, vert_var.txt                   vertex mean (float32, V * 3) and variance
    audio/<segment>.wav                           sound of the sentence segments
    manifest.json                                 optional metadata (pica-mi's own captures)

That is the layout of a Multiface download (``documentation/DATA_STRUCTURE.md`` of
facebookresearch/multiface) plus what pica-mi's synthetic captures add (masks, background
plates, parts, manifest); a download has none of those, and ``pica-mi prepare`` estimates
masks and plates for it (:mod:`pica_mi.capture.prepare`).

``KRT`` holds, per camera, a block of: a line with the camera id; 3 lines of K; 1 line of
the 5 distortion coefficients ``k1 k2 p1 p2 k3``; 3 lines of the world-to-camera ``[R | t]``
(3x4, mm); an empty line. KRT has no image size: it comes from ``manifest.json``'s
``image_sizes`` (``{cam: [W, H]}``, written by :meth:`MultifaceWriter.write_cameras`), else
from the header of the camera's first image, else its background, else it is estimated as
``2 * (cx + 0.5)`` x ``2 * (cy + 0.5)`` (reported by :meth:`Capture.validate`).

Segments and frames are discovered from ``images/`` (from ``tracked_mesh/`` where there are
no images); a frame with both a ``.png`` and an ``.exr`` image uses the PNG. Camera folders not
in KRT are an error. Where ``frame_list.txt`` exists it says which frames the capture has:
frames on disk that it does not list are left out, and a listed frame without an image in any
camera is an error naming the line. Vertices are read from a frame's ``.bin`` where it has one
(as Multiface's own loader does) and from its ``.obj`` otherwise; the topology (faces and
texture coordinates) comes from the first ``.obj``. A frame without a view-averaged texture
gets the mean of its per-camera textures (texels that are 0 in a camera's texture are unseen
there, Multiface's convention).

Multiface stores unwrapped textures upside down relative to UV ``v`` (its loader flips
rows); :meth:`Capture.texture` returns them as stored.
"""
from __future__ import annotations

import json
import os
from pathlib import Path
from typing import Iterable, Mapping

import numpy as np

from pica_mi.capture.camera import Camera, check_rotation
from pica_mi.capture.capture import (Capture, frame_id, read_manifest, register_format,
                                     sort_frame_ids)
from pica_mi.capture.errors import CaptureError
from pica_mi.capture.images import image_size, read_image, write_image, write_mask
from pica_mi.io import atomic_write_text

KRT_NAME = "KRT"
MANIFEST_NAME = "manifest.json"
PARTS_NAME = "parts.json"
FRAME_LIST_NAME = "frame_list.txt"
TEXTURE_FOLDER = "unwrapped_uv_1024"
STATISTICS_FILES = {"tex_mean": "tex_mean.png", "tex_var": "tex_var.txt",
                    "vert_mean": "vert_mean.bin", "vert_var": "vert_var.txt"}
_KRT_ROWS = (("K row 1", 3), ("K row 2", 3), ("K row 3", 3), ("distortion", 5),
             ("[R|t] row 1", 4), ("[R|t] row 2", 4), ("[R|t] row 3", 4))


# ---------------------------------------------------------------------------- KRT
def _read_text(path: Path) -> str:
    try:
        return path.read_text(encoding="utf-8")
    except FileNotFoundError:
        raise CaptureError(path, "file not found") from None
    except (OSError, UnicodeDecodeError) as exc:
        raise CaptureError(path, f"cannot read ({exc})") from None


def parse_krt(path: str | os.PathLike) -> list[dict]:
    """Parse a KRT file into a list of ``{id, K (3, 3), dist (5,), R (3, 3), t (3,), line}``
    in file order (``line``: 1-based line of the id). Raises CaptureError naming the file and
    line for a truncated block, non-numeric values, a wrong number of values, a duplicate id
    or a rotation that is not orthonormal."""
    path = Path(path)
    lines = _read_text(path).splitlines()
    n = len(lines)
    entries: list[dict] = []
    seen: dict[str, int] = {}
    i = 0
    while True:
        while i < n and not lines[i].strip():
            i += 1
        if i >= n:
            break
        toks = lines[i].split()
        if len(toks) != 1:
            raise CaptureError(f"{path}:{i + 1}", f"expected a camera id line, got "
                                                  f"{lines[i].strip()[:60]!r}")
        cid = toks[0]
        if cid in seen:
            raise CaptureError(f"{path}:{i + 1}", f"duplicate camera id {cid!r} (first at line "
                                                  f"{seen[cid]})")
        seen[cid] = i + 1
        rows = []
        for k, (label, count) in enumerate(_KRT_ROWS):
            j = i + 1 + k
            if j >= n or not lines[j].strip():
                at = "end of file" if j >= n else "empty line"
                raise CaptureError(f"{path}:{j + 1}", f"camera {cid!r}: truncated block ({at}), "
                                                      f"expected {label} ({count} numbers)")
            vals = []
            for tok in lines[j].split():
                try:
                    vals.append(float(tok))
                except ValueError:
                    raise CaptureError(f"{path}:{j + 1}", f"camera {cid!r}: non-numeric value "
                                                          f"{tok[:30]!r} in {label}") from None
            if len(vals) != count:
                raise CaptureError(f"{path}:{j + 1}", f"camera {cid!r}: {label} needs {count} "
                                                      f"numbers, got {len(vals)}")
            if not all(np.isfinite(vals)):
                raise CaptureError(f"{path}:{j + 1}", f"camera {cid!r}: non-finite value in "
                                                      f"{label}")
            rows.append(vals)
        K = np.array(rows[0:3], dtype=np.float64)
        rt = np.array(rows[4:7], dtype=np.float64)
        R = check_rotation(rt[:, :3], f"{path}:{i + 6} (camera {cid!r})")
        entries.append({"id": cid, "K": K, "dist": np.array(rows[3], dtype=np.float64), "R": R,
                        "t": rt[:, 3].copy(), "line": i + 1})
        i += 1 + len(_KRT_ROWS)
    return entries


def _estimated_size(K: np.ndarray) -> tuple[int, int]:
    return (max(1, int(round(2 * (K[0, 2] + 0.5)))), max(1, int(round(2 * (K[1, 2] + 0.5)))))


def read_krt(path: str | os.PathLike,
             image_sizes: Mapping[str, tuple[int, int]] | None = None) -> dict[str, Camera]:
    """Cameras of a KRT file, in file order. Sizes come from ``image_sizes`` ({cam: (W, H)})
    or are estimated from the principal point."""
    path = Path(path)
    cams: dict[str, Camera] = {}
    for e in parse_krt(path):
        size = (image_sizes or {}).get(e["id"]) or _estimated_size(e["K"])
        try:
            cams[e["id"]] = Camera(e["id"], e["K"], e["R"], e["t"], int(size[0]), int(size[1]),
                                   e["dist"])
        except CaptureError as exc:
            raise CaptureError(f"{path}:{e['line']}", str(exc)) from None
    return cams


def _fmt(values: Iterable[float]) -> str:
    return " ".join(repr(float(v)) for v in values)


def format_krt(cameras: Iterable[Camera]) -> str:
    """KRT text for ``cameras`` (shortest round-trip float formatting)."""
    out = []
    for c in cameras:
        out.append(c.id)
        out.extend(_fmt(row) for row in c.K)
        out.append(_fmt(c.dist))
        out.extend(_fmt(row) for row in np.hstack([c.R, c.t[:, None]]))
        out.append("")
    return "\n".join(out) + "\n"


def write_krt(path: str | os.PathLike, cameras: Iterable[Camera]) -> Path:
    """Write a KRT file atomically; returns the path."""
    return atomic_write_text(path, format_krt(cameras))


# ---------------------------------------------------------------------------- OBJ
def read_obj(path: str | os.PathLike, vertices_only: bool = False) -> dict:
    """Read a triangle OBJ: ``{vertices (V, 3) float32, faces (F, 3) int32, uvs (T, 2)
    float32, face_uvs (F, 3) int32}`` (0-based; ``uvs`` (0, 2) and ``face_uvs`` (0, 3) without
    texture coordinates). ``vertices_only`` skips faces and uvs (they are then None).
    Polygons with more than 3 vertices, bad indices, non-numeric or non-finite (NaN / inf)
    values raise CaptureError naming the file and line (and the 0-based vertex index)."""
    path = Path(path)
    text = _read_text(path)
    v_rows, v_lines, vt_rows, vt_lines, f_rows, f_lines = [], [], [], [], [], []
    for no, line in enumerate(text.splitlines(), 1):
        head = line[:3]
        if head[:2] in ("v ", "v\t"):
            v_rows.append(line[2:])
            v_lines.append(no)
        elif vertices_only:
            continue
        elif head in ("vt ", "vt\t"):
            vt_rows.append(line[3:])
            vt_lines.append(no)
        elif head[:2] in ("f ", "f\t"):
            f_rows.append(line[2:])
            f_lines.append(no)
    with np.errstate(over="ignore"):
        vertices = _parse_floats(path, v_rows, v_lines, 3, "vertex").astype(np.float32)
    _check_finite(path, vertices, v_lines, "vertex coordinates", "vertex")
    result = {"vertices": vertices, "faces": None, "uvs": None, "face_uvs": None}
    if vertices_only:
        return result
    with np.errstate(over="ignore"):
        uvs = _parse_floats(path, vt_rows, vt_lines, 2, "texture coordinate").astype(np.float32)
    _check_finite(path, uvs, vt_lines, "texture coordinates", "texture coordinate")
    faces, face_uvs = _parse_faces(path, f_rows, f_lines, len(vertices), len(uvs))
    result.update(faces=faces, uvs=uvs, face_uvs=face_uvs)
    return result


def _check_finite(path: Path, values: np.ndarray, lines: list[int], what: str, one: str
                  ) -> None:
    """CaptureError ``<path>:<line>: non-finite <what> (first at <one> K)`` (K 0-based) for
    NaN / inf (or beyond float32) values."""
    bad = ~np.isfinite(values).all(axis=1)
    if bad.any():
        k = int(np.argmax(bad))
        raise CaptureError(f"{path}:{lines[k]}", f"non-finite {what} (first at {one} {k})")


def _parse_floats(path: Path, rows: list[str], lines: list[int], dim: int, what: str
                  ) -> np.ndarray:
    if not rows:
        return np.zeros((0, dim), dtype=np.float64)
    try:
        flat = np.array(" ".join(rows).split(), dtype=np.float64)
        if flat.size == dim * len(rows):
            return flat.reshape(-1, dim)
    except ValueError:
        pass
    out = np.empty((len(rows), dim), dtype=np.float64)
    for k, (row, no) in enumerate(zip(rows, lines)):
        toks = row.split()
        if len(toks) < dim:
            raise CaptureError(f"{path}:{no}", f"{what} needs {dim} numbers, got {len(toks)}")
        try:
            out[k] = [float(t) for t in toks[:dim]]
        except ValueError:
            raise CaptureError(f"{path}:{no}", f"non-numeric {what} {row.strip()[:60]!r}"
                               ) from None
    return out


def _parse_faces(path: Path, rows: list[str], lines: list[int], nv: int, nt: int
                 ) -> tuple[np.ndarray, np.ndarray]:
    if not rows:
        return np.zeros((0, 3), np.int32), np.zeros((0, 3), np.int32)
    tokens = " ".join(rows).split()
    if len(tokens) != 3 * len(rows):
        for row, no in zip(rows, lines):
            k = len(row.split())
            if k != 3:
                kind = "a polygon" if k > 3 else "a degenerate face"
                raise CaptureError(f"{path}:{no}", f"face with {k} vertices is {kind}; only "
                                                   f"triangles are supported")
    first = tokens[0]
    has_vt = "/" in first and first.split("/")[1] != ""
    per = 1 + first.count("/")
    joined = " ".join(tokens)
    ints = None
    if (joined.count("/") == first.count("/") * len(tokens)
            and joined.count("//") == (len(tokens) if "//" in first else 0)):
        try:
            ints = np.array(joined.replace("//", "/0/").replace("/", " ").split(),
                            dtype=np.int64)
        except ValueError:
            pass
    if ints is None or ints.size != per * len(tokens):
        ints, has_vt, per = _parse_face_tokens(path, rows, lines)
    ints = ints.reshape(len(rows), 3, per)

    def resolve(idx: np.ndarray, count: int, what: str, plural: str) -> np.ndarray:
        out = np.where(idx < 0, idx + count, idx - 1)
        bad = (idx == 0) | (out < 0) | (out >= count)
        if np.any(bad):
            f = int(np.argwhere(bad)[0][0])
            value = int(idx[bad][0])
            raise CaptureError(f"{path}:{lines[f]}", f"{what} index {value} out of range "
                                                     f"(file has {count} {plural})")
        return out.astype(np.int32)

    faces = resolve(ints[:, :, 0], nv, "vertex", "vertices")
    if has_vt:
        face_uvs = resolve(ints[:, :, 1], nt, "texture coordinate", "texture coordinates")
    else:
        face_uvs = np.zeros((0, 3), np.int32)
    return faces, face_uvs


def _parse_face_tokens(path: Path, rows: list[str], lines: list[int]
                       ) -> tuple[np.ndarray, bool, int]:
    """Slow path for faces that mix ``v``, ``v/vt``, ``v//vn`` and ``v/vt/vn`` corners."""
    out = np.zeros((len(rows), 3, 2), dtype=np.int64)
    with_vt = set()
    for k, (row, no) in enumerate(zip(rows, lines)):
        for c, tok in enumerate(row.split()):
            parts = tok.split("/")
            try:
                out[k, c, 0] = int(parts[0])
                if len(parts) > 1 and parts[1]:
                    out[k, c, 1] = int(parts[1])
                    with_vt.add(True)
                else:
                    with_vt.add(False)
            except ValueError:
                raise CaptureError(f"{path}:{no}", f"non-integer face index {tok[:30]!r}"
                                   ) from None
    if len(with_vt) > 1:
        raise CaptureError(path, "some face corners have texture coordinates and some do not")
    return out, with_vt == {True}, 2


def format_obj(vertices: np.ndarray, faces: np.ndarray, uvs: np.ndarray | None = None,
               face_uvs: np.ndarray | None = None, where: str = "OBJ") -> str:
    """OBJ text for a triangle mesh: vertices (V, 3), faces (F, 3) 0-based, optional uvs
    (T, 2) and face_uvs (F, 3) 0-based."""
    v = np.asarray(vertices)
    f = np.asarray(faces)
    if v.ndim != 2 or v.shape[1] != 3 or not np.all(np.isfinite(v)):
        raise CaptureError(where, f"vertices must be finite (V, 3), got shape {v.shape}")
    if f.ndim != 2 or f.shape[1] != 3 or (f.size and (f.min() < 0 or f.max() >= len(v))):
        raise CaptureError(where, f"faces must be (F, 3) indices in [0, {len(v)})")
    fmt_f = "%.9g" if v.dtype == np.float32 else "%.17g"
    parts = ["# pica-mi tracked mesh\n",
             (f"v {fmt_f} {fmt_f} {fmt_f}\n" * len(v)) % tuple(v.ravel().tolist())]
    f1 = f.astype(np.int64) + 1
    if uvs is not None and face_uvs is not None and len(uvs):
        t = np.asarray(uvs)
        ft = np.asarray(face_uvs)
        if t.ndim != 2 or t.shape[1] != 2 or not np.all(np.isfinite(t)):
            raise CaptureError(where, f"uvs must be finite (T, 2), got shape {t.shape}")
        if ft.shape != f.shape or ft.min() < 0 or ft.max() >= len(t):
            raise CaptureError(where, f"face_uvs must be (F, 3) indices in [0, {len(t)})")
        fmt_t = "%.9g" if t.dtype == np.float32 else "%.17g"
        parts.append((f"vt {fmt_t} {fmt_t}\n" * len(t)) % tuple(t.ravel().tolist()))
        inter = np.stack([f1, ft.astype(np.int64) + 1], axis=2).ravel().tolist()
        parts.append(("f %d/%d %d/%d %d/%d\n" * len(f)) % tuple(inter))
    else:
        parts.append(("f %d %d %d\n" * len(f)) % tuple(f1.ravel().tolist()))
    return "".join(parts)


def write_obj(path: str | os.PathLike, vertices, faces, uvs=None, face_uvs=None) -> Path:
    """Write a triangle OBJ atomically (see :func:`format_obj`); returns the path."""
    return atomic_write_text(path, format_obj(vertices, faces, uvs, face_uvs, where=str(path)))


# ---------------------------------------------------------------------------- head pose
def read_head_pose(path: str | os.PathLike) -> np.ndarray:
    """(3, 4) float64 ``[R | t]`` from a whitespace-separated 3x4 (or 4x4) text file."""
    path = Path(path)
    try:
        vals = np.array(_read_text(path).split(), dtype=np.float64)
    except ValueError:
        raise CaptureError(path, "head pose has non-numeric values") from None
    if vals.size == 16:
        m = vals.reshape(4, 4)
        if not np.allclose(m[3], [0, 0, 0, 1]):
            raise CaptureError(path, f"4x4 head pose last row must be 0 0 0 1, got {m[3]}")
        m = m[:3]
    elif vals.size == 12:
        m = vals.reshape(3, 4)
    else:
        raise CaptureError(path, f"head pose needs 12 numbers (3x4), got {vals.size}")
    if not np.all(np.isfinite(m)):
        raise CaptureError(path, "head pose has non-finite values")
    check_rotation(m[:, :3], str(path))
    return m


# ---------------------------------------------------------------------------- frame list
def read_frame_list(path: str | os.PathLike) -> dict[str, dict[str, int]]:
    """``frame_list.txt``: ``{segment: {frame: line}}`` (segments in the order they first
    appear, ``line`` 1-based). Lines are ``<segment> <frame>``; empty lines and lines starting
    with ``#`` are skipped; anything else raises CaptureError naming the line."""
    path = Path(path)
    out: dict[str, dict[str, int]] = {}
    for no, line in enumerate(_read_text(path).splitlines(), 1):
        text = line.strip()
        if not text or text.startswith("#"):
            continue
        toks = text.split()
        if len(toks) != 2:
            raise CaptureError(f"{path}:{no}", f"expected '<segment> <frame>', got "
                                               f"{text[:60]!r}")
        seg, frame = toks
        if any(ch in seg + frame for ch in "/\\") or seg in (".", "..") or frame in (".", ".."):
            raise CaptureError(f"{path}:{no}", f"segment and frame must be plain names, got "
                                               f"{text[:60]!r}")
        out.setdefault(seg, {}).setdefault(frame, no)
    return out


def format_frame_list(segments: Mapping[str, Iterable[str]]) -> str:
    """``frame_list.txt`` text: one ``<segment> <frame>`` line per frame."""
    return "".join(f"{seg} {frame_id(f)}\n" for seg, frames in segments.items() for f in frames)


# ---------------------------------------------------------------------------- camera split
def read_camera_split(path: str | os.PathLike, camera_ids: Iterable[str],
                      key: str | None = None) -> tuple[list[str], list[str]]:
    """``(train, heldout)`` camera ids of a Multiface ``camera-split-config*.json``
    (``{"full": {"train": [...], "test": [...], "visual": [...]}}``; ``key`` picks the
    top-level entry, default the only one or ``full``). Held out: the ``test`` cameras that
    are not ``train`` cameras; where ``test`` repeats ``train`` (Multiface's published
    configurations split segments, not cameras), the capture's cameras the split does not
    train on. Both lists keep the order of ``camera_ids``. CaptureError for a file that is
    not of that form, a camera the capture does not have, or an empty side."""
    path = Path(path)
    known = [str(c) for c in camera_ids]
    try:
        data = json.loads(_read_text(path))
    except json.JSONDecodeError as exc:
        raise CaptureError(path, f"not valid JSON ({exc})") from None
    if not isinstance(data, dict) or not data:
        raise CaptureError(path, "expected a JSON object such as {\"full\": {\"train\": [...], "
                                 "\"test\": [...]}}")
    if key is None:
        key = "full" if "full" in data or len(data) != 1 else next(iter(data))
    entry = data.get(key)
    if not isinstance(entry, dict) or not isinstance(entry.get("train"), list):
        raise CaptureError(path, f"entry {key!r} must be an object with a 'train' list of "
                                 f"camera ids (entries: {', '.join(map(str, data))})")
    lists = {}
    for side in ("train", "test"):
        ids = entry.get(side, [])
        if not isinstance(ids, list) or not all(isinstance(c, (str, int)) for c in ids):
            raise CaptureError(path, f"{key}.{side} must be a list of camera ids")
        ids = [str(c) for c in ids]
        unknown = [c for c in ids if c not in known]
        if unknown:
            raise CaptureError(path, f"{key}.{side} names camera(s) {', '.join(unknown[:5])}"
                                     f"{' ...' if len(unknown) > 5 else ''} that the capture "
                                     f"does not have ({len(known)} cameras in KRT)")
        lists[side] = set(ids)
    train = [c for c in known if c in lists["train"]]
    heldout = [c for c in known if c in lists["test"] and c not in lists["train"]]
    if not heldout:
        heldout = [c for c in known if c not in lists["train"]]
    if not train:
        raise CaptureError(path, f"{key}.train is empty")
    if not heldout:
        raise CaptureError(path, f"{key}: every camera of the capture is a training camera, "
                                 "none is left to hold out")
    return train, heldout


def format_camera_split(train: Iterable[str], test: Iterable[str], key: str = "full") -> str:
    """A camera split JSON in Multiface's form (``visual``: the first two test cameras)."""
    test = [str(c) for c in test]
    return json.dumps({key: {"train": [str(c) for c in train], "test": test,
                             "visual": test[:2]}}, indent=4) + "\n"


# ---------------------------------------------------------------------------- .bin vertices
def read_bin_vertices(path: str | os.PathLike, n_vertices: int | None = None) -> np.ndarray:
    """(V, 3) float32 vertices of a Multiface ``.bin`` (little-endian float32 x y z per
    vertex). CaptureError for a length that is not a multiple of 3 floats, or not
    ``3 * n_vertices`` where that is given, and for non-finite values."""
    path = Path(path)
    try:
        raw = path.read_bytes()
    except FileNotFoundError:
        raise CaptureError(path, "file not found") from None
    except OSError as exc:
        raise CaptureError(path, f"cannot read ({exc})") from None
    if len(raw) % 12:
        raise CaptureError(path, f"{len(raw)} bytes is not a whole number of vertices "
                                 f"(12 bytes, float32 x y z, each)")
    v = np.frombuffer(raw, dtype="<f4").reshape(-1, 3).astype(np.float32)
    if n_vertices is not None and len(v) != n_vertices:
        raise CaptureError(path, f"{len(v)} vertices ({len(raw) // 4} float32 values), the "
                                 f"topology has {n_vertices} ({3 * n_vertices} values)")
    bad = ~np.isfinite(v).all(axis=1)
    if bad.any():
        raise CaptureError(path, f"non-finite vertex coordinates (first at vertex "
                                 f"{int(np.argmax(bad))})")
    return v


def write_bin_vertices(path: str | os.PathLike, vertices: np.ndarray) -> Path:
    """Write (V, 3) vertices as a Multiface ``.bin`` atomically; returns the path."""
    from pica_mi.io import atomic_write_bytes

    v = np.asarray(vertices, dtype="<f4")
    if v.ndim != 2 or v.shape[1] != 3 or not np.all(np.isfinite(v)):
        raise CaptureError(path, f"vertices must be finite (V, 3), got shape {v.shape}")
    return atomic_write_bytes(path, v.tobytes())


def _read_scalar(path: Path) -> float:
    try:
        vals = np.array(_read_text(path).split(), dtype=np.float64)
    except ValueError:
        raise CaptureError(path, "expected one number") from None
    if vals.size != 1 or not np.isfinite(vals[0]) or vals[0] < 0:
        raise CaptureError(path, f"expected one finite number >= 0, got {vals.size} values")
    return float(vals[0])


# ---------------------------------------------------------------------------- reader
def is_multiface(path: Path) -> bool:
    """Whether ``path`` is a Multiface capture: a ``KRT`` file, or a folder holding one."""
    path = Path(path)
    return path.name == KRT_NAME if path.is_file() else (path / KRT_NAME).is_file()


@register_format("multiface", is_multiface, file_hint="a KRT file",
                 folder_hint="a Multiface capture (no KRT file)")
class MultifaceCapture(Capture):
    """A capture in the Multiface layout (see the module docstring)."""

    format = "multiface"

    @classmethod
    def from_path(cls, path: Path, cache_size: int = 8, *, allow_outside_paths: bool = False
                  ) -> "MultifaceCapture":
        """Open the capture folder ``path`` or the folder of the ``KRT`` file ``path``
        (``allow_outside_paths`` is ignored: every file lies inside the layout)."""
        path = Path(path)
        return cls(path.parent if path.is_file() else path, cache_size=cache_size)

    def __init__(self, root: str | os.PathLike, cache_size: int = 8):
        root = Path(root)
        krt = root / KRT_NAME
        entries = parse_krt(krt)
        if not entries:
            raise CaptureError(krt, "no cameras")
        manifest = read_manifest(root / MANIFEST_NAME)
        known = {e["id"] for e in entries}
        self._image_index: dict[tuple[str, str], set[str]] = {}
        self._exr_frames: dict[tuple[str, str], set[str]] = {}
        segments = self._discover_images(root, known)
        source = "images"
        if not segments:
            segments, source = self._discover_meshes(root), "tracked_mesh"
        if not any(segments.values()):
            raise CaptureError(root, "capture has no frames (images/ and tracked_mesh/ are "
                                     "empty or missing)")
        self.frame_list_path: Path | None = None
        if (root / FRAME_LIST_NAME).is_file():
            segments = self._apply_frame_list(root / FRAME_LIST_NAME, segments, source)
        self.size_source: dict[str, str] = {}
        sizes = manifest.get("image_sizes", {}) if isinstance(manifest, dict) else {}
        cameras: dict[str, Camera] = {}
        for e in entries:
            cid = e["id"]
            size, source = self._find_size(root, cid, segments, sizes)
            if size is None:
                size, source = _estimated_size(e["K"]), "estimated"
            self.size_source[cid] = source
            try:
                cameras[cid] = Camera(cid, e["K"], e["R"], e["t"], int(size[0]), int(size[1]),
                                      e["dist"])
            except CaptureError as exc:
                raise CaptureError(f"{krt}:{e['line']}", str(exc)) from None
        super().__init__(root, cameras, segments, manifest=manifest, cache_size=cache_size)

    def _discover_images(self, root: Path, known: set[str]) -> dict[str, list[str]]:
        images = root / "images"
        segments: dict[str, list[str]] = {}
        if not images.is_dir():
            return segments
        for seg_dir in sorted(p for p in images.iterdir() if p.is_dir()
                              and not p.name.startswith(".")):
            frames: set[str] = set()
            for cam_dir in sorted(p for p in seg_dir.iterdir() if p.is_dir()
                                  and not p.name.startswith(".")):
                if cam_dir.name not in known:
                    raise CaptureError(cam_dir, f"camera folder {cam_dir.name!r} is not in KRT")
                names = [e.name for e in os.scandir(cam_dir) if not e.name.startswith(".")]
                png = {n[:-4] for n in names if n.endswith(".png")}
                exr = {n[:-4] for n in names if n.endswith(".exr")} - png
                stems = png | exr
                self._image_index[(seg_dir.name, cam_dir.name)] = stems
                if exr:
                    self._exr_frames[(seg_dir.name, cam_dir.name)] = exr
                frames |= stems
            if frames:
                segments[seg_dir.name] = sort_frame_ids(frames)
        return segments

    @staticmethod
    def _discover_meshes(root: Path) -> dict[str, list[str]]:
        meshes = root / "tracked_mesh"
        segments: dict[str, list[str]] = {}
        if not meshes.is_dir():
            return segments
        for seg_dir in sorted(p for p in meshes.iterdir() if p.is_dir()
                              and not p.name.startswith(".")):
            stems = {e.name[:-4] for e in os.scandir(seg_dir)
                     if e.name.endswith((".obj", ".bin")) and not e.name.startswith(".")}
            if stems:
                segments[seg_dir.name] = sort_frame_ids(stems)
        return segments

    def _apply_frame_list(self, path: Path, found: dict[str, list[str]], source: str
                          ) -> dict[str, list[str]]:
        """The segments and frames ``frame_list.txt`` lists, each checked against what was
        found on disk under ``source`` (``images`` or ``tracked_mesh``)."""
        listed = read_frame_list(path)
        if not listed:
            raise CaptureError(path, "frame list is empty")
        have = {seg: set(frames) for seg, frames in found.items()}
        missing = [(line, seg, f) for seg, frames in listed.items() for f, line in frames.items()
                   if f not in have.get(seg, ())]
        if missing:
            line, seg, f = min(missing)
            where = (f"{source}/{seg}/<camera>/{f}.png" if source == "images"
                     else f"{source}/{seg}/{f}.obj or .bin")
            more = f" (and {len(missing) - 1} more listed frames)" if len(missing) > 1 else ""
            raise CaptureError(f"{path}:{line}", f"segment {seg!r} frame {f!r} is listed but "
                                                 f"the capture has no {where}{more}")
        self.frame_list_path = path
        return {seg: sort_frame_ids(frames) for seg, frames in listed.items()}

    def _find_size(self, root: Path, cid: str, segments: dict[str, list[str]], sizes
                   ) -> tuple[tuple[int, int] | None, str]:
        if isinstance(sizes, dict) and cid in sizes:
            s = sizes[cid]
            try:
                w, h = int(s[0]), int(s[1])
            except (TypeError, ValueError, IndexError):
                raise CaptureError(root / MANIFEST_NAME,
                                   f"image_sizes[{cid!r}] must be [W, H], got {s!r}") from None
            return (w, h), "manifest"
        candidates = []
        for seg, frames in segments.items():
            have = self._image_index.get((seg, cid))
            if have:
                first = next(f for f in frames if f in have)
                ext = ".exr" if first in self._exr_frames.get((seg, cid), ()) else ".png"
                candidates.append((root / "images" / seg / cid / f"{first}{ext}", "image"))
        candidates.append((root / "backgrounds" / f"{cid}.png", "background"))
        for path, source in candidates:
            if path.is_file():
                try:
                    return image_size(path), source
                except CaptureError:  # a broken header: try the next file, report it on read
                    continue
        return None, "estimated"

    def image_path(self, segment, frame, cam):
        f = frame_id(frame)
        ext = ".exr" if f in self._exr_frames.get((segment, cam), ()) else ".png"
        return self.root / "images" / segment / cam / f"{f}{ext}"

    def mask_path(self, segment, frame, cam):
        return self.root / "masks" / segment / cam / f"{frame_id(frame)}.png"

    def background_path(self, cam):
        return self.root / "backgrounds" / f"{cam}.png"

    def mesh_path(self, segment, frame):
        """The ``.bin`` vertices where the frame has them, else its ``.obj``."""
        folder = self.root / "tracked_mesh" / segment
        stem = frame_id(frame)
        if f"{stem}.bin" in self._listing(folder):
            return folder / f"{stem}.bin"
        return folder / f"{stem}.obj"

    def topology_path(self, segment, frame):
        return self.root / "tracked_mesh" / segment / f"{frame_id(frame)}.obj"

    def head_pose_path(self, segment, frame):
        return self.root / "tracked_mesh" / segment / f"{frame_id(frame)}_transform.txt"

    def texture_path(self, segment, frame):
        return self.root / TEXTURE_FOLDER / segment / "average" / f"{frame_id(frame)}.png"

    def view_texture_path(self, segment, frame, cam):
        """Camera ``cam``'s unwrapped texture of the frame."""
        return self.root / TEXTURE_FOLDER / segment / cam / f"{frame_id(frame)}.png"

    def view_texture(self, segment: str, frame: str | int, cam: str) -> np.ndarray | None:
        """(S, S, 3) float32 linear RGB of camera ``cam``'s unwrapped texture, or None."""
        f = self._check_frame(segment, frame)
        self.camera(cam)
        path = self.view_texture_path(segment, f, cam)
        if not self.has_file(path):
            return None
        return self._cached(("view_texture", segment, f, cam),
                            lambda: read_image(path)[:, :, :3].copy())

    def has_texture(self, segment: str, frame: str | int) -> bool:
        """Whether the frame has a view-averaged texture or per-camera textures to average."""
        f = self._check_frame(segment, frame)
        return self.has_file(self.texture_path(segment, f)) or any(
            self.has_file(self.view_texture_path(segment, f, c)) for c in self.cameras)

    def texture(self, segment, frame):
        """The view-averaged texture (see :meth:`Capture.texture`); where the frame has none,
        the mean of its per-camera textures over the cameras that see each texel (non-zero
        there)."""
        f = self._check_frame(segment, frame)
        if self.has_file(self.texture_path(segment, f)):
            return super().texture(segment, f)
        views = [c for c in self.cameras if self.has_file(self.view_texture_path(segment, f, c))]
        if not views:
            return None

        def average():
            total = count = None
            for c in views:
                tex = read_image(self.view_texture_path(segment, f, c))[:, :, :3]
                seen = np.any(tex > 0, axis=2, keepdims=True).astype(np.float32)
                if total is None:
                    total, count = np.zeros_like(tex), np.zeros_like(seen)
                elif tex.shape != total.shape:
                    raise CaptureError(self.view_texture_path(segment, f, c),
                                       f"texture is {tex.shape[1]}x{tex.shape[0]}, camera "
                                       f"{views[0]}'s is {total.shape[1]}x{total.shape[0]}")
                total += tex * seen
                count += seen
            return (total / np.maximum(count, 1.0)).astype(np.float32)

        return self._cached(("texture", segment, f), average)

    def statistics(self) -> dict:
        """Multiface's statistics files, each None where absent: ``tex_mean`` (S, S, 3)
        float32 in 0-255 as stored (sRGB values, rows as in the file), ``tex_var`` (float),
        ``vert_mean`` (V, 3) float32, ``vert_var`` (float). CaptureError for a malformed file
        or a ``vert_mean`` whose length is not the tracked meshes' vertex count."""
        out: dict = {k: None for k in STATISTICS_FILES}
        paths = {k: self.root / name for k, name in STATISTICS_FILES.items()}
        if paths["tex_mean"].is_file():
            from pica_mi.capture.images import linear_to_srgb

            out["tex_mean"] = (linear_to_srgb(read_image(paths["tex_mean"])[:, :, :3]) * 255.0
                               ).astype(np.float32)
        for k in ("tex_var", "vert_var"):
            if paths[k].is_file():
                out[k] = _read_scalar(paths[k])
        if paths["vert_mean"].is_file():
            out["vert_mean"] = read_bin_vertices(paths["vert_mean"], self._vertex_count())
        return out

    def audio_path(self, segment: str) -> Path:
        return self.root / "audio" / f"{segment}.wav"

    def parts_path(self):
        return self.root / "tracked_mesh" / PARTS_NAME

    def _parse_mesh_vertices(self, path):
        if path.suffix == ".bin":
            return read_bin_vertices(path)
        return read_obj(path, vertices_only=True)["vertices"]

    def _parse_mesh_topology(self, path):
        obj = read_obj(path)
        return obj["faces"], obj["uvs"], obj["face_uvs"], len(obj["vertices"])

    def _parse_head_pose(self, path):
        return read_head_pose(path)

    def _vertex_count(self) -> int | None:
        """The topology's vertex count; None where there is no topology or its mesh is broken
        (which :meth:`validate` reports on its own)."""
        try:
            return None if self.mesh_topology() is None else self._topology_info[1]
        except CaptureError:
            return None

    def _extra_problems(self) -> list[str]:
        problems = [f"camera {c!r}: image size unknown (no manifest entry, image or "
                    f"background); estimated {self.cameras[c].width}x{self.cameras[c].height} "
                    f"from the principal point"
                    for c, s in self.size_source.items() if s == "estimated"]
        try:
            no_topology = self.mesh_topology() is None
        except CaptureError:
            no_topology = False  # a broken topology mesh: the deep check names it
        if no_topology and any(
                self.has_file(self.mesh_path(s, f)) for s, f in self.frames()):
            problems.append("tracked meshes: .bin vertices but no .obj, so no topology (faces "
                            "and texture coordinates)")
        try:
            self.statistics()
        except CaptureError as exc:
            problems.append(str(exc))
        return problems

    def summary(self) -> dict:
        """:meth:`Capture.summary` plus what only the Multiface layout has: the frame list,
        per-camera textures, the statistics files and audio."""
        info = super().summary()
        views = sum(self.has_file(self.view_texture_path(s, f, c)) for s, f in self.frames()
                    for c in self.cameras if self.expects_view(s, f, c))
        info["frame_list"] = self.frame_list_path is not None
        info["view_textures"] = {"present": views}
        info["statistics"] = [k for k, name in STATISTICS_FILES.items()
                              if (self.root / name).is_file()]
        info["audio"] = [s for s in self.segments if self.audio_path(s).is_file()]
        return info


# ---------------------------------------------------------------------------- writer
def _name(value: str, what: str) -> str:
    if (not isinstance(value, str) or not value or value in (".", "..")
            or any(ch in value for ch in "/\\\0")):
        raise CaptureError(f"{what} {value!r}", f"{what} must be a plain, non-empty name")
    return value


class MultifaceWriter:
    """Write a capture in the Multiface layout under ``root``; every file is written
    atomically. After :meth:`write_cameras`, images, masks and backgrounds are checked against
    the camera ids and sizes. Each ``write_*`` returns the path written."""

    def __init__(self, root: str | os.PathLike):
        self.root = Path(root)
        self.root.mkdir(parents=True, exist_ok=True)
        self.cameras: dict[str, Camera] | None = None

    def _check_view(self, cam: str, arr, what: str, path: Path) -> None:
        if self.cameras is None:
            return
        if cam not in self.cameras:
            raise CaptureError(path, f"camera {cam!r} is not among the written cameras")
        h, w = np.shape(arr)[:2]
        c = self.cameras[cam]
        if (w, h) != c.size:
            raise CaptureError(path, f"{what} is {w}x{h}, camera {cam!r} is "
                                     f"{c.width}x{c.height} (WxH)")

    def _manifest(self) -> dict:
        return read_manifest(self.root / MANIFEST_NAME)

    def write_cameras(self, cameras: Mapping[str, Camera] | Iterable[Camera]) -> Path:
        """Write ``KRT`` and record the image sizes in ``manifest.json``."""
        cams = list(cameras.values()) if isinstance(cameras, Mapping) else list(cameras)
        ids = [c.id for c in cams]
        if len(set(ids)) != len(ids):
            raise CaptureError(self.root / KRT_NAME, "duplicate camera ids")
        for c in cams:
            _name(c.id, "camera id")
        path = write_krt(self.root / KRT_NAME, cams)
        manifest = self._manifest()
        manifest["image_sizes"] = {c.id: [c.width, c.height] for c in cams}
        atomic_write_text(self.root / MANIFEST_NAME, json.dumps(manifest, indent=2) + "\n")
        self.cameras = {c.id: c for c in cams}
        return path

    def write_image(self, segment: str, frame: str | int, cam: str, linear_rgb: np.ndarray,
                    bit_depth: int = 8) -> Path:
        path = (self.root / "images" / _name(segment, "segment") / _name(cam, "camera")
                / f"{_name(frame_id(frame), 'frame')}.png")
        self._check_view(cam, linear_rgb, "image", path)
        return write_image(path, linear_rgb, bit_depth=bit_depth)

    def write_mask(self, segment: str, frame: str | int, cam: str, mask: np.ndarray,
                   bit_depth: int = 8) -> Path:
        path = (self.root / "masks" / _name(segment, "segment") / _name(cam, "camera")
                / f"{_name(frame_id(frame), 'frame')}.png")
        self._check_view(cam, mask, "mask", path)
        return write_mask(path, mask, bit_depth=bit_depth)

    def write_background(self, cam: str, linear_rgb: np.ndarray, bit_depth: int = 8) -> Path:
        path = self.root / "backgrounds" / f"{_name(cam, 'camera')}.png"
        self._check_view(cam, linear_rgb, "background", path)
        return write_image(path, linear_rgb, bit_depth=bit_depth)

    def write_tracked_mesh(self, segment: str, frame: str | int, vertices: np.ndarray,
                           faces: np.ndarray, uvs: np.ndarray | None = None,
                           face_uvs: np.ndarray | None = None) -> Path:
        """Vertices (V, 3) in HEAD-LOCAL coordinates, faces (F, 3), uvs (T, 2), face_uvs (F, 3),
        all 0-based."""
        path = (self.root / "tracked_mesh" / _name(segment, "segment")
                / f"{_name(frame_id(frame), 'frame')}.obj")
        return write_obj(path, vertices, faces, uvs, face_uvs)

    def write_head_pose(self, segment: str, frame: str | int, pose_3x4: np.ndarray) -> Path:
        """Head pose (3, 4) (or (4, 4)) ``[R | t]``, ``x_world = R @ x_head + t``."""
        path = (self.root / "tracked_mesh" / _name(segment, "segment")
                / f"{_name(frame_id(frame), 'frame')}_transform.txt")
        m = np.asarray(pose_3x4, dtype=np.float64)
        if m.shape not in ((3, 4), (4, 4)):
            raise CaptureError(path, f"head pose must be 3x4, got shape {m.shape}")
        m = m[:3]
        check_rotation(m[:, :3], str(path))
        return atomic_write_text(path, "\n".join(_fmt(row) for row in m) + "\n")

    def write_texture(self, segment: str, frame: str | int, linear_rgb: np.ndarray,
                      bit_depth: int = 8) -> Path:
        path = (self.root / "unwrapped_uv_1024" / _name(segment, "segment") / "average"
                / f"{_name(frame_id(frame), 'frame')}.png")
        return write_image(path, linear_rgb, bit_depth=bit_depth)

    def write_tracked_vertices(self, segment: str, frame: str | int, vertices: np.ndarray
                               ) -> Path:
        """The frame's HEAD-LOCAL vertices (V, 3) as Multiface's ``<frame>.bin``."""
        path = (self.root / "tracked_mesh" / _name(segment, "segment")
                / f"{_name(frame_id(frame), 'frame')}.bin")
        return write_bin_vertices(path, vertices)

    def write_view_texture(self, segment: str, frame: str | int, cam: str,
                           linear_rgb: np.ndarray, bit_depth: int = 8) -> Path:
        """Camera ``cam``'s unwrapped texture of the frame (0 where the camera does not see
        a texel)."""
        path = (self.root / TEXTURE_FOLDER / _name(segment, "segment") / _name(cam, "camera")
                / f"{_name(frame_id(frame), 'frame')}.png")
        return write_image(path, linear_rgb, bit_depth=bit_depth)

    def write_frame_list(self, segments: Mapping[str, Iterable[str]]) -> Path:
        """``frame_list.txt`` naming the given ``{segment: [frame, ...]}``."""
        for seg, frames in segments.items():
            _name(seg, "segment")
            for f in frames:
                _name(frame_id(f), "frame")
        return atomic_write_text(self.root / FRAME_LIST_NAME, format_frame_list(segments))

    def write_statistics(self, tex_mean_srgb255: np.ndarray, tex_var: float,
                         vert_mean: np.ndarray, vert_var: float) -> list[Path]:
        """Multiface's ``tex_mean.png`` (S, S, 3) in 0-255 sRGB values, ``tex_var.txt``,
        ``vert_mean.bin`` (V, 3) and ``vert_var.txt``."""
        from pica_mi.capture.images import srgb_to_linear

        mean01 = np.clip(np.asarray(tex_mean_srgb255, np.float64) / 255.0, 0.0, 1.0)
        return [write_image(self.root / STATISTICS_FILES["tex_mean"], srgb_to_linear(mean01)),
                atomic_write_text(self.root / STATISTICS_FILES["tex_var"], f"{float(tex_var)!r}\n"),
                write_bin_vertices(self.root / STATISTICS_FILES["vert_mean"], vert_mean),
                atomic_write_text(self.root / STATISTICS_FILES["vert_var"],
                                  f"{float(vert_var)!r}\n")]

    def write_camera_split(self, name: str, train: Iterable[str], test: Iterable[str]) -> Path:
        """A Multiface camera split ``<name>`` (e.g. ``camera-split-config.json``)."""
        return atomic_write_text(self.root / _name(name, "file name"),
                                 format_camera_split(train, test))

    def write_manifest(self, manifest: dict) -> Path:
        """Write ``manifest.json``; the ``image_sizes`` entry of :meth:`write_cameras` is kept
        unless ``manifest`` has its own."""
        if not isinstance(manifest, dict):
            raise CaptureError(self.root / MANIFEST_NAME, "manifest must be a dict")
        out = dict(manifest)
        old = self._manifest()
        if "image_sizes" not in out and "image_sizes" in old:
            out["image_sizes"] = old["image_sizes"]
        try:
            text = json.dumps(out, indent=2) + "\n"
        except (TypeError, ValueError) as exc:
            raise CaptureError(self.root / MANIFEST_NAME, f"not JSON-serialisable ({exc})"
                               ) from None
        return atomic_write_text(self.root / MANIFEST_NAME, text)
