"""The record every benchmark writes with ``--json PATH``: the figures, and what they were
measured on (commit, machine, threads, variant, date), so that a figure quoted anywhere can
be traced to the run that made it. ``run_all.py`` collects the records into one table.

Every benchmark runs on the variant :func:`pica_mi.set_variant` picks (``PICA_MI_VARIANT``)
and puts its PyTorch side on :func:`pica_mi.device`, so a CUDA run compares GPU with GPU;
:func:`sync` comes before every clock read of work that may still be queued."""
from __future__ import annotations

import datetime
import json
import os
import platform
import subprocess
from pathlib import Path


def _commit() -> str:
    here = Path(__file__).resolve().parent
    try:
        head = subprocess.run(["git", "rev-parse", "--short", "HEAD"], cwd=here,
                              capture_output=True, text=True, timeout=10).stdout.strip()
        dirty = subprocess.run(["git", "status", "--porcelain", "--untracked-files=no"],
                               cwd=here, capture_output=True, text=True, timeout=10).stdout
    except (OSError, subprocess.SubprocessError):
        return "unknown"
    return (head or "unknown") + ("+changes" if dirty.strip() else "")


def _cpu() -> str:
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or platform.machine()


def sync() -> None:
    """Wait for the work Dr.Jit and, under a CUDA variant, PyTorch have queued (both run
    asynchronously on a GPU), so that the clock read next times it."""
    import drjit as dr
    import torch

    import pica_mi

    dr.sync_thread()
    if pica_mi.device().type == "cuda":
        torch.cuda.synchronize()


def result_record(name: str, what: str, ours: float, reference: float | None = None,
                  unit: str = "ms", ratio: float | None = None, target: str = "",
                  **details) -> dict:
    """One figure: ``ours`` against ``reference``; ``ratio`` defaults to reference / ours
    (how many times faster ours is)."""
    if ratio is None and reference is not None and ours > 0:
        ratio = reference / ours
    return {"name": name, "what": what, "ours": ours, "reference": reference, "unit": unit,
            "ratio": ratio, "target": target, "commit": _commit(),
            "machine": f"{_cpu()}, {platform.machine()}, {os.cpu_count()} cores",
            "date": datetime.datetime.now(datetime.timezone.utc).strftime("%Y-%m-%d %H:%M UTC"),
            **details}


def write_result(path: str | os.PathLike | None, name: str, what: str, ours: float,
                 reference: float | None = None, unit: str = "ms", ratio: float | None = None,
                 target: str = "", **details) -> None:
    """:func:`result_record` written to ``path`` (nothing when ``path`` is None)."""
    if path is None:
        return
    record = result_record(name, what, ours, reference, unit, ratio, target, **details)
    Path(path).write_text(json.dumps(record, indent=1))
