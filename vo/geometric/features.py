"""Features of one step: FAST corners bucketed on a grid, pyramidal Lucas-Kanade tracks with a
forward-backward check.
"""

from __future__ import annotations

import numpy as np

from .config import GeometricConfig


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


__all__ = ["detect_features", "track_features"]
