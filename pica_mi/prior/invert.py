"""GAN inversion and pivotal tuning (PTI, Roich et al. 2022), the step HFA-GP starts from:
a person's few posed images -> a W+ latent of the prior (the generator frozen), then the
generator tuned around that pivot so that it reproduces the person exactly.

Both optimise the squared error of ``ray_grid^2`` stratified rays per image and step
(composited over each image's background, black by default), with Adam, on sRGB (the
encoding the images are scored in, whose error weighs the dark parts, eyes, brows and the
mouth, more than the linear one does; the default) or on linear RGB (``loss_space``):

* :func:`invert`: ``ws`` (num_ws, latent_dim) from :meth:`Generator.mean_ws`, plus
  ``lambda_mean |ws - mean|^2`` (mean over entries) so that an image that pins a latent
  down poorly stays near the prior's people;
* :func:`pivotal_tuning`: the generator's weights with ``ws`` fixed, on a copy (the prior
  itself is left as it was), plus ``lambda_anchor`` times the squared distance of the
  weights from their starting values (mean over entries), PTI's locality in weight space.

Stopping rule (both): every ``check_every`` steps the mean loss of those steps is compared
with the best such mean so far; the run stops once ``patience`` checks in a row improved it
by less than ``min_improvement`` (relative), or after ``steps``. The history (mean loss per
check) comes back with the result.
"""
from __future__ import annotations

import copy
from dataclasses import dataclass

import numpy as np
import torch

__all__ = ["InversionConfig", "invert", "pivotal_tuning", "StopRule"]


@dataclass(frozen=True)
class InversionConfig:
    steps: int = 400
    lr: float = 0.02
    ray_grid: int = 16
    lambda_mean: float = 1e-3
    pti_steps: int = 300
    pti_lr: float = 3e-4
    lambda_anchor: float = 1.0
    check_every: int = 20
    patience: int = 3
    min_improvement: float = 0.005
    loss_space: str = "srgb"
    seed: int = 0

    def __post_init__(self):
        if self.loss_space not in ("linear", "srgb"):
            raise ValueError(f"inversion: loss_space must be 'linear' or 'srgb', got "
                             f"{self.loss_space!r}")
        for name in ("ray_grid", "check_every", "patience"):
            if getattr(self, name) < 1:
                raise ValueError(f"inversion: {name} must be >= 1, got {getattr(self, name)}")
        for name in ("steps", "pti_steps"):
            if getattr(self, name) < 0:
                raise ValueError(f"inversion: {name} must be >= 0, got {getattr(self, name)}")
        if self.lr <= 0 or self.pti_lr <= 0:
            raise ValueError("inversion: learning rates must be > 0")


class StopRule:
    """The stopping rule of the module docstring; ``add(loss)`` per step, True to stop."""

    def __init__(self, check_every: int, patience: int, min_improvement: float):
        self.check_every, self.patience, self.min_improvement = check_every, patience, \
            min_improvement
        self.best = float("inf")
        self.stale = 0
        self.window: list[float] = []
        self.history: list[float] = []

    def add(self, loss: float) -> bool:
        self.window.append(float(loss))
        if len(self.window) < self.check_every:
            return False
        mean = float(np.mean(self.window))
        self.window = []
        self.history.append(mean)
        if mean < self.best * (1.0 - self.min_improvement):
            self.best, self.stale = mean, 0
        else:
            self.best = min(self.best, mean)
            self.stale += 1
        return self.stale >= self.patience


def _targets(images, backgrounds, device):
    out = []
    for k, img in enumerate(images):
        img = torch.as_tensor(np.asarray(img, np.float32)).to(device)
        bg = None if backgrounds is None or backgrounds[k] is None else \
            torch.as_tensor(np.asarray(backgrounds[k], np.float32)).to(device)
        out.append((img.reshape(-1, 3), None if bg is None else bg.reshape(-1, 3)))
    return out


