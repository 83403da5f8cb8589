"""A built-in head that needs no file: a closed, smooth, watertight triangle mesh with a clean UV
layout, analytic expression blendshapes (ARKit names) and identity modes.

Construction. The surface is star-shaped around a centre ``C``: for angles (lon, theta) (lon 0
looks towards +Z, theta 0 is straight up) the point is ``C + dir * (r_base + h)``, where
``r_base`` is a smooth union (smooth max of ray-exit distances) of a cranium ellipsoid, a
tapered face/jaw superquadric and a rounded neck stub, and ``h`` is a sum of smooth bumps
(forehead, brow ridges, eye sockets and eyeballs, nose, cheeks, lips, chin, ears, a thin hair
layer). Features are
placed in *chart* coordinates ``X = 100 mm * lon``, ``Y = 100 mm * (pi/2 - theta)`` (roughly mm on
the front of the face). The grid has ``n_lon = round(1.75 * resolution)`` columns and
``resolution - 1`` rings between two poles (crown and the bottom of the neck), denser on the face,
with extra rings across the eyes and a band of thin rings along the mouth line. Finally the mesh
is translated so that the origin is the centre of its bounding box (the same rule as ICT's skin).

UVs: ``u`` follows lon (seam at the back of the head, the face in the middle), ``v`` follows
theta (crown at the top); both are warped so that the face (|lon| < 70 deg, from the hairline to
under the chin) covers u in [0.11, 0.89] and v in [0.15, 0.82], with u and v scales within ~25 %
of each other there (median singular-value ratio of the UV->surface Jacobian ~1.2); the back of
the head is compressed in u, the crown and the neck in v. The rings along the mouth line get
~3x their share of v on purpose: that band is the mouth interior that widens when the jaw opens.

Mouth and eyes are not holes: the mouth is a thin band of surface between the lips (part
``mouth_interior``, recessed; ``jawOpen`` stretches it and pushes it inwards) and each eye opening
is an almond-shaped region, about 32 x 13 mm, containing the eye landmark (parts ``eye_L`` /
``eye_R``, ``iris_L`` / ``iris_R``; it contains the 30 x 12 mm almond that
``pica_mi.synth.albedo`` paints around the eye landmarks) that ``eyeBlink_*`` collapses to 5 %
of its height by sliding the lid skin over it. A texture paints them (see
:func:`procedural_uv_masks`).

Expressions (analytic displacement fields on the neutral, w in [0, 1] free of self-intersections):
``jawOpen`` rotates the mandible region (weight 1 below the mouth band, fading along the line from
the mouth corner to the hinge in front of the ear and down the throat) by 19 deg about a hinge
axis parallel to X with an 8 mm forward glide; the band rings in between stretch and are pushed up
to 11 mm inwards (the chin moves ~32 mm). ``eyeBlink_*`` slides the lid skin over the neutral
surface so the opening closes on a line a quarter of the way up, and fills its recess.
``mouthSmile_*`` / ``mouthFrown_*`` move the corner region up-back-out / down (~6 mm),
``mouthPucker`` pushes the lips 7 mm forwards and narrows them, ``browInnerUp`` /
``browOuterUp_*`` slide the brow skin 7 mm up over the brow ridge, ``cheekPuff`` inflates the
cheeks 9 mm. Identity modes (per unit weight, weights ~[-2, 2]): head width (4 %), back-of-head
depth, lower-face length (7 mm), nose size (30 %), jaw width (7 %), chin protrusion (4 mm), cheek
fullness (1.8 mm), eye spacing (1.6 mm per eye).

Parts (vertex sets): ``hair`` (scalp above the hairline, back of the head), ``neck`` (below the
jaw / nape line), ``face`` (the rest: ``face``, ``hair``, ``neck`` partition the mesh), and inside
``face``: ``mouth`` (= ``lips`` + ``mouth_interior``), ``eye_L`` / ``eye_R`` (the vertices
strictly inside the opening: the visible eyeball), ``eye_region_L`` / ``_R`` (opening + lids),
``iris_*``, ``brows``, ``nose``, ``ears``. ``region_weights`` uses them
directly (``mouth`` and ``hair`` high by default).
"""
from __future__ import annotations

from functools import lru_cache

import numpy as np
from scipy.interpolate import CubicSpline

from .model import HeadModel

__all__ = ["procedural_head", "procedural_uv_masks", "EXPRESSIONS", "IDENTITIES"]

