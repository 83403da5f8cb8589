"""A tiny synthetic PiCA capture (6 cameras of 40 x 40, three segments of two frames)."""
from __future__ import annotations

import pytest


@pytest.fixture(scope="session")
def tiny_capture(tmp_path_factory, variant_name):
    from pica_mi.synth.synthesize import synthesize
    from pica_mi.synth.presets import preset

    cfg = preset("pica", n_cameras=6, width=40, height=40, spp=2, frames_per_segment=2,
                 albedo_size=64, unwrap_size=64, coarse_vertices=500,
                 segments={"E001_neutral": {}, "E002_jaw_open": {"jawOpen": 1.0},
                           "E003_smile": {"mouthSmile_L": 1.0, "mouthSmile_R": 1.0}})
    return synthesize(cfg, tmp_path_factory.mktemp("pica") / "cap", progress=False)
