"""Procedural, per-identity skin albedo in a head model's UV layout.

The albedo is computed texel by texel from the 3D position of every texel (the neutral mesh
interpolated in texture space), so that every feature is continuous across UV seams and lands at
the right place for any UV layout: only the landmarks and part labels of the head tell where the
face is. All colours are LINEAR RGB diffuse albedo, clipped to ``[0, 0.95]``.

What is painted (every parameter drawn from the seed, see :func:`albedo_params`):

* skin tone over a realistic light-to-dark range, low-frequency blotchiness, redness on the cheeks,
  nose, ears and chin, fine grain and pores (3D noise, footprint-filtered so that it does not
  alias at low texture resolutions), optional freckles and moles;
* lips around the mouth line through ``mouth_corner_R``, ``mouth_center``, ``mouth_corner_L``
  (a quadratic curve in the face frame), and along that line between the corners a thin (about
  1.5 mm tall) dark mouth-interior band with a hint of the upper teeth, which a model without
  mouth geometry stretches into an open mouth; texels well behind the lips (a mouth socket,
  tongue, gums) are dark red, ``teeth`` texels ivory;
* eyes: where the ``eye_L`` / ``eye_R`` parts hold an eyeball (a sphere is fitted robustly to the
  part's texels near the landmark, so the part may also hold lids, sockets or lashes), a sclera,
  iris (colour by seed, radial streaks, collarette), pupil and limbal ring around the eyeball's
  forward axis on the texels of that sphere (and its corneal bulge); without such parts the same
  is painted on the skin inside an almond opening (about 30 x 12 mm) centred on the ``eye_L`` /
  ``eye_R`` landmarks; a dark lash line along the lids;
* brows: hair-like strokes along an arc through ``brow_L`` / ``brow_R``, in the hair colour;
  the ``hair`` part (scalp) in the hair colour with strand noise flowing from the crown, and a soft
  hairline; optional stubble on the upper lip, chin and jaw;
* optionally (``styles``) facial hair, a fringe, make-up and a skin mark drawn per person
  (:mod:`pica_mi.synth.styles`).

Face frame: ``x`` from ``eye_R`` to ``eye_L``, ``y`` up (from ``chin`` towards ``forehead``,
made orthogonal to ``x``), ``z = x cross y`` flipped if needed so that the nose is in front,
origin between the eyes. Units are millimetres.

UV charts that overlap (several surfaces sharing texels) cannot all get their own colours:
:func:`make_albedo` warns when more than 1 % of the covered texels are claimed twice.
"""
from __future__ import annotations

import warnings
from dataclasses import dataclass, field
from typing import TYPE_CHECKING

import numpy as np

from pica_mi.head.uvmap import dilate, rasterize_uv
from pica_mi.synth.paint import (Noise, gauss, mix, resolved, smoothstep, softplus, sphere_fit,
                                 texel_footprint)

if TYPE_CHECKING:
    from pica_mi.synth.styles import StyleParams

__all__ = ["AlbedoParams", "albedo_params", "albedo_from_texels", "make_albedo", "srgb_preview"]

MAX_ALBEDO = 0.95

_REQUIRED = ("eye_L", "eye_R", "mouth_center", "mouth_corner_L", "mouth_corner_R", "chin",
             "forehead")


# --------------------------------------------------------------------------------------------
# Colour helpers
# --------------------------------------------------------------------------------------------
def _srgb_to_linear(c) -> np.ndarray:
    c = np.asarray(c, dtype=np.float64) / 255.0
    return np.where(c <= 0.04045, c / 12.92, ((c + 0.055) / 1.055) ** 2.4)


def srgb_preview(albedo: np.ndarray) -> np.ndarray:
    """``uint8`` sRGB-ish preview (``linear ** (1/2.2)``) of a linear albedo image."""
    return (np.clip(albedo, 0.0, 1.0) ** (1 / 2.2) * 255.0 + 0.5).astype(np.uint8)


# Skin tones from very light to very dark (sRGB, roughly a Monk-scale-like ramp).
_SKIN_SRGB = np.array(
    [
        [246, 222, 204],
        [236, 200, 176],
        [222, 178, 148],
        [200, 150, 116],
        [172, 120, 88],
        [140, 94, 66],
        [108, 70, 50],
        [78, 52, 40],
    ],
    dtype=np.float64,
)
_SKIN_LIN = _srgb_to_linear(_SKIN_SRGB)

# Hair colours (linear RGB): black, dark brown, brown, light brown, dark blond, blond, auburn, grey.
_HAIR_LIN = {
    "black": np.array([0.012, 0.010, 0.009]),
    "dark_brown": np.array([0.035, 0.022, 0.014]),
    "brown": np.array([0.085, 0.050, 0.028]),
    "light_brown": np.array([0.17, 0.105, 0.060]),
    "dark_blond": np.array([0.28, 0.19, 0.105]),
    "blond": np.array([0.46, 0.34, 0.19]),
    "auburn": np.array([0.20, 0.065, 0.030]),
    "grey": np.array([0.30, 0.28, 0.26]),
}

# Iris colours (linear RGB): (outer, inner/collarette).
_IRIS_LIN = {
    "brown": (np.array([0.060, 0.028, 0.012]), np.array([0.030, 0.014, 0.006])),
    "dark_brown": (np.array([0.030, 0.015, 0.007]), np.array([0.018, 0.009, 0.004])),
    "blue": (np.array([0.10, 0.17, 0.26]), np.array([0.16, 0.18, 0.17])),
    "grey_blue": (np.array([0.14, 0.17, 0.20]), np.array([0.14, 0.13, 0.10])),
    "green": (np.array([0.08, 0.13, 0.06]), np.array([0.16, 0.11, 0.04])),
    "hazel": (np.array([0.10, 0.10, 0.04]), np.array([0.12, 0.06, 0.02])),
}


@dataclass
class AlbedoParams:
    """Everything :func:`albedo_from_texels` draws from the seed (all colours linear RGB)."""

    seed: int
    skin_tone: float  # 0 = very light ... 1 = very dark
    skin: np.ndarray  # (3,) base skin albedo
    redness: float  # strength of cheek/nose redness
    blotch: float  # low-frequency blotchiness amplitude
    pore_strength: float
    freckles: float  # 0 = none; density of freckle spots
    freckle_strength: float
    n_moles: int
    lip_tint: np.ndarray  # (3,) multiplier applied to the skin for the lips
    hair_name: str
    hair: np.ndarray  # (3,)
    brow_thickness: float  # mm, medial end
    brow_arch: float  # mm
    brow_density: float
    iris_name: str
    iris_outer: np.ndarray
    iris_inner: np.ndarray
    pupil_fraction: float  # pupil radius / iris radius
    stubble: float  # 0 = none
    noise_offsets: np.ndarray = field(repr=False, default=None)  # (16, 3) random lattice shifts
    hash_seed: int = 0
    style: StyleParams | None = None  # per-person styles (pica_mi.synth.styles), or none


