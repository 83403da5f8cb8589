"""Head models: :class:`HeadModel` (neutral mesh + UVs + linear identity / expression
blendshapes + parts + landmarks, in mm), the ICT-FaceKit loaders, the built-in procedural head
and the coarse tracking mesh.

:func:`load_head` takes a spec string or path:

* ``"procedural"`` or ``"procedural:<resolution>"`` -> :func:`procedural_head`;
* ``"ict"`` -> the ICT-FaceKit folder :func:`ict_default_path` (``$PICA_MI_ICT``, else
  ``shared/assets/ict-facekit`` beside the project's checkout);
* a folder holding ``ict_facekit.npz`` -> :func:`load_ict_npz`; a folder holding
  ``generic_neutral_mesh.obj(.gz)`` -> :func:`import_ict_folder`;
* an ``.npz`` file: the package format (:meth:`HeadModel.load_npz`, recognised by its
  ``pica_mi_head_format`` key) or the compact ICT npz.
"""
from __future__ import annotations

from pathlib import Path

from .coarse import CoarseMapping, coarse_mesh
from .ict import import_ict_folder, load_ict_npz
from .model import REQUIRED_LANDMARKS, HeadModel, open_npz
from .procedural import procedural_head

__all__ = [
    "HeadModel", "REQUIRED_LANDMARKS", "load_ict_npz", "import_ict_folder", "procedural_head",
    "coarse_mesh", "CoarseMapping", "load_head", "ict_default_path",
]

ICT_ENV = "PICA_MI_ICT"


def ict_default_path() -> Path:
    """Where the ``"ict"`` head spec looks: ``$PICA_MI_ICT`` when set, else
    ``shared/assets/ict-facekit`` in the folder beside the project's checkout."""
    import os

    env = os.environ.get(ICT_ENV, "").strip()
    if env:
        return Path(env).expanduser()
    return Path(__file__).resolve().parents[3] / "shared" / "assets" / "ict-facekit"


def load_head(spec: str | Path) -> HeadModel:
    """A head model from a spec (see the module docstring)."""
    s = str(spec)
    if s == "procedural" or s.startswith("procedural:"):
        res = s.partition(":")[2]
        return procedural_head(int(res)) if res else procedural_head()
    if s == "ict":
        path = ict_default_path()
        if not (path / "ict_facekit.npz").is_file():
            raise FileNotFoundError(f"{path}: no ICT-FaceKit head (ict_facekit.npz) there; set "
                                    f"${ICT_ENV} or give the head's folder")
        return load_ict_npz(path)
    path = Path(spec).expanduser()
    if path.is_dir():
        if (path / "ict_facekit.npz").is_file():
            return load_ict_npz(path)
        if any((path / f"generic_neutral_mesh.{ext}").is_file() for ext in ("obj", "obj.gz")):
            return import_ict_folder(path)
        raise FileNotFoundError(f"{path}: no ict_facekit.npz or generic_neutral_mesh.obj(.gz)")
    if not path.is_file():
        raise FileNotFoundError(f"head spec {s!r}: not 'procedural[:N]' and no such file/folder")
    if path.suffix.lower() != ".npz":
        raise ValueError(f"head spec {s!r}: expected an .npz file, a folder or 'procedural'")
    with open_npz(path) as d:
        keys = set(d.files)
    if "pica_mi_head_format" in keys:
        return HeadModel.load_npz(path)
    if {"part_vertex_ranges", "expression_deltas", "vertices"} <= keys:
        return load_ict_npz(path)
    raise ValueError(f"{path}: neither a pica_mi head npz nor an ICT-FaceKit npz")