EXPRESSIONS = (
    "jawOpen", "mouthSmile_L", "mouthSmile_R", "mouthFrown_L", "mouthFrown_R", "mouthPucker",
    "eyeBlink_L", "eyeBlink_R", "browInnerUp", "browOuterUp_L", "browOuterUp_R", "cheekPuff",
)
IDENTITIES = (
    "head_width", "head_depth", "face_length", "nose_size", "jaw_width", "chin_protrusion",
    "cheek_fullness", "eye_spacing",
)

R_CHART = 100.0
CENTRE = np.array([0.0, -20.0, -5.0])     # ray origin, design frame (mm)

# Feature layout in chart coordinates (mm-like, X to the subject's left, Y up).
EYE_X, EYE_Y = 32.0, 20.0
EYE_HALF_W_IN, EYE_HALF_W_OUT = 18.0, 21.5      # medial / lateral half-widths of the opening
EYE_UP, EYE_DOWN, EYE_TILT = 7.0, 7.6, 1.2
IRIS_R = 5.8
EYE_RECESS = 1.3                                 # mm, the opening lies behind the lids
BROW_Y = 36.0
NASION_Y, TIP_Y = 26.0, -14.0
MOUTH_Y, MOUTH_W, BAND_H = -48.0, 25.0, 1.0      # mouth line, half-width, band half-height
CHIN_Y = -80.0
JAW_AXIS = np.array([-24.0, -10.0])               # (y, z) of the jaw hinge axis, design frame
JAW_ANGLE = np.deg2rad(19.0)
JAW_GLIDE = 8.0                                  # mm forwards at jawOpen = 1
BLINK_LEFT = 0.05                                # fraction of the eye height left when closed


# ---------------------------------------------------------------------------- small helpers
def _smoothstep(e0, e1, x):
    t = np.clip((np.asarray(x, np.float64) - e0) / (e1 - e0), 0.0, 1.0)
    return t * t * (3 - 2 * t)


def _g(x, y, cx, cy, sx, sy):
    return np.exp(-0.5 * (((x - cx) / sx) ** 2 + ((y - cy) / sy) ** 2))


def _softplus(x, k=4.0):
    return np.logaddexp(0.0, np.asarray(x) / k) * k


def _smax(a, b, k):
    return 0.5 * (a + b + np.sqrt((a - b) ** 2 + k * k))


def _dirs(lon, theta):
    st = np.sin(theta)
    return np.stack([st * np.sin(lon), np.cos(theta), st * np.cos(lon)], axis=-1)


def _ellipsoid_exit(d, centre, semi):
    o = (CENTRE - centre) / semi
    dd = d / semi
    a = (dd * dd).sum(-1)
    b = 2 * (dd * o).sum(-1)
    c = (o * o).sum() - 1.0
    return (-b + np.sqrt(b * b - 4 * a * c)) / (2 * a)


def _superquadric_exit(d, centre, semi, p=2.0, q=2.0, taper=0.0):
    """Ray exit of (|x/a|^p + |z/c|^p)^(q/p) + |y/b|^q = 1 (star-shaped around CENTRE), x
    narrowed by (1 + taper * y/b) towards -y."""
    def f(t):
        x = (CENTRE + t[..., None] * d - centre) / semi
        x[..., 0] /= 1 + taper * np.clip(x[..., 1], -1, 1)
        return (np.abs(x[..., 0]) ** p + np.abs(x[..., 2]) ** p) ** (q / p) + np.abs(x[..., 1]) ** q

    lo = np.zeros(d.shape[:-1])
    hi = np.full(d.shape[:-1], 400.0)
    for _ in range(44):
        mid = 0.5 * (lo + hi)
        inside = f(mid) < 1
        lo = np.where(inside, mid, lo)
        hi = np.where(inside, hi, mid)
    return 0.5 * (lo + hi)


@lru_cache(maxsize=1)
def _hairline():
    deg = np.array([0, 25, 45, 60, 70, 78, 88, 100, 112, 135, 160, 180])
    y = np.array([74, 70, 58, 40, 12, 4, 24, 24, -5, -48, -62, -64], float)
    lon = np.deg2rad(np.concatenate([-deg[:0:-1], deg]))
    yy = np.concatenate([y[:0:-1], y])
    return CubicSpline(lon, yy, bc_type="natural")


def _neckline(lon):
    """Chart Y below which non-hair skin is neck: under the jaw in front, everything behind the
    ears (the nape)."""
    return np.interp(np.rad2deg(np.abs(lon)), [0, 40, 70, 92, 106, 180],
                     [-112, -110, -100, -84, 60, 60])


def _chart(lon, theta):
    return R_CHART * lon, R_CHART * (np.pi / 2 - theta)


