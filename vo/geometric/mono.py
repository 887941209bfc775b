"""Monocular VO (VISO2-M-like): essential matrix by USAC, the scale from the road plane, the
forward-motion prior in turns, and the Sampson-distance covariance (see :mod:`vo.geometric`).
"""

from __future__ import annotations

import math

import numpy as np

from .config import FAILED_VARIANCE, GeometricConfig, _progress, _StepResult
from .covariance import _EPS, _numeric_jacobian, _safe_inverse
from .features import _to_gray, detect_features, track_features
from .ground import _fit_road, _ground_roi, _refine_road, _road_features
from .poses import _matrix_to_rotvec, _rotvec_to_matrix, pose_to_vec


def _sampson_px(T_rel_vec: np.ndarray, x0: np.ndarray, x1: np.ndarray, f_px: float) -> np.ndarray:
    """Sampson distances ``(M,)`` [px] of normalised correspondences ``x0, x1 (M, 3)`` under ``T_rel``."""
    R_rel = _rotvec_to_matrix(T_rel_vec[3:])
    # x1 = R x0 + t with R = R_rel^T, t = -R_rel^T t_rel  (cam k -> cam k+1)
    R = R_rel.T
    t = -R @ T_rel_vec[:3]
    tx = np.array([[0, -t[2], t[1]], [t[2], 0, -t[0]], [-t[1], t[0], 0]])
    E = tx @ R
    Ex0 = x0 @ E.T
    Etx1 = x1 @ E
    num = np.einsum("ij,ij->i", x1, Ex0)
    den = np.sqrt(Ex0[:, 0] ** 2 + Ex0[:, 1] ** 2 + Etx1[:, 0] ** 2 + Etx1[:, 1] ** 2)
    return f_px * num / np.maximum(den, 1e-300)


def _forward_prior(p0, p1, K, R, t, inl, cfg):
    """Return ``(R, t, inliers)``: the essential-matrix pose, or a forward-moving one that fits as well.

    In turns (a few degrees a frame at under 1 m) rotation about the vertical axis and sideways
    translation explain the image motion almost equally well, and RANSAC often returns the
    sideways solution (measured on rendered streets: 0.5 deg of a 3.5 deg turn, translation
    75 deg off the optical axis). A car cannot move sideways (non-holonomic), so when the
    solution's translation is more than ``cfg.forward_prior_deg`` off the optical axis, the
    Sampson error is minimised again (robust soft-L1 loss, scipy's trust-region least squares)
    from a forward translation and the rotation that best explains the tracks as pure rotation; that
    solution is taken if it keeps at least ``cfg.forward_prior_keep`` of the inliers.
    """
    import cv2
    from scipy.optimize import least_squares

    T = np.eye(4)
    T[:3, :3] = R.T
    T[:3, 3] = -R.T @ t
    if T[2, 3] > math.cos(math.radians(cfg.forward_prior_deg)):
        return R, t, inl
    Kinv = np.linalg.inv(K)
    x0 = np.c_[p0, np.ones(len(p0))] @ Kinv.T
    x1 = np.c_[p1, np.ones(len(p1))] @ Kinv.T
    f_px = 0.5 * (K[0, 0] + K[1, 1])
    # rotation-only start: the homography at infinity K R K^-1, projected onto SO(3)
    Hm, _ = cv2.findHomography(p0, p1, cv2.RANSAC, 3.0)
    R0 = np.eye(3) if Hm is None else Kinv @ Hm @ K
    U, _, Vt = np.linalg.svd(R0)
    R0 = U @ np.diag([1, 1, np.linalg.det(U @ Vt)]) @ Vt       # x1 ~ R0 x0

    def res(v):
        u = np.array([v[3], v[4], 1.0])
        return _sampson_px(np.r_[u / np.linalg.norm(u), v[:3]], x0, x1, f_px)

    v0 = np.r_[_matrix_to_rotvec(R0.T), 0.0, 0.0]
    sol = least_squares(res, v0, loss="soft_l1", f_scale=cfg.ransac_px, max_nfev=200)
    e = np.abs(res(sol.x))
    inl_f = e < cfg.ransac_px
    if inl_f.sum() < cfg.forward_prior_keep * inl.sum():
        return R, t, inl
    u = np.array([sol.x[3], sol.x[4], 1.0])
    u /= np.linalg.norm(u)
    R_rel = _rotvec_to_matrix(sol.x[:3])
    return R_rel.T, -R_rel.T @ u, inl_f


