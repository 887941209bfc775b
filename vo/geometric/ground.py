"""The road plane that fixes the monocular scale (VISO2-M's idea): road features triangulated with
a unit baseline, the plane as the mode of their heights refined by total least squares, and
the homography re-tracking of the road features (see :mod:`vo.geometric`).
"""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np

from .config import GeometricConfig
from .features import track_features


def fit_ground_plane(X: np.ndarray, cfg: GeometricConfig
                     ) -> tuple[float, float, int, np.ndarray] | None:
    """Return ``(height, height_std, n_inliers, normal (3,))`` of the road plane through ``X (M, 3)``.

    Points are in the camera frame (y down), in any unit (mono: the step's unit baseline). As
    VISO2-M does, the plane is found as the *mode* of the points' heights along the road
    normal: walls, cars and trees spread over many heights, the road piles up at one. The
    normal is searched on a grid around its prior (the camera's down axis +y tilted by the known
    ``cfg.ground_pitch_deg``, then pitched up to ``cfg.ground_search_pitch_deg`` more and rolled
    up to ``cfg.ground_search_roll_deg``): the one
    whose heights have the highest density peak (most heights within ``cfg.ground_inlier_rel``
    times the median height of one another) wins, and the peak's height is the first
    estimate. The plane is then refined by total least squares on the points within that
    relative distance of it (three times), its normal staying within
    ``cfg.ground_max_tilt_deg`` of +y. ``height_std`` is the standard error of
    the plane's distance (residual std / sqrt(inliers)); ``normal`` points down (+y-ish), the
    plane being ``normal . X = height``. None when fewer than
    ``cfg.ground_min_points`` points support it or the normal tilts too far.
    """
    X = np.asarray(X, dtype=float)
    a = math.radians(cfg.ground_pitch_deg)
    X = X[X @ np.array([0.0, math.cos(a), math.sin(a)]) > 0]    # below the camera
    if len(X) < max(3, cfg.ground_min_points):
        return None
    # candidate normals: the down axis pitched and rolled on a grid (the camera or the car may
    # pitch a few degrees: heights along a wrong normal smear the road's peak)
    p = np.radians(cfg.ground_pitch_deg + np.arange(-cfg.ground_search_pitch_deg,
                                                    cfg.ground_search_pitch_deg + 1e-9, 1.0))
    r = np.radians(np.arange(-cfg.ground_search_roll_deg, cfg.ground_search_roll_deg + 1e-9, 2.0))
    pp, rr = (a.ravel() for a in np.meshgrid(p, r, indexing="ij"))
    normals = np.c_[np.sin(rr) * np.cos(pp), np.cos(rr) * np.cos(pp), np.sin(pp)]
    y = np.sort(X @ normals.T, axis=0)                           # (M, C) heights, sorted
    bw = cfg.ground_inlier_rel * np.abs(np.median(y, axis=0))    # (C,)
    # box-kernel density at each point: how many heights lie within +-bw of it
    cnt = np.empty_like(y)
    for c in range(y.shape[1]):
        cnt[:, c] = (np.searchsorted(y[:, c], y[:, c] + bw[c], side="right")
                     - np.searchsorted(y[:, c], y[:, c] - bw[c], side="left"))
    # among the normals whose peak is within 10 % of the best, the least tilted: with few or
    # noisy road points the peak counts are noisy, and a spurious tilt biases the height
    peak = cnt.max(axis=0)
    tilt = np.hypot(pp - np.radians(cfg.ground_pitch_deg), rr)
    cand = np.flatnonzero(peak >= 0.9 * peak.max())
    j = int(cand[np.argmin(tilt[cand])])
    i = np.flatnonzero(cnt[:, j] == cnt[:, j].max())
    nb = normals[j]
    d = float(np.median(y[i, j]))          # the middle of the densest window(s)
    if d <= 0:
        return None
    cos_tilt = math.cos(math.radians(cfg.ground_max_tilt_deg))
    inl = np.abs(X @ nb - d) < cfg.ground_inlier_rel * d
    for _ in range(3):
        if inl.sum() < cfg.ground_min_points:
            return None
        P = X[inl]
        mu = P.mean(axis=0)
        n_new = np.linalg.svd(P - mu, full_matrices=False)[2][-1]
        if n_new[1] < 0:
            n_new = -n_new
        if n_new[1] <= cos_tilt or float(n_new @ mu) <= 0:
            return None
        nb, d = n_new, float(n_new @ mu)
        inl = np.abs(X @ nb - d) < cfg.ground_inlier_rel * d
    m = int(inl.sum())
    if m < cfg.ground_min_points:
        return None
    r = X[inl] @ nb - d
    std = float(np.sqrt(np.sum(r * r) / max(m - 3, 1)) / math.sqrt(m))
    return d, max(std, 1e-6 * d), m, nb


def _ground_roi(p: np.ndarray, K: np.ndarray, H: int, cfg: GeometricConfig) -> np.ndarray:
    """Mask of image points ``p (M, 2)`` inside the road trapezoid below the horizon."""
    row_min = K[1, 2] + cfg.ground_min_row_frac * (H - K[1, 2])
    return ((p[:, 1] > row_min)
            & (np.abs(p[:, 0] - K[0, 2]) < cfg.ground_lateral_slope * (p[:, 1] - K[1, 2])
               * K[0, 0] / K[1, 1]))


