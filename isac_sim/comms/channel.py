"""The beamformed wideband channel of one traced link: gain per beam and subcarrier.

Downlink, from a base station's array to the UE's, built from the traced paths of
:class:`~isac_sim.radio.trace.PathTable` (``gain`` at the array reference points, element patterns
included; departure ``k_t`` and arrival ``k_r`` directions in the world frame; absolute delay
``τ``). The channel from BS element ``m`` to UE element ``n`` on the subcarrier at baseband
frequency ``f`` is

    H_nm(f) = Σ_p g_p · exp(j2π/λ·k_t,p·r_m) · exp(j2π/λ·k_r,p·r_n) · exp(−j2π·f·τ_p),

Sionna's synthetic-array model (the trace keeps the coefficient at the reference point and the
directions, so any beam can be evaluated afterwards without tracing again). With a BS beam
``w (M,)`` the UE combines its elements by maximum ratio (it estimates the beamformed channel
from the beam's reference signal), so the power gain of beam ``w`` on subcarrier ``f`` is
``‖H(f) w‖²``; with one UE element it is ``|h(f)ᵀ w|²``.
"""

from __future__ import annotations

import numpy as np

from .codebook import steering


def subcarrier_offsets_hz(num_subcarriers: int, spacing_hz: float, count: int) -> np.ndarray:
    """Return ``count`` baseband frequencies [Hz] spread evenly over an OFDM grid of
    ``num_subcarriers`` spaced ``spacing_hz`` (the grid's own subcarriers, centred on 0)."""
    count = min(count, num_subcarriers)
    idx = np.round(np.linspace(0, num_subcarriers - 1, count)).astype(int)
    return (idx - (num_subcarriers - 1) / 2) * spacing_hz


def beam_gains(gain: np.ndarray, tau_s: np.ndarray, k_t_local: np.ndarray,
               k_r_local: np.ndarray, bs_coords: np.ndarray, ue_coords: np.ndarray,
               weights: np.ndarray, freqs_hz: np.ndarray) -> np.ndarray:
    """Return the power gains ``(K, C)`` of beams ``weights (C, M)`` on ``freqs_hz (K,)``.

    One link's paths: ``gain (P,)`` complex, ``tau_s (P,)`` [s], departure directions
    ``k_t_local (P, 3)`` in the BS array's frame and arrival directions ``k_r_local (P, 3)`` in
    the UE array's frame; element coordinates ``bs_coords (M, 2)``, ``ue_coords (N, 2)``
    [wavelengths] (:func:`~isac_sim.comms.codebook.element_coords`). No paths: zeros.
    """
    K, C = len(freqs_hz), weights.shape[0]
    if len(gain) == 0:
        return np.zeros((K, C))
    beam = steering(bs_coords, k_t_local) @ weights.T                   # (P, C)
    taps = np.exp(-2j * np.pi * np.outer(freqs_hz, tau_s)) * gain         # (K, P)
    if ue_coords.shape[0] == 1:
        return np.abs(taps @ beam) ** 2
    a_ue = steering(ue_coords, k_r_local)                                 # (P, N)
    h = np.einsum("kp,pc,pn->kcn", taps, beam, a_ue, optimize=True)
    return np.sum(np.abs(h) ** 2, axis=-1)
