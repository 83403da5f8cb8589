"""The generator interface of the generative head prior, its registry, and two generators.

A :class:`Generator` renders a head from a W+ latent ``ws`` (num_ws, latent_dim): one latent
vector per synthesis layer, as StyleGAN2 and EG3D expose it, so that inversion can optimise
the layers apart. What HFA-GP and PTI need of it, and all a stronger generator (a user's EG3D
wrapper) has to offer to stand in:

* ``latent_dim``, ``num_ws`` and :meth:`Generator.mean_ws` (the latent inversion starts
  from);
* :meth:`Generator.synthesize` ``(ws, camera, head_pose, pixels=None, seed=0, slot=0)`` ->
  ``{"rgb" (H, W, 3) or (N, 3), "alpha" (H, W) or (N,), "depth" (H, W) or (N,) mm, no
  gradient}``, a capture camera (world frame) looking at the head at ``head_pose`` (3, 4),
  differentiable w.r.t. ``ws`` and the generator's parameters; ``pixels`` (N,) flat indices
  renders only those. Renders whose backward runs together (the images of one training
  step) need distinct ``slot`` numbers: a slot's scene holds one render's state until its
  backward has run;
* :meth:`Generator.config_dict` and a constructor from it, so that :func:`save_generator` /
  :func:`load_generator` can write and read ``PRIOR/prior.json`` (the class name and its
  configuration) and ``PRIOR/generator.pt`` (the weights).

Generators register their class with :func:`register_generator`; ``prior.json`` names it.

* :class:`TriplaneGenerator` ("EG3D-lite"): ``ws`` drive the modulated-convolution
  synthesis network (:class:`~pica_mi.prior.networks.PlaneSynthesis`) that writes three
  feature planes over the head volume; the ``triplane`` field kind of the shared volume
  package decodes them (density and colour) and the ``pica_volume`` integrator renders them
  with its replay backward.
* :class:`RefinedTriplaneGenerator`: a tri-plane generator whose planes are upsampled and
  sharpened by a small CNN whose last layer starts at zero (so it starts as the generator it
  wraps, up to the smoothing of the upsampling); HFA-GP's fine-tuning trains it
  (``--plane-refine``), the finer planes the coarse prior cannot give.
* :class:`GlobalCodeGenerator`, the cheap ablation: the layer-mean latent mapped linearly to
  one code vector of the ``global_code`` field (cNeRF's field).
"""
from __future__ import annotations

import dataclasses
import json
from abc import ABC, abstractmethod
from dataclasses import dataclass
from pathlib import Path

import torch
from torch import nn
from torch.nn import functional as F

from pica_mi.prior.networks import PlaneSynthesis
from pica_mi.volume.config import GlobalCodeFieldConfig, TriplaneFieldConfig, VolumeConfig

__all__ = ["Generator", "GENERATORS", "register_generator", "generator_class",
           "TriplaneGeneratorConfig", "TriplaneGenerator", "RefinedTriplaneGeneratorConfig",
           "RefinedTriplaneGenerator", "GlobalCodeGeneratorConfig",
           "GlobalCodeGenerator", "save_generator", "load_generator", "PRIOR_FILE"]

PRIOR_FILE = "prior.json"
WEIGHTS_FILE = "generator.pt"


class Generator(ABC):
    """A 3D-aware head generator (module docstring)."""

    latent_dim: int
    num_ws: int

    @abstractmethod
    def mean_ws(self) -> torch.Tensor:
        """(num_ws, latent_dim): the latent inversion starts from."""

    @abstractmethod
    def synthesize(self, ws: torch.Tensor, camera, head_pose, pixels=None, seed: int = 0,
                   slot: int = 0) -> dict:
        """``{"rgb", "alpha", "depth"}`` of the head ``ws`` (num_ws, latent_dim) drives."""

    @abstractmethod
    def config_dict(self) -> dict:
        """The JSON configuration the class is rebuilt from."""

    def check_ws(self, ws: torch.Tensor) -> None:
        if ws.shape != (self.num_ws, self.latent_dim):
            raise ValueError(f"{type(self).__name__}: ws must be ({self.num_ws}, "
                             f"{self.latent_dim}), got {tuple(ws.shape)}")


GENERATORS: dict[str, type] = {}


def register_generator(cls: type) -> type:
    """Class decorator: makes ``cls`` loadable by the name ``prior.json`` stores."""
    GENERATORS[cls.__name__] = cls
    return cls


def generator_class(name: str) -> type:
    try:
        return GENERATORS[name]
    except KeyError:
        raise ValueError(f"unknown generator class {name!r}; registered: "
                         f"{', '.join(sorted(GENERATORS))}") from None


