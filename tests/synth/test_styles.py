"""Per-person styles (pica_mi.synth.styles) painted over the procedural albedo."""
from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from pica_mi.head.uvmap import rasterize_uv
from pica_mi.synth.albedo import albedo_params, make_albedo
from pica_mi.synth.styles import BEARDS, StyleParams, style_params

SIZE = 256


@pytest.fixture(scope="module")
def head():
    from pica_mi.head.procedural import procedural_head

    return procedural_head()


@pytest.fixture(scope="module")
def texels(head):
    """(valid (S,S), positions (S,S,3) in the face frame: origin between the eyes, y up)."""
    r = rasterize_uv(np.asarray(head.uvs), np.asarray(head.face_uvs), SIZE)
    pos = r.interpolate(np.asarray(head.vertices, dtype=np.float64), np.asarray(head.faces))
    v = np.asarray(head.vertices, dtype=np.float64)
    origin = 0.5 * (v[head.landmarks["eye_L"]] + v[head.landmarks["eye_R"]])
    return r.valid, pos - origin


def _landmark(head, name):
    v = np.asarray(head.vertices, dtype=np.float64)
    o = 0.5 * (v[head.landmarks["eye_L"]] + v[head.landmarks["eye_R"]])
    return v[head.landmarks[name]] - o


def _style(**kw) -> StyleParams:
    base = dict(beard="none", beard_density=0.9, beard_line=0.0, fringe=0.0, fringe_sweep=0.0,
                makeup=0.0, eyeshadow=np.array([0.1, 0.04, 0.08]), lipstick=None, mark="none",
                mark_radius=10.0, mark_seed=3)
    base.update(kw)
    return StyleParams(**base)


def _paint(head, seed, style, hair=None):
    from pica_mi.synth.albedo import albedo_from_texels

    prm = albedo_params(seed)
    if hair is not None:
        prm = dataclasses.replace(prm, hair=np.asarray(hair, dtype=np.float64))
    raster = rasterize_uv(np.asarray(head.uvs), np.asarray(head.face_uvs), SIZE)
    pos = raster.interpolate(np.asarray(head.vertices, dtype=np.float64), np.asarray(head.faces))
    v = np.asarray(head.vertices)
    labels = {}
    for name, idx in head.parts.items():
        ind = np.zeros(len(v))
        ind[np.asarray(idx)] = 1.0
        labels[name] = (raster.interpolate(ind, np.asarray(head.faces)) > 0.5) & raster.valid
    lms = {k: v[int(i)] for k, i in head.landmarks.items()}
    plain = albedo_from_texels(pos, raster.valid, labels, lms, seed, params=prm)
    styled = albedo_from_texels(pos, raster.valid, labels, lms, seed,
                                params=dataclasses.replace(prm, style=style))
    return plain.astype(np.float64), styled.astype(np.float64)


def _changed(plain, styled, valid, tol=0.01):
    return valid & (np.abs(styled - plain).max(-1) > tol)


def test_style_params_deterministic_varied_and_independent_of_the_base():
    a, b = style_params(11), style_params(11)
    assert a.to_json() == b.to_json()
    ps = [style_params(s) for s in range(120)]
    assert {p.beard for p in ps} == set(BEARDS)
    assert {p.mark for p in ps} == {"none", "cafe_au_lait", "port_wine", "vitiligo"}
    assert 0.2 < np.mean([p.fringe > 0 for p in ps]) < 0.5
    assert 0.2 < np.mean([p.makeup > 0 for p in ps]) < 0.5
    assert 0.35 < np.mean([p.beard != "none" for p in ps]) < 0.7
    # styles change nothing else the seed draws
    plain, styled = albedo_params(5), albedo_params(5, styles=True)
    assert plain.style is None and styled.style is not None
    np.testing.assert_array_equal(plain.skin, styled.skin)
    np.testing.assert_array_equal(plain.noise_offsets, styled.noise_offsets)
    assert plain.hair_name == styled.hair_name and plain.hash_seed == styled.hash_seed


def test_styles_off_is_the_base_albedo(head):
    a = make_albedo(head, 4, 64)
    b = make_albedo(head, 4, 64, styles=False)
    np.testing.assert_array_equal(a, b)
    c = make_albedo(head, 4, 64, styles=True)
    assert np.abs(c - a).max() > 0.02  # seed 4 has a goatee and make-up