def albedo_params(seed: int, styles: bool = False) -> AlbedoParams:
    """Draw the identity parameters of the procedural albedo from ``seed`` (deterministic).

    ``styles`` adds the person's facial hair, fringe, make-up and skin mark
    (:func:`pica_mi.synth.styles.style_params`); the other parameters do not change."""
    from pica_mi.synth.styles import style_params

    rng = np.random.default_rng(np.random.SeedSequence([int(seed) & 0xFFFFFFFF, 0xA1BED0]))
    tone = float(rng.uniform(0.0, 1.0))
    x = tone * (len(_SKIN_LIN) - 1)
    k = min(int(x), len(_SKIN_LIN) - 2)
    t = x - k
    skin = (1 - t) * _SKIN_LIN[k] + t * _SKIN_LIN[k + 1]
    # Undertone: a little warmer/redder or more olive.
    under = rng.normal(0.0, 1.0)
    skin = skin * np.exp(np.array([0.03, -0.01, -0.05]) * under)
    skin = skin * np.exp(rng.normal(0.0, 0.04))  # overall lightness jitter

    # Hair: dark skin mostly dark hair; light skin any colour.
    names = list(_HAIR_LIN)
    if tone > 0.55:
        w = np.array([0.55, 0.35, 0.07, 0.0, 0.0, 0.0, 0.0, 0.03])
    else:
        w = np.array([0.10, 0.22, 0.22, 0.14, 0.10, 0.10, 0.06, 0.06])
    hair_name = names[int(rng.choice(len(names), p=w / w.sum()))]
    hair = _HAIR_LIN[hair_name] * np.exp(rng.normal(0.0, 0.12, 3) * [1.0, 0.8, 0.8])

    iris_names = list(_IRIS_LIN)
    if tone > 0.5:
        wi = np.array([0.45, 0.50, 0.0, 0.0, 0.0, 0.05])
    else:
        wi = np.array([0.28, 0.10, 0.22, 0.12, 0.12, 0.16])
    iris_name = iris_names[int(rng.choice(len(iris_names), p=wi / wi.sum()))]
    outer, inner = _IRIS_LIN[iris_name]
    jit = np.exp(rng.normal(0.0, 0.12, 3))

    freckly = rng.uniform() < (0.45 if tone < 0.35 else 0.12)
    lip_tint = np.array([0.80, 0.40, 0.45]) * np.exp(rng.normal(0.0, 0.07, 3))
    # Darker skin: lips less saturated, a little darker/browner.
    lip_tint = lip_tint + (np.array([0.80, 0.72, 0.78]) - lip_tint) * 0.45 * tone
    lip_tint = lip_tint * (1.0 - 0.15 * tone)

    return AlbedoParams(
        seed=int(seed),
        skin_tone=tone,
        skin=skin,
        redness=float(rng.uniform(0.25, 1.0) * (1.0 - 0.5 * tone)),
        blotch=float(rng.uniform(0.03, 0.09)),
        pore_strength=float(rng.uniform(0.10, 0.25)),
        freckles=float(rng.uniform(0.25, 0.9)) if freckly else 0.0,
        freckle_strength=float(rng.uniform(0.25, 0.6)),
        n_moles=int(rng.integers(0, 4)),
        lip_tint=lip_tint,
        hair_name=hair_name,
        hair=hair,
        brow_thickness=float(rng.uniform(7.0, 12.0)),
        brow_arch=float(rng.uniform(2.0, 5.5)),
        brow_density=float(rng.uniform(0.65, 1.0)),
        iris_name=iris_name,
        iris_outer=outer * jit,
        iris_inner=inner * jit,
        pupil_fraction=float(rng.uniform(0.30, 0.42)),
        stubble=float(rng.uniform(0.3, 1.0)) if rng.uniform() < 0.4 else 0.0,
        noise_offsets=rng.uniform(-1000.0, 1000.0, (16, 3)),
        hash_seed=int(rng.integers(1, 2**62)),
        style=style_params(seed) if styles else None,
    )


def _fit_eyeball(pts: np.ndarray, eye: np.ndarray):
    """Robust sphere fit of an eyeball among ``pts`` (face frame, mm) near the eye landmark.

    Starts from a 12 mm ball just behind the landmark and refits on the points near the current
    sphere with a shrinking tolerance, so that lids or sockets in the same part are ignored.
    Returns ``(centre, radius)`` or ``None`` when no eyeball-sized sphere fits."""
    cand = pts[np.linalg.norm(pts - eye, axis=1) < 28.0]
    if len(cand) < 20:
        return None
    c, r = eye - np.array([0.0, 0.0, 12.0]), 12.0
    for tol in (4.0, 2.5, 1.5, 1.0, 1.0):
        d = np.linalg.norm(cand - c, axis=1)
        inl = np.abs(d - r) < tol
        if inl.sum() < 20:
            return None
        c, r = sphere_fit(cand[inl])
    if not 6.0 < r < 20.0:
        return None
    return c, r


# --------------------------------------------------------------------------------------------
# The texels and the face frame
# --------------------------------------------------------------------------------------------
@dataclass
class _Texels:
    """The ``N`` valid texels of an ``S x S`` UV image, in model space and in the face frame.

    Face frame (see the module docstring): ``x`` from ``eye_R`` to ``eye_L``, ``y`` up, ``z``
    forward, origin between the eyes, mm."""

    valid: np.ndarray  # (S, S) bool
    P: np.ndarray  # (N, 3) model-space positions (mm)
    L: np.ndarray  # (N, 3) face-frame positions (mm)
    LM: dict  # name -> (3,) landmark in the face frame (nose tip and brows guessed if missing)
    iod: float  # eye distance (mm)
    fp: np.ndarray  # (N,) texel footprint (mm)
    labels: dict  # part name -> (N,) bool

    @property
    def N(self) -> int:
        return self.P.shape[0]

    def blob(self, center, sig) -> np.ndarray:
        """(N,) Gaussian bump around ``center`` (3,) in the face frame, widths ``sig`` (3,)."""
        d = (self.L - center) / np.asarray(sig)
        return gauss((d * d).sum(1))


