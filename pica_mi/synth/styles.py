"""Per-person styles painted over the procedural albedo: facial hair, fringes, make-up, skin marks.

Real people differ in more than skin tone and proportions. The PVA paper's comparison (section
4.2) names what a global identity code loses on unseen people: "facial hair" and "hair length",
local details that pixel-aligned features copy straight from the input images. The base albedo
(:mod:`pica_mi.synth.albedo`) varies skin, brows, eyes, lips and a little stubble; a corpus made
with styles (``SynthConfig.styles``, ``pica-mi synth --styles on``) also gives each person:

* facial hair: none, a moustache, a goatee, moustache and goatee ("circle"), or a full beard, of a
  drawn density and (full beard) line height, in a darkened hair colour with hair-like strokes;
* a fringe: the hairline brought down the forehead by 12-35 mm, side-swept or straight, with a
  ragged lower edge;
* make-up: eye shadow and eyeliner on the upper lids, and often lipstick;
* a skin mark: a birthmark (brown, cafe-au-lait; or red-purple, port-wine) or a depigmented
  (vitiligo) patch of 6-18 mm radius with an irregular outline, somewhere on the face.

Everything is drawn from the identity seed through its own random stream, so a seed's base
albedo is the same with or without styles. Frequencies (roughly what one sees in a capture
cohort): about half the people have facial hair, a third a fringe, a third make-up, a quarter a
skin mark.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from pica_mi.synth.paint import Noise, mix, smoothstep, softplus

__all__ = ["StyleParams", "style_params", "paint_styles", "BEARDS"]

BEARDS = ("none", "moustache", "goatee", "circle", "full")

_EYESHADOW_LIN = {
    "brown": np.array([0.09, 0.05, 0.035]),
    "plum": np.array([0.10, 0.035, 0.08]),
    "slate": np.array([0.06, 0.075, 0.11]),
    "green": np.array([0.05, 0.09, 0.05]),
    "gold": np.array([0.35, 0.24, 0.09]),
}
_LIPSTICK_LIN = {
    "red": np.array([0.38, 0.025, 0.03]),
    "pink": np.array([0.55, 0.14, 0.20]),
    "plum": np.array([0.16, 0.025, 0.06]),
    "nude": np.array([0.30, 0.14, 0.10]),
}


@dataclass
class StyleParams:
    """Everything :func:`paint_styles` draws from the seed (colours linear RGB)."""

    beard: str  # one of BEARDS
    beard_density: float  # 0..1 coverage where the beard grows
    beard_line: float  # mm: a full beard's cheek line, up (+) or down (-)
    fringe: float  # mm the hairline comes down the forehead (0 = none)
    fringe_sweep: float  # -1..1: the fringe's lower edge slopes to one side
    makeup: float  # 0 = none; strength of eye shadow and eyeliner
    eyeshadow: np.ndarray  # (3,)
    lipstick: np.ndarray | None  # (3,) or None
    mark: str  # "none", "cafe_au_lait", "port_wine", "vitiligo"
    mark_radius: float  # mm
    mark_seed: int

    def to_json(self) -> dict:
        """What a person looks like, for the capture's manifest."""
        return {"beard": self.beard, "beard_density": round(self.beard_density, 3),
                "fringe_mm": round(self.fringe, 1), "makeup": round(self.makeup, 3),
                "lipstick": self.lipstick is not None, "mark": self.mark,
                "mark_radius_mm": round(self.mark_radius, 1)}


