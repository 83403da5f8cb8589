"""Checkpoints: one ``torch.save`` file per step holding the whole training state.

The file is a dict of plain data only (tensors, numbers, strings, bools, None, lists, tuples,
dicts with string or int keys), so it loads with ``torch.load(path, weights_only=True)`` and
no pickled code ever runs::

    {"format": "pica-mi-checkpoint", "version": 1, "step": int,
     "model": {name: Tensor},                      # model.state_dict()
     "optimizer": {"state": ..., "param_groups": [...]},   # optimizer.state_dict()
     "rng": {"numpy": {...},                        # Generator.bit_generator.state
             "torch": ByteTensor,                   # torch.get_rng_state()
             "torch_cuda": [ByteTensor, ...]},      # only when CUDA was initialised
     "extra": {...},                                # caller data (the trainer's counters)
     "saved": {"time": float, "torch": str, "numpy": str}}

A **weights-only** checkpoint (:func:`weights_only_checkpoint`, ``python -m
pica_mi.train.export SRC DST``) keeps ``step``, ``model`` (floating tensors
as float16 by default), ``rng`` and ``extra`` and empties ``optimizer``, with
``"weights_only": True``: a run folder's small final state, enough to evaluate, render and
report it; the trainer refuses to resume from it.

Writes are atomic (temporary file, fsync, ``os.replace``): a crash leaves the previous file
intact and at worst a hidden ``.step_*.tmp.pt`` file, which :meth:`CheckpointDir.latest_good`
removes. Files are not checksummed; truncated or malformed files are detected on load.
"""
from __future__ import annotations

import logging
import os
import re
import time
from pathlib import Path

import numpy as np
import torch

from pica_mi.io import atomic_path

FORMAT = "pica-mi-checkpoint"
VERSION = 1
log = logging.getLogger("pica_mi.train")

_NAME_RE = re.compile(r"^step_(\d{8,})\.pt$")
_TMP_RE = re.compile(r"^\.step_\d{8,}\.pt\..*\.tmp\.pt$")


class CheckpointError(ValueError):
    """A checkpoint file is unreadable, truncated or lacks what a checkpoint holds.

    The message is one line: ``"<path>: <problem>"``.
    """

    def __init__(self, path: str | os.PathLike, problem: str):
        self.path = os.fspath(path)
        self.problem = " ".join(str(problem).split())
        super().__init__(f"{self.path}: {self.problem}")


# ---------------------------------------------------------------------------- plain data
def _plain(obj, where: str):
    """Copy ``obj`` into weights_only-loadable data (numpy scalars/arrays -> ints/floats/
    lists), raising ``TypeError`` naming the offending key for anything else."""
    if obj is None or type(obj) in (bool, int, float, str) or isinstance(obj, torch.Tensor):
        return obj
    if isinstance(obj, (bool, int, float, str)):  # subclasses (TorchVersion, IntEnum) unpickle
        return (str if isinstance(obj, str) else bool if isinstance(obj, bool)  # only as
                else int if isinstance(obj, int) else float)(obj)  # their globals
    if isinstance(obj, np.generic):
        return obj.item()
    if isinstance(obj, np.ndarray):
        return obj.tolist()
    if isinstance(obj, dict):
        out = {}
        for k, v in obj.items():
            if not isinstance(k, (str, int)) or isinstance(k, bool):
                raise TypeError(f"cannot checkpoint {where}: key {k!r} is not a str or int")
            out[k] = _plain(v, f"{where}[{k!r}]")
        return out
    if isinstance(obj, (list, tuple)):
        items = [_plain(v, f"{where}[{i}]") for i, v in enumerate(obj)]
        return items if isinstance(obj, list) else tuple(items)
    raise TypeError(f"cannot checkpoint {where}: a {type(obj).__module__}.{type(obj).__name__} "
                    "(only tensors, numbers, strings, None, lists, tuples and dicts)")


def set_rng_state(rng: np.random.Generator, state: dict) -> None:
    """Restore ``rng`` (same bit generator type) from a ``bit_generator.state`` dict."""
    rng.bit_generator.state = state


def torch_rng_states() -> dict:
    """torch's global generator states: ``{"torch": ByteTensor}`` plus ``"torch_cuda"``
    (one ByteTensor per device) when CUDA is initialised."""
    out = {"torch": torch.get_rng_state()}
    if torch.cuda.is_available() and torch.cuda.is_initialized():
        out["torch_cuda"] = torch.cuda.get_rng_state_all()
    return out


