"""Cell-averaging CFAR on range-Doppler power maps, with the exact threshold for tapered maps.

For each cell under test, the noise level is the mean power of the training cells: a rectangle
of ``guard + train`` cells on each side in range and Doppler, less the inner ``guard``
rectangle (and the cell itself). Both axes of a DFT map are circular, so the window wraps.
With ``N_t`` independent training cells of exponentially distributed noise power (square-law
detection of complex Gaussian noise) the threshold factor ``α = N_t·(P_fa^(−1/N_t) − 1)``
gives the false-alarm probability ``P_fa`` per cell (Richards, *Fundamentals of Radar Signal
Processing*, §6.5).

A tapered map (a Hann window against sidelobes) correlates neighbouring cells, and that formula
then gives too many false alarms. The threshold here is exact for any window: the cell under
test ``x₀`` and the training cells ``x`` are jointly complex Gaussian with the correlation
``Σ`` the window implies (bins ``m`` apart along an axis correlate as ``Σ_n w_n² e^{j2πnm/N} /
Σ_n w_n²``), so ``|x₀|² − (α/N_t)·Σ|x_i|²`` is a Hermitian form ``vᴴAv`` whose one positive
eigenvalue ``μ₊`` and negative ones ``μ_j`` (of ``Σ^{1/2} A Σ^{1/2}``) give

    P_fa(α) = Π_j μ₊ / (μ₊ − μ_j)

(the tail of a sum of independent exponentials of those weights); ``α`` is solved for. For
independent cells this is the formula above. Doppler bins flagged ``excluded`` (the clutter
filter's zero-Doppler notch, where no noise is left) are neither trained on nor tested; the
threshold of each Doppler bin accounts for the training cells it loses to them.
"""

from __future__ import annotations

from functools import lru_cache

import numpy as np
from scipy.ndimage import uniform_filter
from scipy.optimize import brentq


def training_cells(guard: tuple[int, int], train: tuple[int, int]) -> int:
    """Return the number of training cells of a CA-CFAR window (per axis: range, Doppler)."""
    outer = (2 * (guard[0] + train[0]) + 1) * (2 * (guard[1] + train[1]) + 1)
    return outer - (2 * guard[0] + 1) * (2 * guard[1] + 1)


def threshold_factor(false_alarm_prob: float, num_train: int) -> float:
    """Return ``α`` of CA-CFAR for ``P_fa`` with ``num_train`` independent training cells."""
    return num_train * (false_alarm_prob ** (-1.0 / num_train) - 1.0)


def check_window(shape: tuple[int, int], guard: tuple[int, int], train: tuple[int, int]) -> None:
    """Raise ``ValueError("... (fix: ...)")`` when the CFAR window does not fit a map of ``shape``
    (range bins, Doppler bins)."""
    for ax, name in ((0, "range"), (1, "Doppler")):
        width = 2 * (guard[ax] + train[ax]) + 1
        if width > shape[ax]:
            raise ValueError(f"sensing.cfar.guard: the window is {width} {name} cells wide (guard "
                             f"{guard[ax]} + training {train[ax]} each side), larger than the "
                             f"map's {shape[ax]} (fix: smaller guard/train cells, or more "
                             f"{'subcarriers' if ax == 0 else 'symbols'})")


def bin_correlation(window: np.ndarray, max_lag: int) -> np.ndarray:
    """Return the correlation ``ρ[m + max_lag]``, ``|m| ≤ max_lag``, of the DFT bins of white noise
    tapered by ``window`` (length of the transform), ``m`` bins apart."""
    w2 = np.asarray(window, float) ** 2
    n = np.arange(len(w2))
    m = np.arange(-max_lag, max_lag + 1)
    return np.exp(2j * np.pi * np.outer(m, n) / len(w2)) @ w2 / w2.sum()


def _offsets(guard, train):
    a = np.arange(-(guard[0] + train[0]), guard[0] + train[0] + 1)
    b = np.arange(-(guard[1] + train[1]), guard[1] + train[1] + 1)
    A, B = np.meshgrid(a, b, indexing="ij")
    inner = (np.abs(A) <= guard[0]) & (np.abs(B) <= guard[1])
    return np.stack([A[~inner], B[~inner]], 1)


