"""One trainer for every method (PiCA, PVA, ...): the loop, checkpoints, resume, logs and
train / held-out splits.

A method implements :class:`Method` (``model``, ``training_step``, ``samples_per_step``, and
optionally ``after_step`` / ``log_images``); :class:`Trainer` fits it::

    Trainer(run_dir, method, TrainerConfig(iters=2000, lr=1e-3)).fit(resume=False)
"""
from __future__ import annotations

from pica_mi.train.checkpoint import (CheckpointDir, CheckpointError, load_checkpoint,
                                      save_checkpoint)
from pica_mi.train.config import TrainerConfig
from pica_mi.train.logging import RunLogger, plot_losses, read_metrics
from pica_mi.train.method import Method, check_method
from pica_mi.train.splits import SPLIT_NAMES, Splits, make_splits
from pica_mi.train.trainer import Trainer

__all__ = [
    "Method", "check_method", "TrainerConfig", "Trainer",
    "save_checkpoint", "load_checkpoint", "CheckpointDir", "CheckpointError",
    "RunLogger", "read_metrics", "plot_losses",
    "Splits", "make_splits", "SPLIT_NAMES",
]
