"""Covariance calibration against ground truth: per-step 6-vector errors, NEES, and the factor
that makes the mean NEES 6 (``GeometricConfig.cov_scale_*``).
"""

from __future__ import annotations

import numpy as np

from .poses import pose_to_vec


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


__all__ = ["step_errors", "nees", "calibrate_cov_scale"]
