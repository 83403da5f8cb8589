"""Training the generative prior as an auto-decoder: one latent per person and expression,
learned with the generator by multi-view reconstruction (what :class:`~pica_mi.train.Trainer`
runs; the ``fit prior`` command is not wired up yet).

Latents: person ``p`` has ``u_p`` (latent_dim,), its expression segment ``e`` an offset
``v_pe``; the image of that frame is rendered from the W+ latent ``ws = u_p + v_pe`` (the
same vector for every layer: inversion frees the layers later). The prior on ``v`` is
stronger than on ``u`` (``lambda_v > lambda_u``), so that what the people share goes into
the generator and ``u``, and ``v`` keeps only the expression. Loss: the mean squared error of
``ray_grid^2`` stratified rays of each of ``batch_size`` images (composited over the
capture's background plate), plus ``lambda_u mean(u^2) + lambda_v mean(v^2)`` over the
batch's latents. Not adversarial: with no discriminator a latent that explains one person's
views cannot be traded for a sharper but wrong face, and the fit is stable on 2 cores.

Data: a corpus (``synth --preset prior``) through PVA's data manager and splits: held-out
people (never trained on: inversion and pivotal tuning are scored on them), held-out cameras
(evaluation of the trained people), every expression segment trained on.
"""
from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field

import numpy as np
import torch
from torch import nn

import pica_mi
from pica_mi.prior.generator import TriplaneGenerator, TriplaneGeneratorConfig

__all__ = ["PriorConfig", "PriorModel", "PriorMethod"]


@dataclass(frozen=True)
class PriorConfig:
    generator: TriplaneGeneratorConfig = field(default_factory=TriplaneGeneratorConfig)
    batch_size: int = 4
    ray_grid: int = 16
    lambda_u: float = 1e-3
    lambda_v: float = 1e-2
    latent_init_std: float = 0.1
    n_heldout_identities: int = 8
    n_heldout_cameras: int = 2
    seed: int = 0
    iters: int = 20000
    lr: float = 2e-3
    lr_final: float = 0.1

    def __post_init__(self):
        if isinstance(self.generator, dict):
            object.__setattr__(self, "generator", TriplaneGeneratorConfig(**self.generator))
        for name in ("batch_size", "ray_grid", "iters"):
            if getattr(self, name) < 1:
                raise ValueError(f"PriorConfig.{name} must be >= 1, got {getattr(self, name)}")
        if self.lambda_u < 0 or self.lambda_v < 0:
            raise ValueError("PriorConfig: lambda_u and lambda_v must be >= 0")

    def to_json(self) -> dict:
        return dataclasses.asdict(self)

    @classmethod
    def from_json(cls, data: dict) -> PriorConfig:
        names = {f.name for f in dataclasses.fields(cls)}
        return cls(**{k: v for k, v in data.items() if k in names})


class PriorModel(nn.Module):
    """The generator and the latent tables ``u`` (P, D) and ``v`` (P, E, D)."""

    def __init__(self, cfg: PriorConfig, n_people: int, n_segments: int):
        super().__init__()
        self.generator = TriplaneGenerator(cfg.generator)
        D = self.generator.latent_dim
        self.u = nn.Parameter(torch.randn(n_people, D) * cfg.latent_init_std)
        self.v = nn.Parameter(torch.zeros(n_people, n_segments, D))

    def ws(self, person: int, segment: int) -> torch.Tensor:
        """(num_ws, latent_dim) W+ latent of a training frame."""
        w = self.u[person] + self.v[person, segment]
        return w[None].expand(self.generator.num_ws, -1)


