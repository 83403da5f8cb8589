"""What a fitting method (PiCA, PVA, ...) provides to :class:`~pica_mi.train.Trainer`.

A method owns its data, its model and its losses; the trainer owns the optimiser, the loop,
checkpoints, logs and the random number generators. Subclassing :class:`Method` is optional
(duck typing works) but gives the default ``after_step`` / ``log_images``.

Determinism (resume equals an uninterrupted fit, parameter for parameter) holds when:

* every random choice of ``training_step`` comes from the ``rng`` argument or from torch's
  global generator (both are checkpointed); Dr.Jit / Mitsuba seeds are drawn from ``rng``
  (e.g. ``seed = int(rng.integers(2**31))`` passed to ``mi.render(..., seed=seed)``);
* all state that changes during training is in ``model`` (parameters or registered buffers,
  e.g. an EMA copy), since only ``model.state_dict()`` is checkpointed -- no counters or
  caches held elsewhere that change what a step computes;
* the computation itself is deterministic: same thread count, same device; scatter-add
  atomics (Dr.Jit reverse mode on CUDA or multi-threaded LLVM) reorder float sums, so there
  resume matches an uninterrupted run only approximately.
"""
from __future__ import annotations

from typing import Protocol

import numpy as np
import torch


class Method(Protocol):
    """Interface of a trainable method.

    Attributes:
        model: every trainable parameter and every persistent buffer (checkpointed with
            ``state_dict``); the trainer builds one Adam optimiser over its parameters.
        samples_per_step: work per step for the throughput figure (images, rays, ...) of the
            whole step: under data parallelism, of the global batch, not a process's slice; > 0.
    """

    model: torch.nn.Module
    samples_per_step: int

    def training_step(self, step: int, rng: np.random.Generator) -> dict[str, torch.Tensor]:
        """Sample a batch with ``rng`` and compute the losses of step ``step`` (1-based).

        Returns named scalars: ``"loss"`` (0-dim tensor with grad, the total to backprop) and
        any other terms or metrics to log (0-dim tensors or floats, e.g. ``"psnr"``).
        """
        ...

    def after_step(self, step: int) -> None:
        """Called after the optimiser step of ``step`` (under ``torch.no_grad``), e.g. to
        update moving averages. Default: nothing."""
        return None

    # optional: lr_scales(step) -> {param_groups prefix ("" the default group): multiplier
    # >= 0} for this step, e.g. a stage that freezes one group (pica_mi.hfagp)

    def log_images(self, step: int) -> dict[str, np.ndarray]:
        """Images to log at ``step``: name -> ``(H, W, 3)`` float32 linear RGB in [0, 1].

        Called under ``torch.no_grad`` with torch's RNG state saved and restored around the
        call, so drawing from torch's generator here does not change training; must not
        change ``model`` or any state ``training_step`` depends on. Default: none.
        """
        return {}


def check_method(method) -> None:
    """Raise ``TypeError`` / ``ValueError`` with a clear message when ``method`` does not
    provide what :class:`Method` requires."""
    name = type(method).__name__
    model = getattr(method, "model", None)
    if not isinstance(model, torch.nn.Module):
        raise TypeError(f"{name}.model must be a torch.nn.Module, got {type(model).__name__}")
    if not callable(getattr(method, "training_step", None)):
        raise TypeError(f"{name} has no training_step(step, rng) method")
    sps = getattr(method, "samples_per_step", None)
    if isinstance(sps, bool) or not isinstance(sps, (int, np.integer)) or sps <= 0:
        raise ValueError(f"{name}.samples_per_step must be a positive int, got {sps!r}")
    if not any(p.requires_grad for p in model.parameters()):
        raise ValueError(f"{name}.model has no trainable parameters")
