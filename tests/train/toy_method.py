"""A tiny Method for the trainer tests: an MLP regressing y = sin(x0) + x1 * x2 from batches
drawn with the trainer's numpy generator, plus torch-RNG noise (so both generators matter),
an EMA buffer updated in after_step, and switches to fail at a chosen step."""
from __future__ import annotations

import os
import signal

import numpy as np
import torch

from pica_mi.train import Method


class ToyModel(torch.nn.Module):
    def __init__(self, hidden: int = 16):
        super().__init__()
        self.encoder = torch.nn.Linear(3, hidden)
        self.decoder = torch.nn.Linear(hidden, 1)
        self.register_buffer("ema_decoder_weight", self.decoder.weight.detach().clone())

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        """(B, 3) -> (B, 1)."""
        return self.decoder(torch.tanh(self.encoder(x)))


def target(x: torch.Tensor) -> torch.Tensor:
    """(B, 3) -> (B, 1)."""
    return (torch.sin(x[:, 0]) + x[:, 1] * x[:, 2])[:, None]


class ToyMethod(Method):
    """Fails on purpose at the given steps: ``kill_at`` SIGKILLs the process in after_step,
    ``sigint_at`` sends itself SIGINT in after_step, ``raise_interrupt_at`` raises
    KeyboardInterrupt inside training_step, ``nan_at`` returns a NaN loss."""

    def __init__(self, seed: int = 0, batch: int = 32, kill_at: int | None = None,
                 sigint_at: int | None = None, raise_interrupt_at: int | None = None,
                 nan_at: int | None = None):
        with torch.random.fork_rng(devices=[]):
            torch.manual_seed(seed)
            self.model = ToyModel()
        self.samples_per_step = batch
        self.batch = batch
        self.kill_at, self.sigint_at = kill_at, sigint_at
        self.raise_interrupt_at, self.nan_at = raise_interrupt_at, nan_at
        self.steps_seen: list[int] = []

    def training_step(self, step: int, rng: np.random.Generator) -> dict[str, torch.Tensor]:
        self.steps_seen.append(step)
        x = torch.from_numpy(rng.standard_normal((self.batch, 3)).astype(np.float32))
        y = target(x) + 0.01 * torch.randn(self.batch, 1)
        if step == self.raise_interrupt_at:  # after drawing: the trainer must rewind both RNGs
            raise KeyboardInterrupt
        mse = torch.mean((self.model(x) - y) ** 2)
        loss = mse + 1e-4 * self.model.encoder.weight.square().sum()
        if step == self.nan_at:
            loss = loss * float("nan")
        return {"loss": loss, "mse": mse.detach(),
                "psnr": float(-10.0 * torch.log10(mse.detach()))}

    def after_step(self, step: int) -> None:
        self.model.ema_decoder_weight.lerp_(self.model.decoder.weight, 0.1)
        if step == self.kill_at:
            os.kill(os.getpid(), signal.SIGKILL)
        if step == self.sigint_at:
            os.kill(os.getpid(), signal.SIGINT)

    def log_images(self, step: int) -> dict[str, np.ndarray]:
        torch.rand(5)  # must not change training: the trainer restores torch's RNG
        u = torch.linspace(-2, 2, 8)
        grid = torch.stack(torch.meshgrid(u, u, indexing="ij"), -1).reshape(-1, 2)
        x = torch.cat([grid, torch.ones(len(grid), 1)], 1)
        z = torch.sigmoid(self.model(x)).reshape(8, 8, 1).expand(8, 8, 3)
        return {"prediction": z.numpy().astype(np.float32)}