# ---------------------------------------------------------------------------- eyes & mouth
def _almond(X, Y, side):
    """Per point: s (-1 inner .. 1 outer corner), lower/upper boundary Y and the eye's mask
    helpers for the eye at sign ``side`` (+1 = subject's left, +X)."""
    lateral = side * X - EYE_X
    s = lateral / np.where(lateral > 0, EYE_HALF_W_OUT, EYE_HALF_W_IN)
    inside_w = np.clip(1 - s * s, 0, None)
    tilt = EYE_TILT * s
    yu = EYE_Y + tilt + EYE_UP * inside_w ** 0.65 * (1 - 0.12 * s)
    yl = EYE_Y + tilt - EYE_DOWN * inside_w ** 0.7
    return s, yl, yu


def _eye_mask(X, Y, side, soft=0.8):
    s, yl, yu = _almond(X, Y, side)
    m = _smoothstep(0, soft, np.minimum(yu - Y, Y - yl))
    return np.where(np.abs(s) < 1, m, 0.0)


def _mouth_band(X, Y, soft=0.35):
    lens = np.clip(1 - (X / MOUTH_W) ** 2, 0, None)
    return _smoothstep(-soft, soft, BAND_H - np.abs(Y - MOUTH_Y)) * _smoothstep(0, 0.15, lens)


# ---------------------------------------------------------------------------- geometry
def _features(X, Y, lon, identity=None):
    """Radial offset h (mm) of the facial features at chart (X, Y); ``identity`` scales some."""
    ax = np.abs(X)
    idn = identity or {}
    h = np.zeros_like(X)
    h += 2.0 * _g(X, Y, 0, 62, 42, 20)                                   # forehead
    h += 4.5 * _g(ax, Y, 30, BROW_Y, 19, 5.5) + 2.5 * _g(X, Y, 0, BROW_Y - 5, 9, 7)
    h += -7.0 * _g(ax, Y, EYE_X + 2, EYE_Y + 1, 20, 12)                     # eye sockets
    h += 4.6 * _g(ax, Y, EYE_X + 1.5, EYE_Y, 14, 8.5)                        # eyeballs
    eye = _eye_mask(X, Y, 1) + _eye_mask(X, Y, -1)
    h += -EYE_RECESS * eye
    # Upper lid fold just above the opening.
    for side in (1, -1):
        s, yl, yu = _almond(X, Y, side)
        h += 0.9 * np.exp(-0.5 * ((Y - yu - 2.2) / 1.6) ** 2) * _smoothstep(1.2, 0.6, np.abs(s))
    # Nose: a ridge from the nasion to the tip, then a quick fall to the upper lip.
    nose_scale = 1.0 + 0.3 * idn.get("nose_size", 0.0)
    s = _smoothstep(NASION_Y + 2, TIP_Y, Y)
    amp = np.where(Y > NASION_Y + 2, 2.5 * np.exp(-0.5 * ((Y - NASION_Y - 2) / 6) ** 2),
                   2.5 + 18.5 * s ** 1.25)
    amp = amp * np.where(Y < TIP_Y, np.exp(-0.5 * ((Y - TIP_Y) / 5.0) ** 2), 1.0)
    width = 5.5 + 5.0 * s
    nose = amp * np.exp(-0.5 * (X / width) ** 2)
    nose += 5.5 * _g(ax, Y, 11.5, TIP_Y - 3.5, 4.5, 4.5) + 2.5 * _g(X, Y, 0, TIP_Y + 1, 6, 5)
    h += nose * nose_scale
    h += 5.0 * _g(ax, Y, 44, EYE_Y - 22, 17, 13) + 3.0 * _g(ax, Y, 52, EYE_Y - 8, 13, 7)
    h += 1.8 * idn.get("cheek_fullness", 0.0) * _g(ax, Y, 44, EYE_Y - 32, 16, 10)
    # Mouth: muzzle, lips, the recessed band between them, corners, mentolabial fold.
    h += 6.5 * _g(X, Y, 0, MOUTH_Y + 4, 30, 19)
    h += 3.2 * _g(X, Y, 0, MOUTH_Y + 4.2, 19, 3.4) * (1 + 0.25 * _g(X, Y, 0, MOUTH_Y, 4, 30))
    h += 3.6 * _g(X, Y, 0, MOUTH_Y - 5.0, 17, 3.8)
    h += -1.6 * _mouth_band(X, Y) - 1.4 * _g(ax, Y, MOUTH_W, MOUTH_Y, 3, 3)
    h += -1.8 * _g(X, Y, 0, MOUTH_Y - 14, 15, 3.2) - 0.7 * _g(X, Y, 0, MOUTH_Y + 12, 2.5, 4)
    h += (5.0 + 4.0 * idn.get("chin_protrusion", 0.0)) * _g(X, Y, 0, CHIN_Y, 15, 11)
    # Ears (angles: at the sides, slightly behind the middle).
    for side in (1, -1):
        dl = side * lon - np.deg2rad(97)
        el = (Y / R_CHART) - np.deg2rad(-4)
        ear = np.exp(-0.5 * ((dl / 0.12) ** 2 + (el / 0.26) ** 2) ** 1.5)
        concha = np.exp(-0.5 * (((dl + 0.02) / 0.06) ** 2 + ((el + 0.04) / 0.09) ** 2))
        h += 11.0 * ear - 5.5 * concha
    h += 4.0 * _hair_mask(X, Y, lon)
    return h


