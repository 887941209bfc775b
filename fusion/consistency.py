"""Filter consistency: NEES against a known truth, NIS of the innovations, and chi-square bounds.

Three corrections over the textbook figures (mean vs ``dof``, iid chi-square interval):

- **Gate truncation.** The NIS of updates accepted by a chi-square gate at threshold ``gamma``
  follows chi-square(``d``) *truncated* at ``gamma``: mean ``d F_{d+2}(gamma) / F_d(gamma)``
  (``F_k`` the chi-square(k) cdf; from ``x f_d(x) = d f_{d+2}(x)``), second moment
  ``d (d+2) F_{d+4}(gamma) / F_d(gamma)``, per-sample ``prob`` interval
  ``[F_d^-1(a F_d(gamma)), F_d^-1((1-a) F_d(gamma))]``, ``a = (1 - prob) / 2``.
- **Autocorrelation.** NEES along one run is a strongly autocorrelated series (the error drifts
  over many steps), so the iid interval of its mean is far too narrow. :func:`batch_means_interval`
  gives a confidence interval of the true mean from non-overlapping batch means, the batches
  longer than the series' integrated autocorrelation time.
- **Pinned dimensions** are the caller's: a state dimension that a near-exact aiding pins (the
  road height) is left out of the NEES (see ``isac_sim.pipeline.scoring``).
"""

from __future__ import annotations

import math

import numpy as np
from scipy.stats import chi2
from scipy.stats import t as student_t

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


def truncated_chi2_mean(dof, threshold) -> np.ndarray:
    """Return the mean of chi-square(``dof``) truncated to ``[0, threshold]``:
    ``dof F_{dof+2}(threshold) / F_dof(threshold)`` (``dof`` where the threshold is inf)."""
    d = np.asarray(dof, float)
    g = np.asarray(threshold, float)
    with np.errstate(invalid="ignore", divide="ignore"):
        m = d * chi2.cdf(g, d + 2) / chi2.cdf(g, d)
    return np.where(np.isinf(g), d, m)


def truncated_chi2_var(dof, threshold) -> np.ndarray:
    """Return the variance of chi-square(``dof``) truncated to ``[0, threshold]``
    (``2 dof`` where the threshold is inf)."""
    d = np.asarray(dof, float)
    g = np.asarray(threshold, float)
    with np.errstate(invalid="ignore", divide="ignore"):
        m2 = d * (d + 2) * chi2.cdf(g, d + 4) / chi2.cdf(g, d)
    return np.where(np.isinf(g), 2 * d, m2 - truncated_chi2_mean(d, g) ** 2)


def truncated_chi2_interval(dof, threshold, prob: float = 0.95) -> tuple[np.ndarray, np.ndarray]:
    """Return the central ``prob`` interval of chi-square(``dof``) truncated at ``threshold``
    (the plain chi-square interval where the threshold is inf)."""
    d = np.asarray(dof, float)
    g = np.asarray(threshold, float)
    Fg = np.where(np.isinf(g), 1.0, chi2.cdf(g, d))
    a = (1.0 - prob) / 2.0
    return chi2.ppf(a * Fg, d), chi2.ppf((1.0 - a) * Fg, d)


def integrated_autocorrelation_time(x: np.ndarray, c: float = 5.0) -> float:
    """Return the integrated autocorrelation time ``tau = 1 + 2 sum_k rho_k`` of the series
    ``x (N,)`` (the variance of its mean is ``tau var(x) / N``), with Sokal's automatic window:
    the sum runs to the smallest lag ``M >= c tau(M)``. 1 for a constant or too short series."""
    x = np.asarray(x, float)
    n = x.size
    if n < 4:
        return 1.0
    y = x - x.mean()
    var = float(y @ y)
    if var <= 0:
        return 1.0
    nfft = 1 << (2 * n - 1).bit_length()
    f = np.fft.rfft(y, nfft)
    acf = np.fft.irfft(f * np.conj(f), nfft)[:n] / var
    taus = 2.0 * np.cumsum(acf) - 1.0          # tau(M) = 1 + 2 sum_{k=1..M} rho_k
    ok = np.flatnonzero(np.arange(n) >= c * taus)
    m = int(ok[0]) if ok.size else n - 1
    return float(max(taus[m], 1.0))


