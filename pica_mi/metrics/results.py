"""Metrics JSON files.

* :func:`write_metrics_json` writes ``metrics.json`` (one entry per split, merged with the
  splits already in the file, under a lock on the folder) and optionally
  ``metrics_per_image.json`` (:func:`per_image_path`).
* :func:`read_metrics_json` reads either back; :func:`check_existing_metrics` tells, before an
  evaluation, whether an existing file could be merged into.

Every file is written atomically (temporary file in the destination folder, then rename).
"""
from __future__ import annotations

import json
import math
import os
from pathlib import Path
from typing import Mapping, Sequence

import numpy as np

from pica_mi.io import atomic_write_text, locked_folder

__all__ = ["write_metrics_json", "read_metrics_json", "per_image_path",
           "check_existing_metrics"]


def _round_sig(x: float, sig: int = 6):
    """Round to ``sig`` significant digits; non-finite values -> None (JSON null)."""
    x = float(x)
    if not math.isfinite(x):
        return None
    if x == 0.0:
        return 0.0
    return float(f"{x:.{sig}g}")


def _jsonable(v):
    if isinstance(v, Mapping):
        return {str(k): _jsonable(x) for k, x in v.items()}
    if isinstance(v, (list, tuple)):
        return [_jsonable(x) for x in v]
    if isinstance(v, (bool, np.bool_)):
        return bool(v)
    if isinstance(v, (int, np.integer)):
        return int(v)
    if isinstance(v, (float, np.floating)):
        return _round_sig(v)
    if isinstance(v, np.ndarray):
        return _jsonable(v.tolist())
    if v is None or isinstance(v, str):
        return v
    if isinstance(v, os.PathLike):
        return os.fspath(v)
    raise TypeError(f"cannot write a {type(v).__name__} to metrics JSON: {v!r}")


def check_existing_metrics(path) -> dict:
    """The splits already in a metrics JSON ({} when there is none); ValueError naming the
    file when it could not be merged (a merge never overwrites such a file)."""
    path = Path(path)
    if not path.exists():
        return {}
    try:
        data = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, ValueError) as exc:
        raise ValueError(f"{path}: existing metrics file is not valid JSON ({exc}); "
                         f"not overwriting it") from None
    if not isinstance(data, dict):
        raise ValueError(f"{path}: existing metrics file holds a {type(data).__name__}, "
                         f"expected an object of splits; not overwriting it")
    return data


def _merge_write(path: Path, new: Mapping) -> dict:
    with locked_folder(path):
        data = check_existing_metrics(path)
        data.update(_jsonable(dict(new)))
        text = json.dumps(data, indent=2, allow_nan=False) + "\n"
        atomic_write_text(path, text)
    return data


def per_image_path(path: str | os.PathLike) -> Path:
    """``metrics.json`` -> ``metrics_per_image.json`` (same folder)."""
    path = Path(path)
    return path.with_name(f"{path.stem}_per_image{path.suffix or '.json'}")


def write_metrics_json(path: str | os.PathLike, results: Mapping[str, Mapping],
                       per_image: Mapping[str, Sequence[Mapping]] | None = None) -> Path:
    """Write ``{"<split>": {"mse": .., "psnr": .., "ssim": .., "n_images": .., ...}, ...}``.

    ``results`` maps split names to summary dicts (:meth:`MetricsAccumulator.summary`);
    every key of a summary is written. If ``path`` exists, the splits already in it that are
    not in ``results`` are kept (a split in ``results`` replaces its old entry), so evals of
    several splits can share one file. ``per_image`` (split -> list of records, as from
    :meth:`MetricsAccumulator.per_image`) goes, merged the same way, to the sibling
    ``<stem>_per_image.json``. Floats are rounded to 6 significant digits; non-finite
    values (a PSNR of ``inf`` for an exact match) are written as ``null`` so the file is
    strict JSON. Atomic; ValueError if an existing file is not a JSON object (it is left
    alone). Returns ``path``.
    """
    path = Path(path)
    if not isinstance(results, Mapping) or not all(isinstance(v, Mapping)
                                                   for v in results.values()):
        raise ValueError("results must map split names to summary dicts")
    _merge_write(path, results)
    if per_image is not None:
        if not isinstance(per_image, Mapping):
            raise ValueError("per_image must map split names to lists of records")
        _merge_write(per_image_path(path), {k: list(v) for k, v in per_image.items()})
    return path


def read_metrics_json(path: str | os.PathLike) -> dict:
    """Read a file written by :func:`write_metrics_json` (``null`` PSNR -> ``inf``)."""
    data = json.loads(Path(path).read_text(encoding="utf-8"))

    def fix(d):
        if isinstance(d, dict):
            return {k: (float("inf") if k.startswith("psnr") and v is None else fix(v))
                    for k, v in d.items()}
        if isinstance(d, list):
            return [fix(x) for x in d]
        return d

    return fix(data)

