"""Tiny ``prior`` corpora for the prior's tests."""
from __future__ import annotations


def make_prior_corpus(folder, ict_dir, n_identities: int, n_cameras: int = 5, size: int = 24,
                      segments=("E001_neutral", "V001_aa"), spp: int = 2):
    """A ``synth --preset prior`` corpus of ``n_identities`` ICT people, ``n_cameras`` cameras,
    ``size`` x ``size`` pixels and the named expressions of
    :func:`pica_mi.synth.presets.prior_segments`; returns its folder."""
    from pica_mi.synth.presets import preset, prior_segments
    from pica_mi.synth.synthesize import synthesize

    table = prior_segments()
    cfg = preset("prior", head=str(ict_dir), n_identities=n_identities, n_cameras=n_cameras,
                 width=size, height=size, spp=spp, albedo_size=64, unwrap_size=32,
                 coarse_vertices=400, hair_volume=False,
                 segments={k: table[k] for k in segments})
    return synthesize(cfg, folder, progress=False)