def batch_means_interval(x: np.ndarray, prob: float = 0.95, *, max_batches: int = 20,
                         min_batch_tau: float = 5.0) -> dict:
    """Return a ``prob`` confidence interval of the true mean of the stationary series ``x``
    from non-overlapping batch means.

    Batch length ``L = max(ceil(N / max_batches), ceil(min_batch_tau * tau))`` with ``tau``
    the :func:`integrated_autocorrelation_time`; ``B = N // L`` batches (the first ``B L``
    values; the remainder is dropped); interval ``mean_B -+ t_{B-1} s_B / sqrt(B)`` over the
    batch means, centred on the mean of those ``B L`` values. Batches of a few ``tau`` make the
    batch means nearly independent and, by the CLT, nearly normal, so the t-interval covers at
    about its rate where the iid interval (``tau`` times too small a variance) does not.
    ``lo``/``hi`` are None with fewer than 2 batches. Returns ``lo, hi, batches,
    batch_length, tau``."""
    x = np.asarray(x, float)
    n = x.size
    tau = integrated_autocorrelation_time(x)
    L = max(math.ceil(n / max_batches), math.ceil(min_batch_tau * tau), 1) if n else 1
    B = n // L
    if B < 2:
        return dict(lo=None, hi=None, batches=int(B), batch_length=int(L), tau=tau)
    bm = x[:B * L].reshape(B, L).mean(1)
    half = float(student_t.ppf(0.5 + prob / 2.0, B - 1) * bm.std(ddof=1) / math.sqrt(B))
    c = float(bm.mean())
    return dict(lo=c - half, hi=c + half, batches=int(B), batch_length=int(L), tau=tau)


def iid_mean_interval(x: np.ndarray, prob: float = 0.95) -> tuple[float | None, float | None]:
    """Return the ``prob`` t-interval of the mean of ``x`` taken as independent values
    (``mean -+ t_{N-1} s / sqrt(N)``); None with fewer than 2 values. Under-covers for an
    autocorrelated series: that is what :func:`batch_means_interval` is for."""
    x = np.asarray(x, float)
    if x.size < 2:
        return None, None
    half = float(student_t.ppf(0.5 + prob / 2.0, x.size - 1) * x.std(ddof=1) / math.sqrt(x.size))
    return float(x.mean()) - half, float(x.mean()) + half


def consistency_summary(values: np.ndarray, dof, prob: float = 0.95, *, thresholds=None,
                        gate_probability: float | None = None,
                        interval: str = "batch_means") -> dict[str, float | None]:
    """Return the consistency figures of NEES/NIS ``values (M,)`` (in time order) with ``dof``
    (scalar or ``(M,)``).

    - ``mean``; ``expected``: the mean a consistent filter gives. With a gate (``thresholds``,
      scalar or ``(M,)`` NIS thresholds the values were accepted under, inf: none; or
      ``gate_probability``, the gate's chi-square probability) the values are chi-square
      truncated at the gate and ``expected`` is the truncated mean
      ``mean_i d_i F_{d_i+2}(g_i) / F_{d_i}(g_i)``; without, ``mean_i d_i``;
    - ``inside_share``: share of values inside their per-sample ``prob`` interval (of the
      truncated law under a gate);
    - ``mean_lo``, ``mean_hi``: ``prob`` confidence interval of the true mean from the data.
      ``interval="batch_means"`` (default): :func:`batch_means_interval`, valid for an
      autocorrelated series such as NEES along a run (``batches``, ``batch_length`` and
      ``tau``, the integrated autocorrelation time in samples, say how it was made);
      ``"iid"``: :func:`iid_mean_interval`, for values known to be independent. The filter is
      consistent in the mean when ``expected`` lies inside (``expected_inside``);
    - ``count``.
    """
    if interval not in ("batch_means", "iid"):
        raise ValueError(f"interval {interval!r} unknown (fix: 'batch_means' or 'iid')")
    if thresholds is not None and gate_probability is not None:
        raise ValueError("give thresholds or gate_probability, not both (fix: drop one)")
    v = np.asarray(values, dtype=float).ravel()
    d = np.broadcast_to(np.asarray(dof, dtype=float), v.shape)
    if gate_probability is not None:
        g = chi2.ppf(gate_probability, d)
    elif thresholds is not None:
        g = np.broadcast_to(np.asarray(thresholds, dtype=float), v.shape)
    else:
        g = np.full(v.shape, np.inf)
    ok = np.isfinite(v)
    v, d, g = v[ok], d[ok], g[ok]
    empty = dict(mean=None, expected=None, inside_share=None, mean_lo=None, mean_hi=None,
                 expected_inside=None, count=0, interval=interval, batches=None,
                 batch_length=None, tau=None, truncated=bool(np.isfinite(g).any()))
    if v.size == 0:
        return empty
    lo_i, hi_i = truncated_chi2_interval(d, g, prob)
    inside = (v >= lo_i) & (v <= hi_i)
    expected = float(truncated_chi2_mean(d, g).mean())
    out = dict(empty, mean=float(v.mean()), expected=expected,
               inside_share=float(inside.mean()), count=int(v.size))
    if interval == "batch_means":
        bmi = batch_means_interval(v, prob)
        out.update(mean_lo=bmi["lo"], mean_hi=bmi["hi"], batches=bmi["batches"],
                   batch_length=bmi["batch_length"], tau=bmi["tau"])
    else:
        out["mean_lo"], out["mean_hi"] = iid_mean_interval(v, prob)
    if out["mean_lo"] is not None:
        out["expected_inside"] = bool(out["mean_lo"] <= expected <= out["mean_hi"])
    return out