def _texels(positions: np.ndarray, valid: np.ndarray, part_labels: dict,
            landmarks: dict) -> _Texels:
    """The valid texels of ``positions`` (S, S, 3) / ``valid`` (S, S) with their footprints,
    part labels (restricted to the valid texels) and face-frame coordinates."""
    S = valid.shape[0]
    P = positions[valid]  # (N, 3)
    fp_img = texel_footprint(positions, valid)
    fp = fp_img[valid]
    labels = {k: np.asarray(v, dtype=bool)[valid] for k, v in part_labels.items()
              if np.asarray(v).shape == (S, S)}

    lm = {k: np.asarray(v, dtype=np.float64).reshape(3) for k, v in landmarks.items()}
    # Face frame.
    ex = lm["eye_L"] - lm["eye_R"]
    iod = float(np.linalg.norm(ex))
    ex /= max(iod, 1e-9)
    up = lm["forehead"] - lm["chin"]
    ey = up - (up @ ex) * ex
    ey /= max(np.linalg.norm(ey), 1e-9)
    ez = np.cross(ex, ey)
    origin = 0.5 * (lm["eye_L"] + lm["eye_R"])
    # Forward is where the nose (or the mouth) is; with eye_L at -X (a mirrored naming) this
    # makes the frame a reflection, which is fine: only distances and offsets are used.
    probe = lm.get("nose_tip", lm["mouth_center"]) - origin
    if probe @ ez < 0:
        ez = -ez
    R = np.stack([ex, ey, ez])  # rows

    def local(x):
        return (np.asarray(x) - origin) @ R.T

    L = local(P)  # (N, 3) face-frame coordinates
    LM = {k: local(v) for k, v in lm.items()}
    if "nose_tip" not in LM:
        LM["nose_tip"] = np.array([0.0, 0.45 * LM["mouth_center"][1],
                                   max(LM["mouth_center"][2], 0.0) + 15.0])
    for side, sgn in (("L", 1.0), ("R", -1.0)):
        if f"brow_{side}" not in LM:
            e = LM[f"eye_{side}"]
            LM[f"brow_{side}"] = e + np.array([0.1 * sgn * iod, 0.42 * iod, 6.0])
    return _Texels(valid=valid, P=P, L=L, LM=LM, iod=iod, fp=fp, labels=labels)


# --------------------------------------------------------------------------------------------
# Skin
# --------------------------------------------------------------------------------------------
def _paint_skin(tx: _Texels, prm: AlbedoParams, noise: Noise) -> np.ndarray:
    """``(N, 3)`` base skin: the skin tone with low-frequency blotches, redness (cheeks,
    nose, chin, ears, ``nose`` part), a lighter ``neck`` part, dark nostrils and under-eye
    darkening."""
    P, L, LM, iod, labels, N, blob = tx.P, tx.L, tx.LM, tx.iod, tx.labels, tx.N, tx.blob
    col = np.broadcast_to(prm.skin, (N, 3)).copy()
    # Low-frequency lightness and hue blotches.
    b1 = noise.fbm(P, 40.0, 3, layer=0)
    b2 = noise.fbm(P, 14.0, 2, layer=1)
    col *= np.exp(prm.blotch * b1)[:, None]
    red_blotch = np.clip(b2, -1, 1) * 0.35

    # Redness: cheeks, nose, chin, ears, forehead a touch.
    eL, eR = LM["eye_L"], LM["eye_R"]
    nose = LM["nose_tip"]
    mc = LM["mouth_center"]
    red = np.zeros(N)
    for e, sgn in ((eL, 1.0), (eR, -1.0)):
        cheek = e + np.array([sgn * 0.12 * iod, -0.42 * iod, -4.0])
        red += 0.9 * blob(cheek, (0.24 * iod, 0.2 * iod, 14.0))
    red += 1.0 * blob(nose + [0, 0, -4.0], (0.17 * iod, 0.16 * iod, 10.0))
    red += 0.35 * blob(LM["chin"] + [0, 0, -3.0], (0.25 * iod, 0.15 * iod, 12.0))
    # Ears: lateral, between eye and mouth height, behind the eyes.
    ear_x = smoothstep(0.95 * iod, 1.1 * iod, np.abs(L[:, 0]))
    ear_y = (smoothstep(mc[1] * 0.9, mc[1] * 0.5, L[:, 1])
             * smoothstep(0.55 * iod, 0.2 * iod, L[:, 1]))
    red += 0.6 * ear_x * ear_y * smoothstep(-10.0, -40.0, L[:, 2])
    if "nose" in labels:
        red += 0.3 * labels["nose"]
    red = red * prm.redness + red_blotch * (0.3 + 0.5 * prm.redness)
    red = np.clip(red, -0.3, 1.6)
    # Hemoglobin: absorbs green/blue (Beer-Lambert style).
    col *= np.exp(-np.outer(red, [0.02, 0.30, 0.24]))
    if "neck" in labels:
        col *= np.where(labels["neck"], 1.03, 1.0)[:, None]

    # Nostrils: dark openings under the nose tip.
    for sgn in (1.0, -1.0):
        nos = blob(nose + [sgn * 0.12 * iod, -0.19 * iod, -13.0], (3.5, 2.5, 4.0))
        col *= np.exp(-np.outer(1.0 * nos, [1.0, 1.3, 1.3]))

    # Under-eye darkening and eyelid tint.
    for e in (eL, eR):
        ue = blob(e + [0.0, -0.16 * iod, -3.0], (0.22 * iod, 0.09 * iod, 10.0))
        col *= np.exp(-np.outer(ue, [0.10, 0.14, 0.10]))
    return col


def _paint_freckles(col: np.ndarray, tx: _Texels, prm: AlbedoParams, noise: Noise
                    ) -> np.ndarray:
    """Freckles on ``col`` (N, 3), dense on the nose and cheeks (none when
    ``prm.freckles`` is 0)."""
    P, L, iod, fp, blob = tx.P, tx.L, tx.iod, tx.fp, tx.blob
    nose, mc = tx.LM["nose_tip"], tx.LM["mouth_center"]
    if prm.freckles > 0:
        fm = blob(nose + [0, 0.1 * iod, -10.0], (0.8 * iod, 0.55 * iod, 30.0))
        fm = np.clip(0.2 + fm, 0, 1) * (L[:, 1] > mc[1] - 0.8 * iod)
        idx = np.nonzero(fm > 0.05)[0]
        if idx.size:
            sp = noise.spots(P[idx], 2.6, prm.freckles * 0.8, 0.35, 0.9, layer=2, footprint=fp[idx])
            sp2 = noise.spots(P[idx], 1.7, prm.freckles * 0.6, 0.25, 0.55, layer=3,
                              footprint=fp[idx])
            f = np.clip(sp + sp2, 0, 1) * fm[idx] * prm.freckle_strength
            f *= 0.6 + 0.4 * noise.value(P[idx] / 3.0, layer=4)
            col[idx] *= np.exp(-np.outer(f, [0.55, 0.85, 1.15]))
    return col


