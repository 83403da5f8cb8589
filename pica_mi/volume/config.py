"""Configurations of the shared volumetric core: the pixel-aligned field, the global-code
field and the volume the ``pica_volume`` integrator marches through.

Every class is a frozen dataclass, validated once when it is built: derive variants with
``dataclasses.replace`` (which validates the new value again).

Configurations of PVA's volumetric core: the pixel-aligned field, the global-code field
(cNeRF) and the volume the integrator marches through.

``paper()`` follows the PVA paper (sections 3 and 4.1) where it gives a number: n_s = 128
samples per ray in a unit cube around the head, 2 conditioning views, camera-summarized
features (N_cf on the feature plus the camera's rotation quaternion and position), phi the
NeRF encoding. Where it is silent we chose NeRF's network (8 x 256 ReLU layers, the input
fed again to the sixth layer, l = 10), d = 64 feature channels and N_cf = (d + 7) -> 128 ->
64; cNeRF's code has 64 dimensions (section 4.2). Networks this wide run as cooperative
vectors (``mlp_backend="coopvec"``, differentiated by Dr.Jit's AD: the GPU path).

``small()`` fits 2 CPU cores: l = 4, d = 8, N_cf 15 -> 8 -> 8 with a skip connection
(``cf_residual``: f'^(i) = f^(i) + N_cf(f^(i), c_i), the correction starting at zero, so that
8 ReLUs need not carry every feature channel), a 32 -> 16 -> 16 -> 4 radiance
network (1,068 weights in all; ``fit pva --hidden 32 32`` gives the 2,444-weight network of
the measured comparison) in plain Dr.Jit arithmetic with the hand-written fused
backward (``mlp_backend="fused"``), N_feat with the image skip (full-resolution features that
keep each pixel's colour, see :mod:`pica_mi.pva.networks`), 64 samples per ray, and densities
scaled by 10 (``sigma = 10 softplus(raw)``: with Adam's bounded steps an unscaled density needs
thousands of steps to make a head opaque, and the network meanwhile learns to see the background through it),
starting low (raw bias -4, sigma 0.18): a volume that starts as fog is first cleared
everywhere, and once every ray is transparent no colour gradient is left to bring the head
back.

``cf_depth`` (off in both; ``fit pva --cf-depth on``) is an extension beyond the paper: N_cf
also reads the point's depth along each conditioning view's axis.
"""
from __future__ import annotations

from dataclasses import dataclass

from pica_mi.volume.encoding import encoded_size
from pica_mi.volume.mlp import MLPSpec

AGGREGATIONS = ("concat", "mean", "camera_summarized")
MLP_BACKENDS = ("fused", "coopvec")
DENSITY_ACTIVATIONS = ("softplus", "relu")

#: camera information of N_cf: rotation quaternion (4) and position (3)
CAMERA_CODE_SIZE = 7


