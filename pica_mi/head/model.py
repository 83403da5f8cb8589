"""The head model shared by every avatar: a neutral triangle mesh with UVs, linear identity and
expression blendshapes, named parts and landmark vertices.

Conventions: millimetres; head-local frame with +Y up, the face looking towards +Z and the
origin near the centre of the head; ``_L``/``_R`` are the subject's left/right, i.e. ``_L`` lies
at +X. A shape is ``vertices + sum_i a_i * identity_deltas[i] + sum_k w_k * expression_deltas[k]``.

Package npz format (``HeadModel.save_npz`` / ``HeadModel.load_npz``), no pickled objects:

=======================  ==================  ==================================================
key                      shape, dtype        meaning
=======================  ==================  ==================================================
``pica_mi_head_format``  () int64            format version, currently 1
``name``, ``units``      () str              model name; ``"mm"``
``vertices``             (V, 3) float32      neutral
``faces``                (F, 3) int32        triangles
``uvs``                  (T, 2) float32      texture coordinates in [0, 1]
``face_uvs``             (F, 3) int32        per-corner indices into ``uvs``
``identity_names``       (I,) str            identity mode names
``identity_deltas``      (I, V, 3) float32   identity offsets
``expression_names``     (E,) str            expression names
``expression_deltas``    (E, V, 3) float32   expression offsets
``part_names``           (P,) str            part names
``part_offsets``         (P + 1,) int64      part p is ``part_indices[off[p]:off[p + 1]]``
``part_indices``         (N,) int32          concatenated sorted vertex indices
``landmark_names``       (L,) str            landmark names
``landmark_indices``     (L,) int32          landmark vertex indices
=======================  ==================  ==================================================
"""
from __future__ import annotations

import zipfile
import zlib
from collections.abc import Iterable, Mapping
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

__all__ = ["HeadModel", "REQUIRED_LANDMARKS", "FORMAT_KEY", "FORMAT_VERSION", "open_npz"]

FORMAT_KEY = "pica_mi_head_format"
FORMAT_VERSION = 1
NPZ_KEYS = ("name", "units", "vertices", "faces", "uvs", "face_uvs", "identity_names",
            "identity_deltas", "expression_names", "expression_deltas", "part_names",
            "part_offsets", "part_indices", "landmark_names", "landmark_indices")
#: What reading a member of a damaged npz (or building a model from odd arrays) raises.
NPZ_READ_ERRORS = (OSError, ValueError, TypeError, IndexError, KeyError, EOFError,
                   zipfile.BadZipFile, zlib.error)


REQUIRED_LANDMARKS = (
    "eye_L", "eye_R", "nose_tip", "mouth_center", "mouth_corner_L", "mouth_corner_R",
    "chin", "brow_L", "brow_R", "forehead",
)

Weights = None | Mapping[str, float] | np.ndarray | list | tuple


