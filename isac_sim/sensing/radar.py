"""OFDM radar at a base station: the echo of a frame on the time-frequency grid, range-Doppler
maps, and the bounds of their estimates.

A radar frame (coherent processing interval) is ``L`` OFDM symbols spaced ``T`` seconds (the
sensing symbols' interval), each with ``N`` subcarriers spaced ``Δf``. After the receiver divides
out the known transmitted symbols (the standard OFDM-radar processing, e.g. Sturm & Wiesbeck,
Proc. IEEE 2011), an echo path ``p`` of complex amplitude ``b_p``, delay ``τ_p``, Doppler ``ν_p``
and arrival direction ``k_p`` gives the sample

    y_m[n, l] = Σ_p b_p · a_m(k_p) · exp(−j2π n Δf τ_p) · exp(j2π l T ν_p) + w_m[n, l]

at receive element ``m`` (steering ``a_m`` as :mod:`isac_sim.comms.codebook`), with white noise
``w ~ CN(0, σ²)``. ``|b_p|²/σ²`` is the per-sample SNR: transmit power per subcarrier over the
noise per subcarrier, times the path's power gain (radar equation, RCS included, from
Sionna's RCS solver). A range-Doppler map is the 2-D DFT of one beam's samples: an inverse DFT
over subcarriers (range bins ``c/(2NΔf)``) and a DFT over symbols (velocity bins ``λ/(2LT)``).

The Cramér–Rao bounds of a single path's delay and Doppler (a complex tone in white noise,
Rife & Boorstyn 1974) are, with ``SNR = |b|²·M·N·L/σ²`` the coherent post-integration SNR,

    var(τ) ≥ 6 / ((2πΔf)²·SNR·(N² − 1)),    var(ν) ≥ 6 / ((2πT)²·SNR·(L² − 1)).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.fft as sfft

from ..comms.codebook import steering

SPEED_OF_LIGHT = 299_792_458.0


@dataclass(frozen=True)
class RadarGrid:
    """One radar frame: ``num_subcarriers`` spaced ``subcarrier_spacing_hz``, ``num_symbols``
    spaced ``symbol_interval_s``, at carrier ``frequency_hz``."""

    num_subcarriers: int
    subcarrier_spacing_hz: float
    num_symbols: int
    symbol_interval_s: float
    frequency_hz: float

    @property
    def wavelength_m(self) -> float:
        return SPEED_OF_LIGHT / self.frequency_hz

    @property
    def range_bin_m(self) -> float:
        """Monostatic range per bin ``c / (2 N Δf)`` [m] (bistatic: path length / 2 per bin)."""
        return SPEED_OF_LIGHT / (2 * self.num_subcarriers * self.subcarrier_spacing_hz)

    @property
    def max_range_m(self) -> float:
        """Unambiguous monostatic range ``c / (2Δf)`` [m]."""
        return SPEED_OF_LIGHT / (2 * self.subcarrier_spacing_hz)

    @property
    def doppler_bin_hz(self) -> float:
        return 1.0 / (self.num_symbols * self.symbol_interval_s)

    @property
    def velocity_bin_mps(self) -> float:
        """Radial velocity per Doppler bin ``λ / (2 L T)`` [m/s] (monostatic)."""
        return self.wavelength_m * self.doppler_bin_hz / 2

    @property
    def max_velocity_mps(self) -> float:
        """Unambiguous radial velocity ``±λ / (4T)`` [m/s] (monostatic)."""
        return self.wavelength_m / (4 * self.symbol_interval_s)


def echo_samples(grid: RadarGrid, amp: np.ndarray, tau_s: np.ndarray, doppler_hz: np.ndarray,
                 k_local: np.ndarray, coords: np.ndarray) -> np.ndarray:
    """Return the noise-free samples ``(M, N, L)`` complex64 of echo paths on ``grid``.

    ``amp (P,)`` complex amplitudes (``sqrt`` of the per-sample SNR, with phase), ``tau_s (P,)``
    delays [s], ``doppler_hz (P,)``, ``k_local (P, 3)`` arrival directions in the receive array's
    frame, ``coords (M, 2)`` its elements [wavelengths].
    """
    n = np.arange(grid.num_subcarriers)
    li = np.arange(grid.num_symbols)
    M, N, L = coords.shape[0], grid.num_subcarriers, grid.num_symbols
    if len(amp) == 0:
        return np.zeros((M, N, L), np.complex64)
    a = (steering(coords, k_local) * amp[:, None]).astype(np.complex64)          # (P, M)
    fr = np.exp(-2j * np.pi * np.outer(tau_s, n * grid.subcarrier_spacing_hz))  # (P, N)
    sl = np.exp(2j * np.pi * np.outer(doppler_hz, li * grid.symbol_interval_s))  # (P, L)
    tf = (fr[:, :, None] * sl[:, None, :]).reshape(len(amp), N * L).astype(np.complex64)
    return (a.T @ tf).reshape(M, N, L)


def add_noise(samples: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """Return ``samples`` plus unit-variance circular complex Gaussian noise (complex64)."""
    w = rng.standard_normal((2,) + samples.shape, dtype=np.float32) * np.float32(np.sqrt(0.5))
    return samples + (w[0] + 1j * w[1]).astype(np.complex64)


def remove_static(samples: np.ndarray) -> np.ndarray:
    """Return the samples with their mean over the symbols removed (a moving-target indicator:
    zero-Doppler clutter, i.e. the static scene, is cancelled; so is a target at rest)."""
    return samples - samples.mean(axis=-1, keepdims=True)


def range_doppler(beam_samples: np.ndarray, window: str = "hann") -> np.ndarray:
    """Return the range-Doppler maps ``(..., N, L)`` complex of beamformed samples ``(..., N, L)``:
    an inverse DFT over subcarriers (range bin ``r`` ↔ delay ``r/(NΔf)``) and a DFT over symbols,
    Doppler-shifted so that bin ``L//2`` is zero Doppler. ``window``: ``hann`` tapers both axes
    (sidelobes −31 dB instead of −13 dB, so a strong target does not light CFAR cells around it,
    at 1.8 dB of SNR per axis and a wider main lobe), ``none`` (unnormalised: a tone of
    amplitude ``b`` then peaks at ``b·N·L``)."""
    if window == "hann":
        N, L = beam_samples.shape[-2:]
        beam_samples = beam_samples * np.outer(hann(N), hann(L)).astype(np.float32)
    x = sfft.ifft(beam_samples, axis=-2, norm="forward", workers=-1)
    x = sfft.fft(x, axis=-1, workers=-1, overwrite_x=True)
    return sfft.fftshift(x, axes=-1)


def hann(n: int) -> np.ndarray:
    """Return the ``n``-point Hann taper without its zero end points."""
    return np.hanning(n + 2)[1:-1]


def notch_bins(num_symbols: int, width: int = 1) -> np.ndarray:
    """Return the ``(L,)`` mask of the zero-Doppler clutter notch (``±width`` bins around bin
    ``L//2``) of a range-Doppler map whose slow-time mean was removed (tapered: the notch
    spreads over the window's main lobe)."""
    m = np.zeros(num_symbols, bool)
    m[num_symbols // 2 - width:num_symbols // 2 + width + 1] = True
    return m


def crlb_delay_doppler(snr_post: np.ndarray, grid: RadarGrid) -> tuple[np.ndarray, np.ndarray]:
    """Return the CRLB stds ``(σ_τ [s], σ_ν [Hz])`` of one path at post-integration SNR
    ``snr_post`` (linear: ``|b|²·M·N·L/σ²``)."""
    N, L = grid.num_subcarriers, grid.num_symbols
    snr = np.asarray(snr_post, dtype=float)
    var_tau = 6.0 / ((2 * np.pi * grid.subcarrier_spacing_hz) ** 2 * snr * max(N * N - 1, 1))
    var_nu = 6.0 / ((2 * np.pi * grid.symbol_interval_s) ** 2 * snr * max(L * L - 1, 1))
    return np.sqrt(var_tau), np.sqrt(var_nu)