def _paint_moles(col: np.ndarray, tx: _Texels, prm: AlbedoParams) -> np.ndarray:
    """``prm.n_moles`` small dark moles on ``col`` (N, 3), on the front of the face away
    from the eyes and mouth (placed by their own random stream, seeded by ``prm.hash_seed``)."""
    P, L, LM, iod, fp, labels = tx.P, tx.L, tx.LM, tx.iod, tx.fp, tx.labels
    if prm.n_moles:
        rng = np.random.default_rng(prm.hash_seed % (2**32))
        ok = (L[:, 2] > -20.0) & (np.abs(L[:, 0]) < 0.9 * iod) \
            & (L[:, 1] > LM["chin"][1]) & (L[:, 1] < 0.6 * iod)
        for name in ("eye_L", "eye_R", "mouth", "teeth", "hair"):
            if name in labels:
                ok &= ~labels[name]
        for e in (LM["eye_L"], LM["eye_R"], LM["mouth_center"]):
            ok &= np.linalg.norm(L[:, :2] - e[:2], axis=1) > 0.3 * iod
        front = np.nonzero(ok)[0]
        if front.size:
            for c in P[rng.choice(front, size=prm.n_moles)]:
                rad = rng.uniform(0.6, 1.5)
                d = np.linalg.norm(P - c, axis=1)
                gain = np.clip(2 * (rad / np.maximum(fp, rad)) ** 2, 0, 1)
                m = smoothstep(rad, rad * 0.6, d) * gain
                col *= np.exp(-np.outer(m * 0.8, [0.7, 1.0, 1.2]))
    return col


def _paint_pores(col: np.ndarray, tx: _Texels, prm: AlbedoParams, noise: Noise
                 ) -> np.ndarray:
    """Fine grain and pores on ``col`` (N, 3), pores strongest on the nose, cheeks and
    forehead; both footprint-filtered."""
    P, iod, fp, blob, nose = tx.P, tx.iod, tx.fp, tx.blob, tx.LM["nose_tip"]
    grain = noise.fbm(P, 1.2, 2, layer=5, footprint=fp)
    col *= np.exp(0.05 * grain)[:, None]
    pore_zone = 0.45 + 0.55 * np.clip(blob(nose, (0.55 * iod, 0.5 * iod, 25.0)) * 1.3, 0, 1)
    pores = noise.spots(P, 0.75, 0.75, 0.10, 0.22, layer=6, footprint=fp)
    pores = pores + 0.6 * noise.spots(P * 1.37 + 11.0, 0.75, 0.6, 0.08, 0.16, layer=7, footprint=fp)
    col *= (1.0 - prm.pore_strength * np.clip(pores, 0, 1) * pore_zone)[:, None]
    return col


# --------------------------------------------------------------------------------------------
# Mouth and lips
# --------------------------------------------------------------------------------------------
@dataclass
class _Mouth:
    """The mouth line and lip shapes at every texel (all ``(N,)`` unless noted, mm).

    The mouth line is the quadratic (in the face frame) through ``mouth_corner_R``,
    ``mouth_center`` and ``mouth_corner_L``."""

    xs: np.ndarray  # (3,) x of the right corner, the centre and the left corner
    x: np.ndarray  # face-frame x
    s: np.ndarray  # -1 .. 1 between the corners
    dy: np.ndarray  # height above the mouth line
    dz: np.ndarray  # depth in front of the mouth line
    mw: float  # half the mouth width
    hu: np.ndarray  # upper-lip height above the line at each texel's x
    hl: np.ndarray  # lower-lip depth below the line
    lipm: np.ndarray  # 0..1 lip coverage (front surface)
    front: np.ndarray  # 0..1 in front of the mouth cavity
    outline: np.ndarray  # 0..1 inside the lips' outline seen from the front
    inner: np.ndarray  # 0..1 inner (wet) lip surfaces


def _mouth(tx: _Texels) -> _Mouth:
    """The mouth geometry of the texels (see :class:`_Mouth`); paints nothing."""
    L, LM, mc = tx.L, tx.LM, tx.LM["mouth_center"]
    cR, cL = LM["mouth_corner_R"], LM["mouth_corner_L"]
    xs = np.array([cR[0], mc[0], cL[0]])
    if not (xs[0] < xs[1] < xs[2]):
        xs = np.array([min(cR[0], cL[0]), 0.5 * (cR[0] + cL[0]), max(cR[0], cL[0])])

    def quad(vals):
        return np.polyfit(xs, vals, 2)

    py = quad([cR[1], mc[1], cL[1]])
    pz = quad([cR[2], mc[2], cL[2]])
    x = L[:, 0]
    yline = np.polyval(py, x)
    zline = np.polyval(pz, np.clip(x, xs[0], xs[2]))
    half_w = np.where(x < xs[1], xs[1] - xs[0], xs[2] - xs[1])
    s = (x - xs[1]) / np.maximum(half_w, 1e-6)  # -1 .. 1 between the corners
    dy = L[:, 1] - yline
    dz = L[:, 2] - zline
    mw = 0.5 * (xs[2] - xs[0])
    a = np.clip(1.0 - np.abs(s) ** 2.2, 0.0, 1.0)
    hu = (0.30 * mw) * a ** 0.55 * (1.0 - 0.14 * np.exp(-(s / 0.1) ** 2)
                                    + 0.06 * np.exp(-((np.abs(s) - 0.28) / 0.12) ** 2))
    hl = (0.36 * mw) * a ** 0.5
    edge = 0.9
    upper = smoothstep(-0.5, 0.2, dy) * smoothstep(hu + edge, hu - edge, dy)
    lower = smoothstep(0.5, -0.2, dy) * smoothstep(-hl - edge, -hl + edge, dy)
    lipm = np.clip(upper + lower, 0.0, 1.0) * smoothstep(1.12, 0.98, np.abs(s))
    front = smoothstep(-9.0, -5.0, dz)  # lip surface, not the mouth cavity behind it
    lipm *= front
    # Inner (wet) lip surfaces curling into the mouth, and the cavity behind: seen from the
    # front they lie within the lips' outline.
    outline = (smoothstep(-hl - 0.5, -hl + 1.5, dy) * smoothstep(hu + 0.5, hu - 1.5, dy)
               * smoothstep(1.1, 0.95, np.abs(s)))
    inner = outline * smoothstep(-3.0, -6.0, dz) * smoothstep(-14.0, -9.0, dz)
    return _Mouth(xs=xs, x=x, s=s, dy=dy, dz=dz, mw=mw,
                  hu=hu, hl=hl, lipm=lipm, front=front, outline=outline, inner=inner)


