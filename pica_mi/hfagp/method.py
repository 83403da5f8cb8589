"""HFA-GP (Bai et al. 2023) on the project's generative prior: the model and the trainer's
method.

A frame's driver input (its image, its expression coefficients or its speech) goes through
the driver's encoder to K coefficients ``alpha``, the personalized basis makes them a W+
latent ``w = Q alpha + delta`` (:mod:`pica_mi.hfagp.basis`), and the prior's generator
renders ``w`` at the video's camera and the frame's head pose, over the camera's background
plate. Loss: the squared error of ``ray_grid^2`` rays per frame over its head box, on sRGB
(``loss_space``, the default) or linear RGB, plus optional LPIPS on a patch.

**Two stages** (the paper's): up to step ``finetune_from`` the generator is frozen and only
the encoders and the basis learn; after it the generator trains too, its optimiser group
(``generator.``) at ``generator_lr_scale`` times the learning rate. The trainer applies the
stage's multipliers (:meth:`MonocularMethod.lr_scales`); the generator's parameters carry
no gradient in stage one, so Adam leaves them and their moments untouched until stage two.
"""
from __future__ import annotations

import numpy as np
import torch
from torch import nn

import pica_mi
from pica_mi.hfagp.basis import PersonalBasis
from pica_mi.hfagp.config import MonocularConfig
from pica_mi.hfagp.datamanager import Frame, MonocularData
from pica_mi.hfagp.encoders import make_encoder
from pica_mi.prior.generator import RefinedTriplaneGenerator

__all__ = ["MonocularModel", "MonocularMethod"]


class MonocularModel(nn.Module):
    """``generator`` (the prior's, tuned in stage two), ``basis``, and one encoder per driver
    (``encoders[driver]``)."""

    def __init__(self, generator: nn.Module, cfg: MonocularConfig, n_coefficients: int):
        super().__init__()
        self.generator = generator
        self.basis = PersonalBasis(generator.num_ws, generator.latent_dim, cfg.k)
        self.encoders = nn.ModuleDict({d: make_encoder(d, cfg.k, cfg, n_coefficients)
                                       for d in cfg.drivers})

    def ws(self, driver: str, inputs: torch.Tensor) -> torch.Tensor:
        """(N, ...) driver inputs -> (N, num_ws, latent_dim)."""
        return self.basis(self.encoders[driver](inputs))


