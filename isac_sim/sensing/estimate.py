"""From a detected range-Doppler cell to a measurement: delay, Doppler and direction refined to
their maximum-likelihood values, with the covariance of their bounds.

For one dominant path the likelihood of the samples is maximised by the peak of the
periodogram: the coarse DFT cell is refined by maximising ``|Σ_n Σ_l y[n,l]·e^{j2π(nΔfτ − lTν)}|²``
over ``τ`` and ``ν`` (bounded 1-D searches within ±1 bin, alternated), then the element
snapshot at the refined ``(τ, ν)`` is matched over the arrival direction ``(u_y, u_z)``
(Nelder–Mead from the detecting beam's direction). The SNR that sets the bounds is estimated
from the matched peak, its noise part removed: ``|aᴴz|²/(M·N·L) − 1`` (unit noise variance).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.optimize import minimize, minimize_scalar

from ..comms.codebook import steering
from .radar import RadarGrid, crlb_delay_doppler


@dataclass(frozen=True)
class PathEstimate:
    """One detection's estimates: ``tau_s``, ``doppler_hz``, ``u (2,)`` arrival directional
    cosines in the array frame, ``snr_post`` (linear, post-integration), their CRLB stds
    ``std_tau_s``, ``std_doppler_hz``, ``std_u (2,)``."""

    tau_s: float
    doppler_hz: float
    u: np.ndarray
    snr_post: float
    std_tau_s: float
    std_doppler_hz: float
    std_u: np.ndarray


def _k(u: np.ndarray) -> np.ndarray:
    u = np.asarray(u, float)
    return np.concatenate([[np.sqrt(max(1.0 - u @ u, 0.0))], u])


def estimate_path(samples: np.ndarray, weights: np.ndarray, coords: np.ndarray,
                  grid: RadarGrid, cell: tuple[int, int], beam_u: np.ndarray,
                  static_removed: bool = True) -> PathEstimate:
    """Refine the detection at ``cell = (range bin, Doppler bin)`` of beam ``weights (M,)``.

    ``samples (M, N, L)``: the frame's element samples (unit noise variance), ``beam_u (2,)`` the
    detecting beam's direction. With ``static_removed`` (the slow-time mean was subtracted,
    :func:`~isac_sim.sensing.radar.remove_static`) the Doppler model is the tone with its mean
    removed, ``e_l − mean(e)``, normalised: the ML estimate of the filtered data, unbiased near
    the clutter notch where the plain tone is not.
    """
    M, N, L = samples.shape
    n = np.arange(N) * grid.subcarrier_spacing_hz
    li = np.arange(L) * grid.symbol_interval_s
    y = np.tensordot(weights, samples, axes=(0, 0))                 # (N, L) beamformed
    r, d = cell
    tau0 = r / (N * grid.subcarrier_spacing_hz)
    nu0 = (d - L // 2) * grid.doppler_bin_hz
    dtau, dnu = 1.0 / (N * grid.subcarrier_spacing_hz), grid.doppler_bin_hz

    def slow(nu):
        e = np.exp(-2j * np.pi * li * nu)
        if static_removed:
            e = e - e.mean()
            return e / max(np.linalg.norm(e) / np.sqrt(L), 1e-12)
        return e

    def power(tau, nu):
        return abs(np.exp(2j * np.pi * n * tau) @ y @ slow(nu)) ** 2

    tau, nu = tau0, nu0
    for _ in range(2):
        tau = minimize_scalar(lambda t: -power(t, nu), bounds=(tau - dtau, tau + dtau),
                              method="bounded", options=dict(xatol=dtau * 1e-4)).x
        nu = minimize_scalar(lambda v: -power(tau, v), bounds=(nu - dnu, nu + dnu),
                             method="bounded", options=dict(xatol=dnu * 1e-4)).x
    # the element snapshot at (tau, nu): M values, amplitude b·a_m(k)·N·L plus noise of
    # variance N·L per element
    z = np.einsum("mnl,n,l->m", samples, np.exp(2j * np.pi * n * tau), slow(nu))

    def neg(u):
        if u @ u >= 1.0:
            return 0.0
        return -abs(np.conj(steering(coords, _k(u)[None])[0]) @ z) ** 2

    u = minimize(neg, np.asarray(beam_u, float), method="Nelder-Mead",
                 options=dict(xatol=1e-6, fatol=1e-9 * abs(neg(np.asarray(beam_u, float))) + 1e-12,
                              maxiter=400)).x
    peak = -neg(u)                                  # |a^H z|² = |b|² M² N² L² + noise
    snr_post = max(peak / (M * N * L) - 1.0, 1e-3)  # |b|² M N L / σ², the noise term removed
    s_tau, s_nu = crlb_delay_doppler(snr_post, grid)
    # direction: a tone across each array axis, phase step 2π·d per unit u (d in wavelengths);
    # with cnt elements along the axis the same bound as the delay's, over cnt samples
    span = np.array([np.ptp(coords[:, 0]), np.ptp(coords[:, 1])])
    cnt = np.array([len(np.unique(np.round(coords[:, 0], 9))),
                    len(np.unique(np.round(coords[:, 1], 9)))])
    step = np.where(cnt > 1, span / np.maximum(cnt - 1, 1), 0.5)
    var_u = 6.0 / ((2 * np.pi * step) ** 2 * snr_post * np.maximum(cnt ** 2 - 1, 1))
    return PathEstimate(tau_s=float(tau), doppler_hz=float(nu), u=np.asarray(u, float),
                        snr_post=float(snr_post), std_tau_s=float(s_tau),
                        std_doppler_hz=float(s_nu), std_u=np.sqrt(var_u))