def _paint_stubble(col: np.ndarray, tx: _Texels, m: _Mouth, prm: AlbedoParams,
                   noise: Noise) -> np.ndarray:
    """Stubble on ``col`` (N, 3): the upper lip, chin, jaw and cheeks below a beard line,
    not on the lips (none when ``prm.stubble`` is 0)."""
    P, L, LM, iod, fp = tx.P, tx.L, tx.LM, tx.iod, tx.fp
    nose, mc = LM["nose_tip"], LM["mouth_center"]
    xs, s, dy, hu, hl, front = m.xs, m.s, m.dy, m.hu, m.hl, m.front
    if prm.stubble > 0:
        chin = LM["chin"]
        lat = np.abs(L[:, 0])
        cw = max(0.5 * (xs[2] - xs[0]), 1.0)
        # Beard line on the cheeks: from the mouth corners rising towards the sideburns.
        yb = mc[1] + 0.6 * softplus(lat - 0.8 * cw, 4.0) + 2.5 * softplus(lat - 0.95 * iod, 3.0)
        zone = smoothstep(yb + 3.0, yb - 3.0, L[:, 1])
        # Moustache: upper lip up to the nose base.
        top = nose[1] - 0.19 * iod + 1.0
        ul = smoothstep(top + 1.5, top - 2.5, L[:, 1]) * smoothstep(1.25 * cw, 0.7 * cw, lat)
        zone = np.maximum(zone, ul)
        zone *= smoothstep(chin[1] - 42.0, chin[1] - 28.0, L[:, 1])  # down under the chin
        zone *= smoothstep(1.2 * iod, 1.05 * iod, lat)  # stop at the ears
        zone *= smoothstep(-90.0, -60.0, L[:, 2] - chin[2])  # not the nape
        lip_ext = (smoothstep(-hl - 2.5, -hl + 0.5, dy) * smoothstep(hu + 2.5, hu - 0.5, dy)
                   * smoothstep(1.25, 1.05, np.abs(s)))
        zone *= 1.0 - lip_ext * front
        idx = np.nonzero(zone > 0.02)[0]
        if idx.size:
            sp = noise.spots(P[idx], 0.7, 0.8, 0.12, 0.2, layer=8, footprint=fp[idx])
            dens = zone[idx] * prm.stubble * (0.75 + 0.25 * noise.value(P[idx] / 6.0, layer=9))
            shade = dens * (0.35 + 0.65 * np.clip(sp * 3.0, 0, 1))
            stub_col = prm.hair * 0.5 + np.array([0.003, 0.004, 0.006])
            col[idx] = mix(col[idx], stub_col, np.clip(shade * 0.6, 0, 0.85))
    return col


def _paint_lips(col: np.ndarray, tx: _Texels, m: _Mouth, prm: AlbedoParams,
                noise: Noise) -> np.ndarray:
    """Lips on ``col`` (N, 3): the lip colour with variation and vertical creases, darker
    where the lips meet, and the darker inner lip surfaces."""
    P, L, fp, N = tx.P, tx.L, tx.fp, tx.N
    dy, lipm, inner = m.dy, m.lipm, m.inner
    lipc = prm.skin * prm.lip_tint
    lip_var = 1.0 + 0.10 * noise.fbm(P, 4.0, 2, layer=10)
    # Vertical lip creases: high frequency across x, low along y.
    crease = noise.value(np.c_[L[:, 0] / 0.7, L[:, 1] / 3.0, L[:, 2] / 3.0], layer=11)
    crease_res = resolved(0.7, fp)
    lip_col = lipc[None, :] * (lip_var * (1.0 - 0.16 * crease * crease_res))[:, None]
    # Darker towards the line where the lips meet.
    lip_col *= (1.0 - 0.25 * smoothstep(3.0, 0.5, np.abs(dy)))[:, None]
    col = mix(col, lip_col, lipm)
    inner_col = lipc * np.array([0.75, 0.55, 0.6])
    col = mix(col, np.broadcast_to(inner_col, (N, 3)), inner * (1 - lipm))
    return col


def _paint_mouth_interior(col: np.ndarray, tx: _Texels, m: _Mouth, noise: Noise
                          ) -> np.ndarray:
    """The mouth on ``col`` (N, 3): a thin dark band (about 1.5 mm) along the mouth line with
    a hint of the upper teeth, the dark red cavity well behind the lips (and in the ``mouth``
    part), ivory ``teeth``."""
    P, labels, N = tx.P, tx.labels, tx.N
    xs, x, s, dy, dz, mw, outline = m.xs, m.x, m.s, m.dy, m.dz, m.mw, m.outline
    # Mouth-interior band (about 1.5 mm tall) along the line between the corners.
    band_h = 0.75 * (0.35 + 0.65 * np.clip(1.0 - np.abs(s) ** 6, 0, 1))
    band = (smoothstep(band_h + 0.25, band_h - 0.15, np.abs(dy))
            * smoothstep(1.02, 0.96, np.abs(s)))
    band *= smoothstep(-7.0, -4.0, dz)
    interior = np.array([0.035, 0.006, 0.006])
    band_col = np.broadcast_to(interior, (N, 3)).copy()
    # A hint of the upper incisors: upper half of the band, near the middle, tooth gaps.
    ax = np.abs(x - xs[1])
    edges = np.array([0.0, 8.5, 15.0, 22.0, 28.5]) * (mw / 25.0)
    gap = np.min(np.abs(ax[:, None] - edges[None, :]), axis=1)
    tooth = smoothstep(0.05, 0.45, dy) * smoothstep(0.75, 0.3, np.abs(s)) \
        * smoothstep(0.2, 0.7, gap)
    band_col = mix(band_col, np.array([0.30, 0.27, 0.22]), 0.45 * tooth)
    col = mix(col, band_col, band)

    # Mouth cavity: texels well behind the lips.
    cavity = outline * smoothstep(-8.0, -12.0, dz)
    if "mouth" in labels:
        cavity = np.maximum(cavity, labels["mouth"] * smoothstep(-4.0, -8.0, dz))
    cav_var = 1.0 + 0.15 * noise.fbm(P, 3.0, 2, layer=12)
    cav_col = np.array([0.16, 0.035, 0.035]) * cav_var[:, None]
    col = mix(col, cav_col, np.clip(cavity, 0, 1) * (1 - band))
    if "teeth" in labels:
        t = labels["teeth"]
        tooth_var = 1.0 + 0.06 * noise.fbm(P[t], 2.0, 2, layer=13)
        col[t] = np.array([0.62, 0.57, 0.47]) * tooth_var[:, None]
    return col


