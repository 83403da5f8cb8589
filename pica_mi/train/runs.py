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
    _, state = found
    method.model.load_state_dict(state["model"])
    method.checkpoint_step = int(state["step"])
    return method.checkpoint_step