@pytest.mark.parametrize("beard", ["moustache", "goatee", "circle", "full"])
def test_facial_hair_darkens_the_lower_face_only(head, texels, beard):
    valid, L = texels
    dark_hair = [0.02, 0.015, 0.012]
    plain, styled = _paint(head, 0, _style(beard=beard), hair=dark_hair)
    ch = _changed(plain, styled, valid)
    assert ch.sum() > 30, beard
    nose, chin = _landmark(head, "nose_tip"), _landmark(head, "chin")
    y = L[..., 1][ch]
    # below the nose (a full beard's sideburns rise to the ears, below the eyes)
    top = 5.0 if beard == "full" else nose[1]
    assert np.percentile(y, 95) < top and np.percentile(y, 5) > chin[1] - 50.0, beard
    lum = lambda a: a @ np.array([0.2126, 0.7152, 0.0722])  # noqa: E731
    assert lum(styled[ch]).mean() < 0.6 * lum(plain[ch]).mean(), beard
    # the lips stay bare
    mc = _landmark(head, "mouth_center")
    lips = valid & (np.abs(L[..., 0] - mc[0]) < 8) & (np.abs(L[..., 1] - mc[1] - 4) < 1.5) \
        & (L[..., 2] > mc[2] - 4)
    assert lips.sum() > 3
    assert np.abs(styled[lips] - plain[lips]).max() < 0.05, beard
    if beard == "full":
        # a full beard reaches the cheeks, wider than the mouth
        mw = abs(_landmark(head, "mouth_corner_L")[0])
        assert np.abs(L[..., 0][ch]).max() > 1.5 * mw


def test_fringe_covers_the_forehead_in_the_hair_colour(head, texels):
    valid, L = texels
    hair = np.array([0.05, 0.03, 0.02])
    plain, styled = _paint(head, 1, _style(fringe=30.0), hair=hair)
    ch = _changed(plain, styled, valid)
    brow = _landmark(head, "brow_L")
    fh = _landmark(head, "forehead")
    assert ch.sum() > 50
    assert L[..., 1][ch].min() > brow[1]  # never over the brows or the eyes
    covered = valid & (np.abs(L[..., 0]) < 10) & (np.abs(L[..., 1] - (fh[1] + 12)) < 3) \
        & (L[..., 2] > fh[2] - 15)
    assert covered.sum() > 3
    ratio = np.median(styled[covered], axis=0) / hair
    assert np.all(ratio > 0.4) and np.all(ratio < 2.0), ratio
    # a shorter fringe covers less
    _, short = _paint(head, 1, _style(fringe=12.0), hair=hair)
    assert _changed(plain, short, valid).sum() < ch.sum()


def test_makeup_tints_lids_and_lips(head, texels):
    valid, L = texels
    lip = np.array([0.38, 0.025, 0.03])
    plain, styled = _paint(head, 2, _style(makeup=0.9, lipstick=lip))
    ch = _changed(plain, styled, valid)
    eye = _landmark(head, "eye_L")
    mc = _landmark(head, "mouth_center")
    near_eye = np.linalg.norm(L[..., :2] - eye[:2], axis=-1) < 25
    near_mouth = np.linalg.norm(L[..., :2] - mc[:2], axis=-1) < 30
    assert (ch & near_eye).sum() > 10 and (ch & near_mouth).sum() > 10
    assert (ch & ~near_eye & ~near_mouth & ~np.fliplr(near_eye)).sum() <= 0.1 * ch.sum() + 5
    m = ch & near_mouth
    # the lips move towards the lipstick: closer in chromaticity than before
    chroma = lambda a: a / a.sum(-1, keepdims=True)  # noqa: E731
    d0 = np.linalg.norm(chroma(plain[m]) - chroma(lip), axis=-1).mean()
    d1 = np.linalg.norm(chroma(styled[m]) - chroma(lip), axis=-1).mean()
    assert d1 < 0.6 * d0


@pytest.mark.parametrize("mark", ["cafe_au_lait", "port_wine", "vitiligo"])
def test_skin_mark_is_one_compact_patch(head, texels, mark):
    valid, L = texels
    r = 10.0
    plain, styled = _paint(head, 6, _style(mark=mark, mark_radius=r))
    ch = _changed(plain, styled, valid, tol=0.005)
    assert ch.sum() > 20, mark
    pts = L[ch]
    c = np.median(pts, axis=0)
    assert np.linalg.norm(pts - c, axis=1).max() < 2.0 * 1.8 * r, mark
    lum = lambda a: a @ np.array([0.2126, 0.7152, 0.0722])  # noqa: E731
    if mark == "vitiligo":
        assert lum(styled[ch]).mean() > lum(plain[ch]).mean()
    else:
        assert lum(styled[ch]).mean() < lum(plain[ch]).mean()