# --------------------------------------------------------------------------------------------
# Brows, eyes, scalp hair
# --------------------------------------------------------------------------------------------
def _paint_brows(col: np.ndarray, tx: _Texels, prm: AlbedoParams, noise: Noise
                 ) -> np.ndarray:
    """Brows on ``col`` (N, 3): hair-like strokes along an arc through ``brow_L`` /
    ``brow_R``, in the hair colour."""
    P, L, LM, iod, fp = tx.P, tx.L, tx.LM, tx.iod, tx.fp
    for side, sgn in (("L", 1.0), ("R", -1.0)):
        b = LM[f"brow_{side}"]
        bx = (L[:, 0] - b[0]) * sgn  # lateral positive
        by = L[:, 1] - b[1]
        close = (np.abs(bx) < 45) & (np.abs(by) < 25) & (np.abs(L[:, 2] - b[2]) < 20)
        idx = np.nonzero(close)[0]
        if not idx.size:
            continue
        bx, by = bx[idx], by[idx]
        length = 0.8 * iod
        med = 0.36 * length
        t = (bx + med) / length  # 0 medial end .. 1 lateral end
        tp = 0.62
        uu = np.where(t < tp, (t - tp) / tp, (t - tp) / (1 - tp) * 1.25)
        yc = prm.brow_arch * (1.0 - uu ** 2)
        t0 = med / length
        u0 = (t0 - tp) / tp
        yc = yc - prm.brow_arch * (1.0 - u0 ** 2)
        th = prm.brow_thickness * (1.0 - 0.72 * np.clip(t, 0, 1) ** 1.3)
        # Medial brow head sits a little lower.
        yc = yc - 1.5 * smoothstep(0.25, 0.0, t)
        dist = np.abs(by - yc - 0.1 * th)
        fuzz = 1.5 * (noise.value(P[idx] / 1.5, layer=14) - 0.5)
        m = smoothstep(0.5 * th + 1.2, 0.5 * th - 1.0, dist + fuzz)
        m *= smoothstep(-0.05, 0.06, t) * smoothstep(1.05, 0.9, t)
        # Hair direction: up at the medial end, lateral in the body, slightly down at the tail.
        ang = np.deg2rad(np.interp(t, [0.0, 0.15, 0.35, 0.8, 1.0], [80, 55, 20, 5, -15]))
        ca, sa = np.cos(ang), np.sin(ang)
        rel_y = by - yc
        along = ca * bx + sa * rel_y
        across = -sa * bx + ca * rel_y
        wid = np.maximum(0.3, 0.6 * fp[idx])
        strokes = noise.value(np.c_[along / 3.5, across / wid, L[idx, 2] / 3.0 + 7.0 * sgn],
                              layer=15 + (side == "R"))
        strokes2 = noise.value(np.c_[along / 2.5, across / (wid * 1.3), L[idx, 2] / 3.0],
                               layer=17 + (side == "R"))
        hairs = np.clip(1.6 * np.maximum(strokes, strokes2) - 0.55, 0, 1)
        dens = m * prm.brow_density
        cover = np.clip(dens * (0.35 + 0.9 * hairs), 0, 1)
        brow_col = prm.hair * (0.7 if prm.hair_name in ("blond", "dark_blond", "grey") else 0.9)
        col[idx] = mix(col[idx], brow_col, cover)
    return col


def _paint_eyes(col: np.ndarray, tx: _Texels, prm: AlbedoParams, noise: Noise
                ) -> np.ndarray:
    """Eyes on ``col`` (N, 3), each on a fitted eyeball where the ``eye_L`` / ``eye_R``
    part holds one (:func:`_paint_eyeball`), else in an almond opening on the skin
    (:func:`_paint_eye_opening`); lash lines around them."""
    eye_hair = np.minimum(prm.hair, 0.05) * 0.5
    for side in ("L", "R"):
        e = tx.LM[f"eye_{side}"]
        part = tx.labels.get(f"eye_{side}")
        fit = _fit_eyeball(tx.L[part], e) if part is not None and part.sum() >= 20 else None
        if fit is not None:
            col = _paint_eyeball(col, tx, part, fit, side, eye_hair, prm, noise)
        else:
            col = _paint_eye_opening(col, tx, e, side, eye_hair, prm, noise)
    return col


def _paint_eyeball(col: np.ndarray, tx: _Texels, part: np.ndarray, fit, side: str,
                   eye_hair: np.ndarray, prm: AlbedoParams, noise: Noise) -> np.ndarray:
    """Sclera, iris and pupil on the texels of the eye part ``part`` (N,) bool that lie on the
    fitted eyeball ``fit = (centre (3,), radius)`` (face frame, mm) or its corneal bulge, and a
    lash line and pink corner on the skin hugging its front; ``col`` (N, 3)."""
    P, L, fp = tx.P, tx.L, tx.fp
    c, r = fit
    g = np.array([0.0, 0.0, 1.0])  # gaze: the face frame's forward axis
    rel = L - c
    along = rel @ g
    perp = rel - np.outer(along, g)
    rho = np.linalg.norm(perp, axis=1)
    phi = np.arctan2(perp[:, 1], perp[:, 0])
    dsurf = np.linalg.norm(rel, axis=1) - r
    # The part may hold more than the eyeball (lids, sockets, lashes): the eyeball is
    # the part's texels on (or inside) the fitted sphere, or on a corneal bulge (a cap
    # up to 3 mm high over the iris) in front of it.
    bulge = 3.0 * np.clip(1.0 - (rho / 6.5) ** 2, 0.0, 1.0) * (along > 0)
    ball = part & (dsurf < 1.2 + bulge)
    on = ball & (along > -0.5 * r)
    col[on] = _eye_colour(rho[on], phi[on], P[on], fp[on], prm, noise, side)
    col[ball & ~on] = np.array([0.6, 0.52, 0.48])
    # Lash line and caruncle-ish pink on the skin hugging the eyeball's front.
    hug = ~ball & (along > 0.25 * r) & (dsurf < 4.0) & (dsurf > -6.0)
    idx = np.nonzero(hug)[0]
    if idx.size:
        lash = (smoothstep(3.0, 0.5, dsurf[idx])
                * smoothstep(0.25 * r, 0.5 * r, along[idx]))
        col[idx] = mix(col[idx], eye_hair, 0.75 * lash)
        deep = smoothstep(0.5, -2.0, dsurf[idx])
        col[idx] = mix(col[idx], prm.skin * np.array([0.8, 0.45, 0.45]), 0.6 * deep)
    return col


def _paint_eye_opening(col: np.ndarray, tx: _Texels, e: np.ndarray, side: str,
                       eye_hair: np.ndarray, prm: AlbedoParams, noise: Noise) -> np.ndarray:
    """Sclera, iris and pupil inside an almond opening (about 30 x 12 mm) on the skin around
    the eye landmark ``e`` (3,) (face frame), and a lash line around it; ``col`` (N, 3)."""
    P, L, fp = tx.P, tx.L, tx.fp
    rel = L - e
    dxl = rel[:, 0] * (1.0 if side == "L" else -1.0)  # lateral positive
    dyl = rel[:, 1]
    half_w, half_h = 15.0, 6.0
    tilt = 0.06  # outer corner a little higher
    yy = dyl - tilt * dxl
    xx = np.clip(np.abs(dxl) / half_w, 0, 1.5)
    hh = half_h * np.clip(1.0 - xx ** 2, 0, 1) ** 0.75
    # Almond: upper lid fuller towards medial, lower lid flatter.
    hh_up = hh * (1.0 + 0.12 * np.clip(-dxl / half_w, -1, 1))
    hh_lo = hh * 0.85
    depth_ok = np.abs(rel[:, 2]) < 12.0
    opening = np.where(yy >= 0, yy / np.maximum(hh_up, 1e-3), -yy / np.maximum(hh_lo, 1e-3))
    inside = depth_ok & (opening < 1.0) & (xx < 1.0)
    rho = np.hypot(dxl, dyl)
    phi = np.arctan2(dyl, dxl)
    if inside.any():
        col[inside] = _eye_colour(rho[inside], phi[inside], P[inside], fp[inside], prm,
                                  noise, side)
    # Lash line around the opening (heavier on the upper lid).
    ring = depth_ok & (opening >= 1.0) & (opening < 1.6) & (xx < 1.05)
    idx = np.nonzero(ring)[0]
    if idx.size:
        w_up = np.where(yy[idx] >= 0, 0.85, 0.45)
        lash = w_up * smoothstep(1.45, 1.0, opening[idx])
        col[idx] = mix(col[idx], eye_hair, lash)
    return col