@dataclass(frozen=True)
class PixelAlignedFieldConfig:
    """The pixel-aligned radiance field N(phi(X), f_X) -> (c, sigma)."""

    n_views: int = 2                   # conditioning views (``concat`` needs exactly this many)
    feature_channels: int = 8          # d: channels of each conditioning view's feature map
    aggregation: str = "camera_summarized"
    cf_hidden: tuple = (8,)            # N_cf hidden widths
    cf_out: int = 8                    # d': camera-summarized feature size
    cf_residual: bool = False          # f'^(i) = f^(i) + N_cf(f^(i), c_i), N_cf starting at 0
    cf_depth: bool = False             # N_cf also reads X's depth along view i (an extension)
    n_frequencies: int = 4             # l of phi
    include_input: bool = False        # phi also carries X (NeRF's code); PVA's 6 l does not
    view_dependent: bool = False       # eq. 2 has no view direction; True adds phi_dir(d)
    n_dir_frequencies: int = 4
    hidden: tuple = (16, 16)           # radiance network hidden widths (ReLU)
    skips: tuple = ()                  # hidden layers that read [h, input] (NeRF: (5,))
    density_activation: str = "softplus"
    density_bias: float = 0.0          # added to the raw density before the activation
    density_scale: float = 1.0         # sigma = scale * activation(raw + bias)
    density_init: float = 0.0          # initial bias of the raw density output (no kernel change)
    mlp_backend: str = "fused"

    def __post_init__(self):
        for name in ("cf_hidden", "hidden", "skips"):
            object.__setattr__(self, name, tuple(getattr(self, name)))
        if self.aggregation not in AGGREGATIONS:
            raise ValueError(f"aggregation must be one of {AGGREGATIONS}, got {self.aggregation!r}")
        if self.mlp_backend not in MLP_BACKENDS:
            raise ValueError(f"mlp_backend must be one of {MLP_BACKENDS}, got {self.mlp_backend!r}")
        if self.density_activation not in DENSITY_ACTIVATIONS:
            raise ValueError(f"density_activation must be one of {DENSITY_ACTIVATIONS}")
        if self.n_views < 1 or self.feature_channels < 1:
            raise ValueError("n_views and feature_channels must be >= 1")
        if self.cf_depth and self.aggregation != "camera_summarized":
            raise ValueError("cf_depth feeds N_cf: it needs camera_summarized aggregation, "
                             f"not {self.aggregation!r}")
        if self.cf_residual and self.cf_out != self.feature_channels:
            raise ValueError(f"a residual N_cf keeps the feature size: cf_out ({self.cf_out}) "
                             f"must equal feature_channels ({self.feature_channels})")

    @classmethod
    def paper(cls) -> PixelAlignedFieldConfig:
        return cls(n_views=2, feature_channels=64, aggregation="camera_summarized",
                   cf_hidden=(128,), cf_out=64, n_frequencies=10, hidden=(256,) * 8,
                   skips=(5,), mlp_backend="coopvec")

    @classmethod
    def small(cls) -> PixelAlignedFieldConfig:
        return cls(density_scale=10.0, density_init=-4.0, cf_residual=True)

    @property
    def feature_size(self) -> int:
        """Size of the aggregated feature f_X."""
        if self.aggregation == "concat":
            return self.n_views * self.feature_channels
        if self.aggregation == "mean":
            return self.feature_channels
        return self.cf_out

    @property
    def position_size(self) -> int:
        return encoded_size(self.n_frequencies, self.include_input)

    @property
    def direction_size(self) -> int:
        return encoded_size(self.n_dir_frequencies) if self.view_dependent else 0

    def radiance_spec(self) -> MLPSpec:
        """N: [phi(X), f_X, (phi_dir(d))] -> (r, g, b, raw density)."""
        n_in = self.position_size + self.feature_size + self.direction_size
        return MLPSpec(n_in, self.hidden, 4, self.skips)

    def cf_spec(self) -> MLPSpec | None:
        """N_cf: [f^(i), quaternion, position(, depth)] -> f'^(i) (camera_summarized only)."""
        if self.aggregation != "camera_summarized":
            return None
        n_in = self.feature_channels + CAMERA_CODE_SIZE + (1 if self.cf_depth else 0)
        return MLPSpec(n_in, self.cf_hidden, self.cf_out)

    @property
    def n_weights(self) -> int:
        cf = self.cf_spec()
        return self.radiance_spec().n_weights + (cf.n_weights if cf else 0)