def _fit_road(q0, q1, K, R, t, cfg) -> tuple[float, float, int, np.ndarray] | None:
    """Triangulate road-ROI correspondences (unit baseline) and fit the plane: ``(d, std, m, n)``."""
    import cv2

    if len(q0) < cfg.ground_min_points:
        return None
    P0 = K @ np.c_[np.eye(3), np.zeros(3)]
    P1 = K @ np.c_[R, t]
    Xh = cv2.triangulatePoints(P0, P1, q0.T.astype(np.float64), q1.T.astype(np.float64))
    X = (Xh[:3] / Xh[3]).T
    Z1 = X @ R[2] + t[2]
    Kinv = np.linalg.inv(K)
    b0 = np.c_[q0, np.ones(len(q0))] @ Kinv.T
    b1 = (np.c_[q1, np.ones(len(q1))] @ Kinv.T) @ R     # rays of image k+1 in cam k's axes
    b0 /= np.linalg.norm(b0, axis=1, keepdims=True)
    b1 /= np.linalg.norm(b1, axis=1, keepdims=True)
    parallax = np.degrees(np.arccos(np.clip(np.einsum("ij,ij->i", b0, b1), -1, 1)))
    sel = (X[:, 2] > 0) & (Z1 > 0) & (parallax > cfg.ground_min_parallax_deg)
    return fit_ground_plane(X[sel], cfg)


def _refine_road(g0, g1, p_roi, K, R, t, d_init, cfg):
    """Re-track the road features through the plane homography and refit (see module docstring).

    LK assumes a patch only translates, but the near road expands by 10-25 % between frames at
    1 m a step; its tracks come out ~1 px short and the road height several per cent off.
    Warping image k+1 by the homography of the current road plane ``K (R + t n^T / d) K^-1``
    leaves only a residual shift, which LK (one pyramid level) tracks to ~0.1 px; the tracks
    are mapped back through the homography, triangulated and the plane refitted, twice. Without
    ``d_init`` (no first fit, no previous speed) heights 0.3 ... 30 (unit baseline) are tried
    and the one whose refit has the most plane inliers starts the loop.
    """
    import cv2

    if len(p_roi) < cfg.ground_min_points:
        return None
    H, W = g0.shape
    Kinv = np.linalg.inv(K)
    fine = replace(cfg, lk_levels=1)

    def retrack(d, n):
        Hm = K @ (R + np.outer(t, n) / d) @ Kinv             # x1 = Hm x0 on the road
        g1w = cv2.warpPerspective(g1, Hm, (W, H), flags=cv2.INTER_LINEAR | cv2.WARP_INVERSE_MAP)
        q, ok = track_features(g0, g1w, p_roi, fine)
        qh = np.c_[q, np.ones(len(q))] @ Hm.T
        with np.errstate(divide="ignore", invalid="ignore"):
            q1 = qh[:, :2] / qh[:, 2:]
        ok &= np.isfinite(q1).all(axis=1) & (q1[:, 0] >= 0) & (q1[:, 0] <= W - 1) \
            & (q1[:, 1] >= 0) & (q1[:, 1] <= H - 1)
        return q1, ok

    a = math.radians(cfg.ground_pitch_deg)
    n = np.array([0.0, math.cos(a), math.sin(a)])
    if d_init is None:
        best = (0, None)
        for d in np.geomspace(0.3, 30.0, 25):       # 21 % apart: LK copes with the rest
            q1, ok = retrack(d, n)
            fit = _fit_road(p_roi[ok], q1[ok], K, R, t, cfg)
            if fit is not None and fit[2] > best[0]:
                best = (fit[2], fit[0])
        if best[1] is None:
            return None
        d_init = best[1]
    d, plane = d_init, None
    for _ in range(2):
        q1, ok = retrack(d, n)
        plane = _fit_road(p_roi[ok], q1[ok], K, R, t, cfg)
        if plane is None:
            return None
        d, n = plane[0], plane[3]
    return plane


def _road_features(g0: np.ndarray, K: np.ndarray, cfg: GeometricConfig) -> np.ndarray:
    """Return Shi-Tomasi corners ``(M, 2)`` inside the road trapezoid (denser than the bucketed
    FAST corners there: road texture is faint, and the scale rests on these points)."""
    import cv2

    H, W = g0.shape
    v, u = np.mgrid[0:H, 0:W]
    mask = _ground_roi(np.c_[u.ravel(), v.ravel()].astype(float), K, H, cfg).reshape(H, W)
    pts = cv2.goodFeaturesToTrack(g0, maxCorners=cfg.ground_max_features, qualityLevel=0.001,
                                  minDistance=5, mask=mask.astype(np.uint8), blockSize=5)
    return np.zeros((0, 2), np.float32) if pts is None else pts.reshape(-1, 2)


__all__ = ["fit_ground_plane"]