def _ear_mask(lon, Y):
    m = np.zeros_like(lon)
    for side in (1, -1):
        dl = side * lon - np.deg2rad(97)
        el = (Y / R_CHART) - np.deg2rad(-4)
        m = np.maximum(m, np.exp(-0.5 * ((dl / 0.12) ** 2 + (el / 0.26) ** 2) ** 1.5))
    return m


def _hair_mask(X, Y, lon):
    m = _smoothstep(-3, 3, Y - _hairline()(lon))
    return m * (1 - _smoothstep(0.25, 0.6, _ear_mask(lon, Y)))


def _base_radius(d, identity=None):
    wide = 1.0 + 0.04 * (identity or {}).get("head_width", 0.0)
    r_cr = _ellipsoid_exit(d, np.array([0.0, 12.0, -8.0]), np.array([75.0 * wide, 100.0, 95.0]))
    r_face = _superquadric_exit(d, np.array([0.0, -46.0, 10.0]),
                                np.array([60.0 * wide, 70.0, 80.0]), 2.0, 3.0, 0.22)
    r_neck = _superquadric_exit(d, np.array([0.0, -80.0, -18.0]), np.array([54.0, 90.0, 52.0]),
                                2.0, 8.0)
    r = _smax(r_cr, r_face, 14.0)
    return _smax(r, r_neck, 16.0)


def _surface(lon, theta, extra_h=0.0, identity=None):
    """(N, 3) design-frame points at angles (lon, theta) with an extra radial offset."""
    d = _dirs(lon, theta)
    X, Y = _chart(lon, theta)
    r = _base_radius(d, identity) + _features(X, Y, lon, identity) + extra_h
    return CENTRE + d * r[..., None]


# ---------------------------------------------------------------------------- grid & warps
def _inverse_cdf(density, lo, hi, t, n=8192):
    x = np.linspace(lo, hi, n)
    rho = density(x)
    cdf = np.concatenate([[0], np.cumsum(0.5 * (rho[1:] + rho[:-1]) * np.diff(x))])
    cdf /= cdf[-1]
    return np.interp(t, cdf, x), (x, cdf)


def _lon_density_geom(lon):
    return 0.32 + _smoothstep(np.deg2rad(105), np.deg2rad(60), np.abs(lon))


def _lon_density_uv(lon):
    return 0.075 + _smoothstep(np.deg2rad(105), np.deg2rad(62), np.abs(lon))


def _theta_face_window(theta):
    return _smoothstep(np.deg2rad(12), np.deg2rad(35), theta) * \
        _smoothstep(np.deg2rad(152), np.deg2rad(128), theta)


def _theta_density_geom(theta, band_gain):
    tm = np.pi / 2 - MOUTH_Y / R_CHART
    te = np.pi / 2 - EYE_Y / R_CHART
    band = np.exp(-0.5 * ((theta - tm) / (0.9 * BAND_H / R_CHART)) ** 2)
    neck = _smoothstep(np.deg2rad(135), np.deg2rad(150), theta) * \
        _smoothstep(np.deg2rad(176), np.deg2rad(166), theta)
    return (0.3 + _theta_face_window(theta) + 0.9 * np.exp(-0.5 * ((theta - te) / 0.045) ** 2)
            + 0.5 * neck + band_gain * band)


def _theta_density_uv(theta):
    tm = np.pi / 2 - MOUTH_Y / R_CHART
    te = np.pi / 2 - EYE_Y / R_CHART
    band = np.exp(-0.5 * ((theta - tm) / (0.9 * BAND_H / R_CHART)) ** 2)
    return (0.1 + 0.45 * _smoothstep(np.deg2rad(125), np.deg2rad(160), theta)
            + 0.6 * _theta_face_window(theta) + 0.25 * np.exp(-0.5 * ((theta - te) / 0.04) ** 2)
            + 2.0 * band)