def _mono_step(g0, g1, K, cam_h, cfg, prev_speed) -> _StepResult:
    import cv2

    fail = _StepResult(np.eye(4), None, None, None, "failed")
    p0_all = detect_features(g0, cfg)
    p1, ok = track_features(g0, g1, p0_all, cfg)
    p0, p1 = p0_all[ok], p1[ok]
    if len(p0) < cfg.min_tracks:
        return fail
    flow = np.linalg.norm(p1 - p0, axis=1)
    if np.median(flow) < cfg.min_flow_px:
        return _StepResult(np.eye(4), None, 0.0, 0.0, "stationary", len(p0))
    E, mask = cv2.findEssentialMat(p0.astype(np.float64), p1.astype(np.float64), K,
                                   method=cv2.USAC_ACCURATE, prob=cfg.ransac_confidence,
                                   threshold=cfg.ransac_px)
    if E is None or E.shape[0] < 3:
        return fail
    n_in, R, t, mask = cv2.recoverPose(E[:3], p0.astype(np.float64), p1.astype(np.float64), K,
                                       mask=mask.copy())
    inl = mask.ravel() > 0
    if n_in < cfg.min_inliers or inl.sum() < cfg.min_inliers:
        return fail
    t = t.ravel() / np.linalg.norm(t)
    Kinv = np.linalg.inv(K)
    if cfg.forward_prior_deg is not None:
        R, t, inl = _forward_prior(p0, p1, K, R, t, inl, cfg)
    q0, q1 = p0[inl].astype(np.float64), p1[inl].astype(np.float64)
    x0 = np.c_[q0, np.ones(len(q0))] @ Kinv.T
    x1 = np.c_[q1, np.ones(len(q1))] @ Kinv.T
    # T_rel (cam k+1 in cam k) from x1 = R x0 + t, unit baseline
    T_unit = np.eye(4)
    T_unit[:3, :3] = R.T
    T_unit[:3, 3] = -R.T @ t
    plane = None
    if cam_h is not None:
        plane = _fit_road(q0[_ground_roi(q0, K, g0.shape[0], cfg)],
                          q1[_ground_roi(q0, K, g0.shape[0], cfg)], K, R, t, cfg)
        d_init = plane[0] if plane is not None else (cam_h / prev_speed if prev_speed else None)
        plane = _refine_road(g0, g1, _road_features(g0, K, cfg), K, R, t, d_init, cfg)
    f_px = 0.5 * (K[0, 0] + K[1, 1])
    xi = pose_to_vec(T_unit)
    r = _sampson_px(xi, x0, x1, f_px)
    s2 = max(float(np.mean(r * r)), 1e-8)
    J = _numeric_jacobian(lambda v: _sampson_px(v, x0, x1, f_px), xi, _EPS)
    info5 = J.T @ J / s2       # rank 5: blind to the length of t
    if plane is None:
        return _StepResult(T_unit, info5, None, None, "ok", int(inl.sum()))
    h, h_std = plane[0], plane[1]
    scale = cam_h / h
    return _StepResult(T_unit, info5, scale, scale * h_std / h, "ok", int(inl.sum()))


def _scaled_cov(step: _StepResult, scale: float, scale_std: float) -> np.ndarray | None:
    """Covariance (6, 6) of the metric step: the 5-DoF info rescaled, plus the length pseudo-measurement."""
    T = step.T_rel.copy()
    T[:3, 3] *= scale
    # information on translation scales as 1/scale^2 (the residuals depend on t / |t|)
    S = np.diag([1 / scale] * 3 + [1.0] * 3)
    info = S @ step.info @ S
    u = np.zeros(6)
    u[:3] = T[:3, 3] / max(np.linalg.norm(T[:3, 3]), 1e-12)
    info = info + np.outer(u, u) / max(scale_std, 1e-9) ** 2
    return _safe_inverse(info)


def mono_vo(images: np.ndarray, K: np.ndarray, *, camera_height_m: float | None,
            config: GeometricConfig | None = None, rng: np.random.Generator | None = None,
            progress: bool = False) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Return ``(T_rel (N-1, 4, 4), cov (N-1, 6, 6), valid (N-1,))`` of a monocular sequence.

    ``images``: ``(N, H, W, 3)`` RGB or ``(N, H, W)`` grey, uint8. ``K (3, 3)`` pinhole intrinsics
    [px]. ``camera_height_m`` [m]: the camera's height above the road, which fixes the metric
    scale (ground-plane fit, see the module docstring); ``None`` leaves every step at unit
    length (a scale-free trajectory, its steps' length variance set to 1). ``rng`` seeds
    OpenCV's RANSAC (default: seed 0). With the default ``forward_prior_deg`` the camera is
    assumed to move forward (a car driving; set it to None for reversing or sideways motion).
    """
    import cv2

    cfg = config or GeometricConfig()
    rng = rng if rng is not None else np.random.default_rng(0)
    cv2.setRNGSeed(int(rng.integers(0, 2**31 - 1)))
    K = np.asarray(K, dtype=np.float64)
    n = len(images)
    steps: list[_StepResult] = []
    it = range(n - 1)
    if progress:
        it = _progress(it, "mono VO")
    g_prev = _to_gray(images[0])
    prev_speed = None                 # metric length of the last step scaled from the road
    for k in it:
        g = _to_gray(images[k + 1])
        s = _mono_step(g_prev, g, K, camera_height_m, cfg, prev_speed)
        if s.scale:
            prev_speed = s.scale
        steps.append(s)
        g_prev = g
    T_rel = np.tile(np.eye(4), (n - 1, 1, 1))
    cov = np.tile(np.eye(6) * FAILED_VARIANCE, (n - 1, 1, 1))
    valid = np.zeros(n - 1, bool)
    last_speed = None                                  # metres per step of the last scaled step
    # the first steps without a ground fix take the first known scale (look ahead once)
    known = [s.scale for s in steps if s.status == "ok" and s.scale is not None]
    first_known = known[0] if known else None
    for k, s in enumerate(steps):
        if s.status == "failed":
            continue
        if s.status == "stationary":
            T_rel[k] = np.eye(4)
            cov[k] = np.diag([cfg.stationary_std_m ** 2] * 3 + [cfg.stationary_std_rad ** 2] * 3)
            valid[k] = True
            last_speed = 0.0
            continue
        if camera_height_m is None:
            scale, scale_std = 1.0, 1.0
        elif s.scale is not None:
            scale, scale_std = s.scale, s.scale_std
            last_speed = scale
        else:
            ref = last_speed if last_speed else first_known
            if not ref:
                continue                                # no scale anywhere yet: cannot say
            scale, scale_std = ref, cfg.fallback_scale_rel_std * ref
        c = _scaled_cov(s, scale, scale_std)
        if c is None:
            continue
        T = s.T_rel.copy()
        T[:3, 3] *= scale
        T_rel[k] = T
        cov[k] = c * cfg.cov_scale_mono
        valid[k] = True
    return T_rel, cov, valid


__all__ = ["mono_vo"]
