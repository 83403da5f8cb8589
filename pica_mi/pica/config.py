"""PiCA configurations: ``paper`` follows supplemental B exactly; ``small`` trains on 2 CPU
cores (same structure, smaller maps and fewer channels). Frozen dataclasses, validated once:
``dataclasses.replace`` derives a variant."""
from __future__ import annotations

from dataclasses import asdict, dataclass, field

from pica_mi.pica.pixel_decoder import PixelDecoderConfig


@dataclass(frozen=True)
class PiCAModelConfig:
    position_map_size: int = 256                   # w
    texture_size: int = 1024                       # encoder input texture, 4 w
    tex_channels: tuple = (512, 256)
    geom_channels: int = 256
    encoder_channels: tuple = (128, 64, 32, 16, 8)
    latent_channels: int = 4                       # latent is 8 x 8 x 4
    geometry_channels: tuple = (32, 16, 16, 8, 3)
    expression_channels: tuple = (32, 16, 16, 8, 4)
    pixel_decoder: PixelDecoderConfig = field(default_factory=PixelDecoderConfig)
    geometry_scale_mm: float = 10.0                # decoder output 1 = this many mm


@dataclass(frozen=True)
class PiCALossConfig:
    image: float = 1.0
    kl: float = 1e-3
    vertex: float = 1e-4                            # per mm^2
    smooth_gradient: float = 1.0                    # lambda_g (on G in metres)
    smooth_laplacian: float = 0.1                   # lambda_l (on S(G) in metres)
    laplacian_high: float = 1.25                    # W_L on hair and mouth vertices
    laplacian_low: float = 0.25                     # W_L elsewhere
    ema: float = 1e-4                               # lambda_mu of the target V_mu


@dataclass(frozen=True)
class PiCAConfig:
    name: str = "paper"
    model: PiCAModelConfig = field(default_factory=PiCAModelConfig)
    loss: PiCALossConfig = field(default_factory=PiCALossConfig)
    batch_size: int = 4
    lr: float = 1e-3
    lr_final: float = 0.1              # exponential decay to lr * lr_final at the last step
    map_lr_multiplier: float = 10.0    # the uv encoding maps learn like embeddings, faster
    iters: int = 200000
    n_heldout_cameras: int = 4
    n_heldout_segments: int = 1
    #: k: the raster path traces a k x k grid of rays per pixel and box-filters them
    #: (antialiased edges, fractional coverage); 1 traces the pixel centre only
    render_subpixels: int = 1
    #: what the rendered avatar is composited over before it is compared with a capture
    #: image: "capture" (each camera's background plate), "black", or "auto" (the plates when
    #: the capture has one for every camera, else black)
    background: str = "auto"

    def __post_init__(self):
        if self.background not in ("auto", "black", "capture"):
            raise ValueError(f"PiCA background must be 'auto', 'black' or 'capture', got "
                             f"{self.background!r}")
        if int(self.render_subpixels) < 1:
            raise ValueError(f"PiCA render_subpixels must be >= 1, got {self.render_subpixels}")
        for name in ("batch_size", "iters"):
            if int(getattr(self, name)) < 1:
                raise ValueError(f"PiCA {name} must be >= 1, got {getattr(self, name)}")
        for name in ("n_heldout_cameras", "n_heldout_segments"):
            if int(getattr(self, name)) < 0:
                raise ValueError(f"PiCA {name} must be >= 0, got {getattr(self, name)}")

    def to_json(self) -> dict:
        return asdict(self)

    @classmethod
    def from_json(cls, d: dict) -> "PiCAConfig":
        m = dict(d["model"])
        m["pixel_decoder"] = PixelDecoderConfig(**{k: tuple(v) if isinstance(v, list) else v
                                                   for k, v in m["pixel_decoder"].items()})
        m = {k: tuple(v) if isinstance(v, list) else v for k, v in m.items()}
        return cls(name=d["name"], model=PiCAModelConfig(**m), loss=PiCALossConfig(**d["loss"]),
                   **{k: d[k] for k in ("batch_size", "lr", "lr_final", "map_lr_multiplier",
                                        "iters", "n_heldout_cameras", "n_heldout_segments",
                                        "render_subpixels", "background")
                      if k in d})


def paper() -> PiCAConfig:
    return PiCAConfig()


def small() -> PiCAConfig:
    """64 x 64 position and expression maps, 256 x 256 texture input, narrow layers."""
    return PiCAConfig(
        name="small",
        model=PiCAModelConfig(
            position_map_size=64, texture_size=256, tex_channels=(32, 32), geom_channels=32,
            encoder_channels=(32, 16, 8), geometry_channels=(32, 16, 3),
            expression_channels=(32, 16, 4),
            pixel_decoder=PixelDecoderConfig(uv_map_size=256, uv_line_size=256)),
        batch_size=2, lr=2e-3, iters=10000, render_subpixels=2)


CONFIGS = {"paper": paper, "small": small}


def get_config(name: str) -> PiCAConfig:
    if name not in CONFIGS:
        raise ValueError(f"unknown PiCA config '{name}'; choose one of {sorted(CONFIGS)}")
    return CONFIGS[name]()