class MonocularMethod:
    """A monocular video, the prior's generator and a :class:`MonocularConfig`, as the
    trainer's method. With ``cfg.plane_refine`` > 1 a plain tri-plane generator is wrapped
    in a :class:`~pica_mi.prior.generator.RefinedTriplaneGenerator` (a run reopened from its
    record comes refined already)."""

    def __init__(self, data: MonocularData, generator: nn.Module, cfg: MonocularConfig):
        self.cfg, self.data = cfg, data
        if cfg.train_frames:
            data.keep_mildest(cfg.train_frames)
        for driver in cfg.drivers:
            data.check_driver(driver)
        self.device = pica_mi.device()
        if cfg.plane_refine > 1 and not isinstance(generator, RefinedTriplaneGenerator):
            generator = RefinedTriplaneGenerator.from_generator(generator, cfg.plane_refine,
                                                                cfg.refine_width)
        self.model = MonocularModel(generator, cfg, len(data.coefficient_names)).to(self.device)
        self.samples_per_step = cfg.batch_size * cfg.ray_grid ** 2
        self.lpips = None
        if cfg.lambda_lpips > 0:
            from pica_mi.metrics.lpips import LPIPS
            from pica_mi.prior.method import patch_pixels

            cam = data.camera
            patch_pixels(np.random.default_rng(0), cam.width, cam.height, cfg.lpips_patch,
                         cfg.lpips_stride)
            self.lpips = LPIPS(cfg.lpips_net)

    # ------------------------------------------------------------------ stages
    def lr_scales(self, step: int) -> dict[str, float]:
        """Learning-rate multipliers of the optimiser groups at ``step``: the generator's is
        0 in stage one."""
        on = 1.0 if self.cfg.finetunes(step) else 0.0
        return {group: on for group in self.cfg.param_groups()}

    def _stage(self, step: int) -> None:
        self.model.generator.requires_grad_(self.cfg.finetunes(step))

    # ------------------------------------------------------------------ rendering
    def inputs(self, driver: str, frames: list[Frame]) -> torch.Tensor:
        return torch.stack([self.data.driver_input(driver, fr) for fr in frames]).to(self.device)

    def render(self, ws: torch.Tensor, fr: Frame, cam: str | None = None, pixels=None,
               seed: int = 0, slot: int = 0, head_pose=None) -> dict:
        """The generator's render of latent ``ws`` (num_ws, latent_dim) at camera ``cam``
        (default the video's) and frame ``fr``'s head pose, over the camera's plate:
        ``{"rgb" (H, W, 3) or (N, 3), "alpha", "depth"}``."""
        cam = cam or self.data.camera_id
        pose = self.data.head_pose(fr) if head_pose is None else head_pose
        out = self.model.generator.synthesize(ws, self.data.capture.camera(cam), pose,
                                              pixels=pixels, seed=seed, slot=slot)
        bg = self.data.background(cam).to(self.device).reshape(-1, 3)
        if pixels is not None:
            bg = bg[torch.as_tensor(np.asarray(pixels, np.int64))]
        else:
            bg = bg.reshape(out["rgb"].shape)
        out["rgb"] = out["rgb"] + (1.0 - out["alpha"])[..., None] * bg
        return out

    def _encode(self, rgb: torch.Tensor) -> torch.Tensor:
        """Colours in the loss's space (``cfg.loss_space``)."""
        if self.cfg.loss_space == "srgb":
            from pica_mi.capture.images import srgb_torch

            return srgb_torch(rgb)
        return rgb

    def training_step(self, step: int, rng: np.random.Generator) -> dict:
        from pica_mi.train import distributed as dist

        cfg, d = self.cfg, self.data
        self._stage(step)
        batch = []
        for b in range(cfg.batch_size):
            fr = d.train_frames[int(rng.integers(len(d.train_frames)))]
            driver = cfg.drivers[((step - 1) * cfg.batch_size + b) % len(cfg.drivers)]
            batch.append((fr, driver, d.sample_pixels(rng, fr, cfg.ray_grid),
                          int(rng.integers(2 ** 31))))
        mine = dist.shard(batch)
        patch = None
        if self.lpips is not None and mine:
            from pica_mi.prior.method import patch_pixels

            cam = d.camera
            patch = patch_pixels(np.random.default_rng([cfg.seed, step, dist.rank()]),
                                 cam.width, cam.height, cfg.lpips_patch, cfg.lpips_stride,
                                 d.mask(mine[0][0]))
        ws: list = [None] * len(mine)
        for driver in cfg.drivers:
            idx = [i for i, item in enumerate(mine) if item[1] == driver]
            if idx:
                got = self.model.ws(driver, self.inputs(driver, [mine[i][0] for i in idx]))
                for j, i in enumerate(idx):
                    ws[i] = got[j]
        loss, sq = 0.0, 0.0
        for slot, ((fr, _, pixels, seed), w) in enumerate(zip(mine, ws)):
            out = self.render(w, fr, pixels=pixels, seed=seed, slot=slot)
            gt = d.image(fr).reshape(-1, 3)[torch.from_numpy(pixels.astype(np.int64))]
            err = (self._encode(out["rgb"]) - self._encode(gt.to(self.device))).pow(2).mean()
            loss = loss + err / len(mine)
            sq += float(err.detach()) / len(mine)
        out = {"loss": loss, "l2": loss.detach(), "stage": 2.0 if cfg.finetunes(step) else 1.0,
               f"psnr_{cfg.loss_space}": float(-10 * np.log10(max(sq, 1e-12)))}
        if patch is not None:
            from pica_mi.prior.method import patch_lpips

            fr, _, _, seed = mine[0]
            pred = self.render(ws[0], fr, pixels=patch, seed=seed + 1, slot=len(mine))["rgb"]
            gt = d.image(fr).reshape(-1, 3)[torch.from_numpy(patch)].to(self.device)
            lp = patch_lpips(self.lpips, pred, gt, cfg.lpips_patch)
            out["loss"] = out["loss"] + cfg.lambda_lpips * lp
            out["lpips_patch"] = lp.detach()
        return out

    # ------------------------------------------------------------------ evaluation
    def driver_ws(self, driver: str, fr: Frame) -> torch.Tensor:
        """(num_ws, latent_dim) the latent ``driver`` gives frame ``fr`` of the video."""
        return self.model.ws(driver, self.inputs(driver, [fr]))[0]

    @torch.no_grad()
    def predict(self, fr: Frame, cam: str | None = None, driver: str | None = None,
                seed: int = 0) -> dict:
        """Full-image render of video frame ``fr`` at ``cam`` (default the video's camera),
        driven by ``driver`` (default the first trained): numpy ``rgb``, ``alpha``, ``gt``,
        ``mask`` (None without one)."""
        driver = driver or self.cfg.drivers[0]
        out = self.render(self.driver_ws(driver, fr), fr, cam, seed=seed)
        return {"rgb": out["rgb"].cpu().numpy(), "alpha": out["alpha"].cpu().numpy(),
                "gt": self.data.image(fr, cam).numpy(), "mask": self.data.mask(fr, cam)}

    def log_images(self, step: int) -> dict:
        frames = self.data.heldout_frames or self.data.train_frames
        p = self.predict(frames[0])
        return {"heldout-frame": np.concatenate([p["gt"], np.clip(p["rgb"], 0, 1)], 1)}