def _band_gain(n_rows: int, target_rows: float = 5.0) -> float:
    """Gain of the mouth-line density spike so that ~target_rows rings fall inside the band."""
    x = np.linspace(0, np.pi, 8192)
    tm = np.pi / 2 - MOUTH_Y / R_CHART
    inb = np.abs(x - tm) <= BAND_H / R_CHART
    base = _theta_density_geom(x, 0.0)
    spike = _theta_density_geom(x, 1.0) - base
    b0, b1 = np.trapezoid(base * inb, x), np.trapezoid(spike * inb, x)
    t0, t1 = np.trapezoid(base, x), np.trapezoid(spike, x)
    f = target_rows / n_rows
    return max(0.0, (f * t0 - b0) / (b1 - f * t1))


# ---------------------------------------------------------------------------- expressions
def _jaw_weight(X, Y, lon):
    """1 on the mandible (below the mouth line / the line from the mouth corner to the jaw
    hinge, above the jaw's lower border), 0 on the skull and the lower neck."""
    ax = np.abs(X)
    lateral = _softplus(ax - MOUTH_W, 4.0)
    deg = np.rad2deg(np.abs(lon))
    # up from the mouth corner to the hinge in front of the ear, then down the ramus' back edge
    yb = MOUTH_Y + 0.35 * lateral - 3.0 * _softplus(deg - 88.0, 3.0)
    tau = BAND_H + 0.3 * lateral
    w = _smoothstep(0, 1, 0.5 + (yb - Y) / (2 * tau))
    # The under-chin moves rigidly with the jaw; the fade happens on the (vertical) throat so that
    # the chin's backward swing shears the throat instead of folding the under-chin.
    y_low = np.interp(deg, [0, 40, 70, 100, 180], [-112, -108, -92, -66, -66])
    fade = np.interp(deg, [0, 30, 70, 180], [24, 26, 44, 44])
    w = w * _smoothstep(y_low - fade, y_low + 2, Y)
    w = w * _smoothstep(126, 88, deg)
    return w


def _rotate_jaw(p, w):
    """Rotate by JAW_ANGLE * w about the hinge axis (parallel to X) and glide JAW_GLIDE * w
    forwards (the condyle slides forwards as the jaw opens)."""
    a = JAW_ANGLE * w
    dy, dz = p[:, 1] - JAW_AXIS[0], p[:, 2] - JAW_AXIS[1]
    ca, sa = np.cos(a), np.sin(a)
    out = p.copy()
    out[:, 1] = JAW_AXIS[0] + dy * ca - dz * sa
    out[:, 2] = JAW_AXIS[1] + dz * ca + dy * sa + JAW_GLIDE * w
    return out


def _blink_target(X, Y, side):
    """Chart Y after closing the eye at ``side``: the opening collapses onto a line 25 % up."""
    s, yl, yu = _almond(X, Y, side)
    inside = np.abs(s) < 1
    yl = np.where(inside, yl, EYE_Y)
    yu = np.where(inside, yu, EYE_Y)
    ym = yl + 0.25 * (yu - yl)
    k = 1 - BLINK_LEFT
    above = Y - (yu - ym) * k * (1 - _smoothstep(0, 9.0, Y - yu))
    below = Y + (ym - yl) * k * (1 - _smoothstep(0, 6.0, yl - Y))
    mid = ym + (Y - ym) * (1 - k)
    out = np.where(Y > yu, above, np.where(Y < yl, below, mid))
    return np.where(inside, out, Y)


