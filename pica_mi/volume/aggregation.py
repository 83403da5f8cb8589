"""Multi-view feature aggregation f_X (PVA section 3.3).

- ``concat`` (3.3.1): ``[f^(1), ..., f^(n)]`` for a fixed number of views;
- ``mean`` (PIFu): ``(1/n) sum_i f^(i)``;
- ``camera_summarized`` (3.3.2, eqs. 9-10): ``(1/n) sum_i N_cf(f^(i), c_i)`` with ``c_i`` the
  camera's rotation quaternion and position (:func:`pica_mi.volume.cameras.camera_code`), for
  any number of views. With ``residual`` N_cf has a skip connection,
  ``f'^(i) = f^(i) + MLP(f^(i), c_i)`` (d' = d), and its output layer starts at zero: training
  starts from mean pooling and N_cf learns only the camera-dependent correction, so a narrow
  N_cf no longer has to carry every feature channel through its ReLUs. With ``cf_depth``
  (an extension, not in the paper) N_cf also reads z_i, X's depth along view i's axis relative
  to the volume centre: the camera alone does not tell N_cf whether X lies in front of the
  surface view i sees at X's projection or behind it, hidden from that view.

Dr.Jit (one point per lane, a forward and its hand-written adjoint for the fused path; the
forward alone is differentiable by Dr.Jit's AD too) and PyTorch versions.
"""
from __future__ import annotations

import torch

from pica_mi.volume.mlp import MLPSpec, torch_forward
from pica_mi.volume.mlp import backward as mlp_backward
from pica_mi.volume.mlp import forward as mlp_forward


def aggregate_drjit(mode: str, feats: list, cams: list, w, cf_spec: MLPSpec | None,
                    cf_offset: int = 0, keep: bool = False, cf_net=None,
                    residual: bool = False):
    """``feats`` n lists of C Floats (per view), ``cams`` n lists of N_cf's other inputs (7
    camera scalars, and the point's depth with ``cf_depth``). Returns
    (f_X as a list of Floats, saved per view for :func:`aggregate_backward`). ``cf_net``
    optionally evaluates N_cf instead of plain arithmetic (cooperative vectors); ``residual``
    adds each view's feature to N_cf's output."""
    n = len(feats)
    if mode == "concat":
        return [v for f in feats for v in f], None
    if mode == "mean":
        return [sum(f[c] for f in feats) * (1.0 / n) for c in range(len(feats[0]))], None
    outs, saved = [], []
    for f, cam in zip(feats, cams):
        if cf_net is not None:
            o, s = cf_net(list(f) + list(cam)), None
        else:
            o, s = mlp_forward(w, list(f) + list(cam), cf_spec, cf_offset, keep)
        if residual:
            o = [a + b for a, b in zip(f, o)]
        outs.append(o)
        saved.append(s)
    return [sum(o[c] for o in outs) * (1.0 / n) for c in range(cf_spec.n_out)], saved


def aggregate_backward(mode: str, grad_f: list, saved, w, acc: list, cf_spec: MLPSpec | None,
                       cf_offset: int, n_views: int, channels: int,
                       residual: bool = False) -> list:
    """Adjoint of :func:`aggregate_drjit`: dL/df^(i) per view (n lists of C Floats); N_cf's
    weight gradients go to ``acc``."""
    if mode == "concat":
        return [grad_f[v * channels:(v + 1) * channels] for v in range(n_views)]
    scale = 1.0 / n_views
    g = [v * scale for v in grad_f]
    if mode == "mean":
        return [list(g) for _ in range(n_views)]
    need = [True] * channels + [False] * (cf_spec.n_in - channels)
    per_view = [mlp_backward(w, s, g, acc, cf_spec, cf_offset, need)[:channels] for s in saved]
    if residual:
        per_view = [[a + b for a, b in zip(v, g)] for v in per_view]
    return per_view


def aggregate_torch(mode: str, f: torch.Tensor, cams: torch.Tensor | None,
                    cf_flat: torch.Tensor | None, cf_spec: MLPSpec | None,
                    residual: bool = False, depths: torch.Tensor | None = None) -> torch.Tensor:
    """f (N, n, C) sampled features, cams (n, 7), ``cf_flat`` N_cf's flat weights, ``depths``
    (N, n) the points' depths for ``cf_depth`` -> (N, d')."""
    N, n, C = f.shape
    if mode == "concat":
        return f.reshape(N, n * C)
    if mode == "mean":
        return f.mean(1)
    parts = [f, cams[None].expand(N, n, cams.shape[1])]
    if depths is not None:
        parts.append(depths[..., None])
    x = torch.cat(parts, 2).reshape(N * n, -1)
    out = torch_forward(cf_flat, cf_spec, x).reshape(N, n, -1)
    return (f + out if residual else out).mean(1)