def style_params(seed: int) -> StyleParams:
    """Draw the styles of identity ``seed`` (deterministic; independent of the base albedo)."""
    rng = np.random.default_rng(np.random.SeedSequence([int(seed) & 0xFFFFFFFF, 0x57E1E5]))
    beard = BEARDS[int(rng.choice(len(BEARDS), p=[0.48, 0.14, 0.10, 0.12, 0.16]))]
    fringe = float(rng.uniform(12.0, 35.0)) if rng.uniform() < 0.35 else 0.0
    makeup = float(rng.uniform(0.45, 0.9)) if rng.uniform() < 0.32 else 0.0
    shadow = list(_EYESHADOW_LIN)[int(rng.integers(len(_EYESHADOW_LIN)))]
    lip = list(_LIPSTICK_LIN)[int(rng.integers(len(_LIPSTICK_LIN)))]
    has_lipstick = makeup > 0 and rng.uniform() < 0.75
    u = rng.uniform()
    mark = "none" if u >= 0.25 else ("cafe_au_lait", "port_wine", "vitiligo")[int(u / 0.25 * 3)]
    return StyleParams(
        beard=beard,
        beard_density=float(rng.uniform(0.7, 0.95)),
        beard_line=float(rng.uniform(-8.0, 8.0)),
        fringe=fringe,
        fringe_sweep=float(rng.uniform(-1.0, 1.0)),
        makeup=makeup,
        eyeshadow=_EYESHADOW_LIN[shadow] * np.exp(rng.normal(0.0, 0.1, 3)),
        lipstick=(_LIPSTICK_LIN[lip] * np.exp(rng.normal(0.0, 0.1, 3))) if has_lipstick else None,
        mark=mark,
        mark_radius=float(rng.uniform(6.0, 18.0)),
        mark_seed=int(rng.integers(0, 2**31)),
    )


@dataclass
class FaceFrame:
    """What :func:`paint_styles` needs of the texels, in the face frame of
    :func:`pica_mi.synth.albedo.albedo_from_texels` (mm; ``x`` across, ``y`` up, ``z`` forward,
    origin between the eyes). N is the number of valid texels."""

    P: np.ndarray  # (N, 3) texel positions (model space), for the noise
    L: np.ndarray  # (N, 3) texel positions in the face frame
    landmarks: dict  # name -> (3,) in the face frame
    iod: float  # eye distance
    footprint: np.ndarray  # (N,) texel size
    labels: dict  # part name -> (N,) bool
    lips: np.ndarray  # (N,) lip coverage
    mouth_dy: np.ndarray  # (N,) height above the mouth line
    mouth_s: np.ndarray  # (N,) -1 .. 1 between the mouth corners
    mouth_half_width: float
    upper_lip: np.ndarray  # (N,) upper-lip height above the mouth line at each texel's x
    lower_lip: np.ndarray  # (N,) lower-lip depth below the mouth line


def _not_parts(frame: FaceFrame, names) -> np.ndarray:
    ok = np.ones(frame.L.shape[0], dtype=bool)
    for name in names:
        if name in frame.labels:
            ok &= ~frame.labels[name]
    return ok