def _paint_scalp_hair(col: np.ndarray, tx: _Texels, prm: AlbedoParams, noise: Noise
                      ) -> np.ndarray:
    """The ``hair`` part (scalp) on ``col`` (N, 3): the hair colour with strands flowing
    from the crown and a soft hairline (nothing without the part)."""
    P, L, iod, fp, labels, valid = tx.P, tx.L, tx.iod, tx.fp, tx.labels, tx.valid
    hair = labels.get("hair")
    if hair is not None and hair.any():
        idx = np.nonzero(hair)[0]
        Ph = L[idx]
        centre = Ph.mean(0)
        top = Ph[np.argmax(Ph[:, 1])]
        crown = top + np.array([0.0, 0.0, -0.15 * iod])
        axis = crown - centre
        axis /= max(np.linalg.norm(axis), 1e-9)
        # Azimuth/polar angle around the crown axis: strands run along meridians.
        rel = Ph - centre
        rad = np.linalg.norm(rel, axis=1)
        cth = np.clip(rel @ axis / np.maximum(rad, 1e-9), -1, 1)
        theta = np.arccos(cth)
        t1 = np.cross(axis, [1.0, 0.0, 0.0])
        if np.linalg.norm(t1) < 1e-3:
            t1 = np.cross(axis, [0.0, 0.0, 1.0])
        t1 /= np.linalg.norm(t1)
        t2 = np.cross(axis, t1)
        phi = np.arctan2(rel @ t2, rel @ t1)
        rmean = float(np.median(rad))
        fph = fp[idx]
        n_strand = int(round(2 * np.pi * rmean * 0.6 / 0.35))
        ang_c = phi / (2 * np.pi) * n_strand
        strand = noise.periodic(ang_c, theta * rmean / 6.0, n_strand, layer=20)
        strand2 = noise.periodic(ang_c * 0.37, theta * rmean / 11.0,
                                 max(1, int(round(n_strand * 0.37))), layer=21)
        clump = noise.periodic(ang_c / 9.0, theta * rmean / 25.0,
                               max(1, int(round(n_strand / 9.0))), layer=22)
        res = np.clip(0.5 / np.maximum(fph, 1e-3), 0.15, 1.0)
        shade = 1.0 + res * (0.55 * (strand - 0.5) + 0.35 * (strand2 - 0.5)) + 0.35 * (clump - 0.5)
        hc = prm.hair[None, :] * np.clip(shade, 0.3, 1.8)[:, None]
        # Soft hairline: fade over a few mm from the part boundary (texel distance).
        from scipy.ndimage import distance_transform_edt

        # Distance to the nearest valid non-hair texel (chart borders inside the hair do not
        # count as a hairline).
        hair_img = ~valid
        hair_img[valid] = hair
        d_in = distance_transform_edt(hair_img)[valid][idx] * fph  # mm inside the part
        edge_noise = noise.value(P[idx] / 2.0, layer=23)
        alpha = smoothstep(0.0, 6.0, d_in + 3.0 * (edge_noise - 0.5) + 2.0 * (strand - 0.5))
        col[idx] = mix(col[idx], hc, np.clip(0.15 + alpha, 0, 1))
    return col


def _paint_style_layer(col: np.ndarray, tx: _Texels, m: _Mouth, prm: AlbedoParams,
                       noise: Noise, layers: dict | None = None) -> np.ndarray:
    """The person's styles (:func:`pica_mi.synth.styles.paint_styles`) over ``col``
    (N, 3), when ``prm.style`` is set."""
    if prm.style is not None:
        from pica_mi.synth.styles import FaceFrame, paint_styles

        frame = FaceFrame(P=tx.P, L=tx.L, landmarks=tx.LM, iod=tx.iod, footprint=tx.fp,
                          labels=tx.labels, lips=m.lipm, mouth_dy=m.dy, mouth_s=m.s,
                          mouth_half_width=float(m.mw), upper_lip=m.hu, lower_lip=m.hl)
        col = paint_styles(col, prm.style, frame, noise, prm.hair, prm.skin, layers)
    return col


# --------------------------------------------------------------------------------------------
# Main
# --------------------------------------------------------------------------------------------
def albedo_from_texels(
    positions: np.ndarray,
    valid: np.ndarray,
    part_labels: dict[str, np.ndarray],
    landmarks: dict[str, np.ndarray],
    seed: int,
    size: int | None = None,
    params: AlbedoParams | None = None,
    styles: bool = False,
    layers: dict | None = None,
) -> np.ndarray:
    """Paint the procedural albedo from the 3D position of every texel.

    Args:
        positions: ``(S, S, 3)`` position (mm, neutral head, +Y up, face towards +Z) of every
            texel's centre on the surface.
        valid: ``(S, S) bool``, texels that some triangle covers.
        part_labels: name -> ``(S, S) bool`` texels of that part. Used if present: ``eye_L``,
            ``eye_R`` (eyeballs), ``hair`` (scalp), ``mouth`` (mouth interior; only texels well
            behind the lips are painted as interior), ``teeth``, ``neck``, ``nose``. Others are
            ignored.
        landmarks: name -> ``(3,)`` position (mm): ``eye_L``, ``eye_R``, ``mouth_center``,
            ``mouth_corner_L``, ``mouth_corner_R``, ``chin``, ``forehead`` are needed;
            ``brow_L``, ``brow_R`` and ``nose_tip`` are guessed from the others when missing.
        seed: identity seed (see :func:`albedo_params`).
        size: ``S`` (optional; checked against ``positions``).
        params: override the parameters drawn from ``seed``.
        styles: paint the person's styles too (see :mod:`pica_mi.synth.styles`); with
            ``params``, its ``style`` is used instead.
        layers: when given, receives the styles' per-texel layers as ``(S, S)`` maps
            (``"beard"``: where facial hair grows times its density; zero without styles).

    Returns:
        ``(S, S, 3) float32`` linear RGB albedo in ``[0, 0.95]``; texels outside ``valid`` are
        filled by dilation from the valid ones.
    """
    positions = np.asarray(positions, dtype=np.float64)
    valid = np.asarray(valid, dtype=bool)
    S = valid.shape[0]
    if positions.shape != (S, S, 3) or valid.shape != (S, S):
        raise ValueError(f"positions {positions.shape} / valid {valid.shape} must be (S,S,3)/(S,S)")
    if size is not None and int(size) != S:
        raise ValueError(f"size={size} but the texel arrays are {S}x{S}")
    missing = [k for k in _REQUIRED if k not in landmarks]
    if missing:
        raise KeyError(f"albedo_from_texels needs the landmarks {missing}")
    prm = params if params is not None else albedo_params(seed, styles=styles)
    noise = Noise(prm.noise_offsets, prm.hash_seed)

    out = np.zeros((S, S, 3), dtype=np.float64)
    if not valid.any():
        out[:] = prm.skin
        return np.clip(out, 0.0, MAX_ALBEDO).astype(np.float32)

    tx = _texels(positions, valid, part_labels, landmarks)
    col = _paint_skin(tx, prm, noise)
    col = _paint_freckles(col, tx, prm, noise)
    col = _paint_moles(col, tx, prm)
    col = _paint_pores(col, tx, prm, noise)
    mouth = _mouth(tx)
    col = _paint_stubble(col, tx, mouth, prm, noise)
    col = _paint_lips(col, tx, mouth, prm, noise)
    col = _paint_mouth_interior(col, tx, mouth, noise)
    col = _paint_brows(col, tx, prm, noise)
    col = _paint_eyes(col, tx, prm, noise)
    col = _paint_scalp_hair(col, tx, prm, noise)
    texel_layers: dict = {}
    col = _paint_style_layer(col, tx, mouth, prm, noise, texel_layers)
    if layers is not None:
        beard = np.zeros((S, S, 1))
        if "beard" in texel_layers:
            beard[valid, 0] = texel_layers["beard"]
            beard = dilate(beard, valid, iterations=None)
        layers["beard"] = beard[..., 0].astype(np.float32)

    out[valid] = col
    out = np.clip(out, 0.0, MAX_ALBEDO)
    out = dilate(out, valid, iterations=None)
    return np.clip(out, 0.0, MAX_ALBEDO).astype(np.float32)


