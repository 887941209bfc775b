"""Filter consistency: NEES against a known truth, NIS of the innovations, and chi-square bounds."""

from __future__ import annotations

import numpy as np
from scipy.stats import chi2

from .state import state_residual


def nees(x_true: np.ndarray, x_est: np.ndarray, P: np.ndarray, idx=None,
         residual=state_residual) -> np.ndarray:
    """Return the normalised estimation error squared ``e^T P^-1 e`` ``(K,)`` of the states
    ``idx`` (default all). ``x_true``, ``x_est`` ``(K, n)``, ``P`` ``(K, n, n)``."""
    e = residual(np.asarray(x_est, float), np.asarray(x_true, float))
    if idx is not None:
        idx = np.asarray(idx)
        e = e[:, idx]
        P = np.asarray(P)[:, idx[:, None], idx[None, :]]
    return np.einsum("ki,ki->k", e, np.linalg.solve(P, e[..., None])[..., 0])


def chi2_bounds(dof: int, num_runs: int = 1, prob: float = 0.95) -> tuple[float, float]:
    """Return the two-sided ``prob`` interval of the average of ``num_runs`` independent
    chi-square(``dof``) values: ``chi2.ppf((1 -+ prob) / 2, num_runs dof) / num_runs``."""
    a = (1.0 - prob) / 2.0
    return (float(chi2.ppf(a, num_runs * dof) / num_runs),
            float(chi2.ppf(1.0 - a, num_runs * dof) / num_runs))


def consistency_summary(values: np.ndarray, dof, prob: float = 0.95) -> dict[str, float | None]:
    """Return mean, expected mean, the share of values inside their per-sample ``prob`` chi-square
    interval, and the interval of the mean, for NEES/NIS ``values (M,)`` with ``dof`` (scalar or
    ``(M,)``). A consistent filter has mean ~ dof and ~``prob`` of the values inside."""
    v = np.asarray(values, dtype=float)
    d = np.broadcast_to(np.asarray(dof, dtype=float), v.shape)
    ok = np.isfinite(v)
    v, d = v[ok], d[ok]
    if v.size == 0:
        return dict(mean=None, expected=None, inside_share=None, mean_lo=None, mean_hi=None,
                    count=0)
    a = (1.0 - prob) / 2.0
    inside = (v >= chi2.ppf(a, d)) & (v <= chi2.ppf(1 - a, d))
    tot = d.sum()
    return dict(mean=float(v.mean()), expected=float(d.mean()), inside_share=float(inside.mean()),
                # the mean of M independent chi2(d_i) is chi2(sum d)/M
                mean_lo=float(chi2.ppf(a, tot) / v.size), mean_hi=float(chi2.ppf(1 - a, tot) / v.size),
                count=int(v.size))