def set_torch_rng_states(states: dict) -> None:
    """Restore :func:`torch_rng_states`; CUDA states only where CUDA is (for as many devices
    as both have), so that a checkpoint of a GPU run resumes on the CPU and back."""
    torch.set_rng_state(states["torch"])
    if "torch_cuda" in states and torch.cuda.is_available():
        torch.cuda.set_rng_state_all(states["torch_cuda"][:torch.cuda.device_count()])


# ---------------------------------------------------------------------------- save / load
def save_checkpoint(path: str | os.PathLike, model: torch.nn.Module,
                    optimizer: torch.optim.Optimizer | None, step: int,
                    rng: np.random.Generator, extra: dict | None = None) -> Path:
    """Write the training state after ``step`` to ``path`` atomically; returns the path.

    Saves ``model.state_dict()``, ``optimizer.state_dict()`` (``{}`` when None), ``step``,
    the numpy ``rng`` state, torch's current global RNG state(s) and ``extra`` (plain data
    only: ``TypeError`` naming the key otherwise, before anything is written).
    """
    if isinstance(step, bool) or not isinstance(step, (int, np.integer)) or step < 0:
        raise ValueError(f"save_checkpoint: step must be an int >= 0, got {step!r}")
    data = _plain({
        "format": FORMAT,
        "version": VERSION,
        "step": int(step),
        "model": dict(model.state_dict()),
        "optimizer": optimizer.state_dict() if optimizer is not None else {},
        "rng": {"numpy": rng.bit_generator.state, **torch_rng_states()},
        "extra": dict(extra or {}),
        "saved": {"time": time.time(), "torch": torch.__version__, "numpy": np.__version__},
    }, "checkpoint")
    path = Path(path)
    with atomic_path(path) as tmp:
        with open(tmp, "xb") as f:
            torch.save(data, f)
            f.flush()
            os.fsync(f.fileno())
    return path


def _first_line(exc: BaseException) -> str:
    lines = [ln.strip() for ln in str(exc).splitlines() if ln.strip()]
    # torch's weights_only refusal buries the reason under a long preamble
    reason = next((ln for ln in lines if ln.startswith("WeightsUnpickler error:")), None)
    text = reason.split(". Please")[0] if reason else (lines[0] if lines else "")
    return f"{type(exc).__name__}: {text}".rstrip(": ")


def load_checkpoint(path: str | os.PathLike, map_location="cpu") -> dict:
    """Load and validate a checkpoint written by :func:`save_checkpoint`.

    Tensors land on ``map_location`` (CPU by default; ``load_state_dict`` moves them to the
    parameters' device). Raises :class:`CheckpointError` naming the file when it is missing,
    truncated, not a checkpoint, of another format version, or lacks a key.
    """
    path = Path(path)
    if not path.is_file():
        raise CheckpointError(path, "file not found" if not path.exists() else "not a file")
    size = path.stat().st_size
    if size == 0:
        raise CheckpointError(path, "empty file (0 bytes)")
    try:
        data = torch.load(path, map_location=map_location, weights_only=True)
    except Exception as exc:
        raise CheckpointError(path, f"unreadable or truncated checkpoint ({size} bytes; "
                                    f"{_first_line(exc)})") from None
    _validate(path, data)
    return data


def _validate(path: Path, data) -> None:
    def bad(problem: str):
        raise CheckpointError(path, problem)

    if not isinstance(data, dict):
        bad(f"not a pica-mi checkpoint (holds a {type(data).__name__}, not a dict)")
    if data.get("format") != FORMAT:
        bad(f"not a pica-mi checkpoint (format {data.get('format')!r})")
    if data.get("version") != VERSION:
        bad(f"checkpoint format version {data.get('version')!r}; this code reads {VERSION}")
    missing = [k for k in ("step", "model", "optimizer", "rng", "extra") if k not in data]
    if missing:
        bad(f"missing keys {missing}")
    step = data["step"]
    if isinstance(step, bool) or not isinstance(step, int) or step < 0:
        bad(f"'step' must be an int >= 0, got {step!r}")
    model = data["model"]
    if not isinstance(model, dict) or not all(
            isinstance(k, str) and isinstance(v, torch.Tensor) for k, v in model.items()):
        bad("'model' must map parameter names to tensors")
    opt = data["optimizer"]
    if not isinstance(opt, dict) or (opt and not {"state", "param_groups"} <= set(opt)):
        bad("'optimizer' must be an optimizer state_dict with 'state' and 'param_groups'")
    rng = data["rng"]
    if not isinstance(rng, dict) or "numpy" not in rng or "torch" not in rng:
        bad("'rng' must hold 'numpy' and 'torch' states")
    np_state = rng["numpy"]
    if not isinstance(np_state, dict) or "bit_generator" not in np_state or "state" not in np_state:
        bad("'rng.numpy' is not a numpy bit generator state")
    t = rng["torch"]
    if not isinstance(t, torch.Tensor) or t.dtype != torch.uint8 or t.dim() != 1:
        bad("'rng.torch' must be a uint8 tensor (torch.get_rng_state())")
    if not isinstance(data["extra"], dict):
        bad("'extra' must be a dict")