def _ray_loss(generator, ws, targets, cameras, head_pose, rng, ray_grid, loss_space):
    from pica_mi.capture.images import srgb_torch
    from pica_mi.pva.method import grid_pixels

    encode = srgb_torch if loss_space == "srgb" else (lambda x: x)
    loss = 0.0
    for slot, ((img, bg), cam) in enumerate(zip(targets, cameras)):
        pixels = grid_pixels(rng, cam.width, cam.height, ray_grid)
        out = generator.synthesize(ws, cam, head_pose, pixels=pixels,
                                   seed=int(rng.integers(2 ** 31)), slot=slot)
        idx = torch.as_tensor(pixels.astype(np.int64), device=img.device)
        rgb = out["rgb"] if bg is None else out["rgb"] + (1 - out["alpha"])[:, None] * bg[idx]
        loss = loss + (encode(rgb) - encode(img[idx])).pow(2).mean() / len(targets)
    return loss


def _check(images, cameras):
    if len(images) == 0 or len(images) != len(cameras):
        raise ValueError(f"inversion needs one camera per image: {len(images)} images, "
                         f"{len(cameras)} cameras")
    for img, cam in zip(images, cameras):
        shape = tuple(np.shape(img))
        if shape != (cam.height, cam.width, 3):
            raise ValueError(f"an image of shape {shape} for camera {cam.id} of "
                             f"{cam.width}x{cam.height}: images must be (H, W, 3) at the "
                             f"camera's size")


def invert(generator, images, cameras, head_pose, cfg: InversionConfig | None = None,
           backgrounds=None, progress: bool = False):
    """``(ws (num_ws, latent_dim), history)`` for ``images`` (each (H, W, 3) linear RGB)
    seen by capture ``cameras`` at ``head_pose``; the generator is not changed."""
    from tqdm.auto import tqdm

    cfg = cfg or InversionConfig()
    _check(images, cameras)
    params = list(generator.parameters())
    flags = [p.requires_grad for p in params]
    for p in params:
        p.requires_grad_(False)
    try:
        device = generator.mean_ws().device
        targets = _targets(images, backgrounds, device)
        mean = generator.mean_ws().detach()
        ws = mean.clone().requires_grad_()
        opt = torch.optim.Adam([ws], lr=cfg.lr)
        rng = np.random.default_rng([cfg.seed, 71])
        stop = StopRule(cfg.check_every, cfg.patience, cfg.min_improvement)
        for _ in tqdm(range(cfg.steps), desc="invert", unit="step", disable=not progress):
            data = _ray_loss(generator, ws, targets, cameras, head_pose, rng, cfg.ray_grid,
                             cfg.loss_space)
            loss = data + cfg.lambda_mean * (ws - mean).pow(2).mean()
            opt.zero_grad(set_to_none=True)
            loss.backward()
            opt.step()
            if stop.add(float(data.detach())):
                break
    finally:
        for p, f in zip(params, flags):
            p.requires_grad_(f)
    return ws.detach(), stop.history


def pivotal_tuning(generator, ws, images, cameras, head_pose,
                   cfg: InversionConfig | None = None, backgrounds=None,
                   progress: bool = False):
    """``(tuned copy of the generator, history)``: its weights fitted to ``images`` at the
    pivot ``ws`` (fixed)."""
    from tqdm.auto import tqdm

    cfg = cfg or InversionConfig()
    _check(images, cameras)
    tuned = copy.deepcopy(generator)
    params = [p for p in tuned.parameters() if p.requires_grad]
    start = [p.detach().clone() for p in params]
    targets = _targets(images, backgrounds, ws.device)
    ws = ws.detach()
    opt = torch.optim.Adam(params, lr=cfg.pti_lr)
    rng = np.random.default_rng([cfg.seed, 72])
    stop = StopRule(cfg.check_every, cfg.patience, cfg.min_improvement)
    n = sum(p.numel() for p in params)
    for _ in tqdm(range(cfg.pti_steps), desc="pivotal tuning", unit="step",
                  disable=not progress):
        data = _ray_loss(tuned, ws, targets, cameras, head_pose, rng, cfg.ray_grid,
                         cfg.loss_space)
        anchor = sum((p - s).pow(2).sum() for p, s in zip(params, start)) / n
        loss = data + cfg.lambda_anchor * anchor
        opt.zero_grad(set_to_none=True)
        loss.backward()
        opt.step()
        if stop.add(float(data.detach())):
            break
    return tuned, stop.history
