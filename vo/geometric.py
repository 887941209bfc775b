"""Classical feature-based visual odometry (OpenCV): monocular (VISO2-M-like) and stereo (VISO2-S-like).

Both return what the learned models return: relative poses ``T_rel (N-1, 4, 4)`` in the camera
frame of the earlier image (OpenCV: x right, y down, z forward; ``T_rel[k] = inv(T_world_cam[k])
@ T_world_cam[k+1]``), a covariance ``(N-1, 6, 6)`` over ``[t_x, t_y, t_z, r_x, r_y, r_z]`` (m,
rad; ``r`` the rotation vector of ``T_rel[k][:3, :3]``) and a validity flag per step.

Pipeline of one step ``k -> k+1``:

- **features**: FAST corners in image ``k``, bucketed on a grid so they cover the image, tracked
  into image ``k+1`` with pyramidal Lucas-Kanade and kept only if the backward track returns within
  ``fb_max_px`` (forward-backward check).
- **mono** (:func:`mono_vo`): essential matrix by RANSAC with local optimisation
  (``cv2.findEssentialMat`` with ``USAC_ACCURATE``; plain RANSAC's minimal-sample solution has
  2-7 degree heading errors on forward motion, USAC's locally optimised one 0.1-0.6), the pose by
  ``cv2.recoverPose`` (rotation and translation *direction*). The metric scale comes from the
  known camera height, as VISO2-M does: features in a road trapezoid below the horizon are
  triangulated (unit baseline) and the road plane is found as the mode of their heights along the
  camera's down axis, refined by total least squares (:func:`fit_ground_plane`);
  ``scale = camera_height_m / estimated height``. Because LK tracks of the near road come out
  ~1 px short (the road expands 10-25 % between frames, LK assumes pure translation), the road
  features are then re-tracked through the plane's homography and the plane refitted twice,
  which brings them to ~0.1 px (:func:`_refine_road`). Where the road is not seen (too few
  plane inliers) the step keeps the previous step's speed (constant-velocity fallback) with a
  ``fallback_scale_rel_std`` (30 %) length uncertainty, still marked valid; a step that cannot
  fix the motion at all is invalid. Median image motion below ``min_flow_px`` is standing still.
  In turns the essential matrix often prefers a sideways translation with too small a rotation;
  a car does not move sideways, so such a solution is re-fitted from a forward start
  (:func:`_forward_prior`, ``forward_prior_deg``).
- **stereo** (:func:`stereo_vo`): image ``k``'s features are tracked into the right image
  (rectified pair: the track must stay on its row within ``stereo_max_dy_px``), triangulated
  from the disparity (``Z = f b / d``), and the pose is solved from these 3-D points and their
  tracks in left image ``k+1`` by PnP RANSAC (``cv2.solvePnPRansac``) and refined by
  Levenberg-Marquardt on the inliers (``cv2.solvePnPRefineLM``).

Covariance (both methods): the Gauss-Newton covariance of the final estimate,
``(J^T W J)^-1``, from numerical Jacobians of the residuals with respect to the 6-vector
above, at the estimate:

- mono: Sampson distances of the essential-matrix inliers [px], whose noise variance is their
  mean square; they do not see the translation's length, so a pseudo-measurement
  ``|t| = scale`` with the ground-plane fit's standard error (standard error of the plane's
  distance from its inliers) supplies the sixth direction;
- stereo: reprojection residuals in image ``k+1`` [px], each weighted by its own 2x2 covariance
  ``s^2 (I + J_X D J_X^T)`` that carries the triangulated point's uncertainty (image noise on
  ``u, v`` and ``sqrt(2)`` times it on the disparity, propagated through ``J_X``); ``s^2`` is
  estimated from the residuals themselves (mean whitened square).

These are lower bounds that ignore correlated errors (texture aliasing, rolling-shutter-free
rendering, outliers that survive RANSAC), so each method's covariance is multiplied by a
calibration factor ``cov_scale`` chosen so that the mean normalised estimation error squared
(NEES) against ground truth on rendered sequences is 6, its expectation for a consistent 6-D
estimate (see ``docs/vo_results.md`` for the measured factors and how to re-measure them with
:func:`calibrate_cov_scale`).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

import numpy as np

#: Variance given to each component of a failed step (its T_rel is the identity).
FAILED_VARIANCE = 1.0e4


@dataclass(frozen=True)
class GeometricConfig:
    """Settings of both geometric methods (defaults tuned on 640x192 rendered streets)."""

    max_features: int = 2000
    """Features kept per image after bucketing."""
    grid: tuple[int, int] = (4, 12)
    """Bucketing grid (rows, columns); each cell keeps its strongest corners."""
    fast_threshold: int = 10
    """FAST intensity threshold; halved once when an image gives too few corners."""
    lk_window_px: int = 21
    lk_levels: int = 3
    """Pyramid levels above the image; deeper pyramids of a 192-row image break LK."""
    fb_max_px: float = 1.0
    """Largest forward-backward tracking error [px] of a kept track."""
    min_tracks: int = 30
    """Fewer surviving tracks: the step fails."""
    min_flow_px: float = 0.25
    """Median track length [px] below which the camera is taken as standing still (mono)."""
    ransac_px: float = 1.0
    """RANSAC inlier threshold [px] (essential matrix: Sampson distance; PnP: reprojection)."""
    ransac_confidence: float = 0.999
    ransac_iterations: int = 300
    """PnP RANSAC iterations."""
    min_inliers: int = 20
    """Fewer RANSAC inliers: the step fails."""
    forward_prior_deg: float | None = 30.0
    """Mono: a pose whose translation is further than this off the optical axis is re-fitted
    from a forward start (see :func:`_forward_prior`); None: off. Set it from the mount yaw if
    the camera does not look along the direction of travel."""
    forward_prior_keep: float = 0.9
    """... and the forward solution is taken if it keeps this share of the inliers."""
    # ground plane (mono scale)
    ground_min_row_frac: float = 0.08
    """Ground points lie below ``cy + ground_min_row_frac * (H - cy)`` in the image."""
    ground_lateral_slope: float = 2.5
    """... and within ``|u - cx| < slope * (v - cy)``: a road trapezoid reaching ``slope`` camera
    heights to either side, so the walls and parked cars at the image's lower corners stay out."""
    ground_max_tilt_deg: float = 25.0
    """The road plane's normal lies within this angle of the camera's down axis (+y)."""
    ground_inlier_rel: float = 0.015
    """Plane inlier threshold and height-mode bandwidth, relative to the plane's distance."""
    ground_pitch_deg: float = 0.0
    """The camera's known down-tilt relative to the road [deg] (the mount's ``pitch_deg``;
    VISO2-M's ``pitch`` parameter): the road normal's prior direction."""
    ground_search_pitch_deg: float = 2.0
    ground_search_roll_deg: float = 0.0
    """The road's height mode is searched along normals pitched / rolled up to this far off the
    prior (1 and 2 degree grids). Wider searches pick spurious tilts when the road points cover
    a short depth range (measured: +-6 deg doubles the step-length scatter)."""
    ground_max_features: int = 400
    """Corners detected in the road region for the plane fit."""
    ground_min_points: int = 20
    """Fewer plane inliers: no scale from this step (constant-velocity fallback)."""
    ground_min_parallax_deg: float = 0.5
    """Triangulated points with a smaller ray angle are too uncertain for the plane fit."""
    fallback_scale_rel_std: float = 0.3
    """Relative std of the translation length of a step that kept the previous speed."""
    stationary_std_m: float = 0.01
    stationary_std_rad: float = 0.001
    """Standard deviations given to a standing-still step."""
    # stereo
    stereo_max_dy_px: float = 1.0
    """A left-right track may leave its image row by this much (rectified pair)."""
    min_disparity_px: float = 0.5
    max_depth_baselines: float = 200.0
    """Points farther than this many baselines are too uncertain to use in PnP."""
    # covariance calibration (multiplies the Gauss-Newton covariance; see module docstring)
    cov_scale_mono: float = 230.0
    cov_scale_stereo: float = 37.0
    """Measured with :func:`calibrate_cov_scale` (mean NEES = 6) on a rendered calibration
    sequence of a world no evaluation or training set uses (``docs/vo_results.md``)."""


