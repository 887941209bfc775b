"""The per-antenna OFDM pilot response of each link, built from its traced paths, plus noise.

For link ``l`` with paths ``p`` (complex gain ``g_p`` at the array centres, element patterns
included as the trace computes them, absolute delay ``tau_p``, unit directions ``k_p`` at the BS
and ``q_p`` at the UE in the arrays' local frames) the noise-normalised response at pilot ``k``,
BS element ``m`` and UE element ``n`` is

    Y[k, m, n] = sum_p  a_p  exp(-j 2 pi f_k tau_p)  exp(j 2 pi r_m . k_p)  exp(j 2 pi s_n . q_p)
                 + W[k, m, n],      W ~ CN(0, 1),

with ``a_p = g_p sqrt(P_tx boost / (k T B F))``: |a_p|^2 is the per-sample SNR of the path at
one element pair (:meth:`isac_sim.radio.link_budget.LinkBudget.amplitude_scale`, with the
comb's power boost), ``r_m``, ``s_n`` element positions in wavelengths (Sionna's
``PlanarArray`` layout, local y-z plane) and the phase sign that of Sionna's synthetic arrays.
The sum over paths is a matrix product ``(K, P) x (P, M)``, so no Python loop runs over
subcarriers, elements or paths.

Impairments: a delay offset per link (clock and BS synchronisation errors, added to ``tau``),
per-element phase calibration errors of the BS array, and Wiener phase noise applied in the
time domain of the full OFDM symbol (common phase error and inter-carrier interference).
"""

from __future__ import annotations

import numpy as np
import scipy.fft as sfft

from .grid import PilotGrid


def element_yz(rows: int, cols: int, spacing_wavelengths: float) -> np.ndarray:
    """Return ``(rows*cols, 2)`` element positions ``(y, z)`` [wavelengths] in the local frame.

    Sionna's ``PlanarArray`` order: ``y = d (j - (cols-1)/2)``, ``z = -d (i - (rows-1)/2)``,
    element index ``i * cols + j`` (as :func:`isac_sim.radio.trace.element_positions_m`).
    """
    d = float(spacing_wavelengths)
    ii, jj = np.meshgrid(np.arange(rows), np.arange(cols), indexing="ij")
    return np.stack([d * (jj.ravel() - (cols - 1) / 2), -d * (ii.ravel() - (rows - 1) / 2)], -1)


def steering(yz: np.ndarray, k_local: np.ndarray) -> np.ndarray:
    """Return steering vectors ``(*, M)``: ``exp(j 2 pi (y k_y + z k_z))`` for ``k (*, 3)``."""
    ph = 2 * np.pi * (k_local[..., 1, None] * yz[:, 0] + k_local[..., 2, None] * yz[:, 1])
    return np.exp(1j * ph)


def wiener_phase(rng: np.random.Generator, shape: tuple[int, ...], n: int,
                 linewidth_hz: float, sample_rate_hz: float) -> np.ndarray:
    """Return ``shape + (n,)`` Wiener phase-noise samples [rad] at ``sample_rate_hz``.

    Increments are ``N(0, 2 pi linewidth / fs)`` (a free-running oscillator with 3-dB
    linewidth ``linewidth_hz``); each symbol starts at a uniform random phase.
    """
    inc = rng.normal(0.0, np.sqrt(2 * np.pi * linewidth_hz / sample_rate_hz), shape + (n,))
    return np.cumsum(inc, axis=-1) + rng.uniform(-np.pi, np.pi, shape + (1,))