@dataclass(frozen=True)
class GlobalCodeFieldConfig:
    """cNeRF: NeRF conditioned on one global code vector (PVA section 4.2)."""

    code_size: int = 8
    n_frequencies: int = 4
    include_input: bool = False
    hidden: tuple = (16, 16)
    skips: tuple = ()
    density_activation: str = "softplus"
    density_bias: float = 0.0
    density_scale: float = 1.0
    density_init: float = 0.0
    mlp_backend: str = "fused"

    def __post_init__(self):
        for name in ("hidden", "skips"):
            object.__setattr__(self, name, tuple(getattr(self, name)))
        if self.mlp_backend not in MLP_BACKENDS:
            raise ValueError(f"mlp_backend must be one of {MLP_BACKENDS}, got {self.mlp_backend!r}")
        if self.density_activation not in DENSITY_ACTIVATIONS:
            raise ValueError(f"density_activation must be one of {DENSITY_ACTIVATIONS}")
        if self.code_size < 1:
            raise ValueError(f"code_size must be >= 1, got {self.code_size}")

    @classmethod
    def paper(cls) -> GlobalCodeFieldConfig:
        return cls(code_size=64, n_frequencies=10, hidden=(256,) * 8, skips=(5,),
                   mlp_backend="coopvec")

    @classmethod
    def small(cls) -> GlobalCodeFieldConfig:
        return cls(code_size=64, density_scale=10.0, density_init=-4.0)

    def radiance_spec(self) -> MLPSpec:
        n_in = encoded_size(self.n_frequencies, self.include_input) + self.code_size
        return MLPSpec(n_in, self.hidden, 4, self.skips)


@dataclass(frozen=True)
class TriplaneFieldConfig:
    """A tri-plane radiance field (EG3D's representation): three axis-aligned feature planes
    over the volume, ``xy``, ``xz`` and ``yz``, each ``resolution`` x ``resolution`` with
    ``channels`` features; a point reads each plane bilinearly at its two coordinates, the
    three reads are averaged (EG3D's aggregation) and, with the point's positional encoding
    (``n_frequencies``; 0 for none), feed the radiance network ``hidden``."""

    resolution: int = 64
    channels: int = 16
    n_frequencies: int = 2
    include_input: bool = True
    hidden: tuple = (32, 32)
    skips: tuple = ()
    density_activation: str = "softplus"
    density_bias: float = 0.0
    density_scale: float = 10.0
    density_init: float = -4.0
    mlp_backend: str = "fused"

    def __post_init__(self):
        for name in ("hidden", "skips"):
            object.__setattr__(self, name, tuple(getattr(self, name)))
        if self.resolution < 2 or self.channels < 1:
            raise ValueError(f"tri-plane: resolution >= 2 and channels >= 1 needed, got "
                             f"{self.resolution} and {self.channels}")
        if self.mlp_backend not in MLP_BACKENDS:
            raise ValueError(f"mlp_backend must be one of {MLP_BACKENDS}, got {self.mlp_backend!r}")
        if self.density_activation not in DENSITY_ACTIVATIONS:
            raise ValueError(f"density_activation must be one of {DENSITY_ACTIVATIONS}")

    @classmethod
    def paper(cls) -> TriplaneFieldConfig:
        """EG3D's: 256 x 256 planes of 32 channels, a 64-wide decoder of one hidden layer
        (no positional encoding; EG3D's decoder outputs 32 features for its super-resolution
        stage, here the 3 colours and the density directly)."""
        return cls(resolution=256, channels=32, n_frequencies=0, include_input=False,
                   hidden=(64,), mlp_backend="coopvec")

    def radiance_spec(self) -> MLPSpec:
        n_in = encoded_size(self.n_frequencies, self.include_input) + self.channels
        return MLPSpec(n_in, self.hidden, 4, self.skips)


@dataclass(frozen=True)
class VolumeConfig:
    """The volume and its sampling. Head-local millimetres map to the volume's [-1, 1]^3 by
    ``X = (x_head - center_mm) / half_extent_mm``; densities are per unit of that length."""

    n_samples: int = 128               # n_s, stratified along each ray's span inside the cube
    center_mm: tuple = (0.0, 0.0, 0.0)
    half_extent_mm: float = 160.0
    stratified: bool = True            # seeded jitter inside each bin; False: bin centres
    min_transmittance: float = 0.0     # > 0: stop a ray once its transmittance drops below
    background_gain: bool = False      # the older compositing: colour correction on I_bg too

    @classmethod
    def paper(cls) -> VolumeConfig:
        return cls(n_samples=128)

    @classmethod
    def small(cls) -> VolumeConfig:
        return cls(n_samples=64)