# --------------------------------------------------------------------------------------------
# small geometry helpers


def _rotvec_to_matrix(r: np.ndarray) -> np.ndarray:
    import cv2

    return cv2.Rodrigues(np.asarray(r, dtype=np.float64).reshape(3, 1))[0]


def _matrix_to_rotvec(R: np.ndarray) -> np.ndarray:
    import cv2

    return cv2.Rodrigues(np.asarray(R, dtype=np.float64))[0].ravel()


def pose_to_vec(T: np.ndarray) -> np.ndarray:
    """Return ``[t_x, t_y, t_z, r_x, r_y, r_z]`` (m, rad) of a 4x4 pose (``r``: rotation vector)."""
    return np.concatenate([T[:3, 3], _matrix_to_rotvec(T[:3, :3])])


def vec_to_pose(x: np.ndarray) -> np.ndarray:
    """Return the 4x4 pose of a 6-vector ``[t, r]`` (inverse of :func:`pose_to_vec`)."""
    T = np.eye(4)
    T[:3, :3] = _rotvec_to_matrix(x[3:])
    T[:3, 3] = x[:3]
    return T


def _to_gray(img: np.ndarray) -> np.ndarray:
    import cv2

    img = np.asarray(img)
    if img.ndim == 2:
        g = img
    elif img.ndim == 3 and img.shape[2] == 3:
        g = cv2.cvtColor(np.ascontiguousarray(img), cv2.COLOR_RGB2GRAY)
    elif img.ndim == 3 and img.shape[2] == 1:
        g = img[:, :, 0]
    else:
        raise ValueError(f"image of shape {img.shape}; want (H, W), (H, W, 1) or (H, W, 3)")
    if g.dtype != np.uint8:
        raise ValueError(f"image dtype {g.dtype}; want uint8")
    return np.ascontiguousarray(g)


