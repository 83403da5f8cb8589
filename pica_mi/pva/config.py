"""The run configuration of a PVA fit (or of its cNeRF baseline) on a multi-identity corpus.

The field and volume configurations are the shared volume package's
(:mod:`pica_mi.volume.config`); this file adds what training on a corpus needs. Frozen
dataclasses, validated once: ``dataclasses.replace`` derives a variant.
"""
from __future__ import annotations

from dataclasses import dataclass, replace
from dataclasses import field as _default

from pica_mi.volume.config import GlobalCodeFieldConfig, PixelAlignedFieldConfig, VolumeConfig

#: the model a run trains: PVA (pixel-aligned features) or the cNeRF baseline (a global code)
MODELS = ("pva", "cnerf")
ENCODERS = ("pool", "fc")
LOSSES = ("srgb", "linear")
HELDOUT_CAMERAS = ("spread", "off-pool")
HELDOUT_COLOURS = ("plates", "none")
#: what a run file written before a setting existed meant by it
LEGACY = {"loss": "linear", "heldout_cameras": "off-pool", "heldout_colour": "none",
          "encoder": "pool"}


@dataclass(frozen=True)
class PVARunConfig:
    """Everything a PVA (or cNeRF baseline) fit on a multi-identity corpus is made of.

    Training (PVA section 4.1): each step draws ``batch_size`` samples, each an identity, a
    frame, random conditioning views (their count drawn from ``train_views``; ``concat``
    always uses ``field.n_views``) among the ``conditioning_pool`` cameras nearest the rig's
    frontal axis, and a random target camera; the target image is cut into a
    ``ray_grid`` x ``ray_grid`` grid with one random ray per cell; L2 photometric loss on
    ``loss``'s scale: ``srgb`` (the scale of every metric: 8-bit sRGB) or ``linear``.

    ``encoder``: cNeRF's image encoder, ``pool`` (convolutions, global average pooling, a
    linear layer) or ``fc`` (convolutions, flattened, a linear layer: the paper's);
    ``heldout_cameras``: ``spread`` (evenly over the rig's yaw range, then the conditioning
    pool from the rest) or ``off-pool`` (at random outside the pool, the older protocol);
    ``heldout_colour``: how a camera training never saw gets its gain and bias, ``plates``
    (from its background plate against the training cameras': :func:`pica_mi.pva.colour.
    plate_colour`) or ``none`` (gain 1, bias 0).
    """

    name: str = "small"
    model: str = "pva"                              # pva, or the cnerf baseline
    field: PixelAlignedFieldConfig = _default(default_factory=PixelAlignedFieldConfig.small)
    cnerf: GlobalCodeFieldConfig = _default(default_factory=GlobalCodeFieldConfig.small)
    volume: VolumeConfig = _default(default_factory=VolumeConfig.small)
    features: dict = _default(default_factory=lambda: {"kind": "shallow",
                                                       "channels": [16, 32],
                                                       "image_skip": True})
    encoder_channels: tuple = (16, 32, 64)          # cNeRF's image encoder
    encoder: str = "pool"                           # pool or fc (flatten)
    loss: str = "srgb"                              # srgb or linear
    heldout_cameras: str = "spread"                 # spread or off-pool
    heldout_colour: str = "plates"                  # plates or none
    background_residual_scale: int = 4              # N_bg residual at 1/4 resolution
    batch_size: int = 4
    ray_grid: int = 16
    train_views: tuple = (1, 2, 3, 4)
    conditioning_pool: int = 12
    lr: float = 2e-3
    lr_final: float = 0.1                           # lr decays to lr * lr_final at iters
    iters: int = 6000
    n_heldout_identities: int = 4
    n_heldout_cameras: int = 6
    n_heldout_segments: int = 1

    def __post_init__(self):
        object.__setattr__(self, "encoder_channels", tuple(self.encoder_channels))
        object.__setattr__(self, "train_views", tuple(int(v) for v in self.train_views))
        if self.model not in MODELS:
            raise ValueError(f"PVA model must be one of {MODELS}, got {self.model!r}")
        for name, value, allowed in (("encoder", self.encoder, ENCODERS),
                                     ("loss", self.loss, LOSSES),
                                     ("heldout_cameras", self.heldout_cameras, HELDOUT_CAMERAS),
                                     ("heldout_colour", self.heldout_colour, HELDOUT_COLOURS)):
            if value not in allowed:
                raise ValueError(f"PVA {name} must be one of {allowed}, got {value!r}")
        if self.batch_size < 1 or self.ray_grid < 1:
            raise ValueError("batch_size and ray_grid must be >= 1")
        if self.iters < 1:
            raise ValueError(f"iters must be >= 1, got {self.iters}")
        if not self.train_views or min(self.train_views) < 1:
            raise ValueError(f"train_views must be counts >= 1, got {self.train_views}")
        if max(self.train_views) > self.conditioning_pool:
            raise ValueError(f"train_views {self.train_views} exceed the conditioning pool "
                             f"({self.conditioning_pool} cameras)")
        if self.model == "pva" and self.field.aggregation == "concat":
            object.__setattr__(self, "train_views", (self.field.n_views,))

    @property
    def field_kind(self) -> str:
        """The registered field kind this run's model renders (:mod:`pica_mi.volume.kinds`)."""
        return "pixel_aligned" if self.model == "pva" else "global_code"

    @property
    def field_config(self):
        """The configuration of :attr:`field_kind`'s field."""
        return self.field if self.model == "pva" else self.cnerf

    @property
    def feature_config(self):
        from pica_mi.pva.networks import FeatureExtractorConfig

        return FeatureExtractorConfig(**{**self.features,
                                         "out_channels": self.field.feature_channels})

    def with_networks(self, hidden: tuple | None = None, frequencies: int | None = None,
                      **field_options) -> PVARunConfig:
        """A copy whose radiance networks (PVA's and cNeRF's alike) have ``hidden`` widths and
        ``frequencies`` l, and whose pixel-aligned field takes ``field_options``."""
        field, cnerf = self.field, self.cnerf
        if hidden is not None:
            hidden = tuple(int(h) for h in hidden)
            if not hidden or min(hidden) < 1:
                raise ValueError(f"hidden widths must be >= 1, got {list(hidden)}")
            skips = {}
            if max(field.skips + cnerf.skips, default=0) >= len(hidden):
                skips = {"skips": ()}
            field = replace(field, hidden=hidden, **skips)
            cnerf = replace(cnerf, hidden=hidden, **skips)
        if frequencies is not None:
            if frequencies < 1:
                raise ValueError(f"frequencies must be >= 1, got {frequencies}")
            field = replace(field, n_frequencies=frequencies)
            cnerf = replace(cnerf, n_frequencies=frequencies)
        if field_options:
            field = replace(field, **field_options)
        return replace(self, field=field, cnerf=cnerf)

    def to_json(self) -> dict:
        from dataclasses import asdict

        return asdict(self)

    @classmethod
    def from_json(cls, d: dict) -> PVARunConfig:
        d = {**LEGACY, **d}
        d["field"] = PixelAlignedFieldConfig(**d["field"])
        d["cnerf"] = GlobalCodeFieldConfig(**d["cnerf"])
        d["volume"] = VolumeConfig(**{"background_gain": True,
                                      **{k: tuple(v) if isinstance(v, list) else v
                                         for k, v in d["volume"].items()}})
        return cls(**d)


