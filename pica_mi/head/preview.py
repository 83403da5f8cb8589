"""Quick-look PNG of a head model: an orthographic z-buffer rasterizer in numpy (smooth-shaded,
vertex colours from the parts) showing front and side views of a few expressions.

``python -m pica_mi.head.preview SPEC OUT.png`` previews ``load_head(SPEC)``.
"""
from __future__ import annotations

import sys
from pathlib import Path

import numpy as np

from .model import HeadModel

__all__ = ["preview_png", "render_view", "part_colors", "vertex_normals",
           "procedural_preview_texture"]

# (part, RGB) painted in this order, later ones on top.
_PART_COLORS = (
    ("face", (0.86, 0.68, 0.58)),
    ("head_and_neck", (0.86, 0.68, 0.58)),
    ("neck", (0.80, 0.63, 0.54)),
    ("hair", (0.38, 0.27, 0.20)),
    ("brows", (0.30, 0.20, 0.14)),
    ("lips", (0.72, 0.40, 0.40)),
    ("mouth_interior", (0.25, 0.05, 0.06)),
    ("mouth_socket", (0.45, 0.12, 0.12)),
    ("gums_and_tongue", (0.70, 0.30, 0.32)),
    ("teeth", (0.95, 0.93, 0.85)),
    ("eyeball_left", (0.95, 0.95, 0.95)),
    ("eyeball_right", (0.95, 0.95, 0.95)),
    ("iris_L", (0.25, 0.35, 0.55)),
    ("iris_R", (0.25, 0.35, 0.55)),
)
_HIDDEN_PARTS = ("eye_occlusion_left", "eye_occlusion_right", "lacrimal_fluid_left",
                 "lacrimal_fluid_right", "eye_blend_left", "eye_blend_right")

_VIEWS = {
    # name: (screen-x axis, screen-y axis, towards-viewer axis)
    "front": ((1, 0, 0), (0, 1, 0), (0, 0, 1)),
    "side": ((0, 0, 1), (0, 1, 0), (-1, 0, 0)),   # seen from the subject's right (-X)
    "three_quarter": ((0.7071, 0, 0.7071), (0, 1, 0), (-0.7071, 0, 0.7071)),
    "top": ((1, 0, 0), (0, 0, -1), (0, 1, 0)),
    "bottom": ((1, 0, 0), (0, 0, 1), (0, -1, 0)),
}


