"""The configuration of an HFA-GP fit (``pica-mi fit monocular``)."""
from __future__ import annotations

import dataclasses
from dataclasses import dataclass

from pica_mi.hfagp.encoders import DRIVERS

__all__ = ["MonocularConfig"]


@dataclass(frozen=True)
class MonocularConfig:
    """Args:
        drivers: the encoders trained, all on the one basis (each step gives each frame of the
            batch to the next driver in turn).
        k: basis vectors K.
        basis_init: ``inversion`` (frames of the video inverted into W+ with the generator
            frozen: their mean and deviations) or ``random``.
        init_frames: the frames inverted for ``inversion`` (chosen farthest apart in the RGB
            driver's input space); M frames give M - 1 directions, random ones fill the
            rest of K.
        init_steps: inversion steps per frame at most (the stopping rule of
            :mod:`pica_mi.prior.invert` usually ends sooner).
        no_prior: the baseline without a prior: the prior's generator class and size, freshly
            initialised (seeded), fine-tuned from step 1 with a random basis.
        finetune_from: the step after which the generator trains too (stage two); 0 from the
            start, -1 never.
        generator_lr_scale: the generator's learning rate in stage two, as a multiple of
            ``lr``.
        plane_refine: 1, the prior's planes as they are; 2 or 4, the planes upsampled that
            many times and sharpened by a small CNN that starts at zero and trains with the
            generator (:class:`~pica_mi.prior.generator.RefinedTriplaneGenerator`): detail
            finer than the prior's planes, from the video alone.
        refine_width: the CNN's channels.
        refine_lr_scale: the CNN's learning rate as a multiple of the generator's (the
            generator freshly initialised, ``no_prior``, needs less than 1 to keep it alive).
        train_frames: train on this many of the video's training frames, the mildest
            (:meth:`MonocularData.extremity`; 0: all).
        loss_space: where the squared error is taken: ``srgb`` (the encoding the images are
            scored in, as the paper's images are; it weighs errors in dark parts, the mouth's
            inside, the eyes, the hair, as the 8-bit metrics do) or ``linear`` RGB (runs
            written before the option, whose records lack it, read as ``linear``).
        batch_size, ray_grid: frames per step, and a ray per cell of a ray_grid^2 grid over
            each frame's head box.
        lambda_lpips, lpips_patch, lpips_stride: LPIPS on one patch of a step's first frame
            (0: off).
        encoder_size, encoder_width: the RGB encoder's input side and stem channels.
        audio_window: frames the audio driver's attention filter weighs.
    """

    drivers: tuple = ("rgb",)
    k: int = 16
    basis_init: str = "inversion"
    init_frames: int = 8
    init_steps: int = 100
    no_prior: bool = False
    finetune_from: int = 2000
    generator_lr_scale: float = 0.3
    plane_refine: int = 1
    refine_width: int = 32
    refine_lr_scale: float = 1.0
    train_frames: int = 0
    loss_space: str = "srgb"
    batch_size: int = 4
    ray_grid: int = 12
    lambda_lpips: float = 0.0
    lpips_patch: int = 32
    lpips_stride: int = 2
    lpips_net: str = "alex"
    encoder_size: int = 64
    encoder_width: int = 8
    audio_window: int = 8
    iters: int = 4000
    lr: float = 1e-3
    lr_final: float = 0.1
    seed: int = 0

    def __post_init__(self):
        object.__setattr__(self, "drivers", tuple(self.drivers))
        bad = [d for d in self.drivers if d not in DRIVERS]
        if not self.drivers or bad or len(set(self.drivers)) != len(self.drivers):
            raise ValueError(f"MonocularConfig.drivers must be distinct names of "
                             f"{', '.join(DRIVERS)}, got {list(self.drivers)}")
        for name in ("k", "batch_size", "ray_grid", "iters", "encoder_size", "encoder_width",
                     "audio_window", "lpips_stride", "init_frames"):
            if getattr(self, name) < 1:
                raise ValueError(f"MonocularConfig.{name} must be >= 1, got {getattr(self, name)}")
        if self.basis_init not in ("inversion", "random"):
            raise ValueError(f"MonocularConfig.basis_init must be 'inversion' or 'random', got "
                             f"{self.basis_init!r}")
        if self.finetune_from < -1:
            raise ValueError("MonocularConfig.finetune_from must be >= -1 (-1: never), got "
                             f"{self.finetune_from}")
        if self.plane_refine not in (1, 2, 4):
            raise ValueError(f"MonocularConfig.plane_refine must be 1, 2 or 4, got "
                             f"{self.plane_refine}")
        if self.plane_refine > 1 and self.finetune_from == -1:
            raise ValueError("MonocularConfig: plane_refine trains with the generator; it "
                             "needs finetune_from >= 0")
        if self.refine_lr_scale <= 0:
            raise ValueError(f"MonocularConfig.refine_lr_scale must be > 0, got "
                             f"{self.refine_lr_scale}")
        if self.refine_width < 1:
            raise ValueError(f"MonocularConfig.refine_width must be >= 1, got "
                             f"{self.refine_width}")
        if self.loss_space not in ("linear", "srgb"):
            raise ValueError(f"MonocularConfig.loss_space must be 'linear' or 'srgb', got "
                             f"{self.loss_space!r}")
        if self.train_frames < 0:
            raise ValueError(f"MonocularConfig.train_frames must be >= 0 (0: all), got "
                             f"{self.train_frames}")
        if self.init_steps < 0 or self.lr <= 0 or not 0 < self.lr_final <= 1 \
                or self.generator_lr_scale < 0 or self.lambda_lpips < 0:
            raise ValueError("MonocularConfig: init_steps, generator_lr_scale and lambda_lpips "
                             "must be >= 0, lr > 0 and lr_final in (0, 1]")
        if self.lambda_lpips > 0:
            from pica_mi.metrics.lpips import min_image_side

            side = min_image_side(self.lpips_net)
            if self.lpips_patch < side:
                raise ValueError(f"MonocularConfig.lpips_patch must be >= {side} for LPIPS-"
                                 f"{self.lpips_net}, got {self.lpips_patch}")

    def param_groups(self) -> dict[str, float]:
        """The optimiser groups' learning-rate multipliers: the generator's, and the
        refinement CNN's where it has its own rate."""
        groups = {"generator.": self.generator_lr_scale}
        if self.plane_refine > 1 and self.refine_lr_scale != 1.0:
            groups["generator.refine."] = self.generator_lr_scale * self.refine_lr_scale
        return groups

    def finetunes(self, step: int) -> bool:
        """Whether the generator trains at ``step`` (1-based)."""
        return self.finetune_from >= 0 and step > self.finetune_from

    def to_json(self) -> dict:
        d = dataclasses.asdict(self)
        d["drivers"] = list(self.drivers)
        return d

    @classmethod
    def from_json(cls, data: dict) -> MonocularConfig:
        names = {f.name for f in dataclasses.fields(cls)}
        data = {"loss_space": "linear", **data}      # what runs before the option trained on
        return cls(**{k: v for k, v in data.items() if k in names})
