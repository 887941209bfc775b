"""Beam-training overhead: the share of the air time the swept beams take.

Each swept beam costs one SS/PBCH block of ``ssb_symbols`` OFDM symbols (4, TS 38.211
§7.4.3.1). An OFDM symbol with NR's normal cyclic prefix lasts ``(2048 + 144)/2048 / Δf``
(TS 38.211 §5.3.1, the prefix of the symbols other than the first of each half-subframe), so a
sweep of ``n`` beams every ``period_s`` takes the share

    overhead = n · ssb_symbols · T_sym / period_s

of the serving base station's time, and the data rate is ``(1 − overhead)`` times the link's.
The scenario schema checks with :func:`check_comms_config` that a full sweep fits its period.
"""

from __future__ import annotations

import numpy as np

from .codebook import dft_codebook

CP_FRACTION = 144 / 2048
"""Normal cyclic prefix over the useful symbol (TS 38.211 §5.3.1)."""


def ofdm_symbol_s(subcarrier_spacing_hz: float) -> float:
    """Return the duration of one OFDM symbol with the normal cyclic prefix [s]."""
    return (1.0 + CP_FRACTION) / subcarrier_spacing_hz


def training_overhead(num_beams, ssb_symbols: int, subcarrier_spacing_hz: float,
                      period_s: float) -> np.ndarray:
    """Return the air-time share of sweeping ``num_beams`` beams once per ``period_s`` [s]."""
    return (np.asarray(num_beams, dtype=float) * ssb_symbols
            * ofdm_symbol_s(subcarrier_spacing_hz) / period_s)


def codebook_size(arr, oversampling) -> int:
    """Return the number of visible DFT beams of array config ``arr``."""
    return dft_codebook(arr.rows, arr.cols, arr.spacing_wavelengths, tuple(oversampling)).size


def check_comms_config(comms, radio) -> None:
    """Raise ``ValueError("... (fix: ...)")`` where a ``comms`` section cannot run on ``radio``:
    more rate subcarriers than the grid has, or a full sweep longer than the period."""
    if comms.subcarriers > radio.num_subcarriers:
        raise ValueError(f"comms.subcarriers: {comms.subcarriers} is more than the grid's "
                         f"{radio.num_subcarriers} (radio.num_subcarriers) (fix: use at most "
                         f"{radio.num_subcarriers})")
    period = comms.period_s if comms.period_s is not None else 1.0 / radio.rate_hz
    scs = radio.subcarrier_spacing_hz or radio.bandwidth_hz / radio.num_subcarriers
    for bs in radio.base_stations:
        n = codebook_size(bs.array, comms.codebook.oversampling)
        share = float(training_overhead(n, comms.ssb_symbols, scs, period))
        if share > 1.0:
            raise ValueError(
                f"comms.codebook.oversampling: a full sweep of base station {bs.name}'s {n} beams "
                f"takes {share * period * 1e3:.3g} ms, more than the beam-management period "
                f"{period * 1e3:.3g} ms (fix: lower the oversampling or comms.ssb_symbols, or "
                "raise comms.period_s)")