@lru_cache(maxsize=256)
def exact_threshold_factor(false_alarm_prob: float, guard: tuple[int, int],
                           train: tuple[int, int], rho_r: tuple, rho_d: tuple,
                           dropped: tuple = ()) -> float:
    """Return ``α`` giving ``P_fa`` exactly for correlated cells (module docstring).

    ``rho_r``, ``rho_d``: bin correlations per axis (:func:`bin_correlation`, as tuples, lag
    ``−K..K`` with ``K`` at least the window's reach); ``dropped``: Doppler offsets of the window
    whose training cells are excluded.
    """
    off = _offsets(guard, train)
    off = off[~np.isin(off[:, 1], np.array(dropped, int))]
    n_t = len(off)
    pts = np.concatenate([[[0, 0]], off])
    K_r, K_d = (len(rho_r) - 1) // 2, (len(rho_d) - 1) // 2
    dr = pts[:, None, 0] - pts[None, :, 0]
    dd = pts[:, None, 1] - pts[None, :, 1]
    rr = np.asarray(rho_r)[np.clip(dr + K_r, 0, 2 * K_r)] * (np.abs(dr) <= K_r)
    rd = np.asarray(rho_d)[np.clip(dd + K_d, 0, 2 * K_d)] * (np.abs(dd) <= K_d)
    S = rr * rd
    lam, V = np.linalg.eigh(0.5 * (S + S.conj().T))
    root = (V * np.sqrt(np.clip(lam, 0, None))) @ V.conj().T

    def log_pfa(alpha):
        a = np.full(n_t + 1, -alpha / n_t)
        a[0] = 1.0
        mu = np.linalg.eigvalsh(root @ (a[:, None] * root))
        pos = mu.max()
        neg = mu[mu < -1e-12 * pos]
        return float(np.sum(np.log(pos / (pos - neg))))

    target = np.log(false_alarm_prob)
    hi = threshold_factor(false_alarm_prob, max(n_t, 1))
    while log_pfa(hi) > target:
        hi *= 2.0
    return float(brentq(lambda a: log_pfa(a) - target, 1e-9, hi, xtol=1e-10 * hi))


def ca_cfar(power: np.ndarray, guard: tuple[int, int], train: tuple[int, int],
            false_alarm_prob: float, *, window: tuple[np.ndarray, np.ndarray] | None = None,
            excluded_doppler: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Return ``(hits, noise)`` for power maps ``(..., R, D)``: ``hits`` bool where a cell exceeds
    its threshold factor times its training mean, ``noise`` that mean (same shape).

    ``window``: the (range, Doppler) tapers of the map (None: untapered, independent cells);
    ``excluded_doppler (D,)`` bool: Doppler bins left out of training and never hit.
    """
    check_window(power.shape[-2:], guard, train)
    R, D = power.shape[-2:]
    size_o = (2 * (guard[0] + train[0]) + 1, 2 * (guard[1] + train[1]) + 1)
    size_i = (2 * guard[0] + 1, 2 * guard[1] + 1)
    lead = (1,) * (power.ndim - 2)
    exc = np.zeros(D, bool) if excluded_doppler is None else np.asarray(excluded_doppler, bool)
    keep = np.broadcast_to(~exc, (R, D)).astype(np.float32)
    p = power.astype(np.float32, copy=False) * keep

    def box_sum(x, size, extra=lead):
        return uniform_filter(x, size=extra + size, mode="wrap") * (size[0] * size[1])

    n_t = np.maximum(box_sum(keep, size_o, ()) - box_sum(keep, size_i, ()), 1.0)
    noise = (box_sum(p, size_o) - box_sum(p, size_i)) / n_t
    reach = (guard[0] + train[0], guard[1] + train[1])
    if window is None:
        rho_r = rho_d = (1.0,)
    else:
        rho_r = tuple(bin_correlation(window[0], 2 * reach[0]))
        rho_d = tuple(bin_correlation(window[1], 2 * reach[1]))
    alpha = np.empty(D)
    b = np.arange(-reach[1], reach[1] + 1)
    for d in range(D):
        dropped = tuple(int(x) for x in b[exc[(d + b) % D]])
        alpha[d] = exact_threshold_factor(false_alarm_prob, tuple(guard), tuple(train),
                                          rho_r, rho_d, dropped)
    return (p > alpha * noise) & (keep > 0), noise


def local_peaks(power: np.ndarray, hits: np.ndarray) -> np.ndarray:
    """Return ``(K, 2)`` (range, Doppler) indices of hits that are the maximum of their 3 × 3
    neighbourhood (circular): one detection per target response, not one per lit cell."""
    is_max = np.ones_like(hits)
    for dr in (-1, 0, 1):
        for dd in (-1, 0, 1):
            if dr or dd:
                is_max &= power >= np.roll(power, (dr, dd), axis=(0, 1))
    return np.argwhere(hits & is_max)
