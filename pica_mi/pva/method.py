"""PVA (and the cNeRF baseline) as a trainable method: the model, one training step, and
full-image predictions for evaluation and rendering.

A training step (section 4.1): ``batch_size`` samples, each rendered at 256 rays (one random
ray in each cell of a 16 x 16 grid over the target image) through the ``pica_volume``
integrator, composited over the camera's background (initial estimate + learned residual)
and colour-corrected with the camera's gain and bias; L2 against the photo's pixels.
"""
from __future__ import annotations

import numpy as np
import torch
from torch import nn

from dataclasses import dataclass
from typing import Callable

import pica_mi
from pica_mi.capture.images import srgb_torch
from pica_mi.pva.config import PVARunConfig
from pica_mi.pva.datamanager import PVADataManager, Sample
from pica_mi.pva.networks import BackgroundModel, ColourCorrection, FeatureExtractor, ImageEncoder
from pica_mi.train import distributed as dist
from pica_mi.volume import field_kind
from pica_mi.volume.renderer import VolumeRenderer


@dataclass(frozen=True)
class ModelKind:
    """How one of PVA's models conditions its field on the input images.

    ``network`` is the attribute of :class:`PVAModel` holding the conditioning network (its
    name is part of every checkpoint's keys), ``build(cfg)`` makes that network, and
    ``inputs(model, images, cameras, head_pose, cfg)`` turns ``images`` (n, 3, H, W) taken by
    ``cameras`` at ``head_pose`` into the field kind's renderer inputs."""

    network: str
    build: Callable
    inputs: Callable
    trains_field_code: bool = True


def _pixel_aligned_inputs(model, images, cameras, head_pose, cfg):
    features = model.features(images)
    return field_kind("pixel_aligned").inputs(model.field, features, cameras, head_pose,
                                              cfg.volume)


def _global_code_inputs(model, images, cameras, head_pose, cfg):
    return field_kind("global_code").inputs(model.field, model.encoder(images))


MODEL_KINDS = {
    "pva": ModelKind("features", lambda cfg, size: FeatureExtractor(cfg.feature_config),
                     _pixel_aligned_inputs),
    "cnerf": ModelKind("encoder",
                       lambda cfg, size: ImageEncoder(cfg.cnerf.code_size, cfg.encoder_channels,
                                                      cfg.encoder, size),
                       _global_code_inputs, trains_field_code=False),  # the encoder gives it
}


class PVAModel(nn.Module):
    """Every trainable piece: the field's networks, N_feat (PVA) or the image encoder
    (cNeRF), the background residuals and the colour correction."""

    def __init__(self, cfg: PVARunConfig, initial_backgrounds: torch.Tensor,
                 observed: torch.Tensor | None = None):
        super().__init__()
        self.kind = cfg.model
        kind = MODEL_KINDS[cfg.model]
        self.field = field_kind(cfg.field_kind).params(cfg.field_config)
        if not kind.trains_field_code:
            self.field.code.requires_grad_(False)
        setattr(self, kind.network, kind.build(cfg, tuple(initial_backgrounds.shape[2:])))
        self.background = BackgroundModel(initial_backgrounds, observed,
                                          cfg.background_residual_scale)
        self.colour = ColourCorrection(initial_backgrounds.shape[0])


def grid_pixels(rng: np.random.Generator, width: int, height: int, grid: int) -> np.ndarray:
    """One random pixel in each cell of a ``grid`` x ``grid`` partition of the image: (grid^2,)
    flat indices ``y W + x``."""
    xs = np.linspace(0, width, grid + 1).astype(int)
    ys = np.linspace(0, height, grid + 1).astype(int)
    jx, jy = rng.random((grid, grid)), rng.random((grid, grid))
    X = np.minimum(xs[:-1][None, :] + (jx * np.diff(xs)[None, :]).astype(int), width - 1)
    Y = np.minimum(ys[:-1][:, None] + (jy * np.diff(ys)[:, None]).astype(int), height - 1)
    return (Y * width + X).ravel().astype(np.uint32)