def detect_features(gray: np.ndarray, cfg: GeometricConfig) -> np.ndarray:
    """Return FAST corners ``(M, 2)`` float32 [px], bucketed on ``cfg.grid``, strongest first per cell."""
    import cv2

    H, W = gray.shape
    gr, gc = cfg.grid
    thr = cfg.fast_threshold
    for _ in range(2):
        kps = cv2.FastFeatureDetector_create(threshold=int(thr), nonmaxSuppression=True).detect(gray)
        if len(kps) >= cfg.max_features // 4 or thr <= 4:
            break
        thr = max(4, thr // 2)
    if not kps:
        return np.zeros((0, 2), np.float32)
    pts = np.array([k.pt for k in kps], dtype=np.float32)
    resp = np.array([k.response for k in kps], dtype=np.float32)
    cell = (np.minimum((pts[:, 1] * gr / H).astype(int), gr - 1) * gc
            + np.minimum((pts[:, 0] * gc / W).astype(int), gc - 1))
    order = np.lexsort((-resp, cell))
    cell_sorted = cell[order]
    first = np.searchsorted(cell_sorted, cell_sorted, side="left")
    rank = np.arange(len(order)) - first
    per_cell = max(1, cfg.max_features // (gr * gc))
    return pts[order[rank < per_cell]]


def track_features(g0: np.ndarray, g1: np.ndarray, p0: np.ndarray, cfg: GeometricConfig,
                   init: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Return ``(p1 (M, 2), ok (M,))``: LK tracks of ``p0`` from ``g0`` into ``g1``, forward-backward checked."""
    import cv2

    if len(p0) == 0:
        return p0.copy(), np.zeros(0, bool)
    H, W = g0.shape
    lk = dict(winSize=(cfg.lk_window_px, cfg.lk_window_px), maxLevel=cfg.lk_levels,
              criteria=(cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 30, 0.01))
    p0c = np.ascontiguousarray(p0, np.float32).reshape(-1, 1, 2)
    if init is not None:
        p1, st, _ = cv2.calcOpticalFlowPyrLK(g0, g1, p0c, np.ascontiguousarray(
            init, np.float32).reshape(-1, 1, 2), flags=cv2.OPTFLOW_USE_INITIAL_FLOW, **lk)
    else:
        p1, st, _ = cv2.calcOpticalFlowPyrLK(g0, g1, p0c, None, **lk)
    pb, stb, _ = cv2.calcOpticalFlowPyrLK(g1, g0, p1, None, **lk)
    p1 = p1.reshape(-1, 2)
    fb = np.linalg.norm(pb.reshape(-1, 2) - p0, axis=1)
    inside = (p1[:, 0] >= 0) & (p1[:, 0] <= W - 1) & (p1[:, 1] >= 0) & (p1[:, 1] <= H - 1)
    ok = (st.ravel() == 1) & (stb.ravel() == 1) & (fb < cfg.fb_max_px) & inside
    return p1, ok


def _numeric_jacobian(fun, x: np.ndarray, eps: np.ndarray) -> np.ndarray:
    """Central-difference Jacobian ``(M, 6)`` of a vector function ``fun (6,) -> (M,)``."""
    cols = []
    for i in range(len(x)):
        d = np.zeros_like(x)
        d[i] = eps[i]
        cols.append((fun(x + d) - fun(x - d)) / (2 * eps[i]))
    return np.stack(cols, axis=-1)


_EPS = np.array([1e-4, 1e-4, 1e-4, 1e-5, 1e-5, 1e-5])


def _safe_inverse(info: np.ndarray) -> np.ndarray | None:
    """Return ``inv(info)`` symmetrised, or None when ``info`` is singular or not positive definite."""
    try:
        cov = np.linalg.inv(info)
    except np.linalg.LinAlgError:
        return None
    cov = 0.5 * (cov + cov.T)
    if not np.isfinite(cov).all() or np.linalg.eigvalsh(cov).min() <= 0:
        return None
    return cov


# --------------------------------------------------------------------------------------------
# monocular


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


@dataclass
class _StepResult:
    T_rel: np.ndarray
    info: np.ndarray | None     # information of the 5 DoF seen (mono) or all 6 (stereo)
    scale: float | None         # mono: metric length of t (None: not from the ground)
    scale_std: float | None
    status: str                 # "ok" | "stationary" | "failed"
    inliers: int = 0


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


# --------------------------------------------------------------------------------------------
# stereo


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


# --------------------------------------------------------------------------------------------
# covariance calibration


def step_errors(T_rel_est: np.ndarray, T_rel_gt: np.ndarray) -> np.ndarray:
    """Return the 6-vector errors ``(N, 6)``: ``pose_to_vec(T_rel_est) - pose_to_vec(T_rel_gt)``.

    The covariance is over the 6-vector of ``T_rel``, so its error is the difference of the two
    6-vectors (translation [m], rotation vector [rad]; no wrap-around at the small angles of a step).
    """
    return np.stack([pose_to_vec(a) - pose_to_vec(b) for a, b in zip(T_rel_est, T_rel_gt)])


def nees(T_rel_est: np.ndarray, cov: np.ndarray, T_rel_gt: np.ndarray) -> np.ndarray:
    """Return the normalised estimation error squared ``(N,)`` of each step (expectation 6)."""
    e = step_errors(T_rel_est, T_rel_gt)
    return np.einsum("ni,nij,nj->n", e, np.linalg.inv(cov), e)


def calibrate_cov_scale(T_rel_est: np.ndarray, cov: np.ndarray, T_rel_gt: np.ndarray,
                        valid: np.ndarray) -> float:
    """Return the factor that makes the mean NEES of the valid steps 6 (multiply ``cov`` by it).

    Pass a covariance computed with ``cov_scale_* = 1``. The mean is over every valid step,
    outliers included: a factor fitted only to good steps would hide the failures the fusion
    must survive.
    """
    v = np.asarray(valid, bool)
    if not v.any():
        raise ValueError("calibrate_cov_scale: no valid step")
    return float(np.mean(nees(T_rel_est[v], cov[v], T_rel_gt[v])) / 6.0)


def _progress(it, desc):
    try:
        from tqdm import tqdm
    except ImportError:  # pragma: no cover - tqdm is a dependency, but progress is optional
        return it
    return tqdm(it, desc=desc, unit="frame")


__all__ = ["GeometricConfig", "mono_vo", "stereo_vo", "detect_features", "track_features",
           "fit_ground_plane", "pose_to_vec", "vec_to_pose", "step_errors", "nees",
           "calibrate_cov_scale", "FAILED_VARIANCE"]
