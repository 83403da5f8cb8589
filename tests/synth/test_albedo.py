"""Procedural skin albedo (pica_mi.synth.albedo) on an ICT-FaceKit stand-in head and a UV sphere."""
from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import pytest

from pica_mi.head.uvmap import rasterize_uv
from pica_mi.synth.albedo import albedo_from_texels, albedo_params, make_albedo, srgb_preview

ICT_DIR = Path(__file__).resolve().parents[2].parent / "shared/assets/ict-facekit"


@dataclass
class StandInHead:
    """Duck-typed stand-in for pica_mi.head.model.HeadModel (only the attributes albedo uses)."""

    vertices: np.ndarray
    faces: np.ndarray
    uvs: np.ndarray
    face_uvs: np.ndarray
    parts: dict = field(default_factory=dict)
    landmarks: dict = field(default_factory=dict)

    def shape(self, identity=None, expression=None):
        return self.vertices


# ICT parts kept (the transparent overlays - lacrimal fluid, eye blend/occlusion, lashes - are
# dropped) and the atlas cell (u0, v0, scale) each UDIM tile / eyeball goes to.
_ATLAS = {
    "tile0": (0.0, 0.25, 0.75),   # face: most of the texture
    "tile1": (0.75, 0.75, 0.25),  # head_and_neck, mouth socket, eye sockets
    "tile2": (0.75, 0.5, 0.25),   # gums and tongue
    "tile3": (0.75, 0.25, 0.25),  # teeth
    "eyeball_left": (0.0, 0.0, 0.25),
    "eyeball_right": (0.25, 0.0, 0.25),
}
_KEEP = ("face", "head_and_neck", "mouth_socket", "eye_socket_left", "eye_socket_right",
         "gums_and_tongue", "teeth", "eyeball_left", "eyeball_right")