class _VolumeGenerator(nn.Module, Generator):
    """What both built-in generators share: a volume renderer per image size, the running
    mean latent, and the split of the renderer's output."""

    def __init__(self, latent_dim: int, num_ws: int, volume: VolumeConfig):
        super().__init__()
        self.latent_dim, self.num_ws, self.volume = int(latent_dim), int(num_ws), volume
        self.register_buffer("w_mean", torch.zeros(self.latent_dim))
        self._renderers: dict = {}

    def mean_ws(self) -> torch.Tensor:
        return self.w_mean[None].expand(self.num_ws, -1).clone()

    @abstractmethod
    def _make_field(self):
        """A Dr.Jit field of this generator's kind (one per renderer slot)."""

    @abstractmethod
    def _field_inputs(self, ws: torch.Tensor):
        """(differentiable, constant) inputs of the field for latent ``ws``."""

    def _renderer(self, camera):
        from pica_mi.volume.renderer import VolumeRenderer

        key = (camera.width, camera.height)
        if key not in self._renderers:
            self._renderers[key] = VolumeRenderer(self._make_field, self.volume, camera,
                                                  depth=True)
        return self._renderers[key]

    def synthesize(self, ws: torch.Tensor, camera, head_pose, pixels=None, seed: int = 0,
                   slot: int = 0) -> dict:
        self.check_ws(ws)
        diff, const = self._field_inputs(ws)
        out = self._renderer(camera).render(camera, head_pose, diff, const, pixels=pixels,
                                            seed=seed, slot=slot)
        out = out[:, 0] if pixels is not None else out
        return {"rgb": out[..., :3], "alpha": out[..., 3], "depth": out[..., 4].detach()}

    def __getstate__(self):
        state = self.__dict__.copy()
        state["_renderers"] = {}            # Mitsuba scenes are rebuilt on demand
        return state


# ----------------------------------------------------------------------------- tri-plane
@dataclass(frozen=True)
class TriplaneGeneratorConfig:
    """EG3D-lite. ``plane_resolution`` x ``plane_resolution`` planes of ``plane_channels``
    features, written by a synthesis network ``synthesis_width`` channels wide; the field's
    decoder ``decoder_hidden``; the volume ``half_extent_mm`` around the head's origin,
    ``n_samples`` per ray. ``paper()`` is EG3D's size (planes 256 x 256 x 32, W+ of 14 x
    512), far beyond 2 cores."""

    latent_dim: int = 64
    plane_resolution: int = 32
    plane_channels: int = 16
    synthesis_width: int = 32
    decoder_hidden: tuple = (32,)
    n_frequencies: int = 0
    density_scale: float = 10.0
    density_init: float = -4.0
    half_extent_mm: float = 160.0
    n_samples: int = 48

    def __post_init__(self):
        object.__setattr__(self, "decoder_hidden", tuple(self.decoder_hidden))
        for name in ("latent_dim", "plane_channels", "synthesis_width", "n_samples"):
            if getattr(self, name) < 1:
                raise ValueError(f"TriplaneGeneratorConfig.{name} must be >= 1")

    @classmethod
    def paper(cls) -> TriplaneGeneratorConfig:
        return cls(latent_dim=512, plane_resolution=256, plane_channels=32,
                   synthesis_width=512, decoder_hidden=(64,), n_samples=96)

    def field_config(self) -> TriplaneFieldConfig:
        return TriplaneFieldConfig(resolution=self.plane_resolution,
                                   channels=self.plane_channels,
                                   n_frequencies=self.n_frequencies,
                                   include_input=self.n_frequencies > 0,
                                   hidden=self.decoder_hidden, density_scale=self.density_scale,
                                   density_init=self.density_init)

    def volume_config(self) -> VolumeConfig:
        return VolumeConfig(n_samples=self.n_samples, half_extent_mm=self.half_extent_mm)


@register_generator
class TriplaneGenerator(_VolumeGenerator):
    """ws (num_ws, latent_dim) -> planes (3, C, R, R) -> the ``triplane`` field, rendered."""

    def __init__(self, cfg: TriplaneGeneratorConfig | None = None):
        from pica_mi.volume.mlp import MLPParams

        cfg = cfg or TriplaneGeneratorConfig()
        synthesis = PlaneSynthesis(cfg.latent_dim, cfg.plane_resolution, cfg.plane_channels,
                                   cfg.synthesis_width)
        super().__init__(cfg.latent_dim, synthesis.num_ws, cfg.volume_config())
        self.cfg = cfg
        self.field_cfg = cfg.field_config()
        self.synthesis = synthesis
        self.decoder = MLPParams(self.field_cfg.radiance_spec(),
                                 out_bias=[0.0, 0.0, 0.0, cfg.density_init])

    def planes(self, ws: torch.Tensor) -> torch.Tensor:
        """(3, C, R, R) feature planes of ``ws``."""
        self.check_ws(ws)
        return self.synthesis(ws[None])[0]

    def _make_field(self):
        from pica_mi.volume.triplane import TriplaneField

        return TriplaneField(self.field_cfg)

    def _field_inputs(self, ws):
        planes = self.planes(ws)
        return {"weights": self.decoder.flat_weights(),
                "planes": planes.permute(0, 2, 3, 1).contiguous()}, {}

    def config_dict(self) -> dict:
        return dataclasses.asdict(self.cfg)

    @classmethod
    def from_config(cls, data: dict) -> TriplaneGenerator:
        return cls(TriplaneGeneratorConfig(**data))