def _eye_colour(rho, phi, P, fp, prm: AlbedoParams, noise: Noise, side: str):
    """Sclera / iris / pupil colours at distance ``rho`` (mm) from the optical axis."""
    n = rho.shape[0]
    r_iris = 6.0
    r_pupil = r_iris * prm.pupil_fraction
    # Sclera: off-white with faint pink veins towards the corners.
    sclera = np.array([0.72, 0.66, 0.60]) * (1.0 + 0.03 * noise.fbm(P, 3.0, 2, layer=30))[:, None]
    vein_n = noise.value(P / 0.8, layer=31)
    veins = (np.clip(1.0 - np.abs(2.0 * vein_n - 1.0) * 6.0, 0, 1)
             * smoothstep(r_iris + 1.5, r_iris + 6.0, rho))
    sclera = mix(sclera, np.array([0.55, 0.22, 0.20]), 0.35 * veins * resolved(0.8, fp))
    # darker towards the corners
    sclera *= (1.0 - 0.25 * smoothstep(r_iris + 2.0, r_iris + 9.0, rho))[:, None]
    # Iris: radial streaks (angular high frequency), collarette, limbal ring.
    ang = (phi / (2 * np.pi)) * 90.0
    k = 40 if side == "L" else 41
    streak = noise.periodic(ang, rho / 1.2, 90, layer=k)
    streak2 = noise.periodic(ang * (2.0 / 3.0), rho / 0.7, 60, layer=k + 2)
    tr = np.clip((rho - r_pupil) / max(r_iris - r_pupil, 1e-3), 0, 1)
    collar = smoothstep(0.25, 0.45, tr)
    iris = mix(np.broadcast_to(prm.iris_inner, (n, 3)), prm.iris_outer, collar)
    iris = iris * (0.6 + 0.8 * streak * 0.7 + 0.3 * streak2)[:, None]
    iris = mix(iris, iris * 0.35, smoothstep(0.78, 1.0, tr))  # limbal ring
    pupil = np.array([0.008, 0.007, 0.007])
    c = sclera
    c = mix(c, iris, smoothstep(r_iris + 0.25, r_iris - 0.25, rho))
    c = mix(c, np.broadcast_to(pupil, (n, 3)), smoothstep(r_pupil + 0.2, r_pupil - 0.2, rho))
    return c


# --------------------------------------------------------------------------------------------
# Head-model front end
# --------------------------------------------------------------------------------------------
def make_albedo(head, seed: int, size: int = 512, styles: bool = False,
                layers: dict | None = None) -> np.ndarray:
    """Procedural albedo of identity ``seed`` in ``head``'s UV layout.

    ``head`` is any object with ``vertices (V,3)`` (mm), ``faces (F,3)``, ``uvs (T,2)``,
    ``face_uvs (F,3)``, ``parts`` (name -> vertex indices) and ``landmarks`` (name -> vertex
    index), such as :class:`pica_mi.head.model.HeadModel`. Row 0 of the result is ``v = 1``
    (the convention of Mitsuba's bitmap textures, see :mod:`pica_mi.head.uvmap`). ``styles``
    adds facial hair, a fringe, make-up and a skin mark as drawn for ``seed``
    (:mod:`pica_mi.synth.styles`); ``layers``: see :func:`albedo_from_texels`.

    Returns:
        ``(size, size, 3) float32`` linear RGB albedo in ``[0, 0.95]``.
    """
    verts = np.asarray(head.vertices, dtype=np.float64)
    faces = np.asarray(head.faces)
    raster = rasterize_uv(np.asarray(head.uvs), np.asarray(head.face_uvs), size)
    overlap = raster.overlap_fraction
    if overlap > 0.01:
        warnings.warn(
            f"make_albedo: UV charts overlap on {100 * overlap:.1f}% of the covered texels; "
            "surfaces that share texels cannot all get their own colours (each texel is painted "
            "for the triangle that contains it most deeply). Give overlapping parts (e.g. "
            "eyeballs, eye occlusion, a cornea shell over the face tile) their own UV space.",
            stacklevel=2,
        )
    positions = raster.interpolate(verts, faces)
    valid = raster.valid
    parts = getattr(head, "parts", None) or {}
    names = list(parts)
    labels: dict[str, np.ndarray] = {}
    if names:
        ind = np.zeros((verts.shape[0], len(names)), dtype=np.float32)
        for k, name in enumerate(names):
            ind[np.asarray(parts[name], dtype=np.int64), k] = 1.0
        lab = raster.interpolate(ind, faces)
        for k, name in enumerate(names):
            labels[name] = (lab[..., k] > 0.5) & valid
    landmarks = {k: verts[int(v)] for k, v in head.landmarks.items()}
    return albedo_from_texels(positions, valid, labels, landmarks, seed, size, styles=styles,
                              layers=layers)
