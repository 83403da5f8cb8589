"""Texture-space (UV) rasterization of a triangle mesh, and dilation of texture borders.

Convention (the one of OpenGL and of Mitsuba's ``bitmap`` texture): texture coordinate ``v = 0``
is the *bottom* of the image and ``v = 1`` its *top*, so image row 0 holds ``v`` close to 1. The
texel in row ``i``, column ``j`` of an ``S x S`` texture has its centre at::

    u = (j + 0.5) / S,    v = 1 - (i + 0.5) / S

A texel belongs to a triangle when its centre lies inside the triangle's UV footprint (up to a
tiny epsilon, so that texels on a shared edge are never dropped by both neighbours). Texels that
no triangle covers have ``face_index == -1``. UV coordinates outside ``[0, 1]`` (UDIM tiles other
than the first, for instance) simply fall outside the texture and are ignored.

:func:`rasterize_uv` is pure, vectorized numpy: every triangle's texel bounding box is split into
rows, and the rows of all triangles are processed in chunks of about a million candidate texels,
each chunk testing all its texels at once (no padding between triangles of different sizes).
Well under a second for 512 x 512 on the 52k-triangle ICT head; the cost grows with the number of
texels covered (about S^2, times the UV overlap).
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

__all__ = ["UVRaster", "rasterize_uv", "texel_uv", "dilate"]

# Barycentric tolerance: a texel centre counts as inside when every barycentric is >= -EPS.
_EPS = 1e-6
# A texel counts towards ``coverage`` only when strictly inside (not on a shared edge).
_STRICT = 1e-4
# Candidate texels tested per chunk (memory ~ 100 bytes each).
_CHUNK_TEXELS = 1 << 20


@dataclass
class UVRaster:
    """Which triangle covers every texel of a square texture, and where inside it.

    Attributes:
        face_index: ``(S, S) int32``, index of the covering triangle, ``-1`` where there is none.
        barycentric: ``(S, S, 3) float32`` barycentric coordinates of the texel centre with
            respect to the triangle's three corners (rows of ``faces`` / ``face_uvs``); they sum
            to 1 on covered texels and are 0 elsewhere.
        size: ``S``.
        coverage: ``(S, S) int32`` number of triangles whose UV footprint contains the texel
            centre strictly (shared edges do not count twice); above 1 where UV charts overlap,
            i.e. where several surfaces would share one texel. ``None`` if not computed.
    """

    face_index: np.ndarray
    barycentric: np.ndarray
    size: int
    coverage: np.ndarray | None = None

    @property
    def overlap_fraction(self) -> float:
        """Fraction of the covered texels that more than one triangle claims (0 if unknown)."""
        if self.coverage is None:
            return 0.0
        n = int(self.valid.sum())
        return float((self.coverage > 1).sum()) / n if n else 0.0

    @property
    def valid(self) -> np.ndarray:
        """``(S, S) bool``: texels covered by some triangle."""
        return self.face_index >= 0

    def interpolate(self, values: np.ndarray, faces: np.ndarray) -> np.ndarray:
        """Interpolate a per-vertex attribute at the texel centres.

        Args:
            values: ``(V, C)`` (or ``(V,)``) attribute per vertex, e.g. 3D positions.
            faces: ``(F, 3)`` vertex indices of the triangles that were rasterized (the same
                triangle order as the ``face_uvs`` given to :func:`rasterize_uv`). Passing
                ``face_uvs`` itself interpolates a per-UV attribute instead.

        Returns:
            ``(S, S, C)`` (or ``(S, S)``) array, in ``values``' float dtype (float32 for
            integer/bool inputs), zero on texels that no triangle covers.
        """
        values = np.asarray(values)
        faces = np.asarray(faces)
        squeeze = values.ndim == 1
        if squeeze:
            values = values[:, None]
        dtype = values.dtype if np.issubdtype(values.dtype, np.floating) else np.float32
        S = self.size
        out = np.zeros((S, S, values.shape[1]), dtype=dtype)
        valid = self.valid
        fi = self.face_index[valid]
        bary = self.barycentric[valid].astype(np.float64)
        corners = faces[fi]  # (N, 3)
        acc = np.zeros((fi.shape[0], values.shape[1]), dtype=np.float64)
        for k in range(3):
            acc += bary[:, k : k + 1] * values[corners[:, k]]
        out[valid] = acc.astype(dtype)
        return out[..., 0] if squeeze else out


def texel_uv(size: int) -> np.ndarray:
    """``(S, S, 2) float32`` UV coordinates of the texel centres (row 0 is ``v`` close to 1)."""
    c = (np.arange(size, dtype=np.float64) + 0.5) / size
    u, v = np.meshgrid(c, 1.0 - c, indexing="xy")
    return np.stack([u, v], axis=-1).astype(np.float32)


def rasterize_uv(uvs: np.ndarray, face_uvs: np.ndarray, size: int) -> UVRaster:
    """Rasterize triangles in texture space.

    Args:
        uvs: ``(T, 2)`` texture coordinates (``u`` right, ``v`` up, see the module docstring).
        face_uvs: ``(F, 3)`` per-corner indices into ``uvs``.
        size: texture resolution ``S`` (the texture is ``S x S``).

    Returns:
        A :class:`UVRaster`. Where UV triangles overlap, the texel goes to the triangle that
        contains its centre most deeply (largest smallest barycentric); degenerate (zero-area) UV
        triangles cover nothing.
    """
    size = int(size)
    if size <= 0:
        raise ValueError(f"size must be positive, got {size}")
    uvs = np.asarray(uvs, dtype=np.float64)
    face_uvs = np.asarray(face_uvs, dtype=np.int64)
    if uvs.ndim != 2 or uvs.shape[1] != 2:
        raise ValueError(f"uvs must be (T, 2), got {uvs.shape}")
    if face_uvs.ndim != 2 or face_uvs.shape[1] != 3:
        raise ValueError(f"face_uvs must be (F, 3), got {face_uvs.shape}")
    S = size
    n_tex = S * S
    best_face = np.full(n_tex, -1, dtype=np.int64)
    best_score = np.full(n_tex, -np.inf, dtype=np.float64)
    best_bary = np.zeros((n_tex, 3), dtype=np.float64)
    coverage = np.zeros(n_tex, dtype=np.int32)

    if face_uvs.shape[0] > 0:
        # Continuous texel coordinates: texel (i, j) has its centre at (x, y) = (j, i).
        px = uvs[:, 0] * S - 0.5
        py = (1.0 - uvs[:, 1]) * S - 0.5
        x = px[face_uvs]  # (F, 3)
        y = py[face_uvs]
        area = (x[:, 1] - x[:, 0]) * (y[:, 2] - y[:, 0]) - (x[:, 2] - x[:, 0]) * (y[:, 1] - y[:, 0])
        slack = 1e-4  # in texels, so that centres on the box boundary are tested
        with np.errstate(invalid="ignore"):
            jmin = np.clip(np.ceil(x.min(1) - slack), 0, S - 1)
            jmax = np.clip(np.floor(x.max(1) + slack), -1, S - 1)
            imin = np.clip(np.ceil(y.min(1) - slack), 0, S - 1)
            imax = np.clip(np.floor(y.max(1) + slack), -1, S - 1)
        keep = np.isfinite(area) & (np.abs(area) > 1e-12) & np.isfinite(jmin + jmax + imin + imax)
        keep &= (jmax >= jmin) & (imax >= imin)
        # Boxes entirely outside the texture (other UDIM tiles) were clipped onto its border.
        keep &= (x.max(1) >= -slack) & (x.min(1) <= S - 1 + slack)
        keep &= (y.max(1) >= -slack) & (y.min(1) <= S - 1 + slack)
        ids = np.nonzero(keep)[0]
        jmin_k = jmin[ids].astype(np.int64)
        imin_k = imin[ids].astype(np.int64)
        w = jmax[ids].astype(np.int64) - jmin_k + 1
        h = imax[ids].astype(np.int64) - imin_k + 1
        # Barycentric b_k = c_k + gx_k * col + gy_k * row (affine per triangle, either winding).
        A = area[ids]
        coef = np.empty((ids.shape[0], 3, 3), dtype=np.float64)  # [tri, k, (const, gx, gy)]
        for k in range(3):
            a_, b_ = (k + 1) % 3, (k + 2) % 3
            xa, ya, xb, yb = x[ids, a_], y[ids, a_], x[ids, b_], y[ids, b_]
            # Edge function of (a, b) at p: (xa - px)(yb - py) - (xb - px)(ya - py)
            coef[:, k, 0] = (xa * yb - xb * ya) / A
            coef[:, k, 1] = (ya - yb) / A
            coef[:, k, 2] = (xb - xa) / A
        # One work item per (triangle, bounding-box row); no padding between triangles.
        item_tri = np.repeat(np.arange(ids.shape[0]), h)
        first_item = np.cumsum(h) - h
        item_row = imin_k[item_tri] + (np.arange(item_tri.shape[0]) - first_item[item_tri])
        item_len = w[item_tri]
        ends = np.cumsum(item_len)
        start = 0
        n_items = item_tri.shape[0]
        done = 0
        while start < n_items:
            stop = int(np.searchsorted(ends, done + _CHUNK_TEXELS, side="right"))
            stop = max(stop, start + 1)
            _raster_items(
                item_tri[start:stop], item_row[start:stop], item_len[start:stop], jmin_k, coef,
                ids, S, best_face, best_score, best_bary, coverage,
            )
            done = int(ends[stop - 1])
            start = stop

    face_index = best_face.reshape(S, S).astype(np.int32)
    bary = best_bary.reshape(S, S, 3).astype(np.float32)
    return UVRaster(face_index=face_index, barycentric=bary, size=S,
                    coverage=coverage.reshape(S, S))


def _raster_items(item_tri, item_row, item_len, jmin, coef, ids, S,
                  best_face, best_score, best_bary, coverage) -> None:
    # Per item (one row of one triangle's box): b_k = base_k + gx_k * (col - jmin).
    rowf = item_row.astype(np.float64)
    j0 = jmin[item_tri]
    c = coef[item_tri]  # (items, 3, 3)
    base0 = c[:, 0, 0] + c[:, 0, 1] * j0 + c[:, 0, 2] * rowf
    base1 = c[:, 1, 0] + c[:, 1, 1] * j0 + c[:, 1, 2] * rowf
    n = int(item_len.sum())
    first = np.cumsum(item_len) - item_len
    local = np.arange(n) - np.repeat(first, item_len)
    localf = local.astype(np.float64)
    b0 = np.repeat(base0, item_len) + np.repeat(c[:, 0, 1], item_len) * localf
    b1 = np.repeat(base1, item_len) + np.repeat(c[:, 1, 1], item_len) * localf
    b2 = 1.0 - b0 - b1
    score = np.minimum(np.minimum(b0, b1), b2)
    inside = score >= -_EPS
    if not inside.any():
        return
    idx = np.nonzero(inside)[0]
    item = np.repeat(np.arange(item_len.shape[0]), item_len)[idx]
    flat = item_row[item] * S + j0[item] + local[idx]
    sc = score[idx]
    tri = ids[item_tri[item]]
    bb = np.stack([b0[idx], b1[idx], b2[idx]], axis=1)
    np.add.at(coverage, flat[sc > _STRICT], 1)
    # Keep, per texel, the candidate with the highest score (ties: the highest candidate
    # number), including the winners of earlier chunks.
    np.maximum.at(best_score, flat, sc)
    win = np.nonzero(sc >= best_score[flat])[0]
    pick = np.full(best_score.shape[0], -1, dtype=np.int64)
    np.maximum.at(pick, flat[win], win)
    sel = pick[flat[win]]
    sel = np.unique(sel)
    fsel = flat[sel]
    best_face[fsel] = tri[sel]
    best_bary[fsel] = bb[sel]


def dilate(texture: np.ndarray, valid: np.ndarray, iterations: int | None = 8,
           return_valid: bool = False):
    """Push valid texels outwards into the invalid ones (hides seams under bilinear/mip filtering).

    Each iteration gives every invalid texel that has at least one valid 8-neighbour the mean of
    those neighbours, and marks it valid. ``iterations=None`` (or a negative number) keeps going
    until no invalid texel is left: a few averaging rings as above, then every remaining texel
    takes the value of its nearest valid texel.

    Args:
        texture: ``(S, S, C)`` or ``(S, S)`` array.
        valid: ``(S, S) bool``, texels holding real data.
        iterations: number of one-texel rings to fill, or ``None`` for all.
        return_valid: also return the grown validity mask.

    Returns:
        The dilated texture (a new array, same dtype), and the new mask if ``return_valid``.
    """
    tex = np.asarray(texture)
    valid = np.asarray(valid, dtype=bool)
    squeeze = tex.ndim == 2
    if squeeze:
        tex = tex[..., None]
    if tex.shape[:2] != valid.shape:
        raise ValueError(f"texture {tex.shape[:2]} and valid {valid.shape} differ in size")
    out = tex.astype(np.float64, copy=True)
    out[~valid] = 0.0
    cur = valid.copy()
    fill_all = iterations is None or iterations < 0
    n_iter = 16 if fill_all else int(iterations)
    H, W = cur.shape
    for _ in range(n_iter):
        if cur.all():
            break
        m = cur.astype(np.float64)
        pm = np.pad(m, 1)
        pt = np.pad(out * m[..., None], ((1, 1), (1, 1), (0, 0)))
        cnt = np.zeros((H, W), dtype=np.float64)
        acc = np.zeros_like(out)
        for di in (-1, 0, 1):
            for dj in (-1, 0, 1):
                if di == 0 and dj == 0:
                    continue
                cnt += pm[1 + di : 1 + di + H, 1 + dj : 1 + dj + W]
                acc += pt[1 + di : 1 + di + H, 1 + dj : 1 + dj + W]
        grow = (~cur) & (cnt > 0)
        if not grow.any():
            break
        out[grow] = acc[grow] / cnt[grow][:, None]
        cur = cur | grow
    if fill_all and not cur.all() and cur.any():
        from scipy.ndimage import distance_transform_edt

        _, (ri, ci) = distance_transform_edt(~cur, return_indices=True)
        out = out[ri, ci]
        cur = np.ones_like(cur)
    out = out.astype(tex.dtype if np.issubdtype(tex.dtype, np.floating) else np.float32)
    if squeeze:
        out = out[..., 0]
    return (out, cur) if return_valid else out