def _beard_zone(st: StyleParams, f: FaceFrame) -> np.ndarray:
    """(N,) 0..1 where the chosen facial hair grows."""
    L, LM, iod = f.L, f.landmarks, f.iod
    x, y, z = L[:, 0], L[:, 1], L[:, 2]
    lat = np.abs(x)
    mc, chin, nose = LM["mouth_center"], LM["chin"], LM["nose_tip"]
    mw = f.mouth_half_width
    # Upper lip up to the nose base, a little past the mouth corners.
    top = nose[1] - 0.19 * iod + 1.0
    moustache = (smoothstep(top + 1.5, top - 2.0, y)
                 * smoothstep(f.upper_lip - 0.5, f.upper_lip + 1.5, f.mouth_dy)
                 * smoothstep(1.25 * mw, 1.0 * mw, lat))
    # Chin under the lower lip, about as wide as the mouth, down under the chin.
    goatee = (smoothstep(-f.lower_lip + 0.5, -f.lower_lip - 2.0, f.mouth_dy)
              * smoothstep(0.95 * mw, 0.7 * mw, lat)
              * smoothstep(chin[1] - 24.0, chin[1] - 12.0, y))
    if st.beard == "moustache":
        zone = moustache
    elif st.beard == "goatee":
        zone = goatee
    elif st.beard == "circle":
        # moustache and goatee joined around the mouth corners
        sides = (smoothstep(1.2 * mw, 1.0 * mw, lat) * smoothstep(0.8 * mw, 0.95 * mw, lat)
                 * smoothstep(top, top - 3.0, y) * smoothstep(chin[1] - 5.0, chin[1] + 5.0, y))
        zone = np.maximum(np.maximum(moustache, goatee), sides)
    elif st.beard == "full":
        yb = (mc[1] + st.beard_line + 0.6 * softplus(lat - 0.8 * mw, 4.0)
              + 2.5 * softplus(lat - 0.95 * iod, 3.0))
        cheeks = smoothstep(yb + 3.0, yb - 3.0, y)
        cheeks *= smoothstep(chin[1] - 45.0, chin[1] - 30.0, y)
        cheeks *= smoothstep(1.2 * iod, 1.05 * iod, lat)  # stop at the ears
        cheeks *= smoothstep(-90.0, -60.0, z - chin[2])  # not the nape
        zone = np.maximum(np.maximum(moustache, goatee), cheeks)
    else:
        return np.zeros(L.shape[0])
    zone = zone * (1.0 - np.clip(f.lips * 1.5, 0, 1))
    return zone * _not_parts(f, ("eye_L", "eye_R", "hair", "mouth", "teeth"))


