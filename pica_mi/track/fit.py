"""Fitting the ICT head to 2D face-mesh landmarks: least squares on the reprojection error.

Model (head frame, mm): landmark ``k`` of a frame is ``X_k = M_k + sum_i a_i I_ik +
sum_j e_j E_jk`` (:class:`~pica_mi.track.ict_map.LandmarkBasis`: ``a`` identity weights, once
per video; ``e`` expression weights in [0, 1], per frame). A pinhole camera (focal ``f`` px,
principal point at the image centre, OpenCV axes) sees it at ``x = R X + t`` (the head pose
in camera coordinates, per frame), ``u = f x / z + c``.

Residuals are the reprojection errors in per cent of the face's size in the image (the mean
of the landmarks' x and y extents), weighted by the landmark map's ``weights``, so that the
regularisers mean the same at any resolution. Regularisers: ``lambda_identity |a|^2``,
``lambda_expression |e|^2`` and, per frame, ``lambda_temporal |e - e_previous|^2``.

* :meth:`Fitter.fit_frame`: Gauss-Newton on (rotation increment, translation, expression),
  the expression projected onto [0, 1] after each step, warm-started from the previous frame.
* :meth:`Fitter.calibrate`: identity with the key frames' poses and expressions, jointly
  (Gauss-Newton; each frame's block is eliminated by its Schur complement, so a round costs
  one small solve per frame and one for the identity).
* :func:`estimate_focal`: the focal length whose calibration on the key frames reaches the
  smallest objective (data terms plus the identity and expression regularisers), over a grid of vertical fields of view (10 to 64 degrees), refined by a
  parabola in log focal through the best grid point and its neighbours.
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
    lambda_expression: float = 1.0
    lambda_temporal: float = 2.0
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
        centre = obs.mean(0)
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
        s = 100.0 / self._scale(obs)
        w = (self.sqrt_w * s)[:, None]
        nE = len(self.expr_index)
        lam_e = cfg.lambda_expression
        for it in range(n_it):
            use_e = fit_expression and (prev is not None or it >= 3)
            X = self.points(cur.e)
            uv, Q, D = self._project(X, cur.R, cur.t, f)
            r = ((uv - obs) * w).reshape(-1)
            # Jacobian columns: rotation increment (3), translation (3), expression (nE)
            Jr = -np.einsum("kab,kbc->kac", D, _skew(Q))
            Jt = D
            cols = [Jr, Jt]
            if use_e:
                ER = np.einsum("jkc,dc->kdj", self.E, cur.R)       # (K, 3, nE)
                cols.append(np.einsum("kab,kbj->kaj", D, ER))
            J = np.concatenate(cols, axis=2) * w[:, :, None]
            J = J.reshape(-1, J.shape[2])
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
        cur.rms = float(np.sqrt(np.mean(np.sum((uv - obs) ** 2, axis=1))))
        return cur

    def cost(self, obs: np.ndarray, fr: Frame, f: float) -> float:
        """The data term (weighted, in per cent of the face size, squared and summed)."""
        uv, _, _ = self._project(self.points(fr.e), fr.R, fr.t, f)
        s = 100.0 / self._scale(obs)
        return float(np.sum(((uv - obs) * (self.sqrt_w * s)[:, None]) ** 2))

    # --------------------------------------------------------------------------- identity
    def _jacobians(self, obs: np.ndarray, fr: Frame, f: float):
        """Weighted residuals (2K,), their Jacobian in (rotation increment, translation,
        expression) (2K, 6 + E) and in identity (2K, I)."""
        s = 100.0 / self._scale(obs)
        w = (self.sqrt_w * s)[:, None]
        uv, Q, D = self._project(self.points(fr.e), fr.R, fr.t, f)
        r = ((uv - obs) * w).reshape(-1)
        ER = np.einsum("jkc,dc->kdj", self.E, fr.R)
        IR = np.einsum("ikc,dc->kdi", self.I, fr.R)
        Jf = np.concatenate([-np.einsum("kab,kbc->kac", D, _skew(Q)), D,
                             np.einsum("kab,kbj->kaj", D, ER)], axis=2) * w[:, :, None]
        Ja = np.einsum("kab,kbi->kai", D, IR) * w[:, :, None]
        return r, Jf.reshape(-1, Jf.shape[2]), Ja.reshape(-1, Ja.shape[2])

    def calibrate(self, observations: list, f: float) -> tuple[list, float]:
        """Identity and the key frames' poses and expressions, jointly (Gauss-Newton, the
        per-frame blocks eliminated by their Schur complement); returns the frames and the
        objective (data terms and regularisers: the MAP cost, doubled)."""
        cfg = self.cfg
        nI = len(self.I)
        nE = len(self.expr_index)
        self.set_identity(np.zeros(nI))
        frames = [self.fit_frame(o, f, fit_expression=False, iterations=12)
                  for o in observations]
        reg = np.zeros(6 + nE)
        reg[6:] = cfg.lambda_expression
        for _ in range(cfg.calibration_rounds):
            S = np.eye(nI) * cfg.lambda_identity
            b = cfg.lambda_identity * self.a
            blocks = []
            for o, fr in zip(observations, frames):
                r, Jf, Ja = self._jacobians(o, fr, f)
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
        prior = cfg.lambda_identity * float(self.a @ self.a) + cfg.lambda_expression \
            * sum(float(fr.e @ fr.e) for fr in frames)
        return frames, float(data + prior)


def focal_from_fov(fov_y_deg: float, height: int) -> float:
    return 0.5 * height / np.tan(np.radians(fov_y_deg) / 2)


def estimate_focal(fitter: Fitter, observations: list,
                   fovs=(10.0, 14.0, 18.0, 22.0, 26.0, 31.0, 38.0, 48.0, 64.0)) -> float:
    """The focal length (px) of the smallest calibration objective (module docstring). The
    focal length is weakly determined by a face's landmarks: expect 10-30 % errors when
    the head turns little; give ``--focal`` when it is known."""
    fs = np.array([focal_from_fov(v, fitter.height) for v in fovs])
    costs = np.array([fitter.calibrate(observations, f)[1] for f in fs])
    i = int(np.argmin(costs))
    if 0 < i < len(fs) - 1:
        x = np.log(fs[i - 1:i + 2])
        y = costs[i - 1:i + 2]
        a, b, _ = np.polyfit(x, y, 2)
        if a > 0:
            xm = np.clip(-b / (2 * a), x[0], x[2])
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