def synthesize(amp: np.ndarray, tau_s: np.ndarray, k_bs: np.ndarray, k_ue: np.ndarray,
               grid: PilotGrid, bs_yz: np.ndarray, ue_yz: np.ndarray,
               rng: np.random.Generator | None, *, elem_phase_rad: np.ndarray | None = None,
               phase_noise_linewidth_hz: float = 0.0,
               phase_rad: np.ndarray | None = None) -> np.ndarray:
    """Return the pilot response ``Y (L, K, M, Mu)`` complex64 of ``L`` links.

    ``amp (L, P)`` complex path amplitudes [sqrt of per-sample SNR] (0 for padding paths),
    ``tau_s (L, P)`` delays [s] (offsets included), ``k_bs (L, P, 3)`` / ``k_ue (L, P, 3)``
    local unit directions at the BS / UE arrays, ``bs_yz (M, 2)``, ``ue_yz (Mu, 2)`` element
    positions [wavelengths]. ``rng=None``: no noise (for tests and bounds).
    ``elem_phase_rad (M,)``: calibration phase errors of the BS elements.
    ``phase_rad (L, N)``: the oscillators' phase over this symbol's ``N`` time samples [rad]
    when phase noise is on (drawn here as a Wiener process when None; a multi-symbol resource
    passes each symbol its slice of one continuous process).
    """
    L, P = amp.shape
    f = grid.freqs_hz
    a_bs = steering(bs_yz, k_bs)                                         # (L, P, M)
    if elem_phase_rad is not None:
        a_bs = a_bs * np.exp(1j * elem_phase_rad)
    a_ue = steering(ue_yz, k_ue)                                         # (L, P, Mu)
    M, Mu = a_bs.shape[-1], a_ue.shape[-1]
    if phase_noise_linewidth_hz > 0:
        f_all = (np.arange(grid.num_subcarriers) - grid.num_subcarriers // 2) * grid.spacing_hz
    else:
        f_all = f
    d = (amp[:, None, :] * np.exp(-2j * np.pi * f_all[None, :, None] * tau_s[:, None, :]))
    sp = (a_bs[..., :, None] * a_ue[..., None, :]).reshape(L, P, M * Mu)  # (L, P, M Mu)
    # einsum, not matmul: numpy's batched complex matmul is many times slower at these shapes
    Y = np.einsum("lkp,lpm->lkm", d.astype(np.complex64), sp.astype(np.complex64))
    if phase_noise_linewidth_hz > 0:
        Y = _apply_phase_noise(Y, grid, rng, phase_noise_linewidth_hz, phase_rad)
    if rng is not None:
        noise = rng.standard_normal((2,) + Y.shape, dtype=np.float32) * np.float32(np.sqrt(0.5))
        Y += noise[0] + 1j * noise[1]
    return Y.reshape(L, -1, M, Mu)


def pilot_symbols(n: int) -> np.ndarray:
    """Return ``(n,)`` unit-modulus QPSK pilot symbols (a fixed pseudo-random sequence, as
    PRS Gold sequences: spread over the whole symbol in time, unlike a constant pilot)."""
    q = np.random.default_rng(0x5052).integers(0, 4, n)
    return np.exp(1j * (np.pi / 4 + np.pi / 2 * q))


def _apply_phase_noise(Y_full: np.ndarray, grid: PilotGrid, rng, linewidth_hz: float,
                       phase_rad: np.ndarray | None = None):
    """Return the pilot channel estimates ``(L, K, M Mu)`` after Wiener phase noise (one
    oscillator per link: BS and UE noises add) multiplies the time-domain symbol.

    The known QPSK pilots modulate the comb's subcarriers (the rest are empty), the symbol
    goes to the time domain, is multiplied by ``exp(j phi(t))``, comes back, and the receiver
    divides by the pilots (LS estimate): common phase error plus inter-carrier interference.
    """
    L, N, _ = Y_full.shape
    X = np.zeros_like(Y_full)
    X[:, grid.index, :] = Y_full[:, grid.index, :] * pilot_symbols(grid.num_pilots)[:, None]
    if phase_rad is not None:
        phi = phase_rad
    else:
        if rng is None:
            rng = np.random.default_rng(0)
        phi = wiener_phase(rng, (L,), N, 2 * linewidth_hz, grid.bandwidth_hz)
    # baseband subcarrier n sits at FFT bin (n - N//2) mod N
    x = sfft.ifft(np.roll(X, -(N // 2), axis=1), axis=1)
    x *= np.exp(1j * phi)[:, :, None].astype(np.complex64)
    X = np.roll(sfft.fft(x, axis=1), N // 2, axis=1)
    est = X[:, grid.index, :] * np.conj(pilot_symbols(grid.num_pilots))[:, None]
    return est.astype(np.complex64)