def _expression_points(name, lon, theta, neutral):
    X, Y = _chart(lon, theta)
    ax = np.abs(X)
    n = neutral
    d = _dirs(lon, theta)
    if name == "jawOpen":
        t = np.clip((MOUTH_Y + BAND_H - Y) / (2 * BAND_H), 0, 1)
        lens = np.clip(1 - (X / MOUTH_W) ** 2, 0, None)
        push = 11.0 * 4 * t * (1 - t) * lens ** 0.7
        p = n - d * push[:, None]
        return _rotate_jaw(p, _jaw_weight(X, Y, lon))
    if name in ("eyeBlink_L", "eyeBlink_R"):
        side = 1 if name.endswith("_L") else -1
        y2 = _blink_target(X, Y, side)
        th2 = np.pi / 2 - y2 / R_CHART
        X2, _ = _chart(lon, th2)
        # Cancel the opening's recess where the lid now lies and bulge over the cornea.
        fill = EYE_RECESS * _eye_mask(X2, y2, side) + 1.0 * _g(side * X2, y2, EYE_X, EYE_Y, 9, 4.5)
        return _surface(lon, th2, extra_h=fill)
    if name in ("browInnerUp", "browOuterUp_L", "browOuterUp_R"):
        if name == "browInnerUp":
            g = np.exp(-0.5 * ((ax - 13) / 11) ** 2)
        else:
            side = 1 if name.endswith("_L") else -1
            g = np.exp(-0.5 * ((side * X - 42) / 11) ** 2)
        dy = Y - BROW_Y
        prof = np.where(dy > 0, np.exp(-0.5 * (dy / 14) ** 2), np.exp(-0.5 * (dy / 7) ** 2))
        shift = 7.0 * g * prof
        th2 = theta - shift / R_CHART
        return _surface(lon, th2, extra_h=0.8 * g * prof)
    if name in ("mouthSmile_L", "mouthSmile_R", "mouthFrown_L", "mouthFrown_R"):
        side = 1 if name.endswith("_L") else -1
        g = _g(side * X, Y, MOUTH_W, MOUTH_Y, 13, 12)
        if name.startswith("mouthSmile"):
            disp = np.array([3.0 * side, 5.5, -3.5])
            bulge = 2.5 * _g(side * X, Y, 36, MOUTH_Y + 16, 12, 10)
        else:
            disp = np.array([0.8 * side, -5.0, -1.0])
            bulge = np.zeros_like(g)
        return n + g[:, None] * disp + d * bulge[:, None]
    if name == "mouthPucker":
        g = _g(X, Y, 0, MOUTH_Y, 22, 11)
        p = n.copy()
        p[:, 0] -= 0.35 * g * n[:, 0]
        p[:, 2] += 7.0 * g
        return p
    if name == "cheekPuff":
        g = _g(ax, Y, 40, MOUTH_Y + 10, 15, 15)
        return n + d * (9.0 * g)[:, None]
    raise KeyError(name)


def _identity_points(name, lon, theta, neutral):
    """Identity modes: per unit weight a few mm of smooth change (weights ~[-2, 2])."""
    X, Y = _chart(lon, theta)
    deg = np.rad2deg(np.abs(lon))
    if name in ("head_width", "nose_size", "chin_protrusion", "cheek_fullness"):
        return _surface(lon, theta, identity={name: 1.0})
    p = neutral.copy()
    if name == "head_depth":                 # the back of the skull (occiput) grows / shrinks
        p[:, 2] -= 0.06 * _softplus(-20.0 - neutral[:, 2], 8.0) * _smoothstep(-90, -40, Y)
        return p
    if name == "jaw_width":                  # lower face wider / narrower
        p[:, 0] += 0.07 * neutral[:, 0] * _smoothstep(-25, -75, Y) * _smoothstep(125, 95, deg) \
            * _smoothstep(-140, -105, Y)
        return p
    if name == "face_length":                # lower face longer / shorter
        p[:, 1] -= 7.0 * _smoothstep(TIP_Y, CHIN_Y, Y) * _smoothstep(120, 80, deg) \
            * _smoothstep(-150, -112, Y)
        return p
    if name == "eye_spacing":                # both eye regions slide sideways
        p[:, 0] += np.sign(X) * 1.6 * _g(np.abs(X), Y, EYE_X, EYE_Y, 16, 16)
        return p
    raise KeyError(name)


# ---------------------------------------------------------------------------- assembly
def _grid(resolution: int):
    n_lat = int(resolution)
    n_lon = int(round(1.75 * resolution))
    if n_lat < 16:
        raise ValueError(f"resolution must be >= 16, got {resolution}")
    n_lon += n_lon % 2
    # Columns: lon at u = i / n_lon, u = 0.5 the front; symmetric about lon = 0.
    ti = np.arange(n_lon) / n_lon
    lon, _ = _inverse_cdf(_lon_density_geom, -np.pi, np.pi, ti)
    lon = 0.5 * (lon - lon[(n_lon - np.arange(n_lon)) % n_lon])
    lon[0] = -np.pi
    gain = _band_gain(n_lat)
    tj = np.arange(1, n_lat) / n_lat
    theta, _ = _inverse_cdf(lambda t: _theta_density_geom(t, gain), 0.0, np.pi, tj)
    return n_lon, n_lat, lon, theta


def _uv_of(lon, theta):
    _, (xl, cl) = _inverse_cdf(_lon_density_uv, -np.pi, np.pi, 0.0)
    _, (xt, ct) = _inverse_cdf(_theta_density_uv, 0.0, np.pi, 0.0)
    u = np.interp(lon, xl, cl)
    v = 1.0 - np.interp(theta, xt, ct)
    return u, v


