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
batch's latents, plus (``lambda_lpips > 0``, every ``lpips_every`` steps) ``lambda_lpips``
times the LPIPS distance (:class:`pica_mi.metrics.lpips.LPIPS`, on sRGB) of one
``lpips_patch`` x ``lpips_patch`` patch of the first image of the step, its pixels
``lpips_stride`` apart and its centre on the head mask (:func:`patch_pixels`): a
perceptual term needs neighbouring pixels, which the stratified rays never are. Not
adversarial: with no discriminator a latent that explains one person's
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
from pica_mi.capture.images import srgb_torch
from pica_mi.prior.generator import TriplaneGenerator, TriplaneGeneratorConfig

__all__ = ["PriorConfig", "PriorModel", "PriorMethod", "prior_splits", "patch_pixels",
           "patch_lpips", "srgb_torch"]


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
    n_train_identities: int = 0
    seed: int = 0
    iters: int = 20000
    lr: float = 2e-3
    lr_final: float = 0.1
    lambda_lpips: float = 0.0
    lpips_patch: int = 32
    lpips_stride: int = 2
    lpips_every: int = 1
    lpips_net: str = "alex"

    def __post_init__(self):
        if isinstance(self.generator, dict):
            object.__setattr__(self, "generator", TriplaneGeneratorConfig(**self.generator))
        for name in ("batch_size", "ray_grid", "iters", "lpips_stride", "lpips_every"):
            if getattr(self, name) < 1:
                raise ValueError(f"PriorConfig.{name} must be >= 1, got {getattr(self, name)}")
        if self.n_train_identities < 0:
            raise ValueError("PriorConfig.n_train_identities must be >= 0 (0: all), got "
                             f"{self.n_train_identities}")
        if self.lambda_u < 0 or self.lambda_v < 0 or self.lambda_lpips < 0:
            raise ValueError("PriorConfig: lambda_u, lambda_v and lambda_lpips must be >= 0")
        if self.lambda_lpips > 0:
            from pica_mi.metrics.lpips import min_image_side

            side = min_image_side(self.lpips_net)
            if self.lpips_patch < side:
                raise ValueError(f"PriorConfig.lpips_patch must be >= {side} for LPIPS-"
                                 f"{self.lpips_net}, got {self.lpips_patch}")

    def to_json(self) -> dict:
        return dataclasses.asdict(self)

    @classmethod
    def from_json(cls, data: dict) -> PriorConfig:
        names = {f.name for f in dataclasses.fields(cls)}
        return cls(**{k: v for k, v in data.items() if k in names})


def patch_pixels(rng: np.random.Generator, width: int, height: int, size: int, stride: int,
                 mask: np.ndarray | None = None) -> np.ndarray:
    """(size^2,) flat indices ``y W + x`` of a ``size`` x ``size`` patch, its pixels ``stride``
    apart, row by row; its centre a random pixel of ``mask > 0.5`` (anywhere when the mask is
    None or empty), moved so that the patch lies inside the image. ValueError when the patch
    is larger than the image."""
    span = (size - 1) * stride + 1
    if span > width or span > height:
        raise ValueError(f"a {size} x {size} patch at stride {stride} spans {span} pixels, "
                         f"more than the {width} x {height} image")
    on = np.flatnonzero(np.asarray(mask) > 0.5) if mask is not None else np.empty(0, int)
    centre = int(on[rng.integers(len(on))]) if len(on) else int(rng.integers(width * height))
    cy, cx = divmod(centre, width)
    x0 = int(np.clip(cx - span // 2, 0, width - span))
    y0 = int(np.clip(cy - span // 2, 0, height - span))
    ys = y0 + stride * np.arange(size)
    xs = x0 + stride * np.arange(size)
    return (ys[:, None] * width + xs[None, :]).ravel().astype(np.int64)


def patch_lpips(lpips, pred: torch.Tensor, gt: torch.Tensor, size: int) -> torch.Tensor:
    """LPIPS of two ``(size^2, 3)`` LINEAR patches (row by row, as :func:`patch_pixels` lists
    them), through their sRGB encoding: a 0-dim tensor, differentiable in ``pred``."""
    def nchw(x):
        return srgb_torch(x).reshape(size, size, 3).permute(2, 0, 1)[None]

    return lpips(nchw(gt), nchw(pred))[0]


def prior_splits(names: list[str], capture, cfg: PriorConfig):
    """The prior's splits of a corpus of ``names``: held-out people and cameras as PVA
    chooses them (so the held-out people depend only on the seed and their count), then, with
    ``n_train_identities`` > 0, a seeded subset of that many of the remaining people trained
    on (a smaller prior with the same test people)."""
    from pica_mi.pva.datamanager import make_pva_splits

    splits = make_pva_splits(names, capture, cfg.n_heldout_identities, cfg.n_heldout_cameras,
                             0, 0, cfg.seed)
    n = cfg.n_train_identities
    if n:
        people = splits.train_identities
        if n > len(people):
            raise ValueError(f"--train-identities {n}: only {len(people)} people are left "
                             f"after holding out {len(splits.heldout_identities)}")
        keep = set(np.random.default_rng([cfg.seed, 34]).choice(people, n, replace=False)
                   .tolist())
        splits = dataclasses.replace(splits,
                                     train_identities=[p for p in people if p in keep])
    return splits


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
        from pica_mi.pva.datamanager import PVADataManager, read_corpus

        self.cfg = cfg
        self.device = pica_mi.device()
        if splits is None:
            from pica_mi.capture import Capture

            root, names = read_corpus(corpus_dir)
            splits = prior_splits(names, Capture.open(root / names[0]), cfg)
        self.data = PVADataManager(corpus_dir, splits)
        self.people = list(splits.train_identities)
        self.segments = list(splits.train_segments)
        self.model = PriorModel(cfg, len(self.people), len(self.segments)).to(self.device)
        self.samples_per_step = cfg.batch_size * cfg.ray_grid ** 2
        self._plates: dict = {}
        self.lpips = None
        if cfg.lambda_lpips > 0:
            from pica_mi.metrics.lpips import LPIPS

            W, H = self.data.size
            patch_pixels(np.random.default_rng(0), W, H, cfg.lpips_patch, cfg.lpips_stride)
            self.lpips = LPIPS(cfg.lpips_net)      # fails now when the weights are missing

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
        patch = None
        if self.lpips is not None and step % cfg.lpips_every == 0 and mine:
            p, e, frame, cam = mine[0][:4]
            patch = patch_pixels(np.random.default_rng([cfg.seed, step, dist.rank()]), W, H,
                                 cfg.lpips_patch, cfg.lpips_stride,
                                 d.mask(self.people[p], self.segments[e], frame, cam))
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
        out = {"loss": loss + reg, "l2": loss.detach(), "latent_prior": reg.detach(),
               "psnr_linear": float(-10 * np.log10(max(sq, 1e-12)))}
        if patch is not None:
            p, e, frame, cam, _, seed = mine[0]
            P = cfg.lpips_patch
            pred = self.render(p, e, frame, cam, patch, seed=seed + 1, slot=len(mine))["rgb"]
            gt = d.image(self.people[p], self.segments[e], frame, cam).reshape(-1, 3)[
                torch.from_numpy(patch)].to(self.device)
            lp = patch_lpips(self.lpips, pred, gt, P)
            out["loss"] = out["loss"] + cfg.lambda_lpips * lp
            out["lpips_patch"] = lp.detach()
        return out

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