class PVAMethod:
    """Binds a corpus, its splits and a :class:`PVARunConfig` into what the trainer runs.

    The model lives on :attr:`device` (:func:`pica_mi.device` when the method is built); the
    data manager keeps its images on the CPU and a step moves what it uses there once."""

    def __init__(self, corpus_dir, splits, cfg: PVARunConfig, progress: bool = True,
                 estimate_backgrounds: bool = True, image_size: int | None = None):
        """``estimate_backgrounds=False`` leaves the initial backgrounds at zero (a checkpoint
        about to be loaded holds them); ``image_size``: see :class:`PVADataManager`."""
        self.cfg = cfg
        self.device = pica_mi.device()
        self.data = PVADataManager(corpus_dir, splits, image_size)
        if estimate_backgrounds:
            initial, observed = self.data.initial_backgrounds(progress)
        else:
            W, H = self.data.size
            initial = torch.zeros(len(self.data.camera_ids), 3, H, W)
            observed = torch.ones(len(self.data.camera_ids), 1, H, W)
        self.model = PVAModel(cfg, initial, observed).to(self.device)
        cam0 = self.data.cameras[self.data.camera_ids[0]]
        kind = field_kind(cfg.field_kind)
        self._make_field = lambda: kind.field(cfg.field_config)
        self.renderer = VolumeRenderer(self._make_field, cfg.volume, cam0)
        self.samples_per_step = cfg.batch_size * cfg.ray_grid ** 2
        self._depth_renderers: dict = {}
        self.heldout_colour: dict = {"method": "none", "why": "not calibrated"}

    def depth_renderer(self, camera) -> VolumeRenderer:
        """A renderer with the depth channel, for ``camera``'s image size."""
        key = (camera.width, camera.height)
        if key not in self._depth_renderers:
            self._depth_renderers[key] = VolumeRenderer(self._make_field, self.cfg.volume,
                                                        camera, depth=True)
        return self._depth_renderers[key]

    # ------------------------------------------------------------------ rendering
    def field_inputs(self, sample: Sample, images: torch.Tensor | None = None,
                     cameras=None, head_pose=None):
        """(differentiable, constant) field inputs from the sample's conditioning views (or
        given ``images`` (n, 3, H, W) taken by ``cameras`` at ``head_pose``), the images moved
        to :attr:`device`."""
        d = self.data
        if images is None:
            images = d.conditioning_images(sample)
            cameras = [d.cameras[c] for c in sample.conditioning]
            head_pose = d.head_pose(sample.identity, sample.segment, sample.frame)
        return MODEL_KINDS[self.cfg.model].inputs(self.model, images.to(self.device), cameras,
                                                  head_pose, self.cfg)

    def render(self, target_camera, head_pose, inputs, pixels=None, seed: int = 0,
               slot: int = 0, camera_index: int | None = None,
               depth: bool = False) -> torch.Tensor:
        """(H, W, 4) or (N, 1, 4) [rgb, alpha] of ``target_camera``; background and colour
        correction of capture camera ``camera_index`` (None: black, no correction);
        ``depth`` adds a fifth channel, the expected depth in mm (no gradient)."""
        diff, const = inputs
        if camera_index is None:
            bg, gain, bias = None, None, None
        else:
            bg = self.model.background(camera_index)
            gain, bias = self.model.colour(camera_index)
        renderer = self.depth_renderer(target_camera) if depth else self.renderer
        return renderer.render(target_camera, head_pose, diff, const, background=bg,
                               gain=gain, bias=bias, pixels=pixels, seed=seed, slot=slot)

    def calibrate_heldout_colour(self) -> dict:
        """:meth:`heldout_colour_estimates`, kept as :attr:`heldout_colour` for the metrics."""
        self.heldout_colour = self.heldout_colour_estimates()
        return self.heldout_colour

    @torch.no_grad()
    def heldout_colour_estimates(self) -> dict:
        """Give every camera training never saw the gain and bias its background plate tells
        (:func:`pica_mi.pva.colour.plate_colour`), when ``cfg.heldout_colour`` is ``plates``
        and the corpus has plates as recorded; returns what was done, for the metrics
        (``method``, per camera ``gain`` and ``bias``, and for a synthetic corpus the
        estimates' :func:`~pica_mi.pva.colour.response_error` against the truth, and that of
        gain 1, bias 0)."""
        from pica_mi.pva.colour import (plate_colour, plates_as_recorded, response_error,
                                        true_relative_colour)

        d, sp = self.data, self.data.splits
        unseen = [c for c in d.camera_ids if c not in sp.train_cameras]
        if self.cfg.heldout_colour != "plates" or not unseen:
            return {"method": "none" if unseen else "all cameras trained"}
        capture = d.captures[sp.train_identities[0]]
        if not plates_as_recorded(capture):
            return {"method": "none", "why": "the corpus's plates are not as recorded (a "
                                             "synthetic corpus from before plates: observed)"}
        plates = {c: capture.background(c) for c in d.camera_ids}
        colour = self.model.colour
        trained = {c: tuple(t.cpu().numpy() for t in colour(d.camera_index[c]))
                   for c in sp.train_cameras}
        try:
            estimates = plate_colour(plates, trained, unseen)
        except ValueError as exc:
            return {"method": "none", "why": str(exc)}
        for c, (gain, bias) in estimates.items():
            colour.set_estimate(d.camera_index[c], gain, bias)
        out = {"method": "plates", "cameras": {
            c: {"gain": [round(float(v), 4) for v in g], "bias": [round(float(v), 4) for v in b]}
            for c, (g, b) in estimates.items()}}
        truth = true_relative_colour(capture, d.camera_ids[0])
        if truth is not None:
            out["response_error"] = round(float(np.mean(
                [response_error(*estimates[c], *truth[c]) for c in unseen])), 5)
            out["response_error_of_gain_1"] = round(float(np.mean(
                [response_error(np.ones(3), np.zeros(3), *truth[c]) for c in unseen])), 5)
        return out

    # ------------------------------------------------------------------ training
    def training_step(self, step: int, rng: np.random.Generator) -> dict:
        cfg, d = self.cfg, self.data
        samples = d.sample(rng, cfg.batch_size, cfg.train_views)
        W, H = d.size
        pixels = [grid_pixels(rng, W, H, cfg.ray_grid) for _ in samples]
        seeds = [int(rng.integers(2 ** 31)) for _ in samples]
        mine = dist.shard(list(range(len(samples))))
        loss, sq, opacity = 0.0, 0.0, 0.0
        for slot, b in enumerate(mine):
            s = samples[b]
            pose = d.head_pose(s.identity, s.segment, s.frame)
            out = self.render(d.cameras[s.target], pose, self.field_inputs(s), pixels[b],
                              seed=seeds[b], slot=slot, camera_index=d.camera_index[s.target])
            gt = d.image(s.identity, s.segment, s.frame, s.target).reshape(-1, 3)[
                torch.from_numpy(pixels[b].astype(np.int64))].to(self.device)
            pred = out[:, 0, :3]
            if cfg.loss == "srgb":
                pred, gt = srgb_torch(pred), srgb_torch(gt)
            err = (pred - gt).pow(2).mean()
            loss = loss + err / len(mine)
            sq += float(err.detach()) / len(mine)
            opacity += float(out[:, 0, 3].detach().mean()) / len(mine)
        # opacity: the rays' mean alpha; a volume that empties (a fit stuck on the plates
        # alone) shows as opacity -> 0 long before the images are looked at
        return {"loss": loss, "l2": loss.detach() if torch.is_tensor(loss) else loss,
                f"psnr_{cfg.loss}": float(-10 * np.log10(max(sq, 1e-12))),
                "opacity": opacity}

    # ------------------------------------------------------------------ prediction
    @torch.no_grad()
    def predict(self, sample: Sample, seed: int = 0) -> dict:
        """Full-image render of ``sample``: numpy rgb (H, W, 3), alpha (H, W), gt, mask."""
        d = self.data
        pose = d.head_pose(sample.identity, sample.segment, sample.frame)
        img = self.render(d.cameras[sample.target], pose, self.field_inputs(sample),
                          seed=seed, camera_index=d.camera_index[sample.target]).cpu()
        gt = d.image(sample.identity, sample.segment, sample.frame, sample.target)
        mask = d.mask(sample.identity, sample.segment, sample.frame, sample.target)
        return {"rgb": img[..., :3].numpy(), "alpha": img[..., 3].numpy(), "gt": gt.numpy(),
                "mask": None if mask is None else np.asarray(mask, np.float32)}

    def log_images(self, step: int) -> dict:
        out = {}
        for split in ("unseen-identities", "heldout-cameras"):
            samples = self.data.samples_of(split, 2)
            if samples:
                p = self.predict(samples[len(samples) // 2])
                out[split] = np.concatenate([p["gt"], np.clip(p["rgb"], 0, 1)], 1)
        return out