def _topology(n_lon: int, n_lat: int):
    rings = n_lat - 1
    nv = n_lon * rings + 2
    top, bottom = 0, nv - 1

    def vid(i, j):  # ring j in [0, rings), column i (wraps)
        return 1 + j * n_lon + (i % n_lon)

    def tid(i, j):  # uv of ring j, column i in [0, n_lon] (seam duplicated)
        return j * (n_lon + 1) + i

    n_ring_uv = rings * (n_lon + 1)
    faces, fuv = [], []
    i = np.arange(n_lon)
    for j in range(rings - 1):
        a, b, c, dd = vid(i, j), vid(i, j + 1), vid(i + 1, j), vid(i + 1, j + 1)
        ta, tb, tc, td = tid(i, j), tid(i, j + 1), tid(i + 1, j), tid(i + 1, j + 1)
        # Mirror the diagonals across the front (u = 0.5) so the mesh is left-right symmetric.
        left = i < n_lon // 2
        f1 = np.where(left[:, None], np.stack([a, b, c], 1), np.stack([a, b, dd], 1))
        f2 = np.where(left[:, None], np.stack([c, b, dd], 1), np.stack([a, dd, c], 1))
        t1 = np.where(left[:, None], np.stack([ta, tb, tc], 1), np.stack([ta, tb, td], 1))
        t2 = np.where(left[:, None], np.stack([tc, tb, td], 1), np.stack([ta, td, tc], 1))
        faces += [f1, f2]
        fuv += [t1, t2]
    faces.append(np.stack([np.full(n_lon, top), vid(i, 0), vid(i + 1, 0)], 1))
    fuv.append(np.stack([n_ring_uv + i, tid(i, 0), tid(i + 1, 0)], 1))
    faces.append(np.stack([vid(i, rings - 1), np.full(n_lon, bottom), vid(i + 1, rings - 1)], 1))
    fuv.append(np.stack([tid(i, rings - 1), n_ring_uv + n_lon + i, tid(i + 1, rings - 1)], 1))
    return nv, np.concatenate(faces).astype(np.int32), np.concatenate(fuv).astype(np.int32)


def _parts(X, Y, lon):
    hair = _hair_mask(X, Y, lon) > 0.5
    neck = (Y < _neckline(lon)) & ~hair
    face = ~hair & ~neck
    ax = np.abs(X)
    front = np.abs(lon) < np.deg2rad(85)
    out = {"face": face, "hair": hair, "neck": neck}
    interior = front & (_mouth_band(X, Y, soft=0.01) > 0.5)
    lips = front & (((X / (MOUTH_W + 5)) ** 2 + ((Y - MOUTH_Y) / 11.0) ** 2) < 1) & ~interior
    out.update(mouth_interior=interior, lips=lips, mouth=interior | lips)
    for side, tag in ((1, "L"), (-1, "R")):
        s, yl, yu = _almond(X, Y, side)
        # Strictly inside the opening, so a texture painted on this part closes with the lids.
        opening = front & (np.abs(s) < 1) & (np.minimum(yu - Y, Y - yl) > 0.5)
        region = front & ((((side * X - EYE_X - 1.5) / 26.0) ** 2 + ((Y - EYE_Y) / 14.0) ** 2) < 1)
        out[f"eye_{tag}"] = opening
        out[f"eye_region_{tag}"] = region | opening
        out[f"iris_{tag}"] = opening & (((side * X - EYE_X) ** 2 + (Y - EYE_Y) ** 2) < IRIS_R ** 2)
    out["brows"] = front & ((((ax - 31) / 19.0) ** 2 + ((Y - BROW_Y - 1) / 5.0) ** 2) < 1)
    out["nose"] = front & (ax < 20) & (Y < NASION_Y + 4) & (Y > TIP_Y - 12) & \
        ((np.abs(X) < 8 + 0.6 * (NASION_Y - Y)) | (Y < TIP_Y))
    out["ears"] = _ear_mask(lon, Y) > 0.35
    return {k: np.flatnonzero(v & (face if k not in ("face", "hair", "neck") else True))
            for k, v in out.items()}