@dataclass
class HeadModel:
    """Neutral mesh + linear blendshapes (see the module docstring for conventions).

    vertices (V, 3) float32 neutral; faces (F, 3) int32; uvs (T, 2) float32 in [0, 1];
    face_uvs (F, 3) int32 per-corner uv indices (seams make T != V); identity_deltas (I, V, 3)
    and expression_deltas (E, V, 3) float32 with their names; parts: name -> sorted vertex
    indices; landmarks: name -> vertex index.
    """

    name: str
    vertices: np.ndarray
    faces: np.ndarray
    uvs: np.ndarray
    face_uvs: np.ndarray
    identity_names: list[str] = field(default_factory=list)
    identity_deltas: np.ndarray | None = None
    expression_names: list[str] = field(default_factory=list)
    expression_deltas: np.ndarray | None = None
    parts: dict[str, np.ndarray] = field(default_factory=dict)
    landmarks: dict[str, int] = field(default_factory=dict)
    units: str = "mm"

    def __post_init__(self) -> None:
        self.vertices = np.asarray(self.vertices, np.float32)
        self.faces = np.asarray(self.faces, np.int32)
        self.uvs = np.asarray(self.uvs, np.float32)
        self.face_uvs = np.asarray(self.face_uvs, np.int32)
        nv = self.vertices.shape[0] if self.vertices.ndim == 2 else 0
        self.identity_names = [str(n) for n in self.identity_names]
        self.expression_names = [str(n) for n in self.expression_names]
        if self.identity_deltas is None:
            self.identity_deltas = np.zeros((0, nv, 3), np.float32)
        if self.expression_deltas is None:
            self.expression_deltas = np.zeros((0, nv, 3), np.float32)
        self.identity_deltas = np.asarray(self.identity_deltas, np.float32)
        self.expression_deltas = np.asarray(self.expression_deltas, np.float32)
        self.parts = {str(k): np.asarray(v, np.int64).ravel() for k, v in self.parts.items()}
        self.landmarks = {str(k): int(v) for k, v in self.landmarks.items()}

    # ------------------------------------------------------------------ sizes
    @property
    def num_vertices(self) -> int:
        return int(self.vertices.shape[0])

    @property
    def num_faces(self) -> int:
        return int(self.faces.shape[0])

    # ------------------------------------------------------------------ blendshapes
    def expression_index(self, name: str) -> int:
        """Index of expression ``name``; KeyError listing the valid names otherwise."""
        return _index(self.expression_names, name, "expression", self.name)

    def identity_index(self, name: str) -> int:
        """Index of identity mode ``name``; KeyError listing the valid names otherwise."""
        return _index(self.identity_names, name, "identity mode", self.name)

    def _weights(self, w: Weights, names: list[str], kind: str) -> np.ndarray:
        n = len(names)
        if w is None:
            return np.zeros(n, np.float32)
        if isinstance(w, Mapping):
            out = np.zeros(n, np.float32)
            for k, val in w.items():
                out[_index(names, k, kind, self.name)] += float(val)
            return out
        arr = np.asarray(w, np.float32).ravel()
        if arr.shape != (n,):
            raise ValueError(f"{kind} weights: expected {n} values for model {self.name!r}, "
                             f"got {arr.size}")
        return arr

    def shape(self, identity: Weights = None, expression: Weights = None) -> np.ndarray:
        """Vertex positions (V, 3) float32 for identity / expression weights.

        Each of ``identity`` and ``expression`` is None (all zero), a dict name -> weight, or an
        array with one weight per mode (I,) / (E,).
        """
        a = self._weights(identity, self.identity_names, "identity mode")
        w = self._weights(expression, self.expression_names, "expression")
        out = self.vertices.astype(np.float32, copy=True)
        for weights, deltas in ((a, self.identity_deltas), (w, self.expression_deltas)):
            nz = np.flatnonzero(weights)
            if nz.size:
                out += np.tensordot(weights[nz], deltas[nz], axes=1)
        return out

    # ------------------------------------------------------------------ parts
    def part_vertex_mask(self, names: str | Iterable[str]) -> np.ndarray:
        """(V,) bool: vertices in any of the parts ``names`` (one name or several)."""
        if isinstance(names, str):
            names = [names]
        mask = np.zeros(self.num_vertices, bool)
        for n in names:
            if n not in self.parts:
                raise KeyError(f"unknown part {n!r} for model {self.name!r}; "
                               f"valid parts: {sorted(self.parts)}")
            mask[self.parts[n]] = True
        return mask

    def part_face_mask(self, names: str | Iterable[str]) -> np.ndarray:
        """(F,) bool: faces whose three vertices all lie in the parts ``names``."""
        return self.part_vertex_mask(names)[self.faces].all(axis=1)

    def part_faces(self, name: str | Iterable[str]) -> np.ndarray:
        """(F_p, 3) int32 faces (indices into all vertices) whose vertices all lie in the part."""
        return self.faces[self.part_face_mask(name)]

    def region_weights(self, high_parts: Iterable[str] = ("mouth", "hair"), high: float = 1.25,
                       low: float = 0.25) -> np.ndarray:
        """(V,) float32 per-vertex Laplacian weights W_L (PiCA): ``high`` on ``high_parts``,
        ``low`` elsewhere. Which vertices a part name covers is the model's own mapping (see
        ``ict.py`` and ``procedural.py``)."""
        w = np.full(self.num_vertices, low, np.float32)
        w[self.part_vertex_mask(list(high_parts))] = high
        return w

    # ------------------------------------------------------------------ rendering
    def render_mesh(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Split vertices at UV seams so that each render vertex has one uv.

        Returns ``positions_index`` (V',) int64 into the model's vertices, ``uvs`` (V', 2) float32
        and ``faces`` (F, 3) int32 into the render vertices; render positions are
        ``shape[positions_index]``. Render vertices are sorted by (vertex, uv index).
        """
        from pica_mi.render.mesh import split_uv_seams

        return split_uv_seams(self.faces, self.face_uvs, self.uvs)

    # ------------------------------------------------------------------ checks
    def validate(self, require_landmarks: bool = True) -> HeadModel:
        """Raise ValueError naming every problem found (shapes, index ranges, NaNs, names and,
        with ``require_landmarks``, missing :data:`REQUIRED_LANDMARKS`); returns self."""
        errs: list[str] = []
        v, f, uv, fu = self.vertices, self.faces, self.uvs, self.face_uvs
        if v.ndim != 2 or v.shape[1] != 3 or v.shape[0] == 0:
            errs.append(f"vertices must be (V, 3) with V > 0, got {v.shape}")
        nv = v.shape[0] if v.ndim == 2 else 0
        if v.size and not np.isfinite(v).all():
            errs.append(f"vertices contain {int((~np.isfinite(v)).sum())} NaN/inf values")
        if f.ndim != 2 or f.shape[1] != 3:
            errs.append(f"faces must be (F, 3), got {f.shape}")
        elif f.size and (f.min() < 0 or f.max() >= nv):
            errs.append(f"face indices out of range [0, {nv}): min {f.min()}, max {f.max()}")
        if uv.ndim != 2 or uv.shape[1] != 2:
            errs.append(f"uvs must be (T, 2), got {uv.shape}")
        else:
            if uv.size and not np.isfinite(uv).all():
                errs.append("uvs contain NaN/inf values")
            elif uv.size and (uv.min() < 0 or uv.max() > 1):
                errs.append(f"uvs outside [0, 1]: min {uv.min():.4g}, max {uv.max():.4g}")
        if fu.shape != f.shape:
            errs.append(f"face_uvs shape {fu.shape} does not match faces shape {f.shape}")
        elif fu.size and (fu.min() < 0 or fu.max() >= uv.shape[0]):
            errs.append(f"face_uvs indices out of range [0, {uv.shape[0]}): "
                        f"min {fu.min()}, max {fu.max()}")
        for kind, names, d in (("identity", self.identity_names, self.identity_deltas),
                               ("expression", self.expression_names, self.expression_deltas)):
            if d.ndim != 3 or d.shape[1:] != (nv, 3):
                errs.append(f"{kind}_deltas must be ({len(names)}, {nv}, 3), got {d.shape}")
            elif d.shape[0] != len(names):
                errs.append(f"{len(names)} {kind}_names but {d.shape[0]} {kind}_deltas")
            elif d.size and not np.isfinite(d).all():
                bad = sorted({names[i] for i in np.flatnonzero(~np.isfinite(d).all(axis=(1, 2)))})
                errs.append(f"{kind}_deltas contain NaN/inf in {bad}")
            if len(set(names)) != len(names):
                errs.append(f"duplicate {kind} names")
        for pname, idx in self.parts.items():
            if idx.size and (idx.min() < 0 or idx.max() >= nv):
                errs.append(f"part {pname!r} has vertex indices outside [0, {nv})")
            if idx.size > 1 and not (np.diff(idx) > 0).all():
                errs.append(f"part {pname!r} indices are not sorted and unique")
        for lname, i in self.landmarks.items():
            if not 0 <= i < nv:
                errs.append(f"landmark {lname!r} = {i} outside [0, {nv})")
        missing = [n for n in REQUIRED_LANDMARKS if n not in self.landmarks]
        if require_landmarks and missing:
            errs.append(f"missing landmarks {missing}")
        if self.units != "mm":
            errs.append(f"units must be 'mm', got {self.units!r}")
        if errs:
            raise ValueError(f"invalid HeadModel {self.name!r}: " + "; ".join(errs))
        return self

    # ------------------------------------------------------------------ io
    def save_npz(self, path: str | Path, compressed: bool = True) -> Path:
        """Write the package npz format (keys in the module docstring), atomically
        (:func:`pica_mi.io.atomic_path`): a failed write (a full disk, Ctrl-C) leaves an
        existing file at ``path`` as it was. Returns ``path``."""
        from pica_mi.io import atomic_path

        path = Path(path)
        names = list(self.parts)
        offsets = np.concatenate([[0], np.cumsum([self.parts[n].size for n in names])])
        indices = (np.concatenate([self.parts[n] for n in names]) if names
                   else np.zeros(0)).astype(np.int32)
        lm = list(self.landmarks)
        data = {
            FORMAT_KEY: np.int64(FORMAT_VERSION),
            "name": np.str_(self.name),
            "units": np.str_(self.units),
            "vertices": self.vertices,
            "faces": self.faces,
            "uvs": self.uvs,
            "face_uvs": self.face_uvs,
            "identity_names": np.array(self.identity_names, dtype=str),
            "identity_deltas": self.identity_deltas,
            "expression_names": np.array(self.expression_names, dtype=str),
            "expression_deltas": self.expression_deltas,
            "part_names": np.array(names, dtype=str),
            "part_offsets": offsets.astype(np.int64),
            "part_indices": indices,
            "landmark_names": np.array(lm, dtype=str),
            "landmark_indices": np.array([self.landmarks[n] for n in lm], np.int32),
        }
        with atomic_path(path) as tmp:
            with open(tmp, "xb") as fh:
                (np.savez_compressed if compressed else np.savez)(fh, **data)
        return path

    @classmethod
    def load_npz(cls, path: str | Path) -> HeadModel:
        """Read a file written by :meth:`save_npz` (validated). Every problem (missing file or
        keys, a damaged archive, an invalid model) raises an error naming ``path``."""
        with open_npz(path) as d:
            if FORMAT_KEY not in d.files:
                raise ValueError(f"{path} is not a pica_mi head npz (no {FORMAT_KEY!r} key)")
            missing = [k for k in NPZ_KEYS if k not in d.files]
            if missing:
                raise ValueError(f"{path}: pica_mi head npz lacks keys {missing}")
            try:
                version = int(d[FORMAT_KEY])
                head = cls._from_npz(d) if version <= FORMAT_VERSION else None
            except NPZ_READ_ERRORS as exc:
                raise ValueError(f"{path}: cannot read the head npz ({first_line(exc)})"
                                 ) from None
        if head is None:
            raise ValueError(f"{path}: head format {version} is newer than {FORMAT_VERSION}")
        try:
            return head.validate()
        except ValueError as exc:
            raise ValueError(f"{path}: {exc}") from None

    @classmethod
    def _from_npz(cls, d) -> HeadModel:
        off = d["part_offsets"]
        idx = d["part_indices"]
        parts = {str(n): idx[off[i]:off[i + 1]].astype(np.int64)
                 for i, n in enumerate(d["part_names"])}
        landmarks = {str(n): int(i) for n, i in zip(d["landmark_names"], d["landmark_indices"])}
        ident = d["identity_deltas"]
        expr = d["expression_deltas"]
        nv = d["vertices"].shape[0]
        return cls(
            name=str(d["name"]), vertices=d["vertices"], faces=d["faces"], uvs=d["uvs"],
            face_uvs=d["face_uvs"], identity_names=[str(n) for n in d["identity_names"]],
            identity_deltas=ident.reshape(-1, nv, 3) if ident.size == 0 else ident,
            expression_names=[str(n) for n in d["expression_names"]],
            expression_deltas=expr.reshape(-1, nv, 3) if expr.size == 0 else expr,
            parts=parts, landmarks=landmarks, units=str(d["units"]),
        )

    def summary(self) -> str:
        """One line: name, counts, units."""
        return (f"HeadModel {self.name!r}: {self.num_vertices} vertices, {self.num_faces} faces, "
                f"{self.uvs.shape[0]} uvs, {len(self.identity_names)} identity modes, "
                f"{len(self.expression_names)} expressions, {len(self.parts)} parts, "
                f"{len(self.landmarks)} landmarks ({self.units})")


def _index(names: list[str], name: str, kind: str, model: str) -> int:
    try:
        return names.index(name)
    except ValueError:
        raise KeyError(f"unknown {kind} {name!r} for model {model!r}; valid names: "
                       f"{names}") from None


def first_line(exc: BaseException) -> str:
    """``"TypeName: first line of the message"`` of an exception, for one-line errors."""
    text = str(exc).strip().splitlines()
    return f"{type(exc).__name__}: {text[0]}" if text else type(exc).__name__


def open_npz(path: str | Path) -> np.lib.npyio.NpzFile:
    """``np.load(path, allow_pickle=False)`` of an ``.npz`` archive (use it as a context
    manager); FileNotFoundError / ValueError naming the file when it is missing, not a zip
    archive, truncated or corrupt."""
    path = Path(path)
    try:
        with open(path, "rb") as fh:
            magic = fh.read(4)
    except FileNotFoundError:
        raise FileNotFoundError(f"{path}: file not found") from None
    except OSError as exc:
        raise ValueError(f"{path}: cannot read ({first_line(exc)})") from None
    if magic not in (b"PK\x03\x04", b"PK\x05\x06"):
        raise ValueError(f"{path}: not an npz archive (no zip signature)")
    try:
        return np.load(path, allow_pickle=False)
    except (OSError, ValueError, EOFError, zipfile.BadZipFile) as exc:
        raise ValueError(f"{path}: truncated or corrupt npz archive ({first_line(exc)})"
                         ) from None