def run_config(name: str, model: str = "pva", aggregation: str | None = None,
               feature_net: str | None = None, image_skip: bool | None = None
               ) -> PVARunConfig:
    """``small`` (2 CPU cores) or ``paper`` (section 4.1 sizes), for ``model`` pva or cnerf."""
    if name == "small":
        cfg = dict(name="small", model=model)
    elif name == "paper":
        cfg = dict(name="paper", model=model, field=PixelAlignedFieldConfig.paper(),
                   cnerf=GlobalCodeFieldConfig.paper(), volume=VolumeConfig.paper(),
                   features={"kind": "shallow", "channels": [64, 128, 256]},
                   encoder_channels=(64, 128, 256, 256), train_views=(2,),
                   iters=200000, lr=5e-4, lr_final=1.0)
    else:
        raise ValueError(f"unknown PVA config '{name}'; choose small or paper")
    field = cfg.get("field") or PixelAlignedFieldConfig.small()
    if aggregation is not None:
        cfg["field"] = replace(field, aggregation=aggregation)
    features = dict(cfg.get("features") or PVARunConfig().features)
    if feature_net is not None:
        features["kind"] = feature_net
    if image_skip is not None:
        features["image_skip"] = bool(image_skip)
    cfg["features"] = features
    return PVARunConfig(**cfg)