def procedural_head(resolution: int = 64) -> HeadModel:
    """The built-in analytic head (mm, +Y up, face towards +Z, origin = bounding-box centre).

    ``resolution`` is the number of latitude steps (rings + 1); columns = round(1.75 * it).
    The default gives 7058 vertices and 14112 triangles. Expression names in
    :data:`EXPRESSIONS`, identity modes in :data:`IDENTITIES` (weights ~[-2, 2]).
    """
    n_lon, n_lat, lon_c, theta_r = _grid(resolution)
    rings = n_lat - 1
    lon = np.concatenate([[0.0], np.tile(lon_c, rings), [0.0]])
    theta = np.concatenate([[0.0], np.repeat(theta_r, n_lon), [np.pi]])
    neutral = _surface(lon, theta)
    offset = -(neutral.min(axis=0) + neutral.max(axis=0)) / 2
    nv, faces, face_uvs = _topology(n_lon, n_lat)
    assert nv == len(neutral)
    # UVs: ring uvs (with the seam column duplicated at u = 1), then the pole wedges.
    u_cols, _ = _uv_of(lon_c, np.zeros_like(lon_c))
    u_cols = np.concatenate([u_cols, [1.0]])
    u_cols[0] = 0.0
    _, v_rows = _uv_of(np.zeros_like(theta_r), theta_r)
    ring_uv = np.stack(np.meshgrid(u_cols, v_rows), axis=-1).reshape(-1, 2)
    mids = 0.5 * (u_cols[:-1] + u_cols[1:])
    pole_uv = np.concatenate([np.stack([mids, np.ones(n_lon)], 1),
                              np.stack([mids, np.zeros(n_lon)], 1)])
    uvs = np.concatenate([ring_uv, pole_uv])
    ex = np.stack([_expression_points(n, lon, theta, neutral) - neutral for n in EXPRESSIONS])
    ex[:, [0, -1]] = 0.0                                   # poles never move
    idd = np.stack([_identity_points(n, lon, theta, neutral) - neutral for n in IDENTITIES])
    X, Y = _chart(lon, theta)
    verts = neutral + offset
    parts = _parts(X, Y, lon)
    landmarks = _landmarks(verts, offset, parts)
    head = HeadModel(
        name=f"procedural{resolution}", vertices=verts, faces=faces, uvs=uvs, face_uvs=face_uvs,
        identity_names=list(IDENTITIES), identity_deltas=idd,
        expression_names=list(EXPRESSIONS), expression_deltas=ex, parts=parts,
        landmarks=landmarks, units="mm",
    )
    return head.validate()


def _landmarks(verts, offset, parts):
    def at(x, y):
        lon, th = np.array([x / R_CHART]), np.array([np.pi / 2 - y / R_CHART])
        p = _surface(lon, th)[0] + offset
        return int(np.argmin(np.linalg.norm(verts - p, axis=1)))

    nose = parts["nose"]
    lm = {
        "eye_L": at(EYE_X, EYE_Y), "eye_R": at(-EYE_X, EYE_Y),
        "nose_tip": int(nose[np.argmax(verts[nose, 2])]),
        "mouth_center": at(0.0, MOUTH_Y), "mouth_corner_L": at(MOUTH_W, MOUTH_Y),
        "mouth_corner_R": at(-MOUTH_W, MOUTH_Y), "chin": at(0.0, CHIN_Y - 8),
        "brow_L": at(33.0, BROW_Y), "brow_R": at(-33.0, BROW_Y), "forehead": at(0.0, 62.0),
    }
    return lm


def procedural_uv_masks(size: int = 512) -> dict[str, np.ndarray]:
    """Anti-aliased paint masks of the procedural head in its UV space, (size, size) float32 in
    [0, 1] with row 0 at v = 1 (image convention): ``eye_L/R`` (openings), ``iris_L/R``,
    ``mouth_interior``, ``lips``, ``brows``, ``hair``. They do not depend on ``resolution``."""
    _, (xl, cl) = _inverse_cdf(_lon_density_uv, -np.pi, np.pi, 0.0)
    _, (xt, ct) = _inverse_cdf(_theta_density_uv, 0.0, np.pi, 0.0)
    c = (np.arange(size) + 0.5) / size
    lon = np.interp(c, cl, xl)
    theta = np.interp(c, ct, xt)
    LON, TH = np.meshgrid(lon, theta)
    X, Y = _chart(LON, TH)
    ax = np.abs(X)
    out = {}
    for side, tag in ((1, "L"), (-1, "R")):
        m = _eye_mask(X, Y, side, soft=0.4)
        out[f"eye_{tag}"] = m
        r = np.hypot(side * X - EYE_X, Y - EYE_Y)
        out[f"iris_{tag}"] = m * _smoothstep(IRIS_R + 0.4, IRIS_R - 0.4, r)
    out["mouth_interior"] = _mouth_band(X, Y, soft=0.15)
    lips = _smoothstep(1.0, 0.8, np.hypot(X / (MOUTH_W + 3), (Y - MOUTH_Y) / 10.5))
    out["lips"] = np.clip(lips - out["mouth_interior"], 0, 1)
    out["brows"] = _smoothstep(1.0, 0.7, np.hypot((ax - 31) / 19.0, (Y - BROW_Y - 1) / 4.5))
    out["hair"] = _hair_mask(X, Y, LON)
    return {k: v.astype(np.float32) for k, v in out.items()}