# ---------------------------------------------------------------------- refined tri-plane
@dataclass(frozen=True)
class RefinedTriplaneGeneratorConfig:
    """The wrapped generator's configuration ``base``; its planes upsampled ``factor`` times
    (bilinear) and sharpened by a CNN of three 3x3 convolutions ``width`` channels wide over
    the three planes' stacked channels, the way the synthesis network writes them."""

    base: TriplaneGeneratorConfig = dataclasses.field(default_factory=TriplaneGeneratorConfig)
    factor: int = 2
    width: int = 32

    def __post_init__(self):
        if isinstance(self.base, dict):
            object.__setattr__(self, "base", TriplaneGeneratorConfig(**self.base))
        if self.factor not in (2, 4):
            raise ValueError(f"RefinedTriplaneGeneratorConfig.factor must be 2 or 4, got "
                             f"{self.factor}")
        if self.width < 1:
            raise ValueError("RefinedTriplaneGeneratorConfig.width must be >= 1")


@register_generator
class RefinedTriplaneGenerator(TriplaneGenerator):
    """ws -> the base planes (3, C, R, R) -> upsampled (3, C, fR, fR) + CNN residual -> the
    ``triplane`` field at resolution fR. Its base parameters keep the names of a
    :class:`TriplaneGenerator`'s (:meth:`from_generator` takes them over), the CNN's are
    ``refine.*``."""

    def __init__(self, cfg: RefinedTriplaneGeneratorConfig | None = None):
        cfg = cfg or RefinedTriplaneGeneratorConfig()
        super().__init__(cfg.base)
        self.refine_cfg = cfg
        self.field_cfg = dataclasses.replace(self.field_cfg,
                                             resolution=cfg.base.plane_resolution * cfg.factor)
        stacked = 3 * cfg.base.plane_channels
        self.refine = nn.Sequential(
            nn.Conv2d(stacked, cfg.width, 3, padding=1), nn.LeakyReLU(0.2),
            nn.Conv2d(cfg.width, cfg.width, 3, padding=1), nn.LeakyReLU(0.2),
            nn.Conv2d(cfg.width, stacked, 3, padding=1))
        nn.init.zeros_(self.refine[-1].weight)
        nn.init.zeros_(self.refine[-1].bias)

    @classmethod
    def from_generator(cls, generator: TriplaneGenerator, factor: int = 2, width: int = 32
                       ) -> RefinedTriplaneGenerator:
        """``generator`` (its configuration and weights) wrapped, the CNN fresh."""
        if type(generator) is not TriplaneGenerator:
            raise ValueError(f"plane refinement wraps a TriplaneGenerator, not a "
                             f"{type(generator).__name__}")
        refined = cls(RefinedTriplaneGeneratorConfig(generator.cfg, factor, width))
        missing, unexpected = refined.load_state_dict(generator.state_dict(), strict=False)
        if unexpected or not all(k.startswith("refine.") for k in missing):
            raise RuntimeError(f"plane refinement: weights do not match ({missing}, "
                               f"{unexpected})")
        return refined

    def planes(self, ws: torch.Tensor) -> torch.Tensor:
        """(3, C, fR, fR) refined feature planes of ``ws``."""
        coarse = super().planes(ws)
        C, side = coarse.shape[1], coarse.shape[-1] * self.refine_cfg.factor
        up = F.interpolate(coarse, scale_factor=self.refine_cfg.factor, mode="bilinear",
                           align_corners=False).reshape(1, 3 * C, side, side)
        return (up + self.refine(up)).reshape(3, C, side, side)

    def config_dict(self) -> dict:
        return {"base": dataclasses.asdict(self.refine_cfg.base),
                "factor": self.refine_cfg.factor, "width": self.refine_cfg.width}

    @classmethod
    def from_config(cls, data: dict) -> RefinedTriplaneGenerator:
        return cls(RefinedTriplaneGeneratorConfig(**data))