def build_ict_standin(ict_dir: Path = ICT_DIR) -> StandInHead:
    """The ICT-FaceKit neutral head in mm with its UDIM tiles packed into one [0,1]^2 atlas,
    semantic parts and landmarks (the iBUG-68 landmark vertices shipped in vertex_indices.json,
    plus simple geometric picks)."""
    d = np.load(ict_dir / "ict_facekit.npz")
    v = d["vertices"].astype(np.float32) * 10.0  # cm -> mm
    f = d["faces"].astype(np.int64)
    uv = d["uvs"].astype(np.float64)
    fu = d["face_uvs"].astype(np.int64)
    names = [str(n) for n in d["part_names"]]
    ranges = {n: tuple(int(x) for x in r) for n, r in zip(names, d["part_vertex_ranges"])}
    vpart = np.empty(len(v), dtype=np.int64)
    for k, n in enumerate(names):
        a, b = ranges[n]
        vpart[a:b] = k
    fpart = vpart[f[:, 0]]
    keep = np.isin(fpart, [names.index(n) for n in _KEEP])
    # Each ICT eyeball is two shells, an opaque eyeball and a slightly larger transparent cornea
    # shell with the same UVs: keep the inner one only.
    inner_eye = {}
    for eye in ("eyeball_left", "eyeball_right"):
        a, b = ranges[eye]
        outer = _outer_shell(v, f[keep & (fpart == names.index(eye))], a, b)
        keep &= ~np.isin(f[:, 0], outer)
        inner_eye[eye] = np.setdiff1d(np.arange(a, b), outer)
    f, fu, fpart = f[keep], fu[keep], fpart[keep]
    tile = np.floor(uv[fu].mean(1)[:, 0]).astype(np.int64)
    cell_names = np.array([f"tile{t}" for t in tile], dtype=object)
    for eye in ("eyeball_left", "eyeball_right"):
        cell_names[fpart == names.index(eye)] = eye
    cells = list(_ATLAS)
    cell = np.array([cells.index(c) for c in cell_names])
    # New uv per (uv index, cell) pair.
    key = fu * len(cells) + cell[:, None]
    uniq, inv = np.unique(key.ravel(), return_inverse=True)
    src = uv[uniq // len(cells)]
    dst_cell = uniq % len(cells)
    u0 = np.array([_ATLAS[c][0] for c in cells])[dst_cell]
    v0 = np.array([_ATLAS[c][1] for c in cells])[dst_cell]
    sc = np.array([_ATLAS[c][2] for c in cells])[dst_cell]
    tile_of = np.array([int(c[4:]) if c.startswith("tile") else 0 for c in cells])[dst_cell]
    new_uv = np.stack([u0 + sc * (src[:, 0] - tile_of), v0 + sc * src[:, 1]], axis=1)
    new_fu = inv.reshape(-1, 3)

    def rng_of(n):
        a, b = ranges[n]
        return np.arange(a, b)

    info = json.loads((ict_dir / "vertex_indices.json").read_text())
    lm68 = np.array(info["idx_to_landmark_verts"])
    eyeball_l, eyeball_r = inner_eye["eyeball_left"], inner_eye["eyeball_right"]
    face_v = rng_of("face")
    landmarks = {
        "eye_L": int(eyeball_l[np.argmax(v[eyeball_l, 2])]),  # cornea apex, subject's left (+X)
        "eye_R": int(eyeball_r[np.argmax(v[eyeball_r, 2])]),
        "nose_tip": int(lm68[30]),
        "mouth_center": int(lm68[62]),
        "mouth_corner_L": int(lm68[54]),
        "mouth_corner_R": int(lm68[48]),
        "chin": int(lm68[8]),
        "brow_L": int(lm68[24]),
        "brow_R": int(lm68[19]),
    }
    # Forehead: the most forward face vertex 40 mm above the brows, on the midline.
    target_y = v[[landmarks["brow_L"], landmarks["brow_R"]], 1].mean() + 40.0
    cand = face_v[(np.abs(v[face_v, 0]) < 5.0) & (np.abs(v[face_v, 1] - target_y) < 5.0)]
    landmarks["forehead"] = int(cand[np.argmax(v[cand, 2])])

    head_neck = rng_of("head_and_neck")
    chin_y = v[landmarks["chin"], 1]
    skin_v = np.concatenate([face_v, head_neck])
    scalp = skin_v[_is_hair(v[skin_v], v, landmarks)]
    parts = {
        "face": face_v,
        "hair": scalp,
        "neck": np.concatenate([face_v, head_neck])[
            v[np.concatenate([face_v, head_neck]), 1] < chin_y - 10.0],
        "eye_L": eyeball_l,
        "eye_R": eyeball_r,
        "mouth": np.concatenate([rng_of("mouth_socket"), rng_of("gums_and_tongue")]),
        "teeth": rng_of("teeth"),
    }
    return StandInHead(
        vertices=v, faces=f.astype(np.int32), uvs=new_uv.astype(np.float32),
        face_uvs=new_fu.astype(np.int32), parts=parts, landmarks=landmarks,
    )


def _outer_shell(v, faces, a, b):
    """Vertices of the connected component (of faces) whose front reaches furthest in +Z."""
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import connected_components

    n = b - a
    loc = faces - a
    g = coo_matrix((np.ones(loc.size), (loc.ravel(), np.roll(loc, 1, axis=1).ravel())), (n, n))
    _, lab = connected_components(g, directed=False)
    comps = np.unique(lab)
    if len(comps) < 2:
        return np.zeros(0, dtype=np.int64)
    front = [v[a:b][lab == c, 2].max() for c in comps]
    return a + np.nonzero(lab == comps[int(np.argmax(front))])[0]


def _is_hair(p, v, landmarks):
    """Geometric hairline: hair above a height that depends on the azimuth around the head."""
    brow_y = v[[landmarks["brow_L"], landmarks["brow_R"]], 1].mean()
    eye_y = v[[landmarks["eye_L"], landmarks["eye_R"]], 1].mean()
    mouth_y = v[landmarks["mouth_center"], 1]
    psi = np.abs(np.arctan2(p[:, 0], p[:, 2] - 10.0))  # 0 front ... pi back
    # front, temples, sideburn just in front of the ear, over the ear, nape
    knots = [0.0, 0.35, 0.60, 0.90, 1.15, 1.32, 1.42, 1.47, 1.95, 2.30, np.pi]
    heights = [brow_y + 55, brow_y + 55, brow_y + 47, brow_y + 35, eye_y + 20, eye_y + 5,
               eye_y - 5, eye_y + 28, eye_y + 28, mouth_y + 15, mouth_y + 5]
    h = np.interp(psi, knots, heights)
    return p[:, 1] > h


def uv_sphere_head(radius: float = 90.0, n_phi: int = 160, n_theta: int = 80) -> StandInHead:
    """A sphere (mm) with an equirectangular UV layout (seam at the back, u = 0.5 at the front
    +Z, v = 1 at the top +Y), no eye parts, and face landmarks at plausible spots on its front."""
    th = np.linspace(0.0, np.pi, n_theta + 1)  # polar angle from +Y
    ph = np.linspace(-np.pi, np.pi, n_phi + 1)  # azimuth, 0 = +Z
    T, Ph = np.meshgrid(th, ph, indexing="ij")
    verts = np.stack([radius * np.sin(T) * np.sin(Ph), radius * np.cos(T),
                      radius * np.sin(T) * np.cos(Ph)], axis=-1).reshape(-1, 3)
    uvs = np.stack([(Ph + np.pi) / (2 * np.pi), 1.0 - T / np.pi], axis=-1).reshape(-1, 2)
    idx = np.arange((n_theta + 1) * (n_phi + 1)).reshape(n_theta + 1, n_phi + 1)
    a, b = idx[:-1, :-1].ravel(), idx[:-1, 1:].ravel()
    c, d = idx[1:, :-1].ravel(), idx[1:, 1:].ravel()
    faces = np.concatenate([np.stack([a, c, b], 1), np.stack([b, c, d], 1)])
    # Drop the zero-area triangles at the poles.
    p = verts[faces]
    area = np.linalg.norm(np.cross(p[:, 1] - p[:, 0], p[:, 2] - p[:, 0]), axis=1)
    faces = faces[area > 1e-9]
    # Vertices are duplicated along the seam, so faces and face_uvs coincide.

    def on_sphere(x, y):
        return np.array([x, y, np.sqrt(radius**2 - x * x - y * y)])

    spots = {
        "eye_L": on_sphere(32.0, 30.0), "eye_R": on_sphere(-32.0, 30.0),
        "brow_L": on_sphere(36.0, 55.0), "brow_R": on_sphere(-36.0, 55.0),
        "nose_tip": on_sphere(0.0, 0.0), "mouth_center": on_sphere(0.0, -35.0),
        "mouth_corner_L": on_sphere(25.0, -36.0), "mouth_corner_R": on_sphere(-25.0, -36.0),
        "chin": on_sphere(0.0, -65.0), "forehead": on_sphere(0.0, 75.0),
    }
    landmarks = {k: int(np.argmin(np.linalg.norm(verts - p, axis=1))) for k, p in spots.items()}
    hair = np.nonzero((verts[:, 1] > 70.0) | ((verts[:, 2] < -20.0) & (verts[:, 1] > 0.0)))[0]
    return StandInHead(
        vertices=verts.astype(np.float32), faces=faces.astype(np.int32),
        uvs=uvs.astype(np.float32), face_uvs=faces.astype(np.int32),
        parts={"hair": hair}, landmarks=landmarks,
    )


# --------------------------------------------------------------------------------------------
# Fixtures and helpers
# --------------------------------------------------------------------------------------------
SIZE = 512


@pytest.fixture(scope="module")
def ict_head():
    if not (ICT_DIR / "ict_facekit.npz").exists():
        pytest.skip(f"ICT-FaceKit assets not found at {ICT_DIR}")
    return build_ict_standin()


@pytest.fixture(scope="module")
def sphere_head():
    return uv_sphere_head()


class _Cache:
    def __init__(self):
        self.store = {}

    def get(self, head, name, seed, size=SIZE):
        key = (name, seed, size)
        if key not in self.store:
            self.store[key] = make_albedo(head, seed, size)
        return self.store[key]


@pytest.fixture(scope="module")
def albedos():
    return _Cache()


@pytest.fixture(scope="module")
def ict_texels(ict_head):
    r = rasterize_uv(ict_head.uvs, ict_head.face_uvs, SIZE)
    return r, r.interpolate(ict_head.vertices.astype(np.float64), ict_head.faces)


@pytest.fixture(scope="module")
def sphere_texels(sphere_head):
    r = rasterize_uv(sphere_head.uvs, sphere_head.face_uvs, SIZE)
    return r, r.interpolate(sphere_head.vertices.astype(np.float64), sphere_head.faces)


def _lum(c):
    return c @ np.array([0.2126, 0.7152, 0.0722])


def _mouth_frame(head, pos):
    """dy (mm above the mouth line), s (-1..1 between the corners), dz (mm in front of the line)."""
    v = head.vertices.astype(np.float64)
    lm = {k: v[i] for k, i in head.landmarks.items()}
    xs = np.array([lm["mouth_corner_R"][0], lm["mouth_center"][0], lm["mouth_corner_L"][0]])
    py = np.polyfit(xs, [lm[k][1] for k in ("mouth_corner_R", "mouth_center", "mouth_corner_L")], 2)
    pz = np.polyfit(xs, [lm[k][2] for k in ("mouth_corner_R", "mouth_center", "mouth_corner_L")], 2)
    x = pos[..., 0]
    dy = pos[..., 1] - np.polyval(py, x)
    dz = pos[..., 2] - np.polyval(pz, np.clip(x, xs[0], xs[2]))
    s = (x - xs[1]) / (0.5 * (xs[2] - xs[0]))
    return dy, s, dz


def _region_masks(head, raster, pos):
    """Texel masks of the upper lip, the mouth band, a cheek, the forehead, a brow."""
    valid = raster.valid
    v = head.vertices.astype(np.float64)
    lm = {k: v[i] for k, i in head.landmarks.items()}
    dy, s, dz = _mouth_frame(head, pos)
    front = dz > -2.0
    masks = {
        "lips": valid & front & (np.abs(s) < 0.4) & (dy > 2.5) & (dy < 5.0),
        # lower half of the ~1.5 mm band (the upper half may hold a hint of teeth)
        "band": valid & front & (np.abs(s) < 0.5) & (dy > -0.6) & (dy < -0.05),
    }
    eye = lm["eye_L"]
    cheek_c = eye + np.array([8.0, -32.0, 0.0])
    d = np.linalg.norm(pos[..., :2] - cheek_c[:2], axis=-1)
    zc = pos[..., 2][valid & (d < 6.0)].max()
    masks["cheek"] = valid & (d < 6.0) & (pos[..., 2] > zc - 6.0)
    fh = lm["forehead"]
    d = np.linalg.norm(pos - fh, axis=-1)
    masks["forehead"] = valid & (d < 6.0)
    b = lm["brow_L"]
    d = np.linalg.norm(pos - b, axis=-1)
    masks["brow"] = valid & (d < 4.0)
    for k, m in masks.items():
        assert m.sum() >= 5, f"test region {k!r} has only {m.sum()} texels"
    return masks


# --------------------------------------------------------------------------------------------
# Tests
# --------------------------------------------------------------------------------------------
def test_params_deterministic_and_varied():
    a, b = albedo_params(7), albedo_params(7)
    np.testing.assert_array_equal(a.skin, b.skin)
    assert a.hair_name == b.hair_name and a.iris_name == b.iris_name
    ps = [albedo_params(s) for s in range(60)]
    tones = np.array([p.skin_tone for p in ps])
    assert tones.min() < 0.15 and tones.max() > 0.85  # light to dark
    lum = np.array([_lum(p.skin) for p in ps])
    assert lum.max() / lum.min() > 8.0
    assert len({p.hair_name for p in ps}) >= 4
    assert len({p.iris_name for p in ps}) >= 4
    assert any(p.freckles > 0 for p in ps) and any(p.freckles == 0 for p in ps)
    assert any(p.stubble > 0 for p in ps) and any(p.stubble == 0 for p in ps)


def test_deterministic_by_seed(ict_head, albedos):
    a = albedos.get(ict_head, "ict", 0)
    b = make_albedo(ict_head, 0, SIZE)
    np.testing.assert_array_equal(a, b)
    assert b.shape == (SIZE, SIZE, 3) and b.dtype == np.float32
    assert b.min() >= 0.0 and b.max() <= 0.95 and np.isfinite(b).all()


def test_differs_between_seeds(ict_head, albedos):
    a = albedos.get(ict_head, "ict", 0)
    b = albedos.get(ict_head, "ict", 1)
    assert np.abs(a - b).mean() > 0.02
    # the random noise lattices differ too, not only the colours
    assert not np.allclose(albedo_params(0).noise_offsets, albedo_params(1).noise_offsets)


def test_shape_range_and_no_black_seams(ict_head, ict_texels, albedos):
    raster, _ = ict_texels
    for seed in (0, 1, 2):
        a = albedos.get(ict_head, "ict", seed)
        assert a.shape == (SIZE, SIZE, 3) and a.dtype == np.float32
        assert np.isfinite(a).all()
        assert a.min() >= 0.0 and a.max() <= 0.95
        # Texels no triangle covers are filled (dilation), not black ...
        inv = ~raster.valid
        assert inv.any()
        assert a[inv].sum(-1).min() > 1e-3
        # ... with colours of the valid texels next to them.
        nb = inv & (np.roll(raster.valid, 1, 0) | np.roll(raster.valid, -1, 0)
                    | np.roll(raster.valid, 1, 1) | np.roll(raster.valid, -1, 1))
        ii, jj = np.nonzero(nb)
        diffs = []
        for di, dj in ((1, 0), (-1, 0), (0, 1), (0, -1)):
            i2, j2 = np.clip(ii + di, 0, SIZE - 1), np.clip(jj + dj, 0, SIZE - 1)
            ok = raster.valid[i2, j2]
            diffs.append(np.where(ok, np.abs(a[ii, jj] - a[i2, j2]).max(-1), np.inf))
        assert np.median(np.min(diffs, axis=0)) < 0.05


def test_lips_redder_than_cheeks(ict_head, ict_texels, sphere_head, sphere_texels, albedos):
    for head, (raster, pos), name in ((ict_head, ict_texels, "ict"),
                                      (sphere_head, sphere_texels, "sphere")):
        m = _region_masks(head, raster, pos)
        for seed in ((0, 1, 2) if name == "ict" else (0, 2)):
            a = albedos.get(head, name, seed).astype(np.float64)
            lips, cheek = a[m["lips"]].mean(0), a[m["cheek"]].mean(0)
            rg_lips, rg_cheek = lips[0] / lips[1], cheek[0] / cheek[1]
            assert rg_lips > 1.2 * rg_cheek, (name, seed, rg_lips, rg_cheek)


def test_mouth_band_darker_than_lips(ict_head, ict_texels, sphere_head, sphere_texels, albedos):
    for head, (raster, pos), name in ((ict_head, ict_texels, "ict"),
                                      (sphere_head, sphere_texels, "sphere")):
        m = _region_masks(head, raster, pos)
        for seed in ((0, 1, 2) if name == "ict" else (0, 2)):
            a = albedos.get(head, name, seed).astype(np.float64)
            band, lips = _lum(a[m["band"]]).mean(), _lum(a[m["lips"]]).mean()
            assert band < 0.5 * lips, (name, seed, band, lips)


def test_brows_darker_than_forehead(ict_head, ict_texels, albedos):
    raster, pos = ict_texels
    m = _region_masks(ict_head, raster, pos)
    checked = 0
    for seed in (0, 1, 2):
        p = albedo_params(seed)
        if _lum(p.hair) > 0.6 * _lum(p.skin):
            continue  # blond brows on dark skin need not be darker
        a = albedos.get(ict_head, "ict", seed).astype(np.float64)
        assert _lum(a[m["brow"]]).mean() < 0.85 * _lum(a[m["forehead"]]).mean(), seed
        checked += 1
    assert checked >= 2


def _eye_texels(head, raster, pos, side="L"):
    v = head.vertices.astype(np.float64)
    e = v[head.landmarks[f"eye_{side}"]]
    d = np.linalg.norm(pos[..., :2] - e[:2], axis=-1)
    m = raster.valid & (d < 9.0) & (pos[..., 2] > e[2] - 6.0)
    if f"eye_{side}" in head.parts:
        ind = np.zeros(len(v))
        ind[head.parts[f"eye_{side}"]] = 1.0
        m &= raster.interpolate(ind, head.faces) > 0.5
    return m


def test_eyes_have_sclera_and_pupil(ict_head, ict_texels, sphere_head, sphere_texels, albedos):
    for head, (raster, pos), name in ((ict_head, ict_texels, "ict"),
                                      (sphere_head, sphere_texels, "sphere")):
        for side in ("L", "R"):
            m = _eye_texels(head, raster, pos, side)
            assert m.sum() > 50, (name, side)
            for seed in (0, 2):
                lum = _lum(albedos.get(head, name, seed)[m].astype(np.float64))
                bright = (lum > 0.4).mean()
                dark = (lum < 0.02).mean()
                assert bright > 0.05 and dark > 0.02, (name, side, seed, bright, dark)
                # and few texels in between would look like one grey blob: two separate modes
                assert np.percentile(lum, 95) > 10 * np.percentile(lum, 5)


def test_hair_part_in_hair_colour(ict_head, albedos):
    raster = rasterize_uv(ict_head.uvs, ict_head.face_uvs, SIZE)
    ind = np.zeros(len(ict_head.vertices))
    ind[ict_head.parts["hair"]] = 1.0
    hair = raster.interpolate(ind, ict_head.faces) > 0.99
    for seed in (0, 1, 2):
        p = albedo_params(seed)
        a = albedos.get(ict_head, "ict", seed).astype(np.float64)
        mean = np.median(a[hair], axis=0)
        # Median scalp colour within a factor ~2 of the hair colour, per channel.
        ratio = mean / p.hair
        assert np.all(ratio > 0.5) and np.all(ratio < 2.0), (seed, mean, p.hair)


def test_continuous_across_uv_seam(sphere_head, albedos):
    # The sphere's seam is the column pair (0, S-1): 3D neighbours, far apart in UV. Texels
    # across it differ no more than neighbouring texels on either side (noise in UV space, even
    # texel-scale grain, fails this: ratio ~1.8).
    a = albedos.get(sphere_head, "sphere", 0).astype(np.float64)
    rows = slice(SIZE // 8, SIZE - SIZE // 8)
    seam = np.abs(a[rows, 0] - a[rows, -1]).mean()
    inner = 0.5 * (np.abs(a[rows, 0] - a[rows, 1]).mean()
                   + np.abs(a[rows, -1] - a[rows, -2]).mean())
    assert seam < 1.3 * inner, (seam, inner)

    # and blocks of 4 columns (low-frequency blotches) are continuous as well
    def blk(c0, c1):
        return a[rows, c0:c1].mean(1)

    seam4 = np.abs(blk(0, 4) - blk(SIZE - 4, SIZE)).mean()
    inner4 = 0.5 * (np.abs(blk(0, 4) - blk(4, 8)).mean()
                    + np.abs(blk(SIZE - 8, SIZE - 4) - blk(SIZE - 4, SIZE)).mean())
    assert seam4 < 1.3 * inner4, (seam4, inner4)


def test_texel_api_checks(sphere_head, sphere_texels):
    raster, pos = sphere_texels
    v = sphere_head.vertices.astype(np.float64)
    lms = {k: v[i] for k, i in sphere_head.landmarks.items()}
    a = albedo_from_texels(pos, raster.valid, {}, lms, seed=5, size=SIZE)
    assert a.shape == (SIZE, SIZE, 3) and 0 <= a.min() and a.max() <= 0.95
    # The same call through make_albedo differs only by the (absent here) hair part.
    with pytest.raises(ValueError):
        albedo_from_texels(pos, raster.valid, {}, lms, seed=5, size=SIZE // 2)
    with pytest.raises(KeyError):
        albedo_from_texels(pos, raster.valid, {}, {k: lms[k] for k in ("eye_L", "eye_R")}, 5)


def test_warns_on_overlapping_uv_charts(sphere_head):
    import copy

    twice = copy.copy(sphere_head)
    twice.faces = np.concatenate([sphere_head.faces, sphere_head.faces[:, [0, 2, 1]]])
    twice.face_uvs = np.concatenate([sphere_head.face_uvs, sphere_head.face_uvs[:, [0, 2, 1]]])
    with pytest.warns(UserWarning, match="overlap"):
        make_albedo(twice, 0, 64)
    import warnings

    with warnings.catch_warnings():
        warnings.simplefilter("error")
        make_albedo(sphere_head, 0, 64)


def test_save_previews(ict_head, albedos, tmp_path):
    from PIL import Image

    for seed in (0, 1, 2):
        a = albedos.get(ict_head, "ict", seed)
        path = tmp_path / f"albedo_preview_{seed}.png"
        Image.fromarray(srgb_preview(a)).save(path)
        back = np.asarray(Image.open(path))
        assert back.shape == (SIZE, SIZE, 3) and back.std() > 5