def vertex_normals(vertices: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """(V, 3) area-weighted unit vertex normals."""
    v = np.asarray(vertices, np.float64)
    tri = v[faces]
    fn = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    n = np.zeros_like(v)
    for k in range(3):
        np.add.at(n, faces[:, k], fn)
    return n / np.maximum(np.linalg.norm(n, axis=1, keepdims=True), 1e-12)


def part_colors(head: HeadModel) -> np.ndarray:
    """(V, 3) float RGB from the parts the model has (unknown parts stay skin coloured)."""
    col = np.tile(np.array([0.86, 0.68, 0.58]), (head.num_vertices, 1))
    for name, rgb in _PART_COLORS:
        if name in head.parts:
            col[head.parts[name]] = rgb
    return col


def _rasterize(p: np.ndarray, depth: np.ndarray, faces: np.ndarray, h: int, w: int):
    """Z-buffer: p (V, 2) pixel coordinates, depth (V,) larger = nearer. Returns per-pixel
    triangle id (h*w,) (-1 = background) and barycentrics (h*w, 3)."""
    tri = p[faces]                                   # (F, 3, 2)
    lo = np.floor(tri.min(axis=1)).astype(np.int64)
    hi = np.ceil(tri.max(axis=1)).astype(np.int64)
    size = (hi - lo).max(axis=1) + 1
    ok = (hi[:, 0] >= 0) & (hi[:, 1] >= 0) & (lo[:, 0] < w) & (lo[:, 1] < h)
    best_d = np.full(h * w, -np.inf)
    best_t = np.full(h * w, -1, np.int64)
    best_b = np.zeros((h * w, 3))
    bucket = np.ceil(np.log2(np.maximum(size, 1))).astype(int)
    for b in np.unique(bucket[ok]):
        ids = np.flatnonzero(ok & (bucket == b))
        k = 2 ** int(b)
        for chunk in np.array_split(ids, max(1, ids.size * k * k // 2_000_000 + 1)):
            oy, ox = np.mgrid[0:k, 0:k]
            px = lo[chunk, 0:1] + ox.ravel()[None]          # (n, k*k)
            py = lo[chunk, 1:2] + oy.ravel()[None]
            a, bb, c = tri[chunk, 0], tri[chunk, 1], tri[chunk, 2]
            cx, cy = px + 0.5, py + 0.5
            area = ((bb[:, 0] - a[:, 0]) * (c[:, 1] - a[:, 1])
                    - (bb[:, 1] - a[:, 1]) * (c[:, 0] - a[:, 0]))[:, None]
            w0 = ((bb[:, 0:1] - cx) * (c[:, 1:2] - cy) - (bb[:, 1:2] - cy) * (c[:, 0:1] - cx))
            w1 = ((c[:, 0:1] - cx) * (a[:, 1:2] - cy) - (c[:, 1:2] - cy) * (a[:, 0:1] - cx))
            with np.errstate(divide="ignore", invalid="ignore"):
                l0, l1 = w0 / area, w1 / area
            l2 = 1 - l0 - l1
            inside = ((l0 >= 0) & (l1 >= 0) & (l2 >= 0) & (np.abs(area) > 1e-12)
                      & (px >= 0) & (py >= 0) & (px < w) & (py < h))
            if not inside.any():
                continue
            r, cidx = np.nonzero(inside)
            t = chunk[r]
            bary = np.stack([l0[r, cidx], l1[r, cidx], l2[r, cidx]], axis=1)
            d = (bary * depth[faces[t]]).sum(axis=1)
            pix = py[r, cidx] * w + px[r, cidx]
            order = np.lexsort((-d, pix))
            pix, d, t, bary = pix[order], d[order], t[order], bary[order]
            first = np.ones(pix.size, bool)
            first[1:] = pix[1:] != pix[:-1]
            pix, d, t, bary = pix[first], d[first], t[first], bary[first]
            better = d > best_d[pix]
            pix, d, t, bary = pix[better], d[better], t[better], bary[better]
            best_d[pix], best_t[pix], best_b[pix] = d, t, bary
    return best_t, best_b


def render_view(vertices: np.ndarray, faces: np.ndarray, view: str = "front",
                size: int = 384, colors: np.ndarray | None = None,
                extent: tuple[float, float, float, float] | None = None,
                texture: np.ndarray | None = None, uvs: np.ndarray | None = None,
                face_uvs: np.ndarray | None = None) -> np.ndarray:
    """(size, size, 3) float image of the mesh, orthographic, smooth-shaded.

    vertices (V, 3); faces (F, 3); colors (V, 3) or None; extent (x0, x1, y0, y1) in the
    view's screen axes (mm), default the mesh's bounds plus 5 %; texture (H, W, 3) sampled
    (nearest) at uvs (T, 2) / face_uvs (F, 3) instead of the vertex colours.
    """
    ax, ay, az = (np.array(a, np.float64) for a in _VIEWS[view])
    v = np.asarray(vertices, np.float64)
    sx, sy, sz = v @ ax, v @ ay, v @ az
    if extent is None:
        c = np.array([(sx.min() + sx.max()) / 2, (sy.min() + sy.max()) / 2])
        half = 0.55 * max(np.ptp(sx), np.ptp(sy))
        extent = (c[0] - half, c[0] + half, c[1] - half, c[1] + half)
    x0, x1, y0, y1 = extent
    scale = size / max(x1 - x0, y1 - y0)
    p = np.stack([(sx - x0) * scale, (y1 - sy) * scale], axis=1)
    t, bary = _rasterize(p, sz, faces, size, size)
    n = vertex_normals(v, faces)
    if colors is None:
        colors = np.full((v.shape[0], 3), 0.8)
    img = np.ones((size * size, 3))
    hit = t >= 0
    fv = faces[t[hit]]
    b = bary[hit][..., None]
    nrm = (b * n[fv]).sum(axis=1)
    nrm /= np.maximum(np.linalg.norm(nrm, axis=1, keepdims=True), 1e-12)
    if texture is not None:
        uv = (b * uvs[face_uvs[t[hit]]]).sum(axis=1)
        th, tw = texture.shape[:2]
        col = texture[np.clip(((1 - uv[:, 1]) * th).astype(int), 0, th - 1),
                      np.clip((uv[:, 0] * tw).astype(int), 0, tw - 1), :3]
    else:
        col = (b * colors[fv]).sum(axis=1)
    light = np.array([0.35, 0.45, 0.82])
    light = light[0] * ax + light[1] * ay + light[2] * az
    light /= np.linalg.norm(light)
    lam = np.clip(nrm @ light, 0, 1)
    img[hit] = col * (0.25 + 0.75 * lam[:, None])
    return img.reshape(size, size, 3).clip(0, 1)


def _present(head: HeadModel, names: list[str]) -> dict[str, float]:
    return {n: 1.0 for n in names if n in head.expression_names}


def procedural_preview_texture(size: int = 1024) -> np.ndarray:
    """(size, size, 3) float albedo for the procedural head painted from its UV masks."""
    from .procedural import procedural_uv_masks

    m = procedural_uv_masks(size)
    img = np.empty((size, size, 3))
    img[:] = (0.86, 0.68, 0.58)

    def paint(mask, rgb):
        img[:] = img * (1 - mask[..., None]) + np.asarray(rgb) * mask[..., None]

    paint(m["hair"], (0.36, 0.25, 0.18))
    paint(m["brows"], (0.28, 0.18, 0.12))
    paint(m["lips"], (0.74, 0.44, 0.43))
    paint(m["mouth_interior"], (0.28, 0.06, 0.07))
    for tag in ("L", "R"):
        paint(m[f"eye_{tag}"], (0.93, 0.92, 0.90))
        paint(m[f"iris_{tag}"], (0.30, 0.40, 0.55))
    return img


def preview_png(head: HeadModel, path: str | Path, size: int = 320,
                expressions: list[tuple[str, dict[str, float]]] | None = None,
                views: tuple[str, ...] = ("front", "three_quarter", "side"),
                texture: np.ndarray | None = None) -> Path:
    """Save a grid: one row per expression (default neutral, jawOpen, both eyeBlinks, both
    mouthSmiles, brows up, where the model has them), one column per view.

    texture: (H, W, 3) albedo in the head's UV space; default the painted procedural texture
    for procedural heads, part colours otherwise."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    if expressions is None:
        expressions = [("neutral", {})]
        for label, names in (("jawOpen", ["jawOpen"]),
                             ("eyeBlink_L+R", ["eyeBlink_L", "eyeBlink_R"]),
                             ("mouthSmile_L+R", ["mouthSmile_L", "mouthSmile_R"]),
                             ("brows up", ["browInnerUp", "browInnerUp_L", "browInnerUp_R",
                                           "browOuterUp_L", "browOuterUp_R"])):
            w = _present(head, names)
            if w:
                expressions.append((label, w))
    keep = ~head.part_vertex_mask([p for p in _HIDDEN_PARTS if p in head.parts])
    keep_f = keep[head.faces].all(axis=1)
    faces = head.faces[keep_f]
    colors = part_colors(head)
    if texture is None and head.name.startswith("procedural"):
        texture = procedural_preview_texture()
    neutral = head.shape()
    extents = {}
    for view in views:
        ax, ay, _ = (np.array(a, np.float64) for a in _VIEWS[view])
        sx, sy = neutral @ ax, neutral @ ay
        c = ((sx.min() + sx.max()) / 2, (sy.min() + sy.max()) / 2)
        half = 0.55 * max(np.ptp(sx), np.ptp(sy))
        extents[view] = (c[0] - half, c[0] + half, c[1] - half, c[1] + half)
    fig, axes = plt.subplots(len(expressions), len(views),
                             figsize=(3 * len(views), 3 * len(expressions)), squeeze=False)
    for r, (label, weights) in enumerate(expressions):
        verts = head.shape(expression=weights)
        for c, view in enumerate(views):
            axes[r, c].imshow(render_view(verts, faces, view, size, colors, extents[view],
                                          texture, head.uvs, head.face_uvs[keep_f]))
            axes[r, c].set_axis_off()
            axes[r, c].set_title(f"{label} / {view}", fontsize=8)
    fig.suptitle(head.summary(), fontsize=7)
    fig.tight_layout()
    path = Path(path)
    fig.savefig(path, dpi=100)
    plt.close(fig)
    return path


def _main(argv: list[str]) -> int:
    if len(argv) != 2:
        print("usage: python -m pica_mi.head.preview SPEC OUT.png", file=sys.stderr)
        return 2
    from . import load_head

    print(preview_png(load_head(argv[0]), argv[1]))
    return 0


if __name__ == "__main__":
    raise SystemExit(_main(sys.argv[1:]))