def paint_styles(col: np.ndarray, st: StyleParams, f: FaceFrame, noise: Noise, hair: np.ndarray,
                 skin: np.ndarray, layers: dict | None = None) -> np.ndarray:
    """Paint ``st`` over the texel colours ``col`` (N, 3), returning the new colours.

    ``noise`` is the identity's :class:`pica_mi.synth.paint.Noise` (``value(q, layer)``,
    ``fbm(p, scale, octaves, layer, footprint)``), ``hair`` and ``skin`` its base colours (3,).
    ``layers``, when given, receives ``"beard"``: (N,) 0..1, where facial hair grows times its
    density (what :func:`pica_mi.synth.hair.beard_offsets` gives volume)."""
    col = col.copy()
    L, LM, iod, P, fp = f.L, f.landmarks, f.iod, f.P, f.footprint
    N = L.shape[0]

    # ------------------------------------------------------------- facial hair
    zone = _beard_zone(st, f)
    if layers is not None:
        layers["beard"] = zone * st.beard_density
    idx = np.nonzero(zone > 0.02)[0]
    if idx.size:
        # Strokes running down the face, a fraction of a millimetre across.
        wid = np.maximum(0.35, 0.6 * fp[idx])
        q = L[idx]
        strokes = noise.value(np.c_[q[:, 0] / wid, q[:, 1] / 3.0, q[:, 2] / wid], layer=60)
        clumps = noise.value(P[idx] / 5.0, layer=61)
        edge = noise.value(P[idx] / 2.5, layer=62)
        dens = np.clip(zone[idx] * st.beard_density * (1.15 + 0.5 * (edge - 0.5)), 0, 1)
        beard_col = hair * 0.75 * np.clip(0.7 + 0.6 * strokes + 0.3 * (clumps - 0.5), 0.4, 1.6)[:, None]
        col[idx] = mix(col[idx], beard_col, np.clip(dens * (0.8 + 0.2 * strokes), 0, 0.95))

    # ------------------------------------------------------------- fringe
    if st.fringe > 0:
        fh = LM["forehead"]
        brow_y = 0.5 * (LM["brow_L"][1] + LM["brow_R"][1])
        hairline = fh[1] + 0.3 * iod
        edge = noise.value(P / 3.0, layer=63)
        y_edge = (hairline - st.fringe + st.fringe_sweep * 0.2 * L[:, 0]
                  + 4.0 * (edge - 0.5))
        y_edge = np.maximum(y_edge, brow_y + 5.0)
        m = smoothstep(y_edge - 1.5, y_edge + 2.5, L[:, 1])
        m *= smoothstep(1.05 * iod, 0.9 * iod, np.abs(L[:, 0]))
        m *= smoothstep(-45.0, -25.0, L[:, 2] - fh[2])  # the front of the head
        m *= _not_parts(f, ("eye_L", "eye_R"))
        idx = np.nonzero(m > 0.02)[0]
        if idx.size:
            q = L[idx]
            wid = np.maximum(0.35, 0.6 * fp[idx])
            # strands falling from the crown: along y, with the sweep's slant
            across = q[:, 0] - st.fringe_sweep * 0.3 * q[:, 1]
            strands = noise.value(np.c_[across / wid, q[:, 1] / 6.0, q[:, 2] / 3.0], layer=64)
            shade = np.clip(0.75 + 0.5 * strands, 0.4, 1.6)
            col[idx] = mix(col[idx], hair * shade[:, None], np.clip(m[idx], 0, 0.97))

    # ------------------------------------------------------------- make-up
    if st.makeup > 0:
        ok = _not_parts(f, ("eye_L", "eye_R", "hair"))
        for side in ("L", "R"):
            e = LM[f"eye_{side}"]
            d = L - e
            lid = (np.exp(-0.5 * ((d[:, 0] / (0.28 * iod)) ** 2 + ((d[:, 1] - 0.13 * iod)
                                                                   / (0.09 * iod)) ** 2))
                   * smoothstep(-2.0, 2.0, d[:, 1]) * smoothstep(-18.0, -6.0, d[:, 2]))
            col = mix(col, st.eyeshadow, np.clip(st.makeup * 1.1 * lid * ok, 0, 0.9))
            liner = (np.exp(-0.5 * ((d[:, 0] / (0.24 * iod)) ** 2 + ((d[:, 1] - 0.085 * iod)
                                                                     / 1.2) ** 2))
                     * smoothstep(-18.0, -6.0, d[:, 2]))
            col = mix(col, np.array([0.012, 0.010, 0.010]), np.clip(st.makeup * liner * ok, 0, 0.9))
        if st.lipstick is not None:
            col = mix(col, st.lipstick, np.clip(st.makeup * 1.1 * f.lips, 0, 0.95))

    # ------------------------------------------------------------- skin mark
    if st.mark != "none":
        rng = np.random.default_rng(st.mark_seed)
        ok = (L[:, 2] > -25.0) & (np.abs(L[:, 0]) < 1.0 * iod) \
            & (L[:, 1] > LM["chin"][1] - 10.0) & (L[:, 1] < 0.8 * iod)
        ok &= _not_parts(f, ("eye_L", "eye_R", "mouth", "teeth", "hair"))
        for e in (LM["eye_L"], LM["eye_R"]):
            ok &= np.linalg.norm(L[:, :2] - e[:2], axis=1) > 0.25 * iod
        cand = np.nonzero(ok)[0]
        if cand.size:
            c = P[rng.choice(cand)]
            r = st.mark_radius
            d = np.linalg.norm(P - c, axis=1)
            near = np.nonzero(d < 1.8 * r)[0]
            rough = noise.fbm(P[near], 0.6 * r, 3, layer=9, footprint=fp[near])
            r_eff = r * (1.0 + 0.35 * rough)
            m = np.zeros(N)
            m[near] = smoothstep(r_eff, 0.8 * r_eff, d[near])
            m *= _not_parts(f, ("eye_L", "eye_R", "mouth", "teeth"))
            if st.mark == "cafe_au_lait":
                col *= np.exp(-np.outer(0.7 * m, [0.45, 0.75, 1.05]))
            elif st.mark == "port_wine":
                col *= np.exp(-np.outer(m, [0.15, 1.1, 0.8]))
            else:  # vitiligo: pigment gone, the lightest skin tone with a pink cast
                pale = np.maximum(skin, np.array([0.80, 0.62, 0.55]))
                col = mix(col, pale, 0.9 * m)
    return col