class PriorMethod:
    """A corpus, its splits and a :class:`PriorConfig`, as the trainer's method."""

    def __init__(self, corpus_dir, cfg: PriorConfig, splits=None):
        from pica_mi.pva.datamanager import PVADataManager, make_pva_splits, read_corpus

        self.cfg = cfg
        self.device = pica_mi.device()
        if splits is None:
            from pica_mi.capture import Capture

            root, names = read_corpus(corpus_dir)
            splits = make_pva_splits(names, Capture.open(root / names[0]),
                                     cfg.n_heldout_identities, cfg.n_heldout_cameras, 0, 0,
                                     cfg.seed)
        self.data = PVADataManager(corpus_dir, splits)
        self.people = list(splits.train_identities)
        self.segments = list(splits.train_segments)
        self.model = PriorModel(cfg, len(self.people), len(self.segments)).to(self.device)
        self.samples_per_step = cfg.batch_size * cfg.ray_grid ** 2
        self._plates: dict = {}

    def plate(self, person: str, cam: str) -> torch.Tensor:
        """(H, W, 3) the capture's background plate of ``cam`` (black without one)."""
        key = (person, cam)
        if key not in self._plates:
            bg = self.data.captures[person].background(cam)
            W, H = self.data.size
            self._plates[key] = torch.zeros(H, W, 3) if bg is None else \
                torch.as_tensor(np.asarray(bg, np.float32)[..., :3])
        return self._plates[key]

    def render(self, person: int, segment: int, frame: str, cam: str, pixels=None,
               seed: int = 0, slot: int = 0) -> dict:
        """The generator's render of a training frame, composited over the plate:
        ``{"rgb" (H, W, 3) or (N, 3), "alpha", "depth"}``."""
        name, seg = self.people[person], self.segments[segment]
        pose = self.data.head_pose(name, seg, frame)
        out = self.model.generator.synthesize(self.model.ws(person, segment),
                                              self.data.cameras[cam], pose, pixels=pixels,
                                              seed=seed, slot=slot)
        bg = self.plate(name, cam).to(self.device)
        bg = bg.reshape(-1, 3)[torch.as_tensor(np.asarray(pixels, np.int64))] \
            if pixels is not None else bg
        out["rgb"] = out["rgb"] + (1.0 - out["alpha"])[..., None] * bg
        return out

    def training_step(self, step: int, rng: np.random.Generator) -> dict:
        from pica_mi.pva.method import grid_pixels

        from pica_mi.train import distributed as dist

        cfg, d = self.cfg, self.data
        W, H = d.size
        batch = []                       # the whole batch is drawn on every process alike
        for _ in range(cfg.batch_size):
            p = int(rng.integers(len(self.people)))
            e = int(rng.integers(len(self.segments)))
            frames = d.frames(self.people[p], [self.segments[e]])
            _, frame = frames[int(rng.integers(len(frames)))]
            cams = d.splits.train_cameras
            cam = cams[int(rng.integers(len(cams)))]
            batch.append((p, e, frame, cam, grid_pixels(rng, W, H, cfg.ray_grid),
                          int(rng.integers(2 ** 31))))
        mine = dist.shard(batch)         # this process's share under data parallelism
        sq, loss = 0.0, 0.0
        used_p, used_e = [], []
        for slot, (p, e, frame, cam, pixels, seed) in enumerate(mine):
            out = self.render(p, e, frame, cam, pixels, seed=seed, slot=slot)
            gt = d.image(self.people[p], self.segments[e], frame, cam).reshape(-1, 3)[
                torch.from_numpy(pixels.astype(np.int64))].to(self.device)
            err = (out["rgb"] - gt).pow(2).mean()
            loss = loss + err / len(mine)
            sq += float(err.detach()) / len(mine)
            used_p.append(p)
            used_e.append(e)
        u = self.model.u[used_p]
        v = self.model.v[used_p, used_e]
        reg = cfg.lambda_u * u.pow(2).mean() + cfg.lambda_v * v.pow(2).mean()
        return {"loss": loss + reg, "l2": loss.detach(), "latent_prior": reg.detach(),
                "psnr_linear": float(-10 * np.log10(max(sq, 1e-12)))}

    @torch.no_grad()
    def random_ws(self, n: int, seed: int = 0) -> list:
        """``n`` W+ latents of people the prior never saw: ``u`` drawn from a Gaussian with
        the trained people's mean and per-dimension spread, no expression offset."""
        u = self.model.u.detach().cpu()
        g = torch.Generator().manual_seed(seed)
        std = u.std(0) if len(u) > 1 else torch.full_like(u[0], self.cfg.latent_init_std)
        draws = u.mean(0) + std * torch.randn(n, u.shape[1], generator=g)
        return [w.to(self.device)[None].expand(self.model.generator.num_ws, -1) for w in draws]

    def after_step(self, step: int) -> None:
        self.model.generator.w_mean.copy_(self.model.u.mean(0))

    @torch.no_grad()
    def predict(self, person: int, segment: int, frame: str, cam: str, seed: int = 0) -> dict:
        """Full-image render of a training person's frame at ``cam``: numpy rgb, alpha, gt."""
        out = self.render(person, segment, frame, cam, seed=seed)
        gt = self.data.image(self.people[person], self.segments[segment], frame, cam)
        return {"rgb": out["rgb"].cpu().numpy(), "alpha": out["alpha"].cpu().numpy(),
                "gt": gt.numpy()}

    def log_images(self, step: int) -> dict:
        cams = self.data.splits.heldout_cameras or self.data.splits.train_cameras
        frame = self.data.frames(self.people[0], [self.segments[0]])[0][1]
        p = self.predict(0, 0, frame, cams[0])
        return {"heldout-camera": np.concatenate([p["gt"], np.clip(p["rgb"], 0, 1)], 1)}