# ---------------------------------------------------------------------------- a folder of them
class CheckpointDir:
    """``root/step_00001234.pt`` files, the newest ``keep`` of them kept.

    Args:
        root: the folder (usually ``run_dir / "checkpoints"``), created on the first save.
        keep: how many checkpoints to keep, >= 1.
    """

    def __init__(self, root: str | os.PathLike, keep: int = 3):
        if isinstance(keep, bool) or not isinstance(keep, int) or keep < 1:
            raise ValueError(f"CheckpointDir: keep must be an int >= 1, got {keep!r}")
        self.root = Path(root)
        self.keep = keep

    def path_for(self, step: int) -> Path:
        return self.root / f"step_{int(step):08d}.pt"

    def list(self) -> list[tuple[int, Path]]:
        """``(step, path)`` of the checkpoint files, oldest first (``*.corrupt`` excluded)."""
        if not self.root.is_dir():
            return []
        found = []
        for p in self.root.iterdir():
            m = _NAME_RE.match(p.name)
            if m and p.is_file():
                found.append((int(m.group(1)), p))
        return sorted(found)

    def save(self, step: int, model: torch.nn.Module, optimizer: torch.optim.Optimizer | None,
             rng: np.random.Generator, extra: dict | None = None) -> Path:
        """Write ``step_<step>.pt`` (see :func:`save_checkpoint`), then remove the oldest
        checkpoints beyond ``keep``; the file just written is always kept. Returns its path."""
        path = save_checkpoint(self.path_for(step), model, optimizer, step, rng, extra)
        others = [p for _, p in self.list() if p != path]
        for p in others[:max(0, len(others) - (self.keep - 1))]:
            try:
                p.unlink()
            except FileNotFoundError:
                pass
        return path

    def latest_good(self) -> tuple[Path, dict] | None:
        """The newest checkpoint that loads: ``(path, state)``, or None when there is none.

        A newest file that fails to load (or whose step differs from its name) is renamed to
        ``<name>.corrupt`` (kept for inspection, never loaded again) with a warning on the
        ``pica_mi.train`` logger, and the previous one is tried. Stale temporary files of an
        interrupted save are removed.
        """
        self._remove_stale_tmp()
        candidates = list(reversed(self.list()))
        for k, (step, path) in enumerate(candidates):
            try:
                state = load_checkpoint(path)
                if state["step"] != step:
                    raise CheckpointError(path, f"holds step {state['step']}, "
                                                f"but its name says {step}")
                return path, state
            except CheckpointError as exc:
                kept = self._quarantine(path)
                then = "trying the previous one" if k + 1 < len(candidates) else "no older one"
                log.warning("corrupt checkpoint %s (%s); %s, %s", path, exc.problem,
                            f"kept as {kept.name}" if kept else "left in place (the folder is "
                            "read-only)", then)
        return None

    def _quarantine(self, path: Path) -> Path | None:
        """Rename a corrupt checkpoint to ``*.corrupt``; None when the folder does not allow
        it (a read-only run folder: the file stays, and is skipped again next time)."""
        target = path.with_name(path.name + ".corrupt")
        n = 1
        while target.exists():
            target = path.with_name(f"{path.name}.corrupt.{n}")
            n += 1
        try:
            os.replace(path, target)
        except OSError:
            return None
        return target

    def _remove_stale_tmp(self) -> None:
        if not self.root.is_dir():
            return
        for p in self.root.iterdir():
            if _TMP_RE.match(p.name):
                log.info("removing %s (left by an interrupted checkpoint save)", p)
                try:
                    p.unlink()
                except OSError:      # gone already, or a read-only run folder
                    pass


def weights_only_checkpoint(src: str | os.PathLike, dst: str | os.PathLike,
                            dtype: torch.dtype | None = torch.float16) -> Path:
    """Write ``dst``: the checkpoint ``src`` without its optimiser state, floating tensors of
    the model cast to ``dtype`` (None: as they are). Loading it into a model casts them back
    to the model's dtype. Returns ``dst``."""
    state = load_checkpoint(src)
    model = {k: v.to(dtype) if dtype is not None and v.is_floating_point() else v
             for k, v in state["model"].items()}
    out = dict(state, model=model, optimizer={}, weights_only=True)
    dst = Path(dst)
    dst.parent.mkdir(parents=True, exist_ok=True)
    with atomic_path(dst) as tmp:
        torch.save(out, tmp)
    return dst