# --------------------------------------------------------------------------- global code
@dataclass(frozen=True)
class GlobalCodeGeneratorConfig:
    """The ablation: the mean of ``ws`` over layers, mapped linearly to a ``code_size``
    code of the global-code field (``hidden`` wide, ``n_frequencies`` positional encoding)."""

    latent_dim: int = 64
    num_ws: int = 1
    code_size: int = 16
    n_frequencies: int = 4
    hidden: tuple = (32, 32)
    density_scale: float = 10.0
    density_init: float = -4.0
    half_extent_mm: float = 160.0
    n_samples: int = 48

    def __post_init__(self):
        object.__setattr__(self, "hidden", tuple(self.hidden))

    def field_config(self) -> GlobalCodeFieldConfig:
        return GlobalCodeFieldConfig(code_size=self.code_size, n_frequencies=self.n_frequencies,
                                     hidden=self.hidden, density_scale=self.density_scale,
                                     density_init=self.density_init)


@register_generator
class GlobalCodeGenerator(_VolumeGenerator):
    def __init__(self, cfg: GlobalCodeGeneratorConfig | None = None):
        from pica_mi.volume.mlp import MLPParams

        cfg = cfg or GlobalCodeGeneratorConfig()
        super().__init__(cfg.latent_dim, cfg.num_ws,
                         VolumeConfig(n_samples=cfg.n_samples,
                                      half_extent_mm=cfg.half_extent_mm))
        self.cfg = cfg
        self.field_cfg = cfg.field_config()
        self.to_code = nn.Linear(cfg.latent_dim, cfg.code_size)
        self.decoder = MLPParams(self.field_cfg.radiance_spec(),
                                 out_bias=[0.0, 0.0, 0.0, cfg.density_init])

    def _make_field(self):
        from pica_mi.volume.global_code import GlobalCodeField

        return GlobalCodeField(self.field_cfg)

    def _field_inputs(self, ws):
        return {"weights": self.decoder.flat_weights(), "code": self.to_code(ws.mean(0))}, {}

    def config_dict(self) -> dict:
        return dataclasses.asdict(self.cfg)

    @classmethod
    def from_config(cls, data: dict) -> GlobalCodeGenerator:
        return cls(GlobalCodeGeneratorConfig(**data))


# ----------------------------------------------------------------------------- files
def save_generator(generator, folder: str | Path) -> Path:
    """``folder/prior.json`` (class name, configuration) and ``folder/generator.pt``
    (weights), each written atomically."""
    from pica_mi.io import atomic_path, atomic_write_text

    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    with atomic_path(folder / WEIGHTS_FILE) as tmp:
        torch.save(generator.state_dict(), tmp)
    atomic_write_text(folder / PRIOR_FILE, json.dumps(generator_record(generator), indent=1))
    return folder


def generator_record(generator) -> dict:
    """What ``prior.json`` says of a generator (a fitted prior's run file adds its fit)."""
    return {"format": "pica-mi prior", "version": 1, "generator": type(generator).__name__,
            "generator_config": generator.config_dict(), "num_ws": generator.num_ws,
            "latent_dim": generator.latent_dim}


def load_generator(folder: str | Path, expect: str | None = None):
    """The generator ``folder/prior.json`` names, with its weights: ``generator.pt``, or for a
    fitted prior (``pica-mi fit prior``) the newest good checkpoint's ``generator.*``
    entries. ``expect`` a class name the caller needs (another class: ValueError naming
    both)."""
    folder = Path(folder)
    path = folder / PRIOR_FILE
    try:
        meta = json.loads(path.read_text(encoding="utf-8"))
        name, config = meta["generator"], meta["generator_config"]
    except (OSError, ValueError, KeyError, TypeError) as exc:
        raise ValueError(f"{path}: not a pica-mi prior ({exc})") from None
    if expect is not None and name != expect:
        raise ValueError(f"{folder}: holds a {name}, not a {expect}")
    cls = generator_class(name)
    try:
        generator = cls.from_config(config)
    except (TypeError, ValueError) as exc:
        raise ValueError(f"{path}: bad {name} configuration ({exc})") from None
    weights = folder / WEIGHTS_FILE
    if weights.is_file():
        state = torch.load(weights, map_location="cpu", weights_only=True)
    else:
        from pica_mi.train.checkpoint import CheckpointDir

        found = CheckpointDir(folder / "checkpoints").latest_good()
        if found is None:
            raise ValueError(f"{folder}: neither {WEIGHTS_FILE} nor a usable checkpoint")
        state = {k[len("generator."):]: v for k, v in found[1]["model"].items()
                 if k.startswith("generator.")}
    generator.load_state_dict(state)
    return generator
