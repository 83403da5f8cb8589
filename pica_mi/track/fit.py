"""Fitting the ICT head to face-mesh landmarks: least squares on the reprojection error and
on MediaPipe's relative depths.

Model (head frame, mm): landmark ``k`` of a frame is ``X_k = M_k + sum_i a_i I_ik +
sum_j e_j E_jk`` (:class:`~pica_mi.track.ict_map.LandmarkBasis`: ``a`` identity weights, once
per video; ``e`` expression weights in [0, 1], per frame). A pinhole camera (focal ``f`` px,
principal point at the image centre, OpenCV axes) sees it at ``x = R X + t`` (the head pose
in camera coordinates, per frame), ``u = f x / z + c``.

Residuals, in per cent of the face's size in the image (the mean of the landmarks' x and y
extents) and weighted by the landmark map's ``weights``, so that the regularisers mean the same
at any resolution:

* the reprojection errors ``u_k - u_k^seen`` (2 per landmark);
* with 3-column landmarks (:class:`~pica_mi.track.mediapipe_mesh.FaceMesh`'s depth), the
  relative depths on the weak-perspective scale, ``f (z_k / mean(z) - 1)`` against the seen
  depths minus their mean, weighted by ``sqrt(lambda_depth)``. MediaPipe's depths follow the
  head's pitch, which the 2D landmarks of a nearly flat face pin down poorly: without them a
  nod is half absorbed by expressions and translation.

Regularisers: ``lambda_identity |a|^2``, ``lambda_expression |e|^2`` and, per frame,
``lambda_temporal |e - e_previous|^2``.

* :meth:`Fitter.fit_frame`: Gauss-Newton on (rotation increment, translation, expression),
  the expression projected onto [0, 1] after each step, warm-started from the previous frame.
* :meth:`Fitter.calibrate`: identity with the key frames' poses and expressions, jointly
  (Gauss-Newton; each frame's block is eliminated by its Schur complement, so a round costs
  one small solve per frame and one for the identity).
* :func:`estimate_focal`: the focal length whose calibration on the key frames reaches the
  smallest objective (data terms plus the identity and expression regularisers), over a grid of
  vertical fields of view (10 to 64 degrees), refined by a parabola in log focal through the
  best grid point and its neighbours. The identity is held less tightly there
  (``lambda_identity_focal``): a stiff identity prior makes a wide field of view's perspective
  stand in for the person's face shape, and the estimate drifts to short focal lengths.
* :func:`smooth_track`: Gaussian smoothing along time (``sigma`` frames) of rotations (as
  sign-aligned quaternions), translations and expressions, within runs of consecutive frames.
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

__all__ = ["FitConfig", "Frame", "Fitter", "estimate_focal", "smooth_track", "rotvec",
           "rotation_from_vec", "R_FRONT", "DEFAULT_EXCLUDED"]

#: the head frame (+Y up, face towards +Z) seen frontally by an OpenCV camera (+Y down, +Z
#: forward): a half turn about x
R_FRONT = np.diag([1.0, -1.0, -1.0])
#: expressions that move no landmark of the face mesh (gaze, pupils): not fitted
DEFAULT_EXCLUDED = ("PupilDilate_L", "PupilDilate_R", "eyeLookDown_L", "eyeLookDown_R",
                    "eyeLookIn_L", "eyeLookIn_R", "eyeLookOut_L", "eyeLookOut_R",
                    "eyeLookUp_L", "eyeLookUp_R")


@dataclass
class FitConfig:
    identity_modes: int = 30
    lambda_identity: float = 4.0
    lambda_identity_focal: float = 1.0   # ... while the focal length is searched
    lambda_expression: float = 1.0
    lambda_temporal: float = 2.0
    lambda_depth: float = 1.0     # weight of MediaPipe's relative depths (3-column landmarks)
    iterations: int = 5           # Gauss-Newton steps per warm-started frame
    first_iterations: int = 25    # ... for a frame with no previous one
    calibration_rounds: int = 8
    keyframes: int = 10
    excluded: tuple = DEFAULT_EXCLUDED


@dataclass
class Frame:
    R: np.ndarray                 # (3, 3) camera-from-head rotation
    t: np.ndarray                 # (3,) mm
    e: np.ndarray                 # (E,) expression weights of the fitted expressions
    rms: float = float("nan")     # landmark RMS reprojection error, px


def _skew(v: np.ndarray) -> np.ndarray:
    """(..., 3) -> (..., 3, 3) cross-product matrices."""
    z = np.zeros(v.shape[:-1])
    return np.stack([np.stack([z, -v[..., 2], v[..., 1]], -1),
                     np.stack([v[..., 2], z, -v[..., 0]], -1),
                     np.stack([-v[..., 1], v[..., 0], z], -1)], -2)


def rotation_from_vec(r: np.ndarray) -> np.ndarray:
    r = np.asarray(r, np.float64)
    a = np.linalg.norm(r)
    if a < 1e-12:
        return np.eye(3) + _skew(r)
    k = _skew(r / a)
    return np.eye(3) + np.sin(a) * k + (1 - np.cos(a)) * (k @ k)


def rotvec(R: np.ndarray) -> np.ndarray:
    """Axis times angle of a rotation matrix."""
    c = np.clip((np.trace(R) - 1) / 2, -1.0, 1.0)
    a = np.arccos(c)
    w = np.array([R[2, 1] - R[1, 2], R[0, 2] - R[2, 0], R[1, 0] - R[0, 1]])
    if a < 1e-9:
        return w / 2
    if np.pi - a < 1e-6:
        d = np.sqrt(np.clip((np.diag(R) + 1) / 2, 0, None))
        i = int(np.argmax(d))
        axis = R[:, i] + np.eye(3)[i]
        return a * axis / np.linalg.norm(axis)
    return a * w / (2 * np.sin(a))


class Fitter:
    """Fits a :class:`~pica_mi.track.ict_map.LandmarkBasis` to landmarks of ``width x height``
    images (see the module docstring)."""

    def __init__(self, basis, landmark_weights: np.ndarray, width: int, height: int,
                 config: FitConfig | None = None):
        self.cfg = cfg = config or FitConfig()
        self.width, self.height = int(width), int(height)
        self.c = np.array([width / 2 - 0.5, height / 2 - 0.5])
        names = list(basis.expression_names)
        self.expr_index = np.array([i for i, n in enumerate(names) if n not in cfg.excluded])
        self.expression_names = [names[i] for i in self.expr_index]
        self.all_expression_names = names
        self.mean = basis.mean
        self.I = basis.identity[:cfg.identity_modes]
        self.E = basis.expression[self.expr_index]
        self.identity_names = list(basis.identity_names[:cfg.identity_modes])
        self.sqrt_w = np.sqrt(np.clip(landmark_weights, 0, 1))
        self.set_identity(np.zeros(len(self.I)))

    # --------------------------------------------------------------------------- model
    def set_identity(self, a: np.ndarray) -> None:
        self.a = np.asarray(a, np.float64)
        self.base = self.mean + np.tensordot(self.a, self.I, axes=1)

    def full_expression(self, e: np.ndarray) -> np.ndarray:
        out = np.zeros(len(self.all_expression_names))
        out[self.expr_index] = e
        return out

    def points(self, e: np.ndarray) -> np.ndarray:
        return self.base + np.tensordot(e, self.E, axes=1)

    @staticmethod
    def _scale(obs: np.ndarray) -> float:
        return float(max(1e-6, 0.5 * (np.ptp(obs[:, 0]) + np.ptp(obs[:, 1]))))

    def _project(self, X: np.ndarray, R: np.ndarray, t: np.ndarray, f: float):
        Q = X @ R.T
        P = Q + t
        z = P[:, 2:3]
        uv = f * P[:, :2] / z + self.c
        # d(u, v) / d(camera point): (K, 2, 3)
        D = np.zeros((len(X), 2, 3))
        D[:, 0, 0] = D[:, 1, 1] = f / z[:, 0]
        D[:, :, 2] = -f * P[:, :2] / z ** 2
        return uv, Q, D

    def initial_frame(self, obs: np.ndarray, f: float) -> Frame:
        """A frontal pose at the depth that gives the landmarks their observed size."""
        X = self.base
        size3 = 0.5 * (np.ptp(X[:, 0]) + np.ptp(X[:, 1]))
        z = f * size3 / self._scale(obs)
        centre = obs[:, :2].mean(0)
        t = np.array([(centre[0] - self.c[0]) * z / f, (centre[1] - self.c[1]) * z / f, z])
        t -= R_FRONT @ X.mean(0)
        return Frame(R_FRONT.copy(), t, np.zeros(len(self.expr_index)))

    # --------------------------------------------------------------------------- frames
    def fit_frame(self, obs: np.ndarray, f: float, prev: Frame | None = None,
                  iterations: int | None = None, fit_expression: bool = True) -> Frame:
        cfg = self.cfg
        if prev is None:
            cur = self.initial_frame(obs, f)
            n_it = cfg.first_iterations if iterations is None else iterations
            e_prev, lam_t = None, 0.0
        else:
            cur = Frame(prev.R.copy(), prev.t.copy(), prev.e.copy())
            n_it = cfg.iterations if iterations is None else iterations
            e_prev, lam_t = prev.e, cfg.lambda_temporal
        nE = len(self.expr_index)
        lam_e = cfg.lambda_expression
        for it in range(n_it):
            use_e = fit_expression and (prev is not None or it >= 3)
            r, J, _ = self._linearise(obs, cur, f, expression=use_e)
            A = J.T @ J
            g = J.T @ r
            if use_e:
                ie = slice(6, 6 + nE)
                A[ie, ie] += np.eye(nE) * (lam_e + lam_t)
                g[ie] += lam_e * cur.e
                if e_prev is not None:
                    g[ie] += lam_t * (cur.e - e_prev)
            A[np.diag_indices_from(A)] *= 1.0 + 1e-3
            A[np.diag_indices_from(A)] += 1e-9
            step = -np.linalg.solve(A, g)
            cur.R = rotation_from_vec(step[:3]) @ cur.R
            cur.t = cur.t + step[3:6]
            if use_e:
                cur.e = np.clip(cur.e + step[6:], 0.0, 1.0)
        uv, _, _ = self._project(self.points(cur.e), cur.R, cur.t, f)
        cur.rms = float(np.sqrt(np.mean(np.sum((uv - obs[:, :2]) ** 2, axis=1))))
        return cur

    def cost(self, obs: np.ndarray, fr: Frame, f: float) -> float:
        """The data terms (weighted, in per cent of the face size, squared and summed)."""
        r = self._linearise(obs, fr, f, expression=False)[0]
        return float(r @ r)

    def _depth_weight(self, obs: np.ndarray) -> float:
        return float(np.sqrt(self.cfg.lambda_depth)) if obs.shape[1] == 3 else 0.0

    def _linearise(self, obs: np.ndarray, fr: Frame, f: float, expression: bool = True,
                   identity: bool = False):
        """Weighted residuals (2K or 3K,) and their Jacobians in (rotation increment,
        translation[, expression]) (.., 6 [+ E]) and, with ``identity``, in the identity
        weights (.., I); the depth rows (module docstring) when ``obs`` has them."""
        s = 100.0 / self._scale(obs)
        sw = self.sqrt_w * s
        uv, Q, D = self._project(self.points(fr.e), fr.R, fr.t, f)
        K = len(Q)
        # d(camera point) / d(parameters): (K, 3, n)
        cols = [-_skew(Q), np.broadcast_to(np.eye(3), (K, 3, 3))]
        if expression:
            cols.append(np.einsum("jkc,dc->kdj", self.E, fr.R))
        dP = np.concatenate(cols, axis=2)
        dPa = np.einsum("ikc,dc->kdi", self.I, fr.R) if identity else None
        r = ((uv - obs[:, :2]) * sw[:, None]).reshape(-1)
        J = (np.einsum("kab,kbn->kan", D, dP) * sw[:, None, None]).reshape(2 * K, -1)
        Ja = None if dPa is None else \
            (np.einsum("kab,kbn->kan", D, dPa) * sw[:, None, None]).reshape(2 * K, -1)
        wd = self._depth_weight(obs)
        if wd > 0.0:
            z = (Q + fr.t)[:, 2]
            zm = z.mean()
            depth = f * (z / zm - 1.0)
            seen = obs[:, 2] - obs[:, 2].mean()
            wz = (sw * wd)[:, None]
            r = np.concatenate([r, (depth - seen) * wz[:, 0]])

            def depth_rows(dz):        # d depth_k / d theta = f/zm dz_k - f z_k/zm^2 mean(dz)
                return (f / zm * dz - (f * z / zm ** 2)[:, None] * dz.mean(0)) * wz

            J = np.concatenate([J, depth_rows(dP[:, 2])])
            if Ja is not None:
                Ja = np.concatenate([Ja, depth_rows(dPa[:, 2])])
        return r, J, Ja

    def calibrate(self, observations: list, f: float, lambda_identity: float | None = None
                  ) -> tuple[list, float]:
        """Identity and the key frames' poses and expressions, jointly (Gauss-Newton, the
        per-frame blocks eliminated by their Schur complement); returns the frames and the
        objective (data terms and regularisers: the MAP cost, doubled). ``lambda_identity``
        overrides the configuration's."""
        cfg = self.cfg
        lam_a = cfg.lambda_identity if lambda_identity is None else float(lambda_identity)
        nI = len(self.I)
        nE = len(self.expr_index)
        self.set_identity(np.zeros(nI))
        frames = [self.fit_frame(o, f, fit_expression=False, iterations=12)
                  for o in observations]
        reg = np.zeros(6 + nE)
        reg[6:] = cfg.lambda_expression
        for _ in range(cfg.calibration_rounds):
            S = np.eye(nI) * lam_a
            b = lam_a * self.a
            blocks = []
            for o, fr in zip(observations, frames):
                r, Jf, Ja = self._linearise(o, fr, f, identity=True)
                Aff = Jf.T @ Jf + np.diag(reg)
                Aff[np.diag_indices_from(Aff)] *= 1.0 + 1e-3
                Aff[np.diag_indices_from(Aff)] += 1e-9
                gf = Jf.T @ r
                gf[6:] += cfg.lambda_expression * fr.e
                Afa = Jf.T @ Ja
                X = np.linalg.solve(Aff, np.concatenate([Afa, gf[:, None]], axis=1))
                S += Ja.T @ Ja - Afa.T @ X[:, :nI]
                b += Ja.T @ r - Afa.T @ X[:, nI]
                blocks.append((X, Aff, gf, Afa))
            da = -np.linalg.solve(S, b)
            self.set_identity(self.a + da)
            for fr, (X, Aff, gf, Afa) in zip(frames, blocks):
                step = -(X[:, nI] + X[:, :nI] @ da)
                fr.R = rotation_from_vec(step[:3]) @ fr.R
                fr.t = fr.t + step[3:6]
                fr.e = np.clip(fr.e + step[6:], 0.0, 1.0)
        frames = [self.fit_frame(o, f, prev=fr, iterations=3) for o, fr in
                  zip(observations, frames)]
        data = sum(self.cost(o, fr, f) for o, fr in zip(observations, frames))
        prior = lam_a * float(self.a @ self.a) + cfg.lambda_expression \
            * sum(float(fr.e @ fr.e) for fr in frames)
        return frames, float(data + prior)


