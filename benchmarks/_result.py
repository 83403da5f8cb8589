"""The one-line result every benchmark can write with ``--json PATH`` (``run_all.py`` collects
them into one table)."""
from __future__ import annotations

import json
import os
import platform
from pathlib import Path


def write_result(path: str | os.PathLike | None, name: str, what: str, ours: float,
                 reference: float | None = None, unit: str = "ms", ratio: float | None = None,
                 target: str = "", **details) -> None:
    """``ratio`` defaults to reference / ours (how many times faster ours is)."""
    if path is None:
        return
    if ratio is None and reference is not None and ours > 0:
        ratio = reference / ours
    record = {"name": name, "what": what, "ours": ours, "reference": reference, "unit": unit,
              "ratio": ratio, "target": target, "machine": f"{platform.machine()}, "
              f"{os.cpu_count()} cores", **details}
    Path(path).write_text(json.dumps(record, indent=1))
