"""Stereo VO (VISO2-S-like): left-right tracks triangulated from the disparity, PnP RANSAC + LM,
and the reprojection covariance with each point's own uncertainty (see :mod:`vo.geometric`).
"""

from __future__ import annotations

import numpy as np

from .config import FAILED_VARIANCE, GeometricConfig, _progress, _StepResult
from .covariance import _EPS, _numeric_jacobian, _safe_inverse
from .features import _to_gray, detect_features, track_features
from .poses import _rotvec_to_matrix, pose_to_vec


def _project_residuals(xi: np.ndarray, X: np.ndarray, uv1: np.ndarray, K: np.ndarray) -> np.ndarray:
    """Reprojection residuals ``(M, 2)`` [px] of cam-k points ``X`` in image k+1 under ``T_rel(xi)``."""
    R_rel = _rotvec_to_matrix(xi[3:])
    Xc = (X - xi[:3]) @ R_rel           # inv(T_rel) X = R_rel^T (X - t_rel)
    z = Xc[:, 2]
    u = K[0, 0] * Xc[:, 0] / z + K[0, 2]
    v = K[1, 1] * Xc[:, 1] / z + K[1, 2]
    return np.c_[u, v] - uv1


def _stereo_step(gl0, gr0, gl1, K, baseline_m, cfg) -> _StepResult:
    import cv2

    fail = _StepResult(np.eye(4), None, None, None, "failed")
    p0 = detect_features(gl0, cfg)
    # left -> right of the same instant: a rectified pair moves features left along their row
    pr, okr = track_features(gl0, gr0, p0, cfg)
    d = p0[:, 0] - pr[:, 0]
    okr &= (np.abs(pr[:, 1] - p0[:, 1]) < cfg.stereo_max_dy_px) & (d > cfg.min_disparity_px)
    fx, fy, cx, cy = K[0, 0], K[1, 1], K[0, 2], K[1, 2]
    okr &= fx * baseline_m / np.maximum(d, 1e-6) < cfg.max_depth_baselines * baseline_m
    p1, ok1 = track_features(gl0, gl1, p0, cfg)
    ok = okr & ok1
    if ok.sum() < cfg.min_tracks:
        return fail
    u0, v0, dd, uv1 = p0[ok, 0].astype(float), p0[ok, 1].astype(float), d[ok].astype(float), \
        p1[ok].astype(float)
    Z = fx * baseline_m / dd
    X = np.c_[(u0 - cx) * Z / fx, (v0 - cy) * Z / fy, Z]
    okp, rvec, tvec, inl = cv2.solvePnPRansac(
        X, uv1, K, None, iterationsCount=cfg.ransac_iterations,
        reprojectionError=cfg.ransac_px, confidence=cfg.ransac_confidence,
        flags=cv2.SOLVEPNP_EPNP)
    if not okp or inl is None or len(inl) < cfg.min_inliers:
        return fail
    inl = inl.ravel()
    rvec, tvec = cv2.solvePnPRefineLM(X[inl], uv1[inl], K, None, rvec, tvec)
    R = _rotvec_to_matrix(rvec.ravel())
    T = np.eye(4)
    T[:3, :3] = R.T
    T[:3, 3] = -R.T @ tvec.ravel()
    xi = pose_to_vec(T)
    Xi, uvi = X[inl], uv1[inl]
    # per-point residual covariance: pixel noise in image k+1 plus the point's own uncertainty
    # (u, v: s^2, disparity: 2 s^2), propagated through d(residual)/d(u0, v0, d)
    Zi = Z[inl]
    ui, vi, di = u0[inl], v0[inl], dd[inl]
    dX = np.zeros((len(inl), 3, 3))                       # d X / d (u, v, d)
    dX[:, 0, 0] = Zi / fx
    dX[:, 1, 1] = Zi / fy
    dX[:, 0, 2] = -(ui - cx) * Zi / (fx * di)
    dX[:, 1, 2] = -(vi - cy) * Zi / (fy * di)
    dX[:, 2, 2] = -Zi / di
    Rr = T[:3, :3]
    Xc = (Xi - T[:3, 3]) @ Rr
    z = Xc[:, 2]
    dpi = np.zeros((len(inl), 2, 3))                      # d (u1, v1) / d Xc
    dpi[:, 0, 0] = fx / z
    dpi[:, 0, 2] = -fx * Xc[:, 0] / z ** 2
    dpi[:, 1, 1] = fy / z
    dpi[:, 1, 2] = -fy * Xc[:, 1] / z ** 2
    JX = dpi @ Rr.T @ dX                                   # (M, 2, 3)
    A = np.eye(2) + JX @ np.diag([1.0, 1.0, 2.0]) @ np.swapaxes(JX, 1, 2)
    Ainv = np.linalg.inv(A)
    res = _project_residuals(xi, Xi, uvi, K)
    s2 = max(float(np.einsum("mi,mij,mj->", res, Ainv, res)) / (2 * len(inl)), 1e-8)
    J = _numeric_jacobian(lambda v: _project_residuals(v, Xi, uvi, K).ravel(), xi, _EPS)
    J = J.reshape(len(inl), 2, 6)
    info = np.einsum("mai,mab,mbj->ij", J, Ainv, J) / s2
    return _StepResult(T, info, None, None, "ok", len(inl))


def stereo_vo(left: np.ndarray, right: np.ndarray, K: np.ndarray, *, baseline_m: float,
              config: GeometricConfig | None = None, rng: np.random.Generator | None = None,
              progress: bool = False) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Return ``(T_rel (N-1, 4, 4), cov (N-1, 6, 6), valid (N-1,))`` of a rectified stereo sequence.

    ``left``, ``right``: ``(N, H, W, 3)`` RGB or ``(N, H, W)`` grey uint8, rectified, with the
    right camera ``baseline_m`` [m] along the left camera's +x; both share ``K (3, 3)``. Poses are
    of the left camera. ``rng`` seeds OpenCV's RANSAC (default: seed 0).
    """
    import cv2

    cfg = config or GeometricConfig()
    rng = rng if rng is not None else np.random.default_rng(0)
    cv2.setRNGSeed(int(rng.integers(0, 2**31 - 1)))
    K = np.asarray(K, dtype=np.float64)
    n = len(left)
    T_rel = np.tile(np.eye(4), (n - 1, 1, 1))
    cov = np.tile(np.eye(6) * FAILED_VARIANCE, (n - 1, 1, 1))
    valid = np.zeros(n - 1, bool)
    it = range(n - 1)
    if progress:
        it = _progress(it, "stereo VO")
    gl = _to_gray(left[0])
    for k in it:
        gr = _to_gray(right[k])
        gl1 = _to_gray(left[k + 1])
        s = _stereo_step(gl, gr, gl1, K, float(baseline_m), cfg)
        gl = gl1
        if s.status != "ok":
            continue
        c = _safe_inverse(s.info)
        if c is None:
            continue
        T_rel[k], cov[k], valid[k] = s.T_rel, c * cfg.cov_scale_stereo, True
    return T_rel, cov, valid


__all__ = ["stereo_vo"]