def focal_from_fov(fov_y_deg: float, height: int) -> float:
    return 0.5 * height / np.tan(np.radians(fov_y_deg) / 2)


def estimate_focal(fitter: Fitter, observations: list,
                   fovs=(10.0, 14.0, 18.0, 21.0, 24.0, 27.0, 30.0, 34.0, 38.0, 43.0, 48.0, 56.0,
                         64.0)) -> float:
    """The focal length (px) of the smallest calibration objective (module docstring). The
    focal length is weakly determined by a face's landmarks: expect 10-30 % errors when
    the head turns little; give ``--focal`` when it is known."""
    fs = np.array([focal_from_fov(v, fitter.height) for v in fovs])
    lam = fitter.cfg.lambda_identity_focal
    costs = np.array([fitter.calibrate(observations, f, lam)[1] for f in fs])
    i = int(np.argmin(costs))
    if 0 < i < len(fs) - 1:
        x = np.log(fs[i - 1:i + 2])
        y = costs[i - 1:i + 2]
        a, b, _ = np.polyfit(x, y, 2)
        if a > 0:
            xm = np.clip(-b / (2 * a), x.min(), x.max())     # x falls as the fov grows
            return float(np.exp(xm))
    return float(fs[i])


def _quat(R: np.ndarray) -> np.ndarray:
    w = np.sqrt(max(0.0, 1 + np.trace(R))) / 2
    if w > 1e-3:
        return np.array([w, (R[2, 1] - R[1, 2]) / (4 * w), (R[0, 2] - R[2, 0]) / (4 * w),
                         (R[1, 0] - R[0, 1]) / (4 * w)])
    r = rotvec(R)
    a = np.linalg.norm(r)
    return np.concatenate([[np.cos(a / 2)], np.sin(a / 2) * r / max(a, 1e-12)])


