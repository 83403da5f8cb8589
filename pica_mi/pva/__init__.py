"""PVA, Pixel-aligned Volumetric Avatars (Raj et al. 2021): the volumetric core.

| piece | where |
|---|---|
| configurations (``paper()`` / ``small()``): field, cNeRF field, volume | ``config.py`` |
| the field interface (what the integrator evaluates; generic and fused backward) | ``field.py`` |
| positional encoding phi (eq. 2) | ``encoding.py`` |
| MLPs: torch parameters, plain Dr.Jit arithmetic with a hand-written adjoint, cooperative vectors | ``mlp.py`` |
| projection into the conditioning views, bilinear feature lookup, N (eqs. 2-4) | ``pixel_aligned.py`` |
| multi-view aggregation: concat, mean, camera-summarized N_cf (eqs. 9-10) | ``aggregation.py`` |
| second field kind: NeRF on a global code (cNeRF, section 4.2) | ``global_code.py`` |
| cameras relative to the head pose, the volume frame, camera codes | ``cameras.py`` |
| ray span in the unit cube, stratified seeded samples | ``sampling.py`` |
| ray marching, I_rgb / I_alpha (eqs. 6-8), background (eq. 11), gain / bias (3.5), replay backward | ``plugins/volume_integrator.py`` (``pica_volume``) |
| torch -> Mitsuba bridge (one ``dr.wrap`` per render, a scene per batch element) | ``renderer.py`` |
| plain PyTorch reference of the fields and the renderer | ``reference_torch.py`` |

Training and evaluation (section 4.1):

| piece | where |
|---|---|
| feature extractor N_feat (shallow encoder-decoder; U-Net / hourglass to re-check the choice), cNeRF's image encoder, background model (inpainted initial estimate + learned residual N_bg), per-camera gain and bias | ``networks.py`` |
| corpus, splits (unseen identities, held-out cameras and segments, conditioning pool), samples, background estimates | ``datamanager.py`` |
| the model, a training step (16 x 16 grid, one ray per cell, L2), predictions | ``method.py`` |
| run folders, evaluation | ``run.py`` |
| Table 1 and the views ablation | ``report.py`` |
| run configuration (``small`` / ``paper``, pva or cnerf) | ``config.py`` ``PVARunConfig`` |
"""
