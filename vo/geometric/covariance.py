"""Gauss-Newton covariance tools: central-difference Jacobians and a guarded inverse of the
information matrix.
"""

from __future__ import annotations

import numpy as np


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
