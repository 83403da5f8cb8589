"""PVA's convolutional networks and per-camera models (PyTorch).

- :class:`FeatureExtractor` N_feat (section 3.1): a conditioning image (n, 3, H, W) -> a
  pixel-aligned feature map (n, d, H / 2, W / 2), or (n, d, H, W) with ``image_skip``.
  ``kind="shallow"`` is the paper's choice (a shallow encoder-decoder without skips);
  ``"unet"`` adds skip connections at every scale and ``"hourglass"`` goes one scale deeper,
  so that finding can be re-checked. ``image_skip`` lets the output layer read the image
  itself at full resolution next to the upsampled decoder features: at the paper's
  resolution a stride-2 stage keeps an eye's detail, at our 64-128 pixel corpora it averages
  the eye away, and the field then cannot copy what the conditioning views show.
- :class:`ImageEncoder`: cNeRF's identity encoder, images -> one global code (mean over views).
- :class:`BackgroundModel` (section 3.5): I_bg = an inpainted initial estimate per camera
  (a buffer, from the capture's frames with the head masked out) + a learned per-camera
  residual N_bg(C_i) (a low-resolution image per camera, upsampled, starting at zero),
  applied only where the background was seen: a residual free to act where the head always
  is learns the training people's mean head instead (the field then stays transparent and
  every new view, without that residual, shows the background through the head).
- :class:`ColourCorrection` (section 3.5): a learned gain and bias per camera; the first camera
  is the reference (gain 1, bias 0, not learned) so that colour and field are not ambiguous.
"""
from __future__ import annotations

from dataclasses import dataclass

import torch
import torch.nn.functional as F
from torch import nn

FEATURE_NETS = ("shallow", "unet", "hourglass")


@dataclass
class FeatureExtractorConfig:
    kind: str = "shallow"
    channels: tuple = (16, 32)        # encoder widths, one stride-2 stage each after the stem
    out_channels: int = 8             # d
    image_skip: bool = False          # output at full resolution from [decoder, image]

    def __post_init__(self):
        self.channels = tuple(self.channels)
        if self.kind not in FEATURE_NETS:
            raise ValueError(f"feature extractor must be one of {FEATURE_NETS}, got {self.kind!r}")
        if len(self.channels) < 1:
            raise ValueError("feature extractor needs at least one encoder stage")