def _rot(q: np.ndarray) -> np.ndarray:
    w, x, y, z = q / np.linalg.norm(q)
    return np.array([[1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
                     [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
                     [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)]])


def smooth_track(frames: list, indices: np.ndarray, sigma: float) -> list:
    """``frames`` (fitted at video frames ``indices``, ascending) smoothed along time by a
    Gaussian of ``sigma`` frames within runs of consecutive indices; ``sigma <= 0`` returns
    them unchanged."""
    if sigma <= 0 or len(frames) < 2:
        return frames
    indices = np.asarray(indices)
    breaks = np.flatnonzero(np.diff(indices) != 1) + 1
    out = []
    radius = int(np.ceil(3 * sigma))
    for run in np.split(np.arange(len(frames)), breaks):
        q = np.array([_quat(frames[i].R) for i in run])
        for k in range(1, len(q)):
            if np.dot(q[k], q[k - 1]) < 0:
                q[k] = -q[k]
        t = np.array([frames[i].t for i in run])
        e = np.array([frames[i].e for i in run])
        n = len(run)
        for k in range(n):
            lo, hi = max(0, k - radius), min(n, k + radius + 1)
            wts = np.exp(-0.5 * ((np.arange(lo, hi) - k) / sigma) ** 2)
            wts /= wts.sum()
            src = frames[run[k]]
            out.append(Frame(_rot(wts @ q[lo:hi]), wts @ t[lo:hi],
                             np.clip(wts @ e[lo:hi], 0, 1), src.rms))
    return out
