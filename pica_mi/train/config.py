"""Trainer settings, stored as ``run_dir/trainer.json``."""
from __future__ import annotations

import dataclasses
import json
import math
from dataclasses import dataclass


@dataclass
class TrainerConfig:
    """Settings of :class:`~pica_mi.train.Trainer`.

    Args:
        iters: last step of the fit (steps are numbered 1..iters).
        lr, betas, weight_decay: Adam (``torch.optim.Adam``; weight decay is the L2 term).
        grad_clip: clip the global gradient norm to this value; None: no clipping.
        log_every: log scalars (mean over the steps since the last log) every this many
            steps; the last step is always logged.
        checkpoint_every: checkpoint every this many steps; the last step always is.
        image_every: call ``method.log_images`` every this many steps and at the last step;
            0 disables images.
        keep_checkpoints: how many checkpoints to keep (the newest ones); >= 1.
        seed: seed of the numpy generator given to ``training_step`` and of torch's global
            generator at a fresh start (a resumed fit restores both from the checkpoint).
        max_minutes: stop (checkpoint first) after this many minutes of this call to ``fit``;
            None: no limit. Resume to continue.
        progress: show a tqdm progress bar.
        lr_final: the learning rate decays exponentially from ``lr`` (step 1) to
            ``lr * lr_final`` (step ``iters``); 1.0 keeps it constant.
        lr_schedule: what the decay runs over: ``"steps"`` (from step 1 to ``iters``) or
            ``"time"`` (over the first ``max_minutes`` of the run's fitting, counted across
            resumes, or to ``iters`` if that comes first), so that a fit given a time budget
            ends its decay within it on any machine. ``"time"`` needs ``max_minutes``.
        param_groups: parameter-name prefix -> learning-rate multiplier, e.g.
            ``{"decoder.": 0.1}``; the longest matching prefix wins, other parameters use
            ``lr``. Every prefix must match at least one trainable parameter.
    """

    iters: int = 2000
    lr: float = 1e-3
    betas: tuple[float, float] = (0.9, 0.999)
    weight_decay: float = 0.0
    grad_clip: float | None = None
    log_every: int = 10
    checkpoint_every: int = 200
    image_every: int = 500
    keep_checkpoints: int = 3
    seed: int = 0
    max_minutes: float | None = None
    progress: bool = True
    param_groups: dict[str, float] | None = None
    lr_final: float = 1.0
    lr_schedule: str = "steps"

    def __post_init__(self):
        self.betas = tuple(float(b) for b in self.betas)
        if self.param_groups is not None:
            self.param_groups = {str(k): float(v) for k, v in self.param_groups.items()}
        problems = []

        def need(ok: bool, what: str):
            if not ok:
                problems.append(what)

        def is_int(v) -> bool:
            return isinstance(v, int) and not isinstance(v, bool)

        need(is_int(self.iters) and self.iters >= 0, f"iters must be an int >= 0, got {self.iters!r}")
        need(_finite(self.lr) and self.lr > 0, f"lr must be > 0, got {self.lr!r}")
        need(_finite(self.lr_final) and 0 < self.lr_final <= 1,
             f"lr_final must be in (0, 1], got {self.lr_final!r}")
        need(len(self.betas) == 2 and all(0 <= b < 1 for b in self.betas),
             f"betas must be two values in [0, 1), got {self.betas!r}")
        need(_finite(self.weight_decay) and self.weight_decay >= 0,
             f"weight_decay must be >= 0, got {self.weight_decay!r}")
        need(self.grad_clip is None or (_finite(self.grad_clip) and self.grad_clip > 0),
             f"grad_clip must be None or > 0, got {self.grad_clip!r}")
        for name in ("log_every", "checkpoint_every", "keep_checkpoints"):
            v = getattr(self, name)
            need(is_int(v) and v >= 1, f"{name} must be an int >= 1, got {v!r}")
        need(is_int(self.image_every) and self.image_every >= 0,
             f"image_every must be an int >= 0 (0: no images), got {self.image_every!r}")
        need(is_int(self.seed) and self.seed >= 0, f"seed must be an int >= 0, got {self.seed!r}")
        need(self.max_minutes is None or (_finite(self.max_minutes) and self.max_minutes > 0),
             f"max_minutes must be None or > 0, got {self.max_minutes!r}")
        need(self.lr_schedule in ("steps", "time"),
             f"lr_schedule must be 'steps' or 'time', got {self.lr_schedule!r}")
        need(self.lr_schedule != "time" or self.max_minutes is not None,
             "lr_schedule 'time' needs max_minutes (the time the decay spans)")
        need(isinstance(self.progress, bool), f"progress must be a bool, got {self.progress!r}")
        for prefix, mult in (self.param_groups or {}).items():
            need(_finite(mult) and mult >= 0,
                 f"param_groups[{prefix!r}] must be a multiplier >= 0, got {mult!r}")
        if problems:
            raise ValueError("TrainerConfig: " + "; ".join(problems))

    def to_json(self) -> str:
        """The settings as a JSON object (text)."""
        d = dataclasses.asdict(self)
        d["betas"] = list(self.betas)
        return json.dumps(d, indent=2) + "\n"

    @classmethod
    def from_json(cls, text: str) -> "TrainerConfig":
        """Parse :meth:`to_json` output; missing keys take their defaults, unknown keys or
        bad values raise ``ValueError``."""
        try:
            d = json.loads(text)
        except json.JSONDecodeError as exc:
            raise ValueError(f"TrainerConfig: not valid JSON ({exc})") from None
        if not isinstance(d, dict):
            raise ValueError(f"TrainerConfig: expected a JSON object, got {type(d).__name__}")
        known = {f.name for f in dataclasses.fields(cls)}
        unknown = sorted(set(d) - known)
        if unknown:
            raise ValueError(f"TrainerConfig: unknown keys {unknown}; known: {sorted(known)}")
        try:
            return cls(**d)
        except TypeError as exc:
            raise ValueError(f"TrainerConfig: {exc}") from None


def _finite(v) -> bool:
    return isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v)
