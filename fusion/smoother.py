"""Rauch-Tung-Striebel smoothing of a stored filter history (offline runs)."""

from __future__ import annotations

from dataclasses import replace

import numpy as np

from .ekf import FilterResult
from .state import state_residual, wrap_angle, YAW


def rts_arrays(x: np.ndarray, P: np.ndarray, x_prior: np.ndarray, P_prior: np.ndarray,
               F: np.ndarray, *, residual=state_residual, cut: np.ndarray | None = None
               ) -> tuple[np.ndarray, np.ndarray]:
    """Return smoothed means ``(K, n)`` and covariances ``(K, n, n)``.

    ``x, P``: filtered posteriors; ``x_prior, P_prior``: predictions into each step; ``F[k]``:
    the Jacobian of the prediction from step ``k-1`` to ``k`` (``F[0]`` unused). For the EKF the
    predictions are the stored nonlinear ones, so this is the extended RTS smoother:
    ``C_k = P_k F_{k+1}^T (P^-_{k+1})^-1``, ``x^s_k = x_k + C_k (x^s_{k+1} - x^-_{k+1})``,
    ``P^s_k = P_k + C_k (P^s_{k+1} - P^-_{k+1}) C_k^T``; ``residual`` wraps angle differences.
    ``cut (K,)``: steps whose prediction the filter widened because it found itself
    inconsistent (innovation monitoring, lost-track inflation); the smoother does not carry
    later information back across them (``C = 0``), for the model it would do so with was the
    one found wrong there.
    """
    K = len(x)
    xs, Ps = x.copy(), P.copy()
    for k in range(K - 2, -1, -1):
        if cut is not None and cut[k + 1]:
            continue                        # x^s_k = x_k, P^s_k = P_k
        Pp = P_prior[k + 1]
        PFt = P[k] @ F[k + 1].T
        try:
            C = np.linalg.solve(Pp.T, PFt.T).T      # P F^T Pp^-1, Pp symmetric
        except np.linalg.LinAlgError:
            C = PFt @ np.linalg.pinv(Pp)
        xs[k] = x[k] + C @ residual(xs[k + 1], x_prior[k + 1])
        Pk = P[k] + C @ (Ps[k + 1] - Pp) @ C.T
        Ps[k] = 0.5 * (Pk + Pk.T)
    return xs, Ps


def rts_smooth(res: FilterResult) -> FilterResult:
    """Return a copy of the filter history ``res`` with ``x``/``P`` replaced by the RTS-smoothed
    ones (priors, ``F`` and the gate log are the filter's)."""
    xs, Ps = rts_arrays(res.x, res.P, res.x_prior, res.P_prior, res.F, cut=res.widened)
    xs[:, YAW] = wrap_angle(xs[:, YAW])
    return replace(res, x=xs, P=Ps)