def _conv(a: int, b: int, k: int = 3, s: int = 1) -> nn.Sequential:
    return nn.Sequential(nn.Conv2d(a, b, k, s, k // 2 if s == 1 else 1), nn.LeakyReLU(0.2))


def image_input(images: torch.Tensor) -> torch.Tensor:
    """Linear RGB (n, 3, H, W) in [0, 1] -> the networks' input: gamma 1/2.2, centred."""
    return images.clamp(0, 1).pow(1 / 2.2) * 2.0 - 1.0


class FeatureExtractor(nn.Module):
    """N_feat: (n, 3, H, W) linear RGB -> (n, d, ceil(H / 2), ceil(W / 2)) features, or
    (n, d, H, W) with ``cfg.image_skip``."""

    def __init__(self, cfg: FeatureExtractorConfig):
        super().__init__()
        self.cfg = cfg
        c = list(cfg.channels)
        self.stem = _conv(3, c[0])
        depth = len(c) + (1 if cfg.kind == "hourglass" else 0)
        widths = c + ([c[-1]] if cfg.kind == "hourglass" else [])
        self.down = nn.ModuleList(nn.Sequential(nn.Conv2d(a, b, 4, 2, 1), nn.LeakyReLU(0.2))
                                  for a, b in zip([c[0]] + widths[:-1], widths))
        skip = cfg.kind in ("unet", "hourglass")
        self.up = nn.ModuleList()
        # decoder: back up to half resolution (depth - 1 upsamplings)
        for k in range(depth - 1, 0, -1):
            a, b = widths[k], widths[k - 1]
            self.up.append(_conv(a + (b if skip else 0), b))
        self.skip = skip
        self.head = nn.Conv2d(widths[0] + (3 if cfg.image_skip else 0), cfg.out_channels, 1)

    def forward(self, images: torch.Tensor) -> torch.Tensor:
        x = image_input(images)
        h = self.stem(x)
        feats = []
        for down in self.down:
            h = down(h)
            feats.append(h)
        for k, up in enumerate(self.up):
            target = feats[-2 - k]
            h = F.interpolate(h, size=target.shape[-2:], mode="bilinear", align_corners=False)
            h = up(torch.cat([h, target], 1) if self.skip else h)
        if self.cfg.image_skip:
            h = F.interpolate(h, size=x.shape[-2:], mode="bilinear", align_corners=False)
            h = torch.cat([h, x], 1)
        return self.head(h)


class ImageEncoder(nn.Module):
    """cNeRF's encoder: (n, 3, H, W) views of one person -> (K,) code (mean over views).

    Stride-2 convolutions of ``channels``, then ``kind`` ``pool`` (global average pooling and
    a linear layer: the code cannot say where in the image a feature was) or ``fc`` (the
    feature map flattened into a linear layer, as the paper's encoder; needs ``image_size``
    (H, W))."""

    def __init__(self, code_size: int, channels: tuple = (16, 32, 64), kind: str = "pool",
                 image_size: tuple | None = None):
        super().__init__()
        if kind not in ("pool", "fc"):
            raise ValueError(f"cNeRF encoder must be pool or fc, got {kind!r}")
        layers, a = [], 3
        for b in channels:
            layers += [nn.Conv2d(a, b, 4, 2, 1), nn.LeakyReLU(0.2)]
            a = b
        self.conv = nn.Sequential(*layers)
        self.kind = kind
        if kind == "fc":
            if image_size is None:
                raise ValueError("the fc encoder needs the image size")
            h, w = image_size
            for _ in channels:
                h, w = h // 2, w // 2
            a = a * h * w
        self.fc = nn.Linear(a, code_size)

    def forward(self, images: torch.Tensor) -> torch.Tensor:
        h = self.conv(image_input(images))
        h = h.flatten(1) if self.kind == "fc" else h.mean((2, 3))
        return self.fc(h).mean(0)


class BackgroundModel(nn.Module):
    """I_bg per camera: ``initial`` (n_cams, 3, H, W) + ``observed`` (n_cams, 1, H, W) x the
    upsampled learned residual, ``observed`` being the fraction of training frames in which
    the pixel was background (the residual acts fully only where it nearly always was)."""

    def __init__(self, initial: torch.Tensor, observed: torch.Tensor | None = None,
                 residual_scale: int = 4):
        super().__init__()
        n, _, H, W = initial.shape
        if observed is None:
            observed = torch.ones(n, 1, H, W)
        self.register_buffer("initial", initial.clone())
        self.register_buffer("residual_weight", ((observed - 0.5) / 0.45).clamp(0, 1))
        self.residual = nn.Parameter(torch.zeros(n, 3, max(1, H // residual_scale),
                                                 max(1, W // residual_scale)))

    def forward(self, camera_index: int) -> torch.Tensor:
        """(H, W, 3) background of camera ``camera_index`` (index into the camera list)."""
        init = self.initial[camera_index]
        res = F.interpolate(self.residual[camera_index:camera_index + 1], size=init.shape[-2:],
                            mode="bilinear", align_corners=False)[0]
        return (init + self.residual_weight[camera_index] * res).permute(1, 2, 0)


class ColourCorrection(nn.Module):
    """Gain and bias (3,) per camera; camera 0 is the fixed reference. :meth:`set_estimate`
    gives a camera training never saw a response estimated elsewhere (its plate:
    :mod:`pica_mi.pva.colour`); estimates are not part of the weights."""

    def __init__(self, n_cameras: int):
        super().__init__()
        self.log_gain = nn.Parameter(torch.zeros(max(n_cameras - 1, 0), 3))
        self.bias_ = nn.Parameter(torch.zeros(max(n_cameras - 1, 0), 3))
        self.estimates: dict[int, tuple[torch.Tensor, torch.Tensor]] = {}

    def set_estimate(self, camera_index: int, gain, bias) -> None:
        dev = self.log_gain.device
        self.estimates[camera_index] = (torch.as_tensor(gain, dtype=torch.float32, device=dev),
                                        torch.as_tensor(bias, dtype=torch.float32, device=dev))

    def forward(self, camera_index: int) -> tuple[torch.Tensor, torch.Tensor]:
        if camera_index in self.estimates:
            return self.estimates[camera_index]
        if camera_index == 0:
            return (torch.ones(3, device=self.log_gain.device),
                    torch.zeros(3, device=self.log_gain.device))
        return torch.exp(self.log_gain[camera_index - 1]), self.bias_[camera_index - 1]
