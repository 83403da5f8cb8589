"""One entry point for every synthetic capture: :func:`synthesize` hands a configuration to
the synthesizer of its kind, the multi-view capture stage (:mod:`pica_mi.synth.capture_stage`:
the ``pica``, ``pva`` and ``monocular`` presets) or the talking heads
(:mod:`pica_mi.synth.talking_head`), which builds on the stage."""
from __future__ import annotations

from pathlib import Path

from pica_mi.synth.capture_stage import synthesize_stage
from pica_mi.synth.presets import SynthConfig
from pica_mi.synth.talking_head import synthesize_talking_head

__all__ = ["synthesize"]


def synthesize(cfg: SynthConfig, out: str | Path, progress: bool = True, jobs: int = 1,
               resume: bool = False) -> Path:
    """Render the capture (or corpus) ``cfg`` describes into ``out``; ``jobs`` and ``resume``
    as :func:`~pica_mi.synth.capture_stage.synthesize_stage` takes them (a talking head is
    one person: it resumes frame by frame and renders in one process)."""
    if cfg.talking_head:
        return synthesize_talking_head(cfg, Path(out), progress=progress, resume=resume)
    return synthesize_stage(cfg, out, progress=progress, jobs=jobs, resume=resume)
