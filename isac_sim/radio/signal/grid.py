"""The OFDM pilot grid and the up-front checks of a signal-model configuration.

Subcarrier ``n = 0 .. N-1`` sits at baseband frequency ``(n - floor(N/2)) * df`` with
``df = B / N`` (Sionna's OFDM convention, ``subcarrier_spacing * fft_size = bandwidth``). A comb
of spacing ``c`` puts pilots on subcarriers ``0, c, 2c, ...``: ``K = ceil(N / c)`` pilots, each
power boosted by ``N / K`` so the symbol carries the energy of a full grid. Pilots spaced
``c * df`` see delay modulo ``1 / (c * df) = N / (c * B)``: the unambiguous delay range.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .delay import cfar_threshold

BYTES_COMPLEX = 8      # complex64 working tensors
_WORKSET_FACTOR = 3.0  # temporaries per element of the largest tensor (measured, see docs)


@dataclass(frozen=True)
class PilotGrid:
    """Pilot subcarriers of one OFDM symbol. Frequencies in Hz, baseband."""

    num_subcarriers: int
    bandwidth_hz: float
    comb: int
    offset: int = 0
    """First pilot subcarrier (a DL-PRS symbol's ``(k_offset + k') mod comb``)."""

    @property
    def spacing_hz(self) -> float:
        """Subcarrier spacing ``df = B / N`` [Hz]."""
        return self.bandwidth_hz / self.num_subcarriers

    @property
    def index(self) -> np.ndarray:
        """``(K,)`` subcarrier indices carrying pilots."""
        return np.arange(self.offset, self.num_subcarriers, self.comb)

    @property
    def num_pilots(self) -> int:
        return len(self.index)

    @property
    def freqs_hz(self) -> np.ndarray:
        """``(K,)`` pilot baseband frequencies [Hz]."""
        return (self.index - self.num_subcarriers // 2) * self.spacing_hz

    @property
    def pilot_spacing_hz(self) -> float:
        return self.comb * self.spacing_hz

    @property
    def unambiguous_delay_s(self) -> float:
        """Delays are seen modulo this [s]: ``1 / (comb * df)``."""
        return 1.0 / self.pilot_spacing_hz

    @property
    def power_boost(self) -> float:
        """Per-pilot power factor ``N / K`` that keeps the symbol energy of a full grid."""
        return self.num_subcarriers / self.num_pilots


def pilot_grid(radio) -> PilotGrid:
    """Return the :class:`PilotGrid` the estimator works on: the one-symbol ``pilot_comb``
    grid, or with a DL-PRS resource (``measurement.signal.prs``) the full comb-1 grid its
    de-staggered symbols give (:mod:`.prs`)."""
    sig = radio.measurement.signal
    comb = 1 if sig.prs is not None else int(sig.pilot_comb)
    return PilotGrid(int(radio.num_subcarriers), float(radio.bandwidth_hz), comb)


def link_bytes(m_bs: int, m_ue: int, sig, grid: PilotGrid) -> float:
    """Return the working set [bytes] of one link: response, sweep and phase-noise tensors."""
    o = sig.beam_oversampling
    k_time = grid.num_subcarriers if sig.phase_noise_linewidth_hz > 0 else grid.num_pilots
    resp = k_time * m_bs * m_ue
    profile = 2 * grid.num_pilots * m_bs * m_ue          # zero-padded per-element delay profile
    sweep = sig.sweep_taps * o * o * m_bs * (o * o * m_ue if m_ue > 1 else 1)
    return _WORKSET_FACTOR * BYTES_COMPLEX * max(resp, sweep) + 2 * BYTES_COMPLEX * profile


def check_signal_config(radio) -> None:
    """Raise ``ValueError("... (fix: ...)")`` where the signal model cannot work as configured.

    Checks: enough pilots for a delay estimate, a pilot grid whose unambiguous range covers
    ``max_delay_s`` when given, and a single link's working set within ``max_memory_mb``.
    """
    sig = radio.measurement.signal
    grid = pilot_grid(radio)
    if grid.num_pilots < 8:
        raise ValueError(f"measurement.signal.pilot_comb: {sig.pilot_comb} leaves "
                         f"{grid.num_pilots} pilots of {radio.num_subcarriers} subcarriers, "
                         "too few for a delay estimate (fix: lower pilot_comb or raise "
                         "num_subcarriers to give at least 8 pilots)")
    if sig.max_delay_s is not None and sig.max_delay_s >= grid.unambiguous_delay_s:
        raise ValueError(
            f"measurement.signal.max_delay_s: {sig.max_delay_s * 1e9:.0f} ns is beyond the "
            f"pilot grid's unambiguous delay range {grid.unambiguous_delay_s * 1e9:.0f} ns "
            f"(= num_subcarriers / (pilot_comb * bandwidth_hz)) (fix: lower pilot_comb, or "
            "raise num_subcarriers at the same bandwidth)")
    m_ue = radio.ue_array.num_elements
    for i, bs in enumerate(radio.base_stations):
        need = link_bytes(bs.array.num_elements, m_ue, sig, grid) / 2 ** 20
        if need > sig.max_memory_mb:
            raise ValueError(
                f"base_stations[{i}].array: one link of the {bs.array.rows}x{bs.array.cols} "
                f"array needs {need:.0f} MiB, more than measurement.signal.max_memory_mb = "
                f"{sig.max_memory_mb:g} (fix: raise max_memory_mb if the machine has the "
                "memory, or use fewer subcarriers, a larger pilot_comb, fewer sweep_taps "
                "or a smaller array)")


def detection_threshold(radio, grid: PilotGrid, array=None) -> float:
    """Return the linear threshold on a component's post-processing SNR: the higher of
    ``detection_snr_db`` and the CFAR threshold for ``false_alarm_prob`` over one link's whole
    search: ``K`` delay cells times the ``M_bs M_ue`` independent (orthogonal) beams of the DFT
    sweep, for each of the ``delay_beams`` beams the extraction visits (a union bound). The
    sweep picks its beams as the strongest of all, so a noise peak there is the maximum over
    that many cells; a threshold over ``K delay_beams`` cells let noise through at ~20x
    ``false_alarm_prob`` on an 8x8 array. ``array`` one base station's array config; default
    the largest of the scenario's (the bound every base station meets)."""
    m = radio.measurement
    if array is None:
        m_bs = max(bs.array.num_elements for bs in radio.base_stations)
    else:
        m_bs = array.num_elements
    cells = grid.num_pilots * m_bs * radio.ue_array.num_elements * m.signal.delay_beams
    return max(10 ** (m.detection_snr_db / 10),
               cfar_threshold(cells, m.signal.false_alarm_prob))


def detection_thresholds(radio, grid: PilotGrid) -> np.ndarray:
    """Return ``(B,)`` each base station's :func:`detection_threshold` (linear)."""
    return np.array([detection_threshold(radio, grid, bs.array) for bs in radio.base_stations])
