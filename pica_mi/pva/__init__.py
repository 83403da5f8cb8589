"""PVA, Pixel-aligned Volumetric Avatars (Raj et al. 2021), and its cNeRF baseline.

The volumetric core (fields, aggregation, MLPs, encoding, sampling, cameras, the renderer and
its PyTorch reference) is the shared package :mod:`pica_mi.volume`; the march is
``plugins/volume_integrator.py`` (``pica_volume``). What is PVA's own (section 4.1):

| piece | where |
|---|---|
| run configuration (``small`` / ``paper``, pva or cnerf): frozen, built by ``replace`` | ``config.py`` ``PVARunConfig`` |
| feature extractor N_feat (shallow encoder-decoder; U-Net / hourglass to re-check the choice), cNeRF's image encoder (pooled or flattened), background model (inpainted initial estimate + learned residual N_bg), per-camera gain and bias | ``networks.py`` |
| corpus, splits (unseen identities, held-out cameras over the yaw range and segments, conditioning pool), samples, background estimates | ``datamanager.py`` |
| the colour of cameras training never saw, from their plates | ``colour.py`` |
| the model (its model kinds: which field kind and which conditioning network), a training step (16 x 16 grid, one ray per cell, L2 on sRGB), predictions | ``method.py`` |
| run folders, evaluation | ``run.py`` |
| ``pica-mi render pva`` | ``render.py`` |
| Table 1, the views ablation, person-level statistics, the best cNeRF | ``report.py`` |
| the registry entry | ``spec.py`` |
"""
