"""KITTI odometry metrics and trajectory alignment on plain pose arrays (numpy only).

- :func:`kitti_errors` is the KITTI odometry devkit's ``calcSequenceErrors``
  (``evaluate_odometry.cpp``), vectorised: segments of 100 ... 800 m starting every 10 frames,
  error ``inv(dE) dG`` divided by the segment length, plain mean over segments.
- :func:`umeyama_alignment` is Umeyama's (1991) least-squares similarity / rigid fit.

Moved here from ``isac_sim.metrics`` so that ``vo`` (which never imports ``isac_sim``) and the
simulator share one implementation; ``isac_sim.metrics`` re-exports every name.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

#: Segment lengths [m] of the KITTI odometry benchmark.
KITTI_LENGTHS_M = (100.0, 200.0, 300.0, 400.0, 500.0, 600.0, 700.0, 800.0)


# --------------------------------------------------------------------------------------------
# alignment


def umeyama_alignment(src: np.ndarray, dst: np.ndarray, *,
                      with_scale: bool) -> tuple[np.ndarray, np.ndarray, float]:
    """Return ``(R (3, 3), t (3,), s)`` minimising ``sum |dst_i - (s R src_i + t)|^2``.

    Umeyama, "Least-squares estimation of transformation parameters between two point
    patterns", IEEE PAMI 13(4), 1991, eqs. 34-43. ``src, dst (N, 3)``; ``s = 1`` unless
    ``with_scale``. Raises ``ValueError`` when the points do not fix a rotation (fewer than 3,
    or all on one line).
    """
    src = np.asarray(src, dtype=float)
    dst = np.asarray(dst, dtype=float)
    if src.shape != dst.shape or src.ndim != 2 or src.shape[1] != 3:
        raise ValueError(f"umeyama_alignment: src {src.shape} and dst {dst.shape}; "
                         "want two (N, 3) arrays")
    n = len(src)
    if n < 3:
        raise ValueError(f"umeyama_alignment: {n} point pairs; a 3-D alignment needs 3 or more")
    mu_s, mu_d = src.mean(axis=0), dst.mean(axis=0)
    xs, xd = src - mu_s, dst - mu_d
    var_s = np.einsum("ij,ij->", xs, xs) / n                 # eq. 36
    cov = xd.T @ xs / n                                      # eq. 38
    U, d, Vt = np.linalg.svd(cov)
    # rank(cov) >= 2 is needed for a unique rotation (eq. 39ff); relative, not evo's absolute eps
    if not d[0] > 0 or d[1] <= 1e-12 * d[0]:
        raise ValueError("umeyama_alignment: points are (nearly) collinear or coincident; "
                         "the rotation about their line is not determined")
    S = np.ones(3)
    if np.linalg.det(U) * np.linalg.det(Vt) < 0:             # eq. 43: keep det R = +1
        S[2] = -1.0
    R = (U * S) @ Vt                                         # eq. 40
    s = float((d * S).sum() / var_s) if with_scale else 1.0  # eq. 42
    t = mu_d - s * R @ mu_s                                  # eq. 41
    return R, t, s


# --------------------------------------------------------------------------------------------
# KITTI odometry devkit


@dataclass(frozen=True)
class KittiErrors:
    """KITTI devkit relative errors: the two averages and the per-segment table.

    ``t_rel_pct`` [%] and ``r_rel_deg_per_100m`` [deg / 100 m] are plain means over all
    segments, NaN when no segment fits. Per segment, ``(K,)`` arrays in the devkit's order
    (first frame outer, length inner): ``first_frame``, ``last_frame``, ``length_m`` [m],
    ``t_err`` [m/m], ``r_err`` [rad/m], ``speed_mps`` (the devkit's ``len / (0.1 * frames)``,
    which assumes 10 Hz).
    """

    t_rel_pct: float
    r_rel_deg_per_100m: float
    first_frame: np.ndarray
    last_frame: np.ndarray
    length_m: np.ndarray
    t_err: np.ndarray
    r_err: np.ndarray
    speed_mps: np.ndarray

    def per_length(self) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """Return ``(length_m, t_rel_pct, r_rel_deg_per_100m, num_segments)``, one per length.

        Only lengths with at least one segment appear; the devkit's plots keep lengths with 3
        or more (``num > 2.5``), a filter left to the caller.
        """
        L, inv, cnt = np.unique(self.length_m, return_inverse=True, return_counts=True)
        t = np.bincount(inv, self.t_err, len(L)) / cnt * 100.0
        r = np.bincount(inv, self.r_err, len(L)) / cnt * (180.0 / np.pi * 100.0)
        return L, t, r, cnt


def trajectory_distances(T: np.ndarray) -> np.ndarray:
    """Return the cumulative path length ``(N,)`` [m] of poses ``T (N, 4, 4)``, 0 at frame 0."""
    steps = np.linalg.norm(np.diff(T[:, :3, 3], axis=0), axis=1)
    return np.concatenate([[0.0], np.cumsum(steps)])[:len(T)]


def kitti_errors(gt_T: np.ndarray, est_T: np.ndarray, *,
                 lengths: tuple[float, ...] | np.ndarray = KITTI_LENGTHS_M,
                 step: int = 10) -> KittiErrors:
    """Return KITTI odometry relative errors of ``est_T`` against ``gt_T``, both ``(N, 4, 4)``.

    The devkit's ``calcSequenceErrors``, vectorised: for ``first`` in ``range(0, N, step)`` and
    each length ``L`` [m], ``last`` is the first frame whose ground-truth path distance exceeds
    ``dist[first] + L`` (none: segment skipped);
    ``E = inv(inv(est[first]) est[last]) @ (inv(gt[first]) gt[last])``;
    ``t_err = |E[:3, 3]| / L``, ``r_err = acos(clip((E00 + E11 + E22 - 1) / 2, -1, 1)) / L``.
    ``t_rel = mean(t_err) * 100`` [%], ``r_rel = mean(r_err) * 180 / pi * 100`` [deg / 100 m].

    Differences from the devkit, on purpose: double precision throughout (the devkit keeps
    distances and errors in float32); a segment counts only where ``est`` is valid (finite) at
    both ends, so estimates may miss epochs. ``gt_T`` must be finite. Frames are matched by
    index, so ``step`` and the devkit's speed assume the frames of the sequence (10 Hz in KITTI).

    A trajectory shorter than the smallest length (100 m by default) has no segment: both
    averages are NaN. Pass shorter ``lengths`` for short runs.
    """
    gt_T = np.asarray(gt_T, dtype=float)
    est_T = np.asarray(est_T, dtype=float)
    if gt_T.ndim != 3 or gt_T.shape[1:] != (4, 4) or est_T.shape != gt_T.shape:
        raise ValueError(f"kitti_errors: gt {gt_T.shape} and est {est_T.shape}; "
                         "want two (N, 4, 4) arrays, frame-aligned")
    if not np.isfinite(gt_T[:, :3, :]).all():
        raise ValueError("kitti_errors: ground truth holds nan/inf; it must have every frame")
    L = np.asarray(lengths, dtype=float).ravel()
    if L.size == 0 or not (np.isfinite(L).all() and (L > 0).all()):
        raise ValueError(f"kitti_errors: lengths {lengths!r} must be positive metres")
    if int(step) != step or step < 1:
        raise ValueError(f"kitti_errors: step {step!r} must be a positive integer of frames")
    n = len(gt_T)
    dist = trajectory_distances(gt_T)
    valid = np.isfinite(est_T[:, :3, :]).all(axis=(1, 2))
    first, length = (a.ravel() for a in np.meshgrid(np.arange(0, n, int(step)), L,
                                                    indexing="ij"))
    # dist is non-decreasing and dist[first] + L >= dist[first], so the first index with a larger
    # distance (searchsorted right) is the devkit's forward scan from first_frame
    last = np.searchsorted(dist, dist[first] + length, side="right")
    ok = last < n
    ok[ok] &= valid[first[ok]] & valid[last[ok]]
    first, last, length = first[ok], last[ok], length[ok]
    if first.size == 0:
        empty = np.zeros(0)
        return KittiErrors(math.nan, math.nan, first, last, empty, empty, empty, empty)
    # general inverses, as the devkit's Matrix::inv: a file's slightly non-orthonormal rotations
    # are then treated as the devkit treats them
    inv = np.linalg.inv
    d_gt = inv(gt_T[first]) @ gt_T[last]
    d_est = inv(est_T[first]) @ est_T[last]
    E = inv(d_est) @ d_gt
    cos = 0.5 * (E[:, 0, 0] + E[:, 1, 1] + E[:, 2, 2] - 1.0)
    r_err = np.arccos(np.clip(cos, -1.0, 1.0)) / length
    t_err = np.linalg.norm(E[:, :3, 3], axis=1) / length
    speed = length / (0.1 * (last - first + 1))
    return KittiErrors(float(t_err.mean() * 100.0), float(r_err.mean() * 180.0 / np.pi * 100.0),
                       first, last, length, t_err, r_err, speed)
