"""Spectral efficiency of a link: Shannon, and NR's MCS table under a link abstraction.

* Shannon: ``log2(1 + SNR_k)`` averaged over the subcarriers ``k`` (a wideband OFDM link with
  the channel known at the receiver).
* NR: the highest MCS of TS 38.214 Table 5.1.3.1-2 (MCS index table 2 for PDSCH, up to
  256-QAM) whose spectral efficiency ``Q_m·R`` does not exceed the attenuated Shannon capacity
  ``α·C`` of the link, the link-level abstraction of 3GPP TR 36.942 Annex A.2 (``α = 0.6``
  there for the LTE downlink, here the default of ``comms.shannon_attenuation``); a link whose
  ``α·C`` is below MCS 0 is in outage (no transport block fits).
"""

from __future__ import annotations

import numpy as np

# TS 38.214 Table 5.1.3.1-2: (modulation order Q_m, target code rate R x 1024), MCS 0..27
# (28..31 are reserved for retransmissions)
MCS_TABLE_2 = np.array([
    (2, 120), (2, 193), (2, 308), (2, 449), (2, 602),
    (4, 378), (4, 434), (4, 490), (4, 553), (4, 616), (4, 658),
    (6, 466), (6, 517), (6, 567), (6, 616), (6, 666), (6, 719), (6, 772), (6, 822), (6, 873),
    (8, 682.5), (8, 711), (8, 754), (8, 797), (8, 841), (8, 885), (8, 916.5), (8, 948),
])
MCS_SE = MCS_TABLE_2[:, 0] * MCS_TABLE_2[:, 1] / 1024.0
"""Spectral efficiency ``Q_m·R`` of each MCS [bit/s/Hz]."""


def shannon_se(snr_lin: np.ndarray, axis: int = -1) -> np.ndarray:
    """Return ``mean_k log2(1 + SNR_k)`` [bit/s/Hz] over ``axis`` of the linear SNRs."""
    return np.mean(np.log2(1.0 + np.asarray(snr_lin, dtype=float)), axis=axis)


def nr_mcs(se_shannon: np.ndarray, attenuation: float) -> np.ndarray:
    """Return the MCS index (−1: outage) of TS 38.214 Table 5.1.3.1-2 for links of Shannon
    spectral efficiency ``se_shannon`` [bit/s/Hz]: the highest with ``Q_m·R ≤ α·C``."""
    cap = attenuation * np.asarray(se_shannon, dtype=float)
    return np.searchsorted(MCS_SE, cap, side="right") - 1


def nr_se(mcs: np.ndarray) -> np.ndarray:
    """Return the spectral efficiency [bit/s/Hz] of MCS indices ``mcs`` (0 for −1, outage)."""
    mcs = np.asarray(mcs)
    return np.where(mcs >= 0, MCS_SE[np.clip(mcs, 0, None)], 0.0)
