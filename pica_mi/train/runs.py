"""What every method's run folder shares: its JSON description and its newest weights."""
from __future__ import annotations

import json
from collections.abc import Callable
from pathlib import Path

from pica_mi.train.checkpoint import CheckpointDir


def read_run_file(run_dir, name: str, what: str, parse_config: Callable):
    """``(info, config)`` of ``RUN/<name>``: the JSON object and ``parse_config(info["config"])``.
    FileNotFoundError when it is missing; ValueError naming the file when it is not valid JSON
    or lacks / garbles the configuration (``what``: the method's name in messages)."""
    path = Path(run_dir) / name
    try:
        info = json.loads(path.read_text(encoding="utf-8"))
    except FileNotFoundError:
        raise FileNotFoundError(f"{Path(run_dir)}: not a {what} run (no {name})") from None
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise ValueError(f"{path}: not valid JSON ({exc})") from None
    if not isinstance(info, dict) or not isinstance(info.get("config"), dict):
        raise ValueError(f"{path}: expected a JSON object with a 'config' object")
    try:
        cfg = parse_config(info["config"])
    except (KeyError, TypeError, ValueError, AttributeError) as exc:
        problem = f"missing key {exc}" if isinstance(exc, KeyError) else str(exc)
        raise ValueError(f"{path}: invalid {what} configuration ({problem})") from None
    return info, cfg


def load_newest_weights(method, run_dir) -> int:
    """Load the newest good checkpoint of ``RUN/checkpoints`` into ``method.model``; sets and
    returns ``method.checkpoint_step``."""
    found = CheckpointDir(Path(run_dir) / "checkpoints").latest_good()
    if found is None:
        raise FileNotFoundError(f"{run_dir}: no usable checkpoint in checkpoints/")
    path, state = found
    try:
        method.model.load_state_dict(state["model"])
    except (RuntimeError, KeyError, TypeError) as exc:
        text = str(exc).strip().splitlines()
        detail = "; ".join(line.strip() for line in text[:3] if line.strip())
        raise ValueError(f"{path}: does not fit this run's model ({detail[:300]}); was the "
                         f"run's configuration edited?") from None
    method.checkpoint_step = int(state["step"])
    return method.checkpoint_step


def data_signature(capture, identities=None) -> dict:
    """What a run remembers of the data it was fitted to, so that a different capture given
    on ``--resume`` or to ``eval`` is refused: its camera ids and image size (and, for a
    corpus, its people)."""
    first = capture.cameras[capture.camera_ids[0]]
    out = {"cameras": [str(c) for c in capture.camera_ids], "size": [first.width, first.height]}
    if identities is not None:
        out["identities"] = [str(i) for i in identities]
    return out


def recorded_data(info: dict, key: str, data_root, signature_of: Callable) -> dict | None:
    """The data signature a run file recorded; for a run made before run files recorded one,
    the signature of the data folder it names (``info[key]``), when that still exists and is
    not ``data_root`` itself; else None (nothing to compare)."""
    if isinstance(info.get("data"), dict):
        return info["data"]
    original = info.get(key)
    if isinstance(original, str) and Path(original).exists() and \
            Path(original).resolve() != Path(data_root).resolve():
        return signature_of(original)
    return None


def check_same_data(recorded: dict | None, actual: dict, data_path, run_file) -> None:
    """ValueError naming ``data_path`` and what differs when ``actual`` (a
    :func:`data_signature`) is not the data ``recorded`` for the run; extra people in a
    corpus are allowed (a corpus extended with ``synth --resume``)."""
    if not isinstance(recorded, dict) or "cameras" not in recorded:
        return
    problems = []
    missing = [c for c in recorded["cameras"] if c not in set(actual["cameras"])]
    other = [c for c in actual["cameras"] if c not in set(recorded["cameras"])]
    if missing:
        problems.append(f"lacks camera(s) {', '.join(missing[:5])}")
    if other:
        problems.append(f"has camera(s) the run's data had not: {', '.join(other[:5])}")
    if list(recorded.get("size", actual["size"])) != list(actual["size"]):
        (W, H), (w, h) = recorded["size"], actual["size"]
        problems.append(f"its images are {w}x{h}, the run's were {W}x{H}")
    people = [i for i in recorded.get("identities", []) if i not in
              set(actual.get("identities", []))]
    if people:
        problems.append(f"lacks the people {', '.join(people[:5])}")
    if problems:
        raise ValueError(f"{data_path}: not the data the run was fitted to ({run_file}): "
                         + "; ".join(problems))
